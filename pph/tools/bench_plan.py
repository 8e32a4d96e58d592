"""The benchmark's plan: its experiments as data (``reports/benchmark/plan.yaml``), checked.

The file names each experiment, its report group and label, its labeled fraction and seed, its
own ``key=value`` overrides, its targets and, for a seed repeat, the ablation it repeats (the
file's header says what each field means). :func:`load_plan` reads and checks it: a mistake is
one line naming the file, the experiment and the field. :func:`exp_command` turns an experiment
into its ``dvc exp run`` argv, the profile's keys first (``profiles/<profile>.yaml``), then the
labeled fraction and recursion 0's budget for it, then its own keys.
"""

from __future__ import annotations

import re
from pathlib import Path
from typing import Any, NamedTuple

from pipeline.errors import UserError
from pipeline.report.label_choice import GROUPS as LABEL_CHOICE_GROUPS
from pipeline.report.seeds import LEVER_SEED, SELF_TRAINING_SEED
from pipeline.report.study import RunSpec
from pph.config import flatten as flatten_params  # dotted leaves, lists as values
from pph.config import load_config, profile_overrides, read_yaml
from pph.tools.profile import hydra_value

PLAN = Path("reports/benchmark/plan.yaml")
GROUPS = ("fraction", "ablation", "seed", "training", SELF_TRAINING_SEED, LEVER_SEED,
          *LABEL_CHOICE_GROUPS)
SEED_KEYS = ("data.seed", "train.seed", "infer.seed", "search.seed")  # what ``seed: K`` sets
TOP_FIELDS = ("profile", "ablation_fraction", "reference", "self_training", "r0_epochs",
              "experiments")
REQUIRED = ("name", "group", "label", "labeled_fraction")
OPTIONAL = ("seed", "overrides", "targets", "repeats")
_NAME = re.compile(r"[A-Za-z0-9][A-Za-z0-9._-]*\Z")  # a DVC experiment name: no space or /
_KEY = re.compile(r"[A-Za-z_]\w*(\.[A-Za-z_]\w*)+\Z")  # section.key[.key...]


class Plan(NamedTuple):
    """The benchmark plan: ``experiments`` in run order, and what the report needs to read
    them (the reference run, plain self-training, the ablations' labeled share)."""

    path: Path
    profile: str  # profiles/<profile>.yaml: every experiment's keys before its own
    ablation_fraction: float
    reference: str  # the full method at ablation_fraction
    self_training: str  # plain self-training at ablation_fraction
    r0_epochs: dict[float, int]  # recursion 0's budget (train.epochs) per labeled fraction
    experiments: list[RunSpec]


def _fail(path: Path, where: str, field: str, expected: str, got: Any = None) -> UserError:
    shown = "" if got is None else f", got {got!r}"
    return UserError(f"{path}: {where}: {field}: expected {expected}{shown}")


def _fraction(value: Any) -> bool:
    return isinstance(value, int | float) and not isinstance(value, bool) and 0 < value <= 1


def _strings(path: Path, where: str, field: str, value: Any) -> tuple[str, ...]:
    if not isinstance(value, list) or not all(isinstance(v, str) and v for v in value):
        raise _fail(path, where, field, "a list of strings", value)
    return tuple(value)


def _overrides(path: Path, where: str, value: Any) -> tuple[str, ...]:
    """An experiment's own ``key=value`` settings, each key once and none that another field
    sets (the labeled fraction, the seeds)."""
    items = _strings(path, where, "overrides", value)
    keys: list[str] = []
    for item in items:
        key = item.split("=", 1)[0]
        if "=" not in item or not _KEY.match(key):
            raise _fail(path, where, "overrides", "section.key=value items", item)
        if key in keys:
            raise _fail(path, where, "overrides", "each key once", key)
        if key == "data.labeled_fraction" or key in SEED_KEYS:
            field = "labeled_fraction" if key == "data.labeled_fraction" else "seed"
            raise _fail(path, where, "overrides", f"no {key} (give it as `{field}:`)", item)
        keys.append(key)
    return items


