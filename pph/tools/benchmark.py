"""``pph benchmark``: the semi-supervised benchmark as DVC experiments, and its report.

    pph benchmark plan                 # the experiments and their `dvc exp run` lines
    pph benchmark run                  # queue them in DVC and run them (hours on 2 cores)
    pph benchmark run --only bench-f10 --only bench-no-search
    pph benchmark curve f100 --fraction 1.0   # a labeled-only learning curve (validation split)
    pph benchmark curve p3d-f10 --profile pascal3d --fraction 0.1 --epochs 15,30,60,120
    pph benchmark cost --profile pascal3d      # one recursion's cost on a GPU node, projected
    pph benchmark report               # reports/benchmark.md, .json and figures (timings: the
                                       # committed reports/bench records; --local-timings)

The plan is data: ``reports/benchmark/plan.yaml`` (:mod:`pph.tools.bench_plan` reads and checks
it). Every experiment is ``dvc exp run -n NAME -S <profiles/benchmark.yaml> -S <its own keys>``
from the committed HEAD, so each is a named DVC experiment (``dvc exp show``, ``dvc exp
diff bench-f10 bench-no-search``). ``run`` queues them in DVC's experiment queue and starts one
worker (:mod:`pph.tools.bench_queue`), so ``params.yaml`` is never edited in the workspace and a
stopped sweep goes on with ``dvc queue start``. Stages whose inputs are unchanged come from
DVC's run cache (the ablations at 10 % reuse bench-f10's recursion 0). ``report`` reads each
experiment's metric files through DVC (the newest run of each name) and keeps them in a
committed record per experiment (``reports/benchmark/runs/NAME.json``,
:mod:`pph.tools.bench_runs`), from which a clone without the experiments renders the same
report; it needs no workspace state and runs in seconds.
"""

from __future__ import annotations

import json
import subprocess
from pathlib import Path
from typing import Annotated

import typer

from pipeline.errors import UserError
from pipeline.report.curves import curves_markdown, plot_learning_curves
from pipeline.report.label_choice import label_choice, label_choice_markdown
from pipeline.report.search_choices import diagnostics_markdown
from pipeline.report.seeds import seed_runs
from pipeline.report.study import summarise
from pipeline.report.study_figures import plot_test_curves, plot_unlabeled_curves
from pipeline.report.study_markdown import DETAIL, render_detail, render_markdown
from pipeline.report.throughput import throughput_markdown
from pipeline.runtime.atomic import write_bytes, write_text
from pph.config import load_config, profile_overrides
from pph.options import user_errors
from pph.tools.bench_plan import (
    exp_command,
    exp_settings,
    load_plan,
    plan,
    r0_budget_note,
    select,
)
from pph.tools.bench_queue import TIMINGS, QueueError, run_plan
from pph.tools.bench_runs import (
    RUNS,
    collect_runs,
    head_params,
    record_json,
    record_path,
    search_diagnostics,
)
from pph.tools.bench_suggest import FIGURE as SUGGEST_FIGURE
from pph.tools.bench_suggest import make_suggestions
from pph.tools.profile import hydra_value

app = typer.Typer(help="Semi-supervised benchmark: DVC experiments and their report.",
                  no_args_is_help=True)

PROFILE = "benchmark"  # `curve`'s default profile: the plan's (reports/benchmark/plan.yaml)
BENCH_JSON = Path("reports/bench")  # make bench: train.json, recursion.json
CURVES = Path("reports/benchmark/curves")
CONVERGED = 0.05  # the budget: doubling it changes the 100 % model's 2D L2 by less than this


def git(*args: str, check: bool = True) -> subprocess.CompletedProcess:
    return subprocess.run(["git", *args], capture_output=True, text=True, check=check)


@app.command("plan")
@user_errors
def plan_command() -> None:
    """Print the experiments and the `dvc exp run` line of each."""
    loaded = load_plan()
    for spec in loaded.experiments:
        share = "" if "% labels" in spec.label else f", {spec.labeled_fraction:.0%} labels"
        typer.echo(f"# {spec.name}: {spec.label}{share}"
                   + r0_budget_note(spec.labeled_fraction, loaded))
        typer.echo(" ".join(exp_command(spec, loaded)))


