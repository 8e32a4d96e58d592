"""The benchmark report (pipeline.report.study): gap closure, goals, tables and figures from
hand-made experiment results, and the direction-accuracy metric against a loop reference; the
run's report (pipeline.report.summary, .gallery): hand-made metrics, the tiny run's artifacts."""

import json
import os
import subprocess
from pathlib import Path

import cv2
import numpy as np
import pytest
from defaults import committed_params

from pipeline import UNCERTAIN
from pipeline.data.prepared import load_prepared
from pipeline.errors import DataError
from pipeline.hulls import load_hulls
from pipeline.predict import load_model
from pipeline.pseudo.io import read_filtered, read_mc
from pipeline.pseudo.quality import direction_accuracy
from pipeline.report.figures import Mark, class_palette, legend_strip
from pipeline.report.gallery import (
    LEGEND,
    STEPS,
    STRIP_SAMPLES,
    TILE,
    gallery_indices,
    read_step_artifacts,
    recursion_gallery,
    samples_strip,
    tile_scale,
)
from pipeline.report.seeds import LEVER_SEED, SELF_TRAINING_SEED
from pipeline.report.study import RunSpec, curves, gap_closed, summarise
from pipeline.report.study_figures import plot_test_curves, plot_unlabeled_curves
from pipeline.report.study_markdown import render_detail, render_markdown
from pipeline.report.summary import (
    build_report,
    read_json,
    read_metrics,
    read_pseudo_metrics,
    summary_means,
)

ROOT = Path(__file__).resolve().parents[1]
CATS = ("car", "chair")


def _metric(v):
    return {"mean": v, "per_category": {c: v for c in CATS}}


def _metrics(mpjpe, l2, miou=0.5):
    split = {"mpjpe": _metric(mpjpe), "stress": _metric(mpjpe / 2), "l2_all": _metric(l2),
             "l2_vis": _metric(l2 - 0.5), "miou": _metric(miou), "n_samples": 10}
    return {"test": split, "unlabeled": json.loads(json.dumps(split))}


def _run(mpjpes, l2s, acc=(0.9, 0.92, 0.95)):
    run = {}
    for i, (m, l) in enumerate(zip(mpjpes, l2s, strict=True)):
        run[f"r{i}"] = {"metrics": _metrics(m, l, 0.4 + 0.01 * i)}
        if i:
            run[f"r{i}"]["filter"] = {"certain_accuracy": _metric(acc[i - 1]),
                                      "certain_fraction": _metric(0.8),
                                      "direction_accuracy": _metric(0.7)}
            run[f"r{i}"]["search"] = {"moved_fraction": _metric(0.5),
                                      "error_before_px": _metric(l + 0.2),
                                      "error_after_px": _metric(l - 0.1 * i)}
    return run


def _digests(runs):
    """What the report keeps of each run: its per-recursion means."""
    return {name: curves(run) for name, run in runs.items()}


SPECS = [
    RunSpec("f10", "fraction", "full", 0.1),
    RunSpec("f100", "fraction", "100 %", 1.0),
    RunSpec("nos", "ablation", "no search", 0.1),
    RunSpec("seed1", "seed", "seed 1", 0.1, seed=1),
    RunSpec("nos1", SELF_TRAINING_SEED, "no search, seed 1", 0.1, seed=1),
    RunSpec("f05", "fraction", "full", 0.05),
]


def test_gap_closed():
    assert gap_closed(16.0, 14.0, 12.0) == pytest.approx(0.5)
    assert gap_closed(16.0, 17.0, 12.0) == pytest.approx(-0.25)
    assert gap_closed(None, 14.0, 12.0) is None
    assert gap_closed(12.0, 12.0, 12.0) is None


def _seed_summary(f10_mpjpe, seed1_mpjpe, nos1_mpjpe):
    """The summary of runs at 10 %: two seeds of each method (seed 0 of self-training fixed),
    the 100 % model; MPJPE per recursion as given."""
    runs = {
        "f10": _run(f10_mpjpe, [12.0, 11.5, 11.0, 10.5]),
        "f100": {"r0": {"metrics": _metrics(12.0, 8.0)}},
        "nos": _run([16.0, 16.0, 16.2, 16.4], [12.0, 12.1, 12.2, 12.3]),
        "seed1": _run(seed1_mpjpe, [12.2, 11.6, 11.1, 10.8]),
        "nos1": _run(nos1_mpjpe, [12.2, 12.2, 12.3, 12.4]),
    }
    return summarise(SPECS, _digests(runs), 0.1, "nos", "f10")