def _experiment(path: Path, index: int, entry: Any, earlier: dict[str, RunSpec]) -> RunSpec:
    where = f"experiments[{index}]"
    if not isinstance(entry, dict):
        raise _fail(path, where, "entry", f"a mapping with {', '.join(REQUIRED)}", entry)
    name = entry.get("name")
    if not isinstance(name, str) or not _NAME.match(name):
        raise _fail(path, where, "name", "a DVC experiment name (letters, digits, . _ -)", name)
    where = f"experiment {name}"
    if name in earlier:
        raise _fail(path, where, "name", "a name no other experiment has", name)
    unknown = [k for k in entry if k not in (*REQUIRED, *OPTIONAL)]
    if unknown:
        raise _fail(path, where, str(unknown[0]), f"one of {', '.join((*REQUIRED, *OPTIONAL))}")
    missing = [k for k in REQUIRED if k not in entry]
    if missing:
        raise _fail(path, where, missing[0], "a value (required)")
    group, label, fraction = entry["group"], entry["label"], entry["labeled_fraction"]
    if group not in GROUPS:
        raise _fail(path, where, "group", f"one of {', '.join(GROUPS)}", group)
    if not isinstance(label, str) or not label.strip():
        raise _fail(path, where, "label", "a non-empty string", label)
    if not _fraction(fraction):
        raise _fail(path, where, "labeled_fraction", "a number in (0, 1]", fraction)
    seed = entry.get("seed", 0)
    if not isinstance(seed, int) or isinstance(seed, bool) or seed < 0:
        raise _fail(path, where, "seed", "an integer >= 0", seed)
    own = _overrides(path, where, entry.get("overrides", []))
    seeded = tuple(f"{k}={seed}" for k in SEED_KEYS) if seed else ()
    targets = _strings(path, where, "targets", entry.get("targets", []))
    repeats = entry.get("repeats", "")
    if (group == LEVER_SEED) != bool(repeats):
        raise _fail(path, where, "repeats", f"an ablation's name exactly when group is "
                    f"{LEVER_SEED}", repeats or None)
    if repeats:
        base = earlier.get(repeats)
        if base is None or base.group != "ablation":
            raise _fail(path, where, "repeats", "an ablation listed before it", repeats)
        if (base.labeled_fraction, base.overrides) != (float(fraction), own):
            raise _fail(path, where, "repeats", f"the labeled_fraction and overrides of "
                        f"{repeats} ({base.labeled_fraction}, {list(base.overrides)})",
                        [fraction, list(own)])
    return RunSpec(name, group, label, float(fraction), seed=seed, overrides=(*own, *seeded),
                   targets=targets, repeats=repeats)


def load_plan(path: Path = PLAN) -> Plan:
    """The plan in ``path``, checked; :class:`UserError` names the file, the experiment (or
    the top-level field) and the field at the first mistake."""
    tree = read_yaml(path)
    unknown = [k for k in tree if k not in TOP_FIELDS]
    if unknown:
        raise UserError(f"{path}: {unknown[0]}: unknown field (expected "
                        f"{', '.join(TOP_FIELDS)})")
    missing = [k for k in TOP_FIELDS if k not in tree]
    if missing:
        raise UserError(f"{path}: {missing[0]}: missing (expected {', '.join(TOP_FIELDS)})")
    profile = tree["profile"]
    if not isinstance(profile, str) or not profile:
        raise UserError(f"{path}: profile: expected a profile name, got {profile!r}")
    if not _fraction(tree["ablation_fraction"]):
        raise UserError(f"{path}: ablation_fraction: expected a number in (0, 1], got "
                        f"{tree['ablation_fraction']!r}")
    budgets = tree["r0_epochs"]
    if not isinstance(budgets, dict) or not all(
            _fraction(f) and isinstance(e, int) and not isinstance(e, bool) and e > 0
            for f, e in budgets.items()):
        raise UserError(f"{path}: r0_epochs: expected labeled fraction: epochs (a positive "
                        f"integer) pairs, got {budgets!r}")
    entries = tree["experiments"]
    if not isinstance(entries, list) or not entries:
        raise UserError(f"{path}: experiments: expected a non-empty list, got {entries!r}")
    specs: dict[str, RunSpec] = {}
    for i, entry in enumerate(entries):
        spec = _experiment(path, i, entry, specs)
        specs[spec.name] = spec
    for field in ("reference", "self_training"):
        if tree[field] not in specs:
            raise UserError(f"{path}: {field}: expected the name of an experiment of the "
                            f"plan, got {tree[field]!r}")
    return Plan(path, profile, float(tree["ablation_fraction"]), tree["reference"],
                tree["self_training"], {float(f): e for f, e in budgets.items()},
                list(specs.values()))