@app.command("run")
def run_command(
    only: Annotated[list[str] | None, typer.Option(help="run just these experiments")] = None,
    dry_run: Annotated[bool, typer.Option(help="print the commands only")] = False,
) -> None:
    """Queue the experiments in DVC's experiment queue, start one worker and wait for them
    (each one's log as it runs; wall times in reports/benchmark/timings.json)."""
    try:
        loaded = load_plan()
        commands = [(s.name, exp_command(s, loaded)) for s in select(loaded, only)]
    except UserError as exc:
        typer.echo(f"error: {exc}", err=True)
        raise typer.Exit(2) from None
    if not dry_run and git("diff", "HEAD", "--stat", "--", "params.yaml").stdout.strip():
        typer.echo("error: params.yaml: uncommitted changes; commit or restore it first "
                   "(the queue takes the workspace as it is: every experiment would carry "
                   "them)", err=True)
        raise typer.Exit(2)
    try:
        code = run_plan(commands, lambda line: typer.echo(line, err=True), dry_run=dry_run)
    except QueueError as exc:
        typer.echo(f"error: {exc}", err=True)
        raise typer.Exit(exc.code) from None
    except KeyboardInterrupt:
        typer.echo("stopped following; DVC's queue goes on (`dvc queue status`, `dvc queue "
                   "logs NAME`; `dvc queue stop` to stop it after the running experiment, "
                   "`dvc queue kill NAME` at once)", err=True)
        raise typer.Exit(130) from None
    if code:
        raise typer.Exit(code)


def _budgets(text: str, option: str = "--steps") -> list[int]:
    unit = "epoch" if option == "--epochs" else "step"
    try:
        budgets = sorted({int(v) for v in text.split(",") if v.strip()})
    except ValueError:
        raise UserError(f"{option} {text!r}: expected comma-separated {unit} counts") from None
    if not budgets or budgets[0] <= 0:
        raise UserError(f"{option} {text!r}: expected positive {unit} counts")
    return budgets


def curve_record(name: str, fraction: float, val_fraction: float, seed: int,
                 settings: dict, points: list[dict], complete: bool) -> dict:
    """The JSON of one learning curve, with the budgets chosen on its validation split."""
    from pipeline.train.curve import best_budget, converged_budget, doubling_changes

    record = {"name": name, "labeled_fraction": fraction, "val_fraction": val_fraction,
              "seed": seed, "settings": settings, "complete": complete, "points": points}
    if points:
        record["choice"] = {
            "best_val_l2_steps": best_budget(points, "val"),
            "converged_val_l2_steps": converged_budget(points, CONVERGED, "val"),
            "converged_test_l2_steps": converged_budget(points, CONVERGED, "test"),
            **{f"doubling_change_{split}_l2": {str(b): c for b, c in
                                               doubling_changes(points, split).items()}
               for split in ("val", "test")},
            "tolerance": CONVERGED,
        }
    return record


@app.command("curve")
@user_errors
def curve_command(
    name: Annotated[str, typer.Argument(help="curve name: reports/benchmark/curves/NAME.json")],
    fraction: Annotated[float, typer.Option(help="labeled fraction of the training split")],
    steps: Annotated[str | None, typer.Option(
        help="budgets to evaluate in steps, comma-separated (default 400,800,1600,3200)")] = None,
    epochs: Annotated[str | None, typer.Option(
        help="budgets in full passes over the labeled training samples, comma-separated "
             "(instead of --steps)")] = None,
    profile: Annotated[str, typer.Option(
        help="the profile whose settings train (profiles/NAME.yaml over params.yaml)")] = PROFILE,
    val_fraction: Annotated[float, typer.Option(
        help="share of each category's labeled samples held out for validation")] = 0.2,
    data: Annotated[Path, typer.Option(help="prepared data (train/test.parquet)")] = Path(
        "data/prepared"),
    out_dir: Annotated[Path, typer.Option(help="where the curve JSON goes")] = CURVES,
    progress: Annotated[bool, typer.Option(help="progress bars")] = True,
) -> None:
    """Train a labeled-only model (recursion 0) for each budget and evaluate it on a
    validation split carved from the labeled training samples, and on the test split (writes
    the curve after every point; --profile: the benchmark's settings by default)."""
    from pipeline.data.prepared import load_prepared
    from pipeline.train.curve import curve_split, labeled_epoch_steps, learning_curve
    from pph.build import build_model_args, build_train_args, set_threads
    from pph.data import build_hulls

    if steps is not None and epochs is not None:
        raise UserError("--steps and --epochs: give one of them, not both")
    sets = [f"{k}={hydra_value(v)}" for k, v in profile_overrides(profile)]
    cfg = load_config("params.yaml", [*sets, f"data.labeled_fraction={fraction!r}"])
    set_threads(cfg)
    hulls = build_hulls(cfg.data)
    train_data, validation = curve_split(
        load_prepared(data / "train.parquet", hulls), fraction, val_fraction, cfg.data.seed)
    test_data = load_prepared(data / "test.parquet", hulls)
    train_args = build_train_args(cfg, "r0")
    if epochs is not None:
        per_epoch = labeled_epoch_steps(train_data, train_args)
        budgets = [e * per_epoch for e in _budgets(epochs, "--epochs")]
    else:
        budgets = _budgets(steps or "400,800,1600,3200")
    settings = {"profile": profile, "batch_size": train_args.batch_size, "lr": train_args.lr,
                "lr_schedule": train_args.lr_schedule,
                "steps_per_epoch": train_args.steps_per_epoch, "seed": train_args.seed,
                "n_train_labeled": int(train_data.is_labeled.sum()),
                "n_val": len(validation), "n_test": len(test_data), "data": str(data)}
    out = out_dir / f"{name}.json"
    typer.echo(f"curve {name}: {settings['n_train_labeled']} labeled samples to train on, "
               f"{len(validation)} to validate, budgets {budgets}", err=True)

    def write(points: list[dict], complete: bool = False) -> None:
        record = curve_record(name, fraction, val_fraction, cfg.data.seed, settings, points,
                              complete)
        out.parent.mkdir(parents=True, exist_ok=True)
        write_text(out, json.dumps(record, indent=2, sort_keys=True) + "\n")
        last = points[-1] if points and not complete else None
        if last is not None:
            typer.echo(f"  {last['steps']} steps: val L2 {last['val']['l2_all']:.2f}, "
                       f"test L2 {last['test']['l2_all']:.2f}, MPJPE "
                       f"{last['test']['mpjpe']:.2f} ({last['wall_s']:.0f} s)", err=True)

    points = learning_curve(
        train_data, test_data, validation, hulls, build_model_args(cfg, hulls), train_args,
        budgets, eval_batch_size=cfg.evaluate.batch_size, progress=progress, on_point=write)
    write(points, complete=True)
    typer.echo(f"wrote {out}")


