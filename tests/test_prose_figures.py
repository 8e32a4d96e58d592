"""Figures written in README.md and docs/ against the data they quote (reports/benchmark.json),
so prose cannot say "five" above a table that marks four."""

from __future__ import annotations

import json
import re
import statistics
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
BENCHMARK = json.loads((ROOT / "reports/benchmark.json").read_text())
README = " ".join((ROOT / "README.md").read_text().split())  # one line: prose wraps anywhere
NUMERICS = " ".join((ROOT / "docs/numerics.md").read_text().split())
WORDS = ["zero", "one", "two", "three", "four", "five", "six", "seven", "eight", "nine"]
FULL = ("bench-f10", "bench-seed1", "bench-seed2")
SELF_TRAINING = ("bench-no-search", "bench-no-search-seed1", "bench-no-search-seed2")


def _found(pattern: str, text: str) -> tuple[str, ...]:
    match = re.search(pattern, text)
    assert match, f"not found: {pattern}"
    return match.groups()


def _mean(runs: tuple[str, ...], metric: str, index: int) -> float:
    return statistics.mean(BENCHMARK["runs"][name]["test"][metric][index] for name in runs)


def test_readme_counts_the_goal_rows_the_report_marks():
    met, total = _found(r"(\w+) of the (\w+) goal rows are met", README)
    goals = BENCHMARK["goals"]
    assert WORDS.index(met.lower()) == sum(g["met"] for g in goals)
    assert WORDS.index(total.lower()) == len(goals)
    unmet = _found(r"why the other (\w+) \(", README)[0]
    assert WORDS.index(unmet) == len(goals) - sum(g["met"] for g in goals)


def test_readme_says_how_many_runs_the_report_holds():
    from pipeline.report.label_choice import GROUPS
    from pph.tools.benchmark import plan

    found, planned = map(int, _found(r"from (\d+) runs of the plan's (\d+)", README))
    assert found == len(BENCHMARK["runs"]) and planned == len(plan())
    missing = BENCHMARK["missing"]
    assert len(missing) == planned - found
    lacking = re.search(r"the (\d+) it lacks (?:are|is) the label-choice measurement's", README)
    if missing:  # README says how many are missing, and they are the label choice's
        assert lacking and int(lacking[1]) == len(missing)
        assert {s.group for s in plan() if s.name in missing} <= set(GROUPS)
    else:
        assert lacking is None


def test_readme_headline_figures_are_the_seed_means():
    mpjpe = _found(r"test MPJPE from ([\d.]+) to ([\d.]+)", README)
    l2 = _found(r"2D L2 from ([\d.]+) to ([\d.]+)", README)
    assert mpjpe == (f"{_mean(FULL, 'mpjpe', 0):.2f}", f"{_mean(FULL, 'mpjpe', -1):.2f}")
    assert l2 == (f"{_mean(FULL, 'l2_all', 0):.2f}", f"{_mean(FULL, 'l2_all', -1):.2f}")
    ends = _found(r"plain self-training ends at ([\d.]+) / ([\d.]+)", README)
    assert ends == (f"{_mean(SELF_TRAINING, 'mpjpe', -1):.2f}",
                    f"{_mean(SELF_TRAINING, 'l2_all', -1):.2f}")
    paired = BENCHMARK["seeds"]["mpjpe"]["paired"]
    diff = _found(r"paired MPJPE difference ([\d.]+) \+- ([\d.]+), ([\d.]+) % relative", README)
    relative = next(g["measured"] for g in BENCHMARK["goals"] if "self-training" in g["goal"])
    assert diff == (f"{paired['mean']:.2f}", f"{paired['std']:.2f}", f"{100 * relative:.1f}")
    assert paired["all_favour_full"] and "worse than the full method on every seed" in README


def test_numerics_quotes_the_seed_spread_tolerance_reads():
    spread = BENCHMARK["spread"]
    found = _found(r"recursion 0: MPJPE ([\d.]+), L2 ([\d.]+) px; final recursion: ([\d.]+) and "
                   r"([\d.]+) px", NUMERICS)
    assert found == tuple(f"{spread[m][k]:.2f}" for k in ("r0_std", "final_std")
                          for m in ("mpjpe", "l2_all"))


