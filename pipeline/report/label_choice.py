"""The benchmark's label-choice measurement (``pph suggest`` against random extra labels): on
the same 5 % base of each seed, 5 % more labels chosen by ``pph suggest`` from that base run's
last recursion, or 5 % more drawn at random; the random 10 % runs of the same seeds beside them.

:func:`label_choice` pairs the runs by seed from the plan's groups (:data:`BASE`,
:data:`SUGGESTED`, :data:`RANDOM`; the 10 % reference is the full method's seed runs) and
measures the goal; the :data:`ABLATION` runs change the suggestion's weights (one score part
dropped, or the typicality part alone per category), and are set beside their seed's
suggested and random arms. :func:`label_choice_markdown` renders
the section of the report.
"""

from __future__ import annotations

from typing import Any

from pipeline.report.seeds import last_value, mean_or_none
from pipeline.report.study import cell

BASE = "label-base"  # the 5 % run of a seed whose last recursion pph suggest ranks
SUGGESTED = "label-suggested"  # the base's 5 % + 5 % chosen by pph suggest
RANDOM = "label-random"  # the base's 5 % + 5 % drawn at random
ABLATION = "label-ablation"  # the base's 5 % + 5 % chosen by pph suggest with other weights
GROUPS = (BASE, SUGGESTED, RANDOM, ABLATION)
METRICS = (("mpjpe", "MPJPE"), ("l2_all", "2D L2 all"), ("miou", "mIoU"))
GOAL = 0.10  # suggested labels: at least this much lower final MPJPE than random ones


def _measured(name: str | None, found: dict, timings: dict[str, float]) -> dict[str, Any]:
    """A run's final test metrics and wall minutes (None where it has not run)."""
    run = found.get(name) if name else None
    return {"found": run is not None,
            **{m: last_value(run["test"][m]) if run else None for m, _ in METRICS},
            "minutes": timings[name] / 60 if name in timings else None}


def _cells(row: dict[str, Any]) -> tuple[str, str]:
    """The metric cells and the wall cell of a row of :func:`_measured`."""
    values = " | ".join(cell(row[m], digits=3 if m == "miou" else 2) for m, _ in METRICS)
    return values, "–" if row["minutes"] is None else f"{row['minutes']:.0f} min"


def label_choice(specs: list, found: dict, reference_seeds: dict[int, str],
                 timings: dict[str, float]) -> dict[str, Any]:
    """Per seed the arms' final test metrics and wall times, the paired MPJPE differences
    (suggested - random: negative favours the suggestion) and the goal.

    Args:
        specs: the plan's :class:`~pipeline.report.study.RunSpec` list.
        found: run name -> :func:`~pipeline.report.study.curves` of the runs found.
        reference_seeds: seed -> the random 10 % run (the full method's seed runs).
        timings: run name -> wall seconds.
    """
    arms = {g: {s.seed: s.name for s in specs if s.group == g} for g in GROUPS}
    base_of = {s.seed: s.name for s in specs if s.group == "fraction"
               and s.labeled_fraction == 0.05 and s.seed == 0}  # seed 0's base: bench-f05
    seeds = sorted(set(arms[SUGGESTED]) | set(arms[RANDOM]))
    rows, pairs = [], []
    for seed in seeds:
        names = {"base 5 %": arms[BASE].get(seed) or base_of.get(seed),
                 "5 % + 5 % random": arms[RANDOM].get(seed),
                 "5 % + 5 % suggested": arms[SUGGESTED].get(seed),
                 "random 10 %": reference_seeds.get(seed)}
        for arm, name in names.items():
            rows.append({"seed": seed, "arm": arm, "name": name,
                         **_measured(name, found, timings)})
        by_arm = {r["arm"]: r for r in rows if r["seed"] == seed}
        rand, sugg = by_arm["5 % + 5 % random"]["mpjpe"], by_arm["5 % + 5 % suggested"]["mpjpe"]
        if rand is not None and sugg is not None:
            pairs.append({"seed": seed, "random": rand, "suggested": sugg, "diff": sugg - rand,
                          "rel": (rand - sugg) / rand})
    mean_rand = mean_or_none([p["random"] for p in pairs])
    mean_sugg = mean_or_none([p["suggested"] for p in pairs])
    rel = None if mean_rand is None else (mean_rand - mean_sugg) / mean_rand
    every = None if not pairs else all(p["diff"] < 0 for p in pairs)
    complete = len(pairs) == len(seeds) and len(seeds) >= 3
    met = None if rel is None or not complete else rel >= GOAL and bool(every)
    by_name = {r["name"]: r for r in rows}
    ablations = []
    for spec in (s for s in specs if s.group == ABLATION):
        row = {"seed": spec.seed, "name": spec.name, "label": spec.label,
               **_measured(spec.name, found, timings)}
        for key, name in (("vs_suggested", arms[SUGGESTED].get(spec.seed)),
                          ("vs_random", arms[RANDOM].get(spec.seed))):
            other = by_name[name]["mpjpe"] if name in by_name else None
            row[key] = None if row["mpjpe"] is None or other is None else row["mpjpe"] - other
        ablations.append(row)
    return {"seeds": seeds, "rows": rows, "pairs": pairs, "mean_random": mean_rand,
            "mean_suggested": mean_sugg, "rel": rel, "every_seed": every, "met": met,
            "complete": complete, "ablations": ablations}