@app.command("cost")
@user_errors
def cost_command(
    profile: Annotated[str, typer.Option(
        help="the profile whose settings are costed (profiles/NAME.yaml over params.yaml)")
    ] = "pascal3d",
    out: Annotated[Path, typer.Option(help="where the JSON goes")] = Path(
        "reports/bench/cost.json"),
) -> None:
    """One recursion's cost at the real PASCAL3D+ size on one GPU node: each stage measured
    here at two small sizes on a generated fixture, FLOPs counted by torch, then projected
    (benchmarks/cost.py; about 10 minutes on 2 cores)."""
    from benchmarks import cost

    cost.show(cost.run(profile, out, log=lambda line: typer.echo(line, err=True)))
    typer.echo(f"wrote {out}")


def read_curves(directory: Path) -> list[dict]:
    """The learning-curve records under ``directory`` (``pph benchmark curve``), by path."""
    records = []
    for path in sorted(directory.rglob("*.json")):
        try:
            record = json.loads(path.read_text())
        except json.JSONDecodeError as exc:
            raise UserError(f"{path}: not JSON ({exc})") from None
        missing = [k for k in ("name", "labeled_fraction", "settings", "points") if k not in record]
        if missing:
            raise UserError(f"{path}: not a learning curve (no {', '.join(missing)})")
        records.append(record)
    return records


def _read_json(path: Path) -> dict | None:
    """The JSON object in ``path``, or None when the file does not exist."""
    return json.loads(path.read_text()) if path.is_file() else None


def throughput_section(local: bool) -> str:
    """The report's throughput from the committed timing records (``make bench`` rewrites the
    workspace's copies with this machine's), or with ``local`` from the workspace's, saying so."""
    def read(path: Path) -> dict | None:
        if local:
            return _read_json(path)
        proc = git("show", f"HEAD:{path.as_posix()}", check=False)
        return json.loads(proc.stdout) if proc.returncode == 0 else None

    text = throughput_markdown(read(BENCH_JSON / "train.json"),
                               read(BENCH_JSON / "recursion.json"))
    source = ("this workspace's `reports/bench/` (`--local-timings`: this machine's `make bench`, "
              "not the committed record)" if local else
              "the committed `reports/bench/train.json` and `recursion.json`")
    return f"From {source}.\n\n{text}"


@app.command("suggest")
@user_errors
def suggest_command(
    seed: Annotated[int, typer.Option(help="the seed whose arms get the labels")] = 0,
    base: Annotated[str, typer.Option(help="its 5 % experiment (default: the plan's)")] = "",
    figure: Annotated[bool, typer.Option(help="also reports/benchmark/suggest.png")] = False,
    ablations: Annotated[bool, typer.Option(
        help="also the picks without each score part (seedK-no-PART/)")] = False,
    typical: Annotated[bool, typer.Option(
        help="also the typicality part's picks, an equal share per category "
             "(seedK-typical/)")] = False,
) -> None:
    """Write one seed's suggested and random extra labels from its 5 % base experiment."""
    name = base or ("bench-f05" if seed == 0 else f"bench-f05-seed{seed}")
    for kind, path in make_suggestions(seed, name, figure=figure, ablations=ablations,
                                       typical=typical).items():
        typer.echo(f"{kind}: {path}")