def test_summary_goals_and_report():
    s = _seed_summary([16.0, 15.0, 14.0, 13.5], [16.4, 15.2, 14.4, 13.9],
                      [16.4, 16.3, 16.5, 16.6])
    assert s["missing"] == ["f05"]
    gap_mpjpe, gap_l2, step_mpjpe, step_l2, step_miou, rel, pseudo = s["goals"]
    assert step_l2["met"] is True
    # means over the two full-method seeds: r0 16.2, final 13.7; 100 % model 12.0
    assert gap_mpjpe["measured"] == pytest.approx((16.2 - 13.7) / (16.2 - 12.0))
    assert gap_mpjpe["met"] is True
    assert gap_l2["measured"] == pytest.approx((12.1 - 10.65) / (12.1 - 8.0))
    assert gap_l2["met"] is False
    # every step improves MPJPE on both seeds: met; the worst step is the last (-0.5, -0.5)
    assert step_mpjpe["met"] is True and step_mpjpe["measured"]["step"] == "r2->r3"
    assert step_mpjpe["measured"]["mean"] == pytest.approx(-0.5)
    assert step_miou["met"] is True  # mIoU rises by 0.01 per recursion on both seeds
    st_mean, full_mean = (16.4 + 16.6) / 2, (13.5 + 13.9) / 2
    assert rel["measured"] == pytest.approx((st_mean - full_mean) / st_mean)
    assert rel["met"] is True and "2 paired" in rel["shown"]
    assert pseudo["met"] is True  # accuracy, mIoU rise; target error falls, every recursion
    paired = s["seeds"]["mpjpe"]["paired"]
    assert paired["per_seed"] == pytest.approx({0: 16.4 - 13.5, 1: 16.6 - 13.9})
    assert paired["all_favour_full"] is True
    assert s["seeds"]["mpjpe"]["full"]["std"] == pytest.approx(np.std([13.5, 13.9], ddof=1))
    assert [r["labeled_fraction"] for r in s["table"]] == [0.1, 1.0]
    assert s["spread"]["mpjpe"]["gains"] == pytest.approx([-2.5, -2.5])
    assert s["spread"]["mpjpe"]["final_std"] == pytest.approx(np.std([13.5, 13.9], ddof=1))
    row = next(r for r in s["table"] if r["name"] == "f10")
    assert (row["mpjpe_r0"], row["mpjpe_final"], row["recursions"]) == (16.0, 13.5, 3)
    md = render_markdown(s, {"title": "T", "intro": "i", "sections": [("Departures", "d")]})
    assert "| 10% | 3 | 16.00 | 13.50 | 8.00 | 6.75 |" in md
    assert "| no search | 16.40 |" in md
    assert "| MPJPE | paired difference | 2.90 | 2.70 | 2.80 | 0.14 |" in md
    assert "## Departures" in md and "Planned but without results: f05." in md
    stale = render_markdown({**s, "stale": {"f05": ["train.seed=1 (plan: 0)"]}}, {})
    assert "Planned but without results" not in stale  # f05 ran, with other settings
    assert "- f05: train.seed=1 (plan: 0)" in stale
    for png in (plot_test_curves(s, SPECS), plot_unlabeled_curves(s, SPECS)):
        assert png[:8] == b"\x89PNG\r\n\x1a\n" and len(png) > 10_000
    json.dumps(s)  # JSON-able


def test_a_step_worse_than_its_seed_noise_and_a_seed_where_self_training_wins_fail():
    s = _seed_summary([16.0, 15.0, 15.5, 13.5], [16.4, 15.2, 15.8, 13.9],
                      [16.4, 14.0, 13.8, 13.6])
    _, _, step_mpjpe, _, _, rel, _ = s["goals"]
    # r1 -> r2: +0.5 and +0.6 on the two seeds, std 0.07: worse by more than the noise
    assert step_mpjpe["met"] is False and step_mpjpe["measured"]["step"] == "r1->r2"
    assert s["seeds"]["mpjpe"]["paired"]["all_favour_full"] is False
    assert rel["met"] is False


def test_a_lever_repeated_at_other_seeds_is_paired_with_the_full_method():
    """An ablation with runs of group lever-seed: its finals beside the full method's, the
    paired difference (full - lever), and the goals measured with the lever as the method."""
    specs = [*SPECS, RunSpec("lev", "ablation", "a lever", 0.1),
             RunSpec("lev1", LEVER_SEED, "a lever, seed 1", 0.1, seed=1, repeats="lev"),
             RunSpec("other1", LEVER_SEED, "another lever, seed 1", 0.1, seed=1, repeats="x")]
    runs = {
        "f10": _run([16.0, 15.0, 14.0, 13.5], [12.0, 11.5, 11.0, 10.5]),
        "f100": {"r0": {"metrics": _metrics(12.0, 8.0)}},
        "nos": _run([16.0, 16.0, 16.2, 16.4], [12.0, 12.1, 12.2, 12.3]),
        "seed1": _run([16.4, 15.2, 14.4, 13.9], [12.2, 11.6, 11.1, 10.8]),
        "nos1": _run([16.4, 16.3, 16.5, 16.6], [12.2, 12.2, 12.3, 12.4]),
        "lev": _run([16.0, 14.6, 13.8, 13.0], [12.0, 11.2, 10.6, 10.1]),
        "lev1": _run([16.4, 14.9, 14.1, 13.6], [12.2, 11.4, 10.9, 10.6]),
        "other1": _run([16.4, 16.4, 16.4, 16.4], [12.2, 12.2, 12.2, 12.2]),
    }
    s = summarise(specs, _digests(runs), 0.1, "nos", "f10")
    assert list(s["levers"]) == ["lev"]  # "other1" repeats no ablation that ran
    t = s["levers"]["lev"]["vs_full"]
    assert t["runs"] == {"full": {0: "lev", 1: "lev1"}, "self_training": {0: "f10", 1: "seed1"}}
    assert t["mpjpe"]["paired"]["per_seed"] == pytest.approx({0: 0.5, 1: 0.3})
    assert t["mpjpe"]["paired"]["all_favour_full"] is True  # every seed favours the lever
    gap = s["levers"]["lev"]["goals"][0]  # r0 16.2, lever final 13.3, 100 % model 12.0
    assert gap["measured"] == pytest.approx((16.2 - 13.3) / (16.2 - 12.0))
    rel = s["levers"]["lev"]["goals"][5]
    assert rel["measured"] == pytest.approx((16.5 - 13.3) / 16.5)
    md, detail = render_markdown(s, {"title": "T"}), render_detail(s, {"title": "T"})
    assert "## Across seeds: lev (a lever)" in detail and "Across seeds" not in md
    assert "| MPJPE | paired difference | 0.50 | 0.30 | 0.40 | 0.14 |" in detail
    assert md.count("| goal | measured | met |") == 1 and detail.count("| goal |") == 1
    assert "[benchmark_runs.md](benchmark_runs.md)" in md