def _dvc_view(tmp_path: Path, *command: str) -> list[str]:
    """The lines ``dvc COMMAND`` prints for the committed dvc.yaml, params.yaml and metrics."""
    import os
    import subprocess
    import sys

    from defaults import committed_params

    def committed(path: str) -> str:
        return subprocess.run(["git", "show", f"HEAD:{path}"], cwd=ROOT, capture_output=True,
                              text=True, check=True).stdout

    tracked = subprocess.run(["git", "ls-files", "reports"], cwd=ROOT, capture_output=True,
                             text=True, check=True).stdout.split()
    for path in ["dvc.yaml", *(p for p in tracked if p.endswith("/metrics.json"))]:
        (tmp_path / path).parent.mkdir(parents=True, exist_ok=True)
        (tmp_path / path).write_text(committed(path))
    (tmp_path / "params.yaml").write_text(committed_params().read_text())
    dvc = [sys.executable, "-m", "dvc"]
    subprocess.run([*dvc, "init", "--no-scm", "-q"], cwd=tmp_path, check=True)
    res = subprocess.run([*dvc, *command], cwd=tmp_path, capture_output=True, text=True,
                         check=True, env={**os.environ, "COLUMNS": "1000"})
    return res.stdout.rstrip("\n").split("\n")


def test_readme_gives_the_width_of_dvc_metrics_show(tmp_path):
    lines = _dvc_view(tmp_path, "metrics", "show")
    width = max(map(len, lines))
    assert width <= 200  # fits a terminal of 200 columns (issue #44)
    assert len(lines) == 1 + len([p for p in (tmp_path / "reports").iterdir() if p.is_dir()])
    stated = int(_found(r"prints one row per model in (\d+) columns", README)[0])
    assert stated == width


def test_readme_gives_the_size_of_dvc_dag(tmp_path):
    lines = _dvc_view(tmp_path, "dag")
    rows, cols = map(int, _found(r"ASCII art, (\d+) lines and more than (\d+) columns", README))
    assert rows == len(lines) and max(map(len, lines)) > cols


def test_readme_says_which_way_the_label_choice_went():
    """README's warning names the seeds whose suggested arm lost to its random arm, by how
    much the suggested arms' mean MPJPE is higher over them, and the MPJPE of the arms without
    the uncertain-pixel part beside their random arms."""
    choice = BENCHMARK["label_choice"]
    pairs = choice["pairs"]
    seeds = _found(r"on the benchmark's seeds? ([\d, and]+) the 50 suggested labels trained a "
                   r"worse model than 50 drawn at random", README)[0]
    named = [int(k) for k in re.findall(r"\d+", seeds)]
    assert named == [p["seed"] for p in pairs if p["diff"] > 0] and named
    higher, count = _found(r"final test MPJPE ([\d.]+) % higher over the (\w+) seeds", README)
    assert choice["rel"] < 0 and higher == f"{-100 * choice['rel']:.1f}"
    assert WORDS.index(count) == len(pairs)
    # the arms without the uncertain-pixel part against their seeds' random arms
    seeds, pairs = _found(r"without it the picks on seeds ([\d, and]+) end level with the random "
                          r"ones or just below them \(MPJPE ([\d./ and]+)\)", README)
    dropped = [a for a in choice["ablations"] if "without the uncertain-pixel part" in a["label"]]
    assert [int(k) for k in re.findall(r"\d+", seeds)] == [a["seed"] for a in dropped]
    assert re.findall(r"([\d.]+) / ([\d.]+)", pairs) == [
        (f"{a['mpjpe']:.2f}", f"{a['mpjpe'] - a['vs_random']:.2f}") for a in dropped]
    assert all(-0.5 < a["vs_random"] <= 0 for a in dropped)  # "level with or just below"
