"""``pph benchmark``: the semi-supervised benchmark as DVC experiments, and its report.

    pph benchmark plan                 # the experiments and their `dvc exp run` lines
    pph benchmark run                  # run them one after another (hours on 2 cores)
    pph benchmark run --only bench-f10 --only bench-no-search
    pph benchmark curve f100 --fraction 1.0   # a labeled-only learning curve (validation split)
    pph benchmark curve p3d-f10 --profile pascal3d --fraction 0.1 --epochs 15,30,60,120
    pph benchmark cost --profile pascal3d      # one recursion's cost on a GPU node, projected
    pph benchmark report               # reports/benchmark.md, .json and figures (timings: the
                                       # committed reports/bench records; --local-timings)

Every experiment is ``dvc exp run -n NAME -S <profiles/benchmark.yaml> -S <its own keys>``
from the committed HEAD, so each is a named DVC experiment (``dvc exp show``, ``dvc exp
diff bench-f10 bench-no-search``); ``run`` restores ``params.yaml`` after each so settings never
leak from one to the next. Stages whose inputs are unchanged come from DVC's run cache (the
ablations at 10 % reuse bench-f10's recursion 0). ``dvc exp run --queue`` with the lines that
``plan`` prints works too (then ``dvc queue start``). ``report`` reads each experiment's
metric files from its Git ref (``refs/exps/...``, the newest run of each name) and keeps them
in a committed record per experiment (``reports/benchmark/runs/NAME.json``,
:mod:`pph.tools.bench_runs`), from which a clone without the refs renders the same report; it
needs no workspace state and runs in seconds.
"""

from __future__ import annotations

import json
import subprocess
import time
from pathlib import Path
from typing import Annotated, Any

import typer

from pipeline.errors import UserError
from pipeline.report.curves import curves_markdown, plot_learning_curves
from pipeline.report.search_choices import diagnostics_markdown, plane_choice_stats
from pipeline.report.seeds import LEVER_SEED, SELF_TRAINING_SEED
from pipeline.report.study import RunSpec, summarise
from pipeline.report.study_figures import plot_test_curves, plot_unlabeled_curves
from pipeline.report.study_markdown import DETAIL, render_detail, render_markdown
from pipeline.report.throughput import throughput_markdown
from pipeline.runtime.atomic import write_bytes, write_text
from pph.config import _flatten as flatten_params  # dotted leaves, lists as values
from pph.config import load_config, parse_override, profile_overrides, read_yaml
from pph.options import user_errors
from pph.tools.bench_runs import (
    RECURSIONS,
    RUNS,
    experiment_refs,
    git,
    read_record,
    record_from_ref,
    record_json,
    record_path,
    yaml_at,
)
from pph.tools.profile import hydra_value

app = typer.Typer(help="Semi-supervised benchmark: DVC experiments and their report.",
                  no_args_is_help=True)

PROFILE = "benchmark"
ABLATION_FRACTION = 0.1
REFERENCE = "bench-f10"
SELF_TRAINING = "bench-no-search"
TIMINGS = Path("reports/benchmark/timings.json")
BENCH_JSON = Path("reports/bench")  # make bench: train.json, recursion.json
CURVES = Path("reports/benchmark/curves")
CONVERGED = 0.05  # the budget: doubling it changes the 100 % model's 2D L2 by less than this
# Recursion 0's budget below 100 % labels, in epochs (of the profile's steps_per_epoch): the
# budget of lowest validation 2D L2 on that fraction's learning curve (`pph benchmark curve`,
# reports/benchmark/curves/). The 100 % model and every recursion train for the profile's
# train.epochs / recursion_epochs, the budget whose doubling changes the 100 % model's
# validation 2D L2 by less than CONVERGED.
R0_EPOCHS: dict[float, int] = {0.05: 40, 0.1: 20, 0.5: 80}


def _profile_setting(key: str) -> Any:
    return dict(profile_overrides(PROFILE))[key]


def _finetune() -> tuple[str, ...]:
    """The previous default of the recursions, run beside the default at 5, 10 and 50 %
    labels: fine-tune the previous model for a quarter of the budget at lr 1e-4."""
    epochs = _profile_setting("train.recursion_epochs") // 4
    return ("train.fresh_start_each_recursion=false", f"train.recursion_epochs={epochs}",
            "train.recursion_lr=0.0001")