def test_training_variants_sit_beside_the_default_of_their_fraction():
    specs = [*SPECS, RunSpec("ft10", "training", "fine-tune", 0.1),
             RunSpec("ft05", "training", "fine-tune", 0.05),
             RunSpec("ft50", "training", "fine-tune", 0.5)]  # no f50 run: no row
    runs = {
        "f10": _run([16.0, 15.0, 14.0, 13.5], [12.0, 11.5, 11.0, 10.5]),
        "f05": _run([18.0, 17.0, 16.5, 16.4], [14.0, 13.5, 13.2, 13.1]),
        "f100": {"r0": {"metrics": _metrics(12.0, 8.0)}},
        "ft10": _run([16.0, 15.5, 15.2, 15.0], [12.0, 11.8, 11.6, 11.4]),
        "ft05": _run([18.0, 17.8, 17.7, 17.6], [14.0, 13.9, 13.8, 13.7]),
        "ft50": _run([15.0, 13.0, 12.5, 12.3], [10.0, 9.0, 8.5, 8.1]),
    }
    s = summarise(specs, _digests(runs), 0.1, "nos", "f10")
    rows = s["training"]
    assert [(r["name"], r["default"]) for r in rows] == [("ft05", "f05"), ("ft10", "f10")]
    r = rows[1]
    assert (r["mpjpe_r0"], r["mpjpe_default"], r["mpjpe_variant"]) == (16.0, 13.5, 15.0)
    assert (r["l2_all_r0"], r["l2_all_default"], r["l2_all_variant"]) == (12.0, 10.5, 11.4)
    # the variant at the ablation fraction is an ablation row too; the others are not
    assert [a["name"] for a in s["ablations"]] == ["f10", "ft10"]
    md = render_markdown(s, {})
    assert "| 5% | fine-tune | 18.00 | 16.40 | 17.60 | 14.00 | 13.10 | 13.70 |" in md
    assert "| 10% | fine-tune | 16.00 | 13.50 | 15.00 | 12.00 | 10.50 | 11.40 |" in md


def test_regression_is_flagged():
    runs = {"f10": _run([16.0, 15.0, 16.5, 16.0], [12.0, 11.0, 11.5, 11.2],
                        acc=(0.95, 0.93, 0.9)),
            "f100": {"r0": {"metrics": _metrics(12.0, 8.0)}},
            "seed1": _run([16.1, 15.1, 16.4, 16.1], [12.0, 11.1, 11.4, 11.3])}
    s = summarise(SPECS, _digests(runs), 0.1, "nos", "f10")
    # r1 -> r2: +1.5 and +1.3, mean +1.4 against a seed std of 0.14
    step = s["goals"][2]["measured"]
    assert step["mean"] == pytest.approx(1.4) and step["std"] == pytest.approx(0.1414, abs=1e-4)
    assert s["goals"][2]["met"] is False
    assert s["goals"][5]["met"] is None  # no self-training run
    assert s["goals"][6]["measured"]["certain-pixel accuracy"] is False
    assert s["goals"][6]["met"] is False


def _slow_direction_accuracy(direction, pred, gt):
    out = []
    for d, p, g in zip(direction, pred, gt, strict=True):
        s = 0.0
        for i in range(len(p)):
            s += d * (p[i, 2] - np.mean(p[:, 2])) * (g[i, 2] - np.mean(g[:, 2]))
        out.append(1.0 if s > 0 else 0.0)
    return out


def test_direction_accuracy_matches_loop():
    rng = np.random.default_rng(0)
    gt = [rng.normal(size=(6, 3)) for _ in range(20)]
    pred = [g * rng.choice([-1, 1], size=(1, 3)) + rng.normal(0, 0.3, (6, 3)) for g in gt]
    direction = rng.choice([-1, 1], size=20).astype(np.int8)
    cats = ["car"] * 10 + ["chair"] * 10
    got = direction_accuracy(direction, pred, gt, cats)
    ref = _slow_direction_accuracy(direction, pred, gt)
    assert got["per_category"]["car"] == pytest.approx(np.mean(ref[:10]))
    assert got["mean"] == pytest.approx((np.mean(ref[:10]) + np.mean(ref[10:])) / 2)


def test_plan_commands_are_valid_experiments():
    """Every planned experiment has a unique name and a `dvc exp run` line whose overrides
    the config accepts (exp_command validates them against params.yaml)."""
    from pph.tools.bench_plan import exp_command, load_plan

    loaded = load_plan()
    specs = loaded.experiments
    names = [s.name for s in specs]
    assert len(names) == len(set(names))
    assert loaded.reference in names and loaded.self_training in names
    fractions = sorted(s.labeled_fraction for s in specs if s.group == "fraction")
    assert fractions == [0.05, 0.1, 0.5, 1.0]
    assert all(s.labeled_fraction == loaded.ablation_fraction for s in specs
               if s.group in ("ablation", "seed"))
    # every recursion-training variant has a default run of its fraction to sit beside
    assert {s.labeled_fraction for s in specs if s.group == "training"} <= set(fractions)
    for s in specs:
        argv = exp_command(s, loaded)
        assert argv[:5] == ["dvc", "exp", "run", "-n", s.name]
        assert f"data.labeled_fraction={s.labeled_fraction!r}" in argv
        assert all(o in argv or f"++{o}" in argv for o in s.overrides)  # ++: a key added