def _signed(value: float | None) -> str:
    return "–" if value is None else f"{value:+.2f}"


def label_choice_markdown(lc: dict[str, Any]) -> str:
    """The report's section: the arms per seed, the paired differences and the goal row."""
    lines = ["Same label budget in both arms, 10 % of the training set, on the same 5 % base "
             "per seed: 5 % more chosen by `pph suggest -r r3` from the base run, or 5 % more "
             "at random (`--strategy random`); the random 10 % runs of the same seeds for "
             "reference. Final recursion, test split.", "",
             "| seed | arm | run | MPJPE | 2D L2 all | mIoU | wall |",
             "|---|---|---|---|---|---|---|"]
    for r in lc["rows"]:
        values, wall = _cells(r)
        run = r["name"] or "–"
        lines.append(f"| {r['seed']} | {r['arm']} | {run if r['found'] else run + ' (not run)'}"
                     f" | {values} | {wall} |")
    lines += ["", "| seed | MPJPE random | MPJPE suggested | suggested - random | relative |",
              "|---|---|---|---|---|"]
    for p in lc["pairs"]:
        lines.append(f"| {p['seed']} | {cell(p['random'])} | {cell(p['suggested'])} | "
                     f"{p['diff']:+.2f} | {cell(p['rel'], pct=True)} |")
    lines.append(f"| mean | {cell(lc['mean_random'])} | {cell(lc['mean_suggested'])} | | "
                 f"{cell(lc['rel'], pct=True)} |")
    every = lc["every_seed"]
    state = ("met" if lc["met"] else "NOT met") if lc["met"] is not None else (
        f"not measured ({len(lc['pairs'])} of {len(lc['seeds'])} seeds paired; three needed)")
    lines += ["", f"Goal, suggested labels give >= {GOAL:.0%} lower final MPJPE than random "
              f"extra labels (means over seeds) and better on every seed: {state} "
              f"(relative {cell(lc['rel'], pct=True)}; better on every seed: "
              f"{'–' if every is None else 'yes' if every else 'no'})."]
    if lc["ablations"]:
        lines += ["", "The suggestion with other weights, on the same base and budget: each "
                  "score part dropped in turn from the suggested arm's weights (uncertain, "
                  "rejected, disagreement and scarcity at 1) and the typicality part alone "
                  "with an equal share per category (`--weight typical=1 --per-category`, the "
                  "others at 0); MPJPE differences to the seed's suggested and random arms, "
                  "negative = lower error:", "",
                  "| seed | run | labels | MPJPE | 2D L2 all | mIoU | vs suggested | "
                  "vs random | wall |", "|---|---|---|---|---|---|---|---|---|"]
        for r in lc["ablations"]:
            values, wall = _cells(r)
            run = r["name"] if r["found"] else f"{r['name']} (not run)"
            lines.append(f"| {r['seed']} | {run} | {r['label']} | {values} | "
                         f"{_signed(r['vs_suggested'])} | {_signed(r['vs_random'])} | {wall} |")
    return "\n".join(lines)