def _online() -> tuple[str, ...]:
    """The paper's online search, from the middle of each recursion's training (a fresh start
    searches around noise at first: reports/benchmark_notes.md)."""
    return ("search.online=true",
            f"search.online_start_epoch={_profile_setting('train.recursion_epochs') // 2}")


def _seeded(seed: int) -> tuple[str, ...]:
    return tuple(f"{k}.seed={seed}" for k in ("data", "train", "infer", "search"))


def _more_recursions(last: int) -> tuple[str, ...]:
    """Recursions after params.yaml's ``r1..r3``: ``r4`` .. ``r<last>``, each after the one
    before (keys params.yaml lacks: :func:`exp_command` passes them as Hydra additions)."""
    return tuple(f"recursions.r{k}.prev=r{k - 1}" for k in range(len(RECURSIONS), last + 1))


def _lever_seeds(name: str, label: str, keys: tuple[str, ...]) -> list[RunSpec]:
    """The ablation ``name`` (settings ``keys``) again at seeds 1 and 2, paired with the full
    method's seeds in its "Across seeds" table."""
    return [RunSpec(f"{name}-seed{k}", LEVER_SEED, f"{label}, seed {k}", ABLATION_FRACTION,
                    seed=k, overrides=(*keys, *_seeded(k)), repeats=name) for k in (1, 2)]


def plan() -> list[RunSpec]:
    """The benchmark's experiments, in the order ``run`` takes them (most needed first)."""
    f = ABLATION_FRACTION
    finetune = _finetune()
    finetune_label = (f"recursions fine-tune the previous model ({finetune[1].split('=')[1]} "
                      "epochs, lr 1e-4)")
    unbalanced = "unbalanced segmentation loss on pseudo-labels (the previous default)"
    unbalanced_keys = ("train.balance_unlabeled_seg=false",)
    five = "five recursions (r4, r5 added: the paper's convergence check)"
    return [
        RunSpec("bench-f10", "fraction", "full method", f),
        RunSpec("bench-f100", "fraction", "100 % labels", 1.0, targets=("evaluate_r0",)),
        RunSpec("bench-no-search", "ablation", "no search (plain self-training)", f,
                overrides=("search.enabled=false",)),
        RunSpec("bench-seed1", "seed", "full method, seed 1", f, seed=1, overrides=_seeded(1)),
        RunSpec("bench-no-search-seed1", SELF_TRAINING_SEED, "plain self-training, seed 1", f,
                seed=1, overrides=("search.enabled=false", *_seeded(1))),
        RunSpec("bench-seed2", "seed", "full method, seed 2", f, seed=2, overrides=_seeded(2)),
        RunSpec("bench-no-search-seed2", SELF_TRAINING_SEED, "plain self-training, seed 2", f,
                seed=2, overrides=("search.enabled=false", *_seeded(2))),
        RunSpec("bench-no-seg-balance", "ablation", unbalanced, f, overrides=unbalanced_keys),
        *_lever_seeds("bench-no-seg-balance", unbalanced, unbalanced_keys),
        RunSpec("bench-online", "ablation", "online search (paper), from mid-training", f,
                overrides=_online()),
        RunSpec("bench-no-agreement", "ablation", "no plane agreement", f,
                overrides=("filter.use_agreement=false",)),
        *_lever_seeds("bench-no-agreement", "no plane agreement",
                      ("filter.use_agreement=false",)),
        RunSpec("bench-alpha-decay", "ablation",
                "Welch level x 0.2 per recursion (0.05, 0.01, 0.002)", f,
                overrides=("infer.alpha_decay=0.2",)),
        RunSpec("bench-f05", "fraction", "full method", 0.05),
        RunSpec("bench-f50", "fraction", "full method", 0.5),
        RunSpec("bench-single-step", "ablation", "search as one step, sigma 0.01 (paper)", f,
                overrides=("search.n_rounds=1", "search.sigma=0.01")),
        RunSpec("bench-no-mc", "ablation", "no MC-dropout certainty", f,
                overrides=("filter.use_mc=false",)),
        RunSpec("bench-no-visibility", "ablation", "no visibility reasoning", f,
                overrides=("filter.use_visibility=false",)),
        RunSpec("bench-no-coordconv", "ablation", "no CoordConv", f,
                overrides=("model.coordconv=false",)),
        RunSpec("bench-finetune", "training", finetune_label, f, overrides=finetune),
        RunSpec("bench-finetune-f05", "training", finetune_label, 0.05, overrides=finetune),
        RunSpec("bench-finetune-f50", "training", finetune_label, 0.5, overrides=finetune),
        *_lever_seeds("bench-no-visibility", "no visibility reasoning",
                      ("filter.use_visibility=false",)),
        RunSpec("bench-r5", "ablation", five, f, overrides=_more_recursions(5)),
        *_lever_seeds("bench-r5", five, _more_recursions(5)),
        RunSpec("bench-oracle-search", "ablation", "ground-truth segmentation for the search "
                "only (a ceiling, not the method)", f, overrides=("filter.oracle_labels=search",)),
        RunSpec("bench-oracle-labels", "ablation", "ground-truth segmentation for the search "
                "and the segmentation branch (a ceiling, not the method)", f,
                overrides=("filter.oracle_labels=all",)),
    ]