def test_plan_names_each_labeled_share_once():
    from typer.testing import CliRunner

    from pph.tools.benchmark import app

    res = CliRunner().invoke(app, ["plan"])
    assert res.exit_code == 0, res.output
    heads = [line for line in res.stdout.splitlines() if line.startswith("# ")]
    assert heads[1] == "# bench-f100: 100 % labels"
    # every line names its labeled share exactly once
    assert all(line.replace("% labels", "%labels").count("%labels") == 1 for line in heads)


def test_plane_choice_stats_matches_counting():
    from pipeline.report.search_choices import plane_choice_stats

    cats = ["car", "car", "chair"]
    plane = [np.array([0, 1, -1, 1]), np.array([1, 1, 2, -1]), np.array([0, 0, 3])]
    cand = [np.array([0, 3, -1, 0]), np.array([2, 0, 0, -1]), np.array([1, 0, 0])]
    d = plane_choice_stats(cats, plane, cand, {"chair": 4, "car": 3})
    assert list(d["plane_share"]) == ["car", "chair"]  # name order, as benchmark.json's
    assert d["no_plane"] == pytest.approx(2 / 11)
    assert d["exploratory_win"] == pytest.approx(3 / 9)  # (3, 2, 1) among 9 with a plane
    assert d["plane_share"]["car"] == [0.125, 0.5, 0.125]
    assert d["plane_share"]["chair"] == [round(2 / 3, 4), 0.0, 0.0, round(1 / 3, 4)]


def _dvc_repo(path):
    """A Git repository with DVC initialised in ``path``; its ``git(*args, date=None)``
    (``date``: the commit's date)."""
    from dvc.repo import Repo

    def git(*args, date=None):
        env = {**os.environ, "GIT_AUTHOR_NAME": "t", "GIT_AUTHOR_EMAIL": "t@t",
               "GIT_COMMITTER_NAME": "t", "GIT_COMMITTER_EMAIL": "t@t"}
        if date:
            env |= {"GIT_AUTHOR_DATE": date, "GIT_COMMITTER_DATE": date}
        return subprocess.run(["git", *args], cwd=path, check=True, capture_output=True,
                              text=True, env=env).stdout.strip()

    git("init", "-q")
    Repo.init(str(path)).close()
    return git


def _exp(git, name, baseline, date=None):
    """Commit the tree as experiment ``name`` of commit ``baseline``, the way DVC keeps one
    (refs/exps/<baseline[:2]>/<baseline[2:]>/<name>), and move HEAD back to ``baseline``."""
    git("add", "-A")
    git("commit", "-q", "--allow-empty", "-m", name, date=date)
    ref = f"refs/exps/{baseline[:2]}/{baseline[2:]}/{name}"
    git("update-ref", ref, "HEAD")
    git("reset", "-q", "--soft", baseline)
    return ref


def test_runs_are_read_from_experiment_refs(tmp_path, monkeypatch):
    """`pph benchmark report` lists the experiments of every baseline through DVC (the newest
    run of each name) and reads each one's metric files at its revision (dvc.api's
    DVCFileSystem), without touching the workspace."""
    from pph.tools.bench_runs import Experiment, experiment_refs, read_run

    monkeypatch.setenv("DVC_NO_ANALYTICS", "1")
    git = _dvc_repo(tmp_path)
    (tmp_path / "params.yaml").write_text("a: 1\n")
    git("add", "-A")
    git("commit", "-qm", "baseline")
    first = git("rev-parse", "HEAD")
    r0 = tmp_path / "reports" / "r0"
    r0.mkdir(parents=True)
    # today's layout: the headline metrics.json and the full tree beside it, which is read
    (r0 / "per_category.json").write_text(json.dumps(_metrics(16.0, 12.0)))
    (r0 / "metrics.json").write_text(json.dumps({"test": {"mpjpe": 99.0},
                                                 "unlabeled": {"mpjpe": 99.0}}))
    newest = _exp(git, "bench-f10", first, date="2030-01-02T00:00:00")
    (r0 / "per_category.json").write_text(json.dumps(_metrics(17.0, 12.0)))
    git("commit", "-qam", "next baseline")
    older = _exp(git, "bench-f10", git("rev-parse", "HEAD"), date="2030-01-01T00:00:00")
    other = _exp(git, "bench-f05", first)
    monkeypatch.chdir(tmp_path)
    refs = experiment_refs()
    assert refs == {"bench-f10": Experiment(newest, git("rev-parse", newest)),
                    "bench-f05": Experiment(other, git("rev-parse", other))}
    assert older != newest
    run = read_run(refs["bench-f10"].ref)
    assert list(run) == ["r0"] and run["r0"]["metrics"]["test"]["mpjpe"]["mean"] == 16.0
    assert "filter" not in run["r0"]
    assert read_run(older)["r0"]["metrics"]["test"]["mpjpe"]["mean"] == 17.0
    assert read_run(newest, ("r1",)) == {}
    assert (r0 / "per_category.json").read_text() == json.dumps(_metrics(17.0, 12.0))