@app.command("report")
@user_errors
def report_command(
    out: Annotated[Path, typer.Option(help="Markdown report")] = Path("reports/benchmark.md"),
    json_out: Annotated[Path, typer.Option(help="JSON summary")] = Path("reports/benchmark.json"),
    figures: Annotated[Path, typer.Option(help="figure directory")] = Path("reports/benchmark"),
    local_timings: Annotated[bool, typer.Option(
        help="the throughput section from this workspace's reports/bench/ (make bench) instead "
             "of the committed timing records")] = False,
) -> None:
    """Collect the experiments' metrics into reports/benchmark.{md,json} and two PNGs (the
    throughput section from the committed timing records unless --local-timings)."""
    loaded = load_plan()
    specs, reference = loaded.experiments, loaded.reference
    records, stale = collect_runs(specs, head_params(), loaded=loaded)
    if not records:
        typer.echo(f"error: refs/exps, {RUNS}: no benchmark experiment found; run "
                   "`pph benchmark run` first", err=True)
        raise typer.Exit(2)
    summary = summarise(specs, {k: r["digest"] for k, r in records.items()},
                        loaded.ablation_fraction, loaded.self_training, reference)
    timings = _read_json(TIMINGS) or {}
    summary["stale"] = stale
    summary["timings_s"] = {k: timings[k] for k in records if k in timings}
    summary["refs"] = {k: r["ref"] for k, r in records.items()}
    summary["ref_commits"] = {k: r["commit"] for k, r in records.items()}
    diag = {}
    if reference in records:
        record = records[reference]
        known = record.get("search_diagnostics")  # from its record of the same commit
        diag = (search_diagnostics(record["ref"], known=known) if record["source"] == "ref"
                else known or {})
        record["search_diagnostics"] = diag
    summary["search_diagnostics"] = {reference: diag}
    for name, record in records.items():
        write_text(record_path(name), record_json(record))
    curves = read_curves(CURVES)
    summary["learning_curves"] = curves
    full_seeds = seed_runs(specs, summary["runs"], reference, loaded.self_training)["full"]
    summary["label_choice"] = label_choice(specs, summary["runs"], full_seeds, timings)
    total = sum(summary["timings_s"].values())
    timing_lines = "\n".join(
        f"- {k}: {v / 60:.1f} min" for k, v in summary["timings_s"].items())
    meta = {
        "title": "Semi-supervised benchmark (synthetic data, 5 categories)",
        "intro": (
            "Generated by `pph benchmark report` from the DVC experiments that "
            "`pph benchmark run` made (profile `profiles/benchmark.yaml`, every run 3 "
            "recursions unless noted; the 100 % model is recursion 0 only, without a "
            "segmentation branch, as in the paper). Metrics are on the test split, per "
            "category then averaged, in pixels of the 64 px images. Runs found: "
            f"{', '.join(records)}."),
        "sections": [("Learning curves", curves_markdown(curves)),
                     ("Which images to label next (pph suggest)",
                      label_choice_markdown(summary["label_choice"])
                      + (f"\n\n![pph suggest's top 16 beside 16 random picks, seed 0]"
                         f"({SUGGEST_FIGURE.relative_to('reports').as_posix()})"
                         if SUGGEST_FIGURE.is_file() else "")),
                     ("Throughput", throughput_section(local_timings))],
        "detail_sections": [
            ("Time", (f"Measured wall time of `pph benchmark run` per experiment "
                      f"(2 CPU cores), {total / 60:.0f} min in all:\n" + timing_lines)
             if timing_lines else "No timings recorded."),
            (f"Search choices ({reference})",
             "Which plane eq. 6 picks per keypoint, and whether an exploratory "
             "candidate still won that plane in the last round:\n\n"
             + diagnostics_markdown(diag))],
    }
    figures.mkdir(parents=True, exist_ok=True)
    write_bytes(figures / "recursions.png", plot_test_curves(summary, specs))
    write_bytes(figures / "unlabeled.png", plot_unlabeled_curves(summary, specs))
    if curves:
        write_bytes(figures / "curves.png", plot_learning_curves(curves))
    write_text(json_out, json.dumps(summary, indent=2, sort_keys=True) + "\n")
    write_text(out, render_markdown(summary, meta))
    write_text(out.with_name(DETAIL), render_detail(summary, meta))
    typer.echo(f"wrote {out}, {json_out}, {figures}/recursions.png, {figures}/unlabeled.png "
               f"({len(records)} of {len(specs)} experiments; records in {RUNS})")


# the plan's names, for code that reads them from here (tests, docs)
__all__ = ["app", "curve_record", "exp_command", "exp_settings", "plan", "read_curves",
           "throughput_section"]