def exp_settings(spec: RunSpec) -> list[str]:
    """The ``key=value`` overrides of one experiment, each key once: the profile's keys, the
    labeled fraction and recursion 0's budget for it (:data:`R0_EPOCHS`), its own keys (a later
    one replaces an earlier one of the same key)."""
    sets = {k: hydra_value(v) for k, v in profile_overrides(PROFILE)}
    sets["data.labeled_fraction"] = repr(spec.labeled_fraction)
    if spec.labeled_fraction in R0_EPOCHS:
        sets["train.epochs"] = str(R0_EPOCHS[spec.labeled_fraction])
    for override in spec.overrides:
        key, value = override.split("=", 1)
        sets[key] = value
    return [f"{k}={v}" for k, v in sets.items()]


def exp_command(spec: RunSpec) -> list[str]:
    """``dvc exp run`` argv of one experiment (:func:`exp_settings`)."""
    sets = exp_settings(spec)
    load_config("params.yaml", sets)  # a typo stops here, before DVC edits params.yaml
    present = {key for key, _ in flatten_params(read_yaml(Path("params.yaml")))}
    argv = ["dvc", "exp", "run", "-n", spec.name]
    for s in sets:
        # a key params.yaml lacks (an added recursion) is a Hydra addition; ``++`` also sets
        # it where DVC left a previous experiment's params.yaml with it
        argv += ["-S", s if s.split("=", 1)[0] in present else f"++{s}"]
    return argv + list(spec.targets)


def _select(only: list[str] | None) -> list[RunSpec]:
    specs = plan()
    if not only:
        return specs
    known = {s.name for s in specs}
    bad = [n for n in only if n not in known]
    if bad:
        raise UserError(f"benchmark: unknown experiment {', '.join(bad)} (known: "
                        f"{', '.join(sorted(known))})")
    return [s for s in specs if s.name in only]


@app.command("plan")
def plan_command() -> None:
    """Print the experiments and the `dvc exp run` line of each."""
    for spec in plan():
        share = "" if "% labels" in spec.label else f", {spec.labeled_fraction:.0%} labels"
        typer.echo(f"# {spec.name}: {spec.label}{share}" + r0_budget_note(spec.labeled_fraction))
        typer.echo(" ".join(exp_command(spec)))


def r0_budget_note(fraction: float) -> str:
    """Where recursion 0's budget at ``fraction`` comes from, for the plan's listing."""
    if fraction >= 1.0 or fraction in R0_EPOCHS:
        return ""
    return (f" (recursion 0 at the profile's budget: no learning curve at {fraction:.0%} yet, "
            f"`pph benchmark curve f{round(100 * fraction):02d} --fraction {fraction}`)")