def test_search_choices_come_from_the_previous_report_when_the_cache_lacks_the_targets(
    monkeypatch, capsys
):
    """An experiment's outputs stay in the cache of the machine that ran it; a clone with its
    refs re-renders the committed "Search choices" table from the report that had them, and
    without one leaves out only the recursions it cannot read, with a warning."""
    import dvc.api

    from pph.tools.bench_runs import search_diagnostics

    def missing(path, rev=None, mode="r"):
        raise FileNotFoundError(path)

    monkeypatch.setattr(dvc.api, "open", missing)
    known = {"r1": {"no_plane": 0.5}, "r3": {"no_plane": 0.25}}
    assert search_diagnostics("refs/exps/x/bench-f10", known=known) == known
    assert capsys.readouterr().err.count("not readable") == 1  # r2: neither cache nor report
    assert search_diagnostics("refs/exps/x/bench-f10") == {}


def test_partial_runs_read_only_their_recursions():
    """The 100 % run reproduces evaluate_r0 only; its ref's older reports/r1.. are ignored."""
    from pph.tools.bench_plan import plan
    from pph.tools.bench_runs import RECURSIONS, recursions_of

    specs = {s.name: s for s in plan()}
    assert recursions_of(specs["bench-f100"]) == ("r0",)
    assert recursions_of(specs["bench-f10"]) == RECURSIONS
    assert recursions_of(RunSpec("x", "fraction", "x", 0.1,
                                 targets=("evaluate@r2",))) == ("r2",)


def test_added_recursions_are_read_and_planned(tmp_path):
    """bench-r5 adds r4 and r5 after params.yaml's recursions: DVC's override adds them (and
    sets them again in a workspace that has them), the config accepts them, the report reads
    their metrics, and a run's params.yaml with them is the plan's."""
    import itertools
    import shutil

    import yaml
    from dvc.utils.hydra import apply_overrides

    from pph.config import flatten as flatten_params
    from pph.config import load_config
    from pph.tools.bench_plan import exp_command, plan
    from pph.tools.bench_runs import RECURSIONS, head_params, recursions_of, settings_mismatch

    spec = {s.name: s for s in plan()}["bench-r5"]
    assert recursions_of(spec) == (*RECURSIONS, "r4", "r5")
    assert recursions_of(RunSpec("x", "ablation", "x", 0.1, overrides=spec.overrides,
                                 targets=("evaluate@r5",))) == ("r5",)
    params = tmp_path / "params.yaml"
    shutil.copy(committed_params(), params)
    argv = exp_command(spec)
    sets = [v for k, v in itertools.pairwise(argv) if k == "-S"]
    assert [s for s in sets if s.startswith("++")] == [
        "++recursions.r4.prev=r3", "++recursions.r5.prev=r4"]  # only the keys params.yaml lacks
    for _ in range(2):  # the second time over a params.yaml that already has them
        apply_overrides(str(params), sets)
    cfg = load_config(params)
    assert {k: v.prev for k, v in cfg.recursions.items()} == {
        "r1": "r0", "r2": "r1", "r3": "r2", "r4": "r3", "r5": "r4"}
    run = dict(flatten_params(yaml.safe_load(params.read_text())))
    assert settings_mismatch(run, spec, head_params()) == []
    del run["recursions.r5.prev"]
    assert settings_mismatch(run, spec, head_params()) == [
        "recursions.r5.prev=missing (plan: 'r4')"]


def _write_reports(tmp_path, names):
    for i, name in enumerate(names):
        (tmp_path / name).mkdir()
        (tmp_path / name / "per_category.json").write_text(
            json.dumps(_metrics(16.0 - i, 12.0 - i)))
    return tmp_path


def test_run_report_reads_metrics_and_refuses_a_missing_or_broken_one(tmp_path):
    reports = _write_reports(tmp_path, ["r0", "r1"])
    results = read_metrics(reports, ["r0", "r1"])
    assert list(results) == ["baseline", "r0", "r1"] and results["baseline"] is None
    assert read_pseudo_metrics(reports, ["r1"]) == {"r1": {"filter": None, "search": None}}
    with pytest.raises(DataError, match=r"r2/per_category\.json: missing \(run evaluate for r2\)"):
        read_metrics(reports, ["r0", "r2"])
    (reports / "r1" / "filter.json").write_text("{broken")
    with pytest.raises(DataError, match=r"filter\.json: not valid JSON"):
        read_json(reports / "r1" / "filter.json")


def test_run_report_without_galleries(tmp_path):
    reports = _write_reports(tmp_path, ["r0"])
    results = read_metrics(reports, ["r0"])
    means = {"mpjpe": 16.0, "stress": 8.0, "l2_all": 12.0, "l2_vis": 11.5, "miou": 0.5}
    assert summary_means(results) == {"r0": {"test": means, "unlabeled": means}}
    hulls = load_hulls("synthetic")
    # without recursions with pseudo-labels there is no gallery: no samples are read
    report = build_report(results, {}, None, hulls, tmp_path, "synthetic", 0.1, 4)
    heading = f"# PPH results (synthetic, 10% labels, hull set {hulls.name})\n"
    assert report.summary_md.startswith(heading)
    assert report.test_table in report.summary_md and "| r0 | 16.00 |" in report.test_table
    assert "## mpjpe per category (test)" in report.summary_md
    assert "Pseudo-labels step by step" not in report.summary_md
    assert report.recursions_csv.splitlines()[1].startswith("0,r0,16,8,12,")
    assert json.loads(report.summary_json) == summary_means(results)
    assert list(report.galleries) == ["recursions.png"]
    assert report.galleries["recursions.png"][:8] == b"\x89PNG\r\n\x1a\n"