def plan(path: Path = PLAN) -> list[RunSpec]:
    """The benchmark's experiments, in the order ``run`` takes them (most needed first)."""
    return load_plan(path).experiments


def exp_settings(spec: RunSpec, loaded: Plan | None = None) -> list[str]:
    """The ``key=value`` overrides of one experiment, each key once: the profile's keys, the
    labeled fraction and recursion 0's budget for it (the plan's ``r0_epochs``), its own keys
    (a later one replaces an earlier one of the same key). ``loaded``: the plan it is of
    (:func:`load_plan`, read when not given)."""
    loaded = loaded or load_plan()
    sets = {k: hydra_value(v) for k, v in profile_overrides(loaded.profile)}
    sets["data.labeled_fraction"] = repr(spec.labeled_fraction)
    if spec.labeled_fraction in loaded.r0_epochs:
        sets["train.epochs"] = str(loaded.r0_epochs[spec.labeled_fraction])
    for override in spec.overrides:
        key, value = override.split("=", 1)
        sets[key] = value
    return [f"{k}={v}" for k, v in sets.items()]


def exp_command(spec: RunSpec, loaded: Plan | None = None) -> list[str]:
    """``dvc exp run`` argv of one experiment (:func:`exp_settings`); a setting the config
    refuses (a typo, a wrong type) stops here, naming the plan file and the experiment."""
    loaded = loaded or load_plan()
    sets = exp_settings(spec, loaded)
    try:
        load_config("params.yaml", sets)
    except UserError as exc:
        raise UserError(f"{loaded.path}: experiment {spec.name}: {exc}") from None
    present = {key for key, _ in flatten_params(read_yaml(Path("params.yaml")))}
    argv = ["dvc", "exp", "run", "-n", spec.name]
    for s in sets:
        # a key params.yaml lacks (an added recursion) is a Hydra addition; ``++`` also sets
        # it where DVC left a previous experiment's params.yaml with it
        argv += ["-S", s if s.split("=", 1)[0] in present else f"++{s}"]
    return argv + list(spec.targets)


def select(loaded: Plan, only: list[str] | None) -> list[RunSpec]:
    """The plan's experiments named in ``only`` (all when empty), in plan order."""
    specs = loaded.experiments
    if not only:
        return specs
    known = {s.name for s in specs}
    bad = [n for n in only if n not in known]
    if bad:
        raise UserError(f"benchmark: unknown experiment {', '.join(bad)} (known: "
                        f"{', '.join(sorted(known))}; {loaded.path})")
    return [s for s in specs if s.name in only]


def r0_budget_note(fraction: float, loaded: Plan) -> str:
    """Where recursion 0's budget at ``fraction`` comes from, for the plan's listing."""
    if fraction >= 1.0 or fraction in loaded.r0_epochs:
        return ""
    return (f" (recursion 0 at the profile's budget: no learning curve at {fraction:.0%} yet, "
            f"`pph benchmark curve f{round(100 * fraction):02d} --fraction {fraction}`)")


__all__ = ["PLAN", "Plan", "exp_command", "exp_settings", "load_plan", "plan",
           "r0_budget_note", "select"]