@app.command("run")
def run_command(
    only: Annotated[list[str] | None, typer.Option(help="run just these experiments")] = None,
    dry_run: Annotated[bool, typer.Option(help="print the commands only")] = False,
) -> None:
    """Run the experiments one after another as named DVC experiments."""
    try:
        specs = _select(only)
        commands = [(s, exp_command(s)) for s in specs]
    except UserError as exc:
        typer.echo(f"error: {exc}", err=True)
        raise typer.Exit(2) from None
    if git("diff", "HEAD", "--stat", "--", "params.yaml").stdout.strip():
        typer.echo("error: params.yaml: uncommitted changes; commit or restore it first "
                   "(experiments start from HEAD and run restores params.yaml after each)",
                   err=True)
        raise typer.Exit(2)
    timings = _read_json(TIMINGS) or {}
    for i, (spec, argv) in enumerate(commands, 1):
        typer.echo(f"[{i}/{len(commands)}] {spec.name}: " + " ".join(argv), err=True)
        if dry_run:
            continue
        start = time.monotonic()
        try:
            proc = subprocess.run(argv)
        finally:
            # from HEAD, not the index: DVC stages the experiment's params.yaml
            git("checkout", "HEAD", "--", "params.yaml", check=False)
        if proc.returncode:
            typer.echo(f"error: experiment {spec.name} failed (exit {proc.returncode})", err=True)
            raise typer.Exit(proc.returncode)
        timings[spec.name] = round(time.monotonic() - start, 1)
        TIMINGS.parent.mkdir(parents=True, exist_ok=True)
        write_text(TIMINGS, json.dumps(timings, indent=2, sort_keys=True) + "\n")
        typer.echo(f"{spec.name}: {timings[spec.name]:.0f} s", err=True)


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


# Keys added to params.yaml after runs were made, each with the value that does what the code
# did before the key existed: a run whose params.yaml lacks the key is the run with that value
# (:func:`settings_mismatch`). Kept here, not in pph/config.py, which every stage depends on.
ADDED_KEYS: dict[str, Any] = {
    "train.balance_unlabeled_seg": False,
    "infer.alpha_decay": 1.0,
    "filter.oracle_labels": "none",
}
_MISSING = object()


def head_params() -> dict:
    """HEAD's ``params.yaml``, which every run of the plan starts from."""
    head = yaml_at("HEAD", "params.yaml")
    if head is None:
        raise UserError("params.yaml: not in HEAD; the plan's runs start from HEAD")
    return head


def planned_params(spec: RunSpec, base: dict) -> dict[str, Any]:
    """Every leaf of ``base`` (HEAD's ``params.yaml``) with :func:`exp_settings` applied: the
    params the plan's run of ``spec`` has."""
    params = dict(flatten_params(base))
    params.update(parse_override(setting) for setting in exp_settings(spec))
    return params


def settings_mismatch(found: dict[str, Any] | None, spec: RunSpec,
                      head: dict | None = None) -> list[str]:
    """The params in which a run (``found``: its ``params.yaml`` as dotted leaves, None when it
    has none) differs from the plan's run of ``spec`` (HEAD's ``params.yaml`` with
    :func:`exp_settings`), as ``key=found (plan: expected)``: a run made before the plan or a
    default changed, or before a key existed (unless the plan wants the value that
    :data:`ADDED_KEYS` says the code before it had); empty when the run is the plan's.
    ``head``: HEAD's params (:func:`head_params`), read when not given."""
    if found is None:
        return ["params.yaml (not in the run)"]
    expected = planned_params(spec, head_params() if head is None else head)
    out = []
    for key in [*expected, *(k for k in found if k not in expected)]:
        want, got = expected.get(key, _MISSING), found.get(key, _MISSING)
        if got is _MISSING and key in ADDED_KEYS and want == ADDED_KEYS[key]:
            continue  # made before the key existed, with the code that the value reproduces
        if want != got:
            shown = "missing" if got is _MISSING else repr(got)
            out.append(f"{key}={shown} (plan: "
                       f"{'no such key' if want is _MISSING else repr(want)})")
    return out


def collect_runs(specs: list[RunSpec], head: dict, directory: Path = RUNS
                 ) -> tuple[dict[str, dict], dict[str, list[str]]]:
    """Each planned experiment's record (:mod:`pph.tools.bench_runs`): from its newest ref
    under ``refs/exps`` when there is one and it was run with the plan's params, else from its
    committed record in ``directory`` when that one was; and, for the experiments that have
    only other runs, what differs (``stale``: the newest run's :func:`settings_mismatch`)."""
    refs = experiment_refs()
    records, stale = {}, {}
    for spec in specs:
        committed = read_record(spec.name, directory)
        candidates = []
        if spec.name in refs:
            fresh = record_from_ref(spec.name, refs[spec.name], recursions_of(spec))
            if fresh is not None and committed and committed["commit"] == fresh["commit"] \
                    and "search_diagnostics" in committed:
                # the table read once from the DVC cache that held the experiment's targets
                fresh["search_diagnostics"] = committed["search_diagnostics"]
            candidates.append(fresh)
        candidates = [c for c in (*candidates, committed) if c is not None]
        for record in candidates:
            if not settings_mismatch(record["params"], spec, head):
                records[spec.name] = record
                break
        else:
            if candidates:
                newest = candidates[0]
                stale[spec.name] = settings_mismatch(newest["params"], spec, head)
                typer.echo(f"warning: {spec.name}: {newest['ref']} was run with other "
                           f"settings ({', '.join(stale[spec.name])}); left out, rerun it",
                           err=True)
    return records, stale