HEADER = 26  # the header strip (24 px captions and the top padding) above the tiles


def _legend_rows(picture: np.ndarray) -> int:
    """Height of the legend below the tiles: as the legend of the picture's width."""
    return legend_strip(picture.shape[1], LEGEND).shape[0]


def _tile(picture: np.ndarray, row: int, column: int, tile: int):
    """Tile (row, column) of a gallery: the header strip, then 2 px padded tiles."""
    top = HEADER + 2 + row * (tile + 2)
    left = 2 + column * (tile + 2)
    return picture[top : top + tile, left : left + tile]


def test_legend_strip_wraps_its_entries_to_the_width():
    marks = [Mark(kind, (200, 30, 30), f"entry {i} {kind}")
             for i, kind in enumerate(("swatch", "dot", "ring", "arrow", "outline"))]
    wide, narrow = legend_strip(2000, marks), legend_strip(200, marks)
    assert wide.shape == (28, 2000, 3) and narrow.shape == (5 * 24 + 4, 200, 3)  # one per row
    assert (wide[:, :, 0] == 200).any() and (wide == 255).any()  # marks and white text
    assert not (wide[:, 1000:] != 40).any()  # nothing beyond the entries
    with pytest.raises(ValueError, match="unknown kind 'star'"):
        legend_strip(100, [Mark("star", (0, 0, 0), "x")])


def test_gallery_shows_each_step_of_the_tiny_run(tiny_pipeline):
    root = tiny_pipeline.root
    hulls = load_model(root / "models/r0/model.pt").hulls
    train = load_prepared(root / "data/prepared/train.parquet", hulls)
    unlabeled = train.subset(~train.is_labeled)
    n = 5
    scale = tile_scale(unlabeled.images.shape[1])
    shown = unlabeled.subset(gallery_indices(len(unlabeled), n))
    steps = read_step_artifacts(root / "data/r1", shown, hulls)
    picture = recursion_gallery(hulls, shown, steps)
    tile = unlabeled.images.shape[1] * scale
    assert picture.dtype == np.uint8 and abs(tile - TILE) < unlabeled.images.shape[1]
    body = HEADER + 2 + n * (tile + 2)
    assert picture.shape == (body + _legend_rows(picture), 2 + len(STEPS) * (tile + 2), 3)
    np.testing.assert_array_equal(picture[body:], legend_strip(picture.shape[1], LEGEND))
    mc = read_mc(root / "data/r1/mc", shown, hulls)
    filtered = read_filtered(root / "data/r1/filtered", shown)
    palette = class_palette(hulls.num_classes)
    for j in range(n):
        certain = np.where(mc.certain[j], mc.labels[j], UNCERTAIN).astype(np.uint8)
        for column, labels in ((1, certain), (3, filtered.pseudo_labels[j])):
            blend = np.where((labels > 0)[..., None],
                             0.3 * shown.images[j] + 0.7 * palette[labels], shown.images[j])
            expected = np.repeat(np.repeat(blend.astype(np.uint8), scale, 0), scale, 1)
            np.testing.assert_array_equal(_tile(picture, j, column, tile), expected)
    # the same samples in every recursion: the strip's blocks agree for the same artifacts
    strip = samples_strip(hulls, shown, {"r1": steps, "again": steps})
    rows = min(n, STRIP_SAMPLES)
    assert strip.shape == (HEADER + 2 + rows * (tile + 2) + _legend_rows(strip),
                           2 + 5 * (tile + 2), 3)
    for j in range(rows):
        for c in (1, 2):
            np.testing.assert_array_equal(_tile(strip, j, c, tile), _tile(strip, j, c + 2, tile))
        np.testing.assert_array_equal(_tile(strip, j, 1, tile), _tile(picture, j, 3, tile))
    results = {"baseline": None, "r0": _metrics(16.0, 12.0), "r1": _metrics(15.0, 11.0)}
    report = build_report(results, {"r1": {"filter": None, "search": None}}, unlabeled, hulls,
                          root / "data", "synthetic", 0.5, 5)
    assert sorted(report.galleries) == ["r1.png", "recursions.png", "samples.png"]
    decoded = cv2.imdecode(np.frombuffer(report.galleries["r1.png"], np.uint8), cv2.IMREAD_COLOR)
    assert decoded.shape[:2] == picture.shape[:2]
    np.testing.assert_array_equal(decoded[..., ::-1], picture)  # lossless
    assert "![r1 gallery](galleries/r1.png)" in report.summary_md
    assert "![the same samples across recursions](galleries/samples.png)" in report.summary_md


def test_a_run_made_with_other_settings_than_the_plan_is_found(tmp_path, monkeypatch):
    """The report leaves out an experiment whose ref's params.yaml differs from the plan's run
    (HEAD's params.yaml with the plan's overrides): one of the overrides (it ran before the
    budget changed), a default, a key it lacks (made before the key existed) or one HEAD lacks;
    and says which."""
    import copy
    import shutil

    import yaml

    from pph.tools import bench_runs
    from pph.tools.bench_plan import exp_settings, load_plan
    from pph.tools.bench_runs import ref_params
    from pph.tools.bench_runs import settings_mismatch as mismatch

    loaded = load_plan()

    def settings_mismatch(ref, spec):
        return mismatch(ref_params(ref), spec, loaded=loaded)

    spec = next(s for s in loaded.experiments if s.name == "bench-no-search")
    with open(committed_params()) as fh:
        params = yaml.safe_load(fh)
    head = copy.deepcopy(params)
    for setting in exp_settings(spec, loaded):
        key, value = setting.split("=", 1)
        *path, last = key.split(".")
        node = params
        for part in path:
            node = node[part]
        node[last] = yaml.safe_load(value)

    monkeypatch.setenv("DVC_NO_ANALYTICS", "1")
    git = _dvc_repo(tmp_path)

    def commit(name, tree):
        (tmp_path / "params.yaml").write_text(yaml.safe_dump(tree))
        git("add", "-A")
        git("commit", "-qm", name)
        git("update-ref", f"refs/exps/x/{name}", "HEAD")

    commit("now", params)
    before = copy.deepcopy(params)
    before["train"]["recursion_epochs"] = 3
    commit("before", before)
    older = copy.deepcopy(params)
    del older["train"]["balance_unlabeled_seg"]
    older["train"]["retired_key"] = 1
    older["evaluate"]["batch_size"] = params["evaluate"]["batch_size"] + 1
    commit("older", older)
    commit("head", head)  # HEAD: the committed defaults, which the plan's runs start from
    shutil.copytree("profiles", tmp_path / "profiles")  # the plan reads them from the cwd
    monkeypatch.chdir(tmp_path)
    assert settings_mismatch("refs/exps/x/now", spec) == []
    planned = dict(s.split("=", 1) for s in exp_settings(spec, loaded))["train.recursion_epochs"]
    assert settings_mismatch("refs/exps/x/before", spec) == [
        f"train.recursion_epochs=3 (plan: {planned})"]
    balance = params["train"]["balance_unlabeled_seg"]
    batch = params["evaluate"]["batch_size"]
    others = ["train.retired_key=1 (plan: no such key)",
              f"evaluate.batch_size={batch + 1} (plan: {batch})"]
    # a key the run lacks matches only the value that reproduces the code before the key
    monkeypatch.setattr(bench_runs, "ADDED_KEYS", {"train.balance_unlabeled_seg": not balance})
    assert sorted(settings_mismatch("refs/exps/x/older", spec)) == sorted([
        f"train.balance_unlabeled_seg=missing (plan: {balance!r})", *others])
    monkeypatch.setattr(bench_runs, "ADDED_KEYS", {"train.balance_unlabeled_seg": balance})
    assert sorted(settings_mismatch("refs/exps/x/older", spec)) == sorted(others)
    (tmp_path / "params.yaml").unlink()
    git("commit", "-qam", "no params")
    git("update-ref", "refs/exps/x/none", "HEAD")
    assert ref_params("refs/exps/x/none") is None
    assert mismatch(None, spec, loaded=loaded) == ["params.yaml (not in the run)"]


def test_runs_come_from_their_ref_else_their_committed_record(tmp_path, monkeypatch):
    """A clone has no refs/exps: the report reads each experiment's committed record
    (reports/benchmark/runs/NAME.json); a ref run with the plan's params replaces it; a record
    run with other params is left out as stale; a broken record is one clear error."""
    import shutil

    import yaml

    from pipeline.errors import UserError
    from pph.config import flatten
    from pph.tools.bench_plan import load_plan
    from pph.tools.bench_runs import (
        collect_runs,
        planned_params,
        read_record,
        record_json,
        record_path,
    )

    with open(committed_params()) as fh:
        head = yaml.safe_load(fh)
    loaded = load_plan()  # the shipped plan, read before leaving the repository
    shutil.copytree("profiles", tmp_path / "profiles")
    monkeypatch.setenv("DVC_NO_ANALYTICS", "1")
    git = _dvc_repo(tmp_path)
    (tmp_path / "params.yaml").write_text(yaml.safe_dump(head))
    git("add", "-A")
    git("commit", "-qm", "head")
    monkeypatch.chdir(tmp_path)
    specs = [s for s in loaded.experiments if s.name in ("bench-f10", "bench-no-search")]
    runs_dir = tmp_path / "runs"
    runs_dir.mkdir()
    kept = {"name": "bench-no-search", "ref": "refs/exps/gone/bench-no-search",
            "commit": "c0ffee", "source": "migrated",
            "params": planned_params(specs[1], head, loaded),
            "digest": curves(_run([16.0, 16.1], [12.0, 12.1]))}
    record_path("bench-no-search", runs_dir).write_text(record_json(kept))
    old = dict(kept, name="bench-f10", params={**planned_params(specs[0], head, loaded),
                                                "search.n_rounds": 3})
    record_path("bench-f10", runs_dir).write_text(record_json(old))

    records, stale = collect_runs(specs, head, runs_dir, loaded)
    assert list(records) == ["bench-no-search"] and records["bench-no-search"] == kept
    assert stale == {"bench-f10": [f"search.n_rounds=3 (plan: {head['search']['n_rounds']})"]}

    # a run of the plan's params on a ref replaces the stale record, with its metric files
    params = yaml.safe_load(yaml.safe_dump(head))
    for key, value in planned_params(specs[0], head, loaded).items():
        *path, last = key.split(".")
        node = params
        for part in path:
            node = node[part]
        node[last] = value
    assert dict(flatten(params)) == planned_params(specs[0], head, loaded)
    (tmp_path / "params.yaml").write_text(yaml.safe_dump(params))
    for r, m in (("r0", 16.0), ("r1", 14.5)):
        (tmp_path / "reports" / r).mkdir(parents=True)
        # a run from before the headline/detail split: its full tree is in metrics.json
        (tmp_path / "reports" / r / "metrics.json").write_text(json.dumps(_metrics(m, 12.0)))
    ref = _exp(git, "bench-f10", git("rev-parse", "HEAD"))
    records, stale = collect_runs(specs, head, runs_dir, loaded)
    assert stale == {} and records["bench-f10"]["source"] == "ref"
    assert (records["bench-f10"]["ref"], records["bench-f10"]["commit"]) == (
        ref, git("rev-parse", ref))
    assert records["bench-f10"]["digest"]["test"]["mpjpe"] == [16.0, 14.5]
    assert list(records["bench-f10"]["stage_files"]) == ["r0", "r1"]

    # its record, once written, gives the same digest from the metric files it holds
    record_path("bench-f10", runs_dir).write_text(record_json(records["bench-f10"]))
    assert read_record("bench-f10", runs_dir) == records["bench-f10"]

    record_path("bench-no-search", runs_dir).write_text('{"name": "bench-no-search"}')
    with pytest.raises(UserError, match=r"bench-no-search.json: not the benchmark record of "
                                        r"bench-no-search \(no ref, commit, params, digest\)"):
        read_record("bench-no-search", runs_dir)