def recursions_of(spec: RunSpec) -> tuple[str, ...]:
    """The recursions an experiment reproduces: all (with those its overrides add to
    params.yaml's: :func:`_more_recursions`), or those its ``targets`` name (a run of
    ``evaluate_r0`` only still carries the workspace's older ``reports/r1..`` files, which are
    not its results)."""
    added = (key.split(".")[1] for key, _ in map(parse_override, spec.overrides)
             if key.startswith("recursions."))
    every = RECURSIONS + tuple(r for r in added if r not in RECURSIONS)
    if not spec.targets:
        return every
    return tuple(r for r in every if any(t.endswith((f"_{r}", f"@{r}")) for t in spec.targets))


def search_diagnostics(
    ref: str, hulls_name: str = "synthetic", known: dict[str, dict] | None = None
) -> dict[str, dict]:
    """:func:`plane_choice_stats` of each recursion's ``targets`` artifact of an experiment,
    read from the DVC cache at that experiment's revision.

    ``known``: the statistics a previous report computed for the same ``ref`` (its
    ``benchmark.json``); a recursion whose artifact this cache lacks takes them from there (an
    experiment's outputs stay in the cache of the machine that ran it: ``dvc push`` sends the
    workspace's only), so a clone with the experiment refs renders the committed table."""
    import io

    import dvc.api
    import pyarrow.parquet as pq

    from pipeline.hulls import load_hulls

    hulls = load_hulls(hulls_name)
    n_planes = {c: hulls[c].num_planes for c in hulls.category_names}
    out = {}
    for r in RECURSIONS[1:]:
        path = f"data/{r}/targets/part-00000.parquet"
        try:
            with dvc.api.open(path, rev=ref, mode="rb") as fh:
                table = pq.read_table(io.BytesIO(fh.read()))
        except Exception as exc:  # a missing artifact only drops this table
            if known and r in known:
                out[r] = known[r]
                continue
            typer.echo(f"warning: {ref}:{path}: not readable ({type(exc).__name__})", err=True)
            continue
        out[r] = plane_choice_stats(table.column("category").to_pylist(),
                                    table.column("chosen_plane").to_pylist(),
                                    table.column("chosen_candidate").to_pylist(), n_planes)
    return out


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
    specs = plan()
    records, stale = collect_runs(specs, head_params())
    if not records:
        typer.echo(f"error: refs/exps, {RUNS}: no benchmark experiment found; run "
                   "`pph benchmark run` first", err=True)
        raise typer.Exit(2)
    summary = summarise(specs, {k: r["digest"] for k, r in records.items()},
                        ABLATION_FRACTION, SELF_TRAINING, REFERENCE)
    timings = _read_json(TIMINGS) or {}
    summary["stale"] = stale
    summary["timings_s"] = {k: timings[k] for k in records if k in timings}
    summary["refs"] = {k: r["ref"] for k, r in records.items()}
    summary["ref_commits"] = {k: r["commit"] for k, r in records.items()}
    diag = {}
    if REFERENCE in records:
        record = records[REFERENCE]
        known = record.get("search_diagnostics")  # from its record of the same commit
        diag = (search_diagnostics(record["ref"], known=known) if record["source"] == "ref"
                else known or {})
        record["search_diagnostics"] = diag
    summary["search_diagnostics"] = {REFERENCE: diag}
    for name, record in records.items():
        write_text(record_path(name), record_json(record))
    curves = read_curves(CURVES)
    summary["learning_curves"] = curves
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
                     ("Throughput", throughput_section(local_timings))],
        "detail_sections": [
            ("Time", (f"Measured wall time of `pph benchmark run` per experiment "
                      f"(2 CPU cores), {total / 60:.0f} min in all:\n" + timing_lines)
             if timing_lines else "No timings recorded."),
            (f"Search choices ({REFERENCE})",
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