def test_throughput_section_quotes_both_benchmarks():
    from pipeline.report.throughput import throughput_markdown

    train = {
        "settings": {"params": "git abc:params.yaml", "batch_size": 32, "image_size": 64},
        "images_per_second": {"today": 160.0, "reference": 80.0},
        "median_seconds_per_step": {"today": 0.2, "reference": 0.4},
        "reference": "0123abc", "speedup": 2.0, "goal_speedup": 2.0, "goal_met": True,
        "torch_threads": 2,
        "numerics": "avx2", "phase_seconds": {"forward": 0.05, "backward": 0.12},
        "top_ops_ms_per_step": {"aten::mm": 38.7}, "machine": "a CPU",
    }
    recursion = {"settings": {"params": {"today": "git abc:params.yaml"}, "recursion": "r1"},
                 "stage_seconds": {"infer": 20.0, "train": 90.0}, "total_seconds": 110.0,
                 "goal_seconds": 120.0, "goal_seconds_met": True, "quick": False,
                 "machine": "a CPU", "torch_threads": 2}
    text = throughput_markdown(train, recursion)
    assert "160.0 images/s (200 ms per step) against 80.0 images/s (400 ms)" in text
    assert "2.00x (goal 2x: met)" in text and "forward 50.0, backward 120.0" in text
    assert "`mm` 38.7" in text and "a CPU" in text
    assert "110.0 s (goal 120 s: met); per stage, s: infer 20.0, train 90.0." in text
    missing = throughput_markdown(None, None)
    assert "benchmarks.bench_train" in missing and "benchmarks.bench_recursion" in missing


def test_pseudo_table_shows_the_object_columns_where_a_run_has_them():
    """Runs made before the filter reported the object's share keep records without those
    keys (curves leaves them out); their rows show – and the others' show the figures."""
    from pipeline.report.study_markdown import _pseudo_tables

    old = _run([16.0, 15.0], [12.0, 11.0])
    new = _run([16.0, 15.0], [12.0, 11.0])
    new["r1"]["filter"].update(object_certain_fraction=_metric(0.25),
                               object_certain_accuracy=_metric(0.4),
                               background_certain_accuracy=_metric(0.99))
    digests = _digests({"old": old, "new": new})
    assert "object_certain_accuracy" not in digests["old"]["pseudo"]
    assert digests["new"]["pseudo"]["object_certain_accuracy"] == [None, 0.4]
    lines = _pseudo_tables({"runs": digests})
    header = next(line for line in lines if line.startswith("| run |")).split("|")
    rows = {line.split("|")[1].strip(): dict(zip(header, line.split("|"), strict=True))
            for line in lines if "| r1 |" in line}
    assert rows["new"][" object acc. "].strip() == "40.0%"
    assert rows["new"][" object px certain "].strip() == "25.0%"
    assert rows["old"][" object acc. "].strip() == "–"


def test_the_report_takes_timings_from_the_committed_record_unless_asked(tmp_path, monkeypatch):
    """`make bench` rewrites reports/bench/ with this machine's timings; `pph benchmark report`
    renders the committed ones, so it leaves git status clean, and --local-timings says so."""
    from pph.tools.benchmark import throughput_section

    bench = tmp_path / "reports" / "bench"
    bench.mkdir(parents=True)
    for name in ("train.json", "recursion.json"):
        (bench / name).write_text((ROOT / "reports" / "bench" / name).read_text())
    git = ["git", "-c", "user.name=t", "-c", "user.email=t@t"]
    for cmd in (["init", "-q"], ["add", "-A"], ["commit", "-qm", "timings"]):
        assert subprocess.run([*git, *cmd], cwd=tmp_path).returncode == 0
    local = json.loads((bench / "train.json").read_text())
    committed_machine = local["machine"]
    local["machine"] = "a laptop that ran make bench"
    (bench / "train.json").write_text(json.dumps(local))
    monkeypatch.chdir(tmp_path)
    text = throughput_section(local=False)
    assert committed_machine in text and "a laptop" not in text
    assert text.startswith("From the committed `reports/bench/train.json`")
    text = throughput_section(local=True)
    assert "a laptop that ran make bench" in text and "--local-timings" in text
