"""dvc.yaml lists exactly the code and the data that each stage uses.

A stage's code is the import closure, within ``pipeline/``, ``pph/`` and ``stages/``, of what its
cmd runs: ``python -m pph <command>`` executes ``pph/__main__.py`` (and so the ``pph`` package and
``pph/cli.py``), which imports ``stages/<command>.py`` at run time (importlib). Every ``import`` and
``from`` of a module counts, at any depth and also inside functions; importing ``a.b.c`` runs
``a/__init__.py`` and ``a/b/__init__.py`` too; ``from pkg import name`` imports the submodule
``pkg/name.py`` when there is one, or the one that the lazy ``_EXPORTS`` table of
``pkg/__init__.py`` names for ``name``. A dep covers a file when it is the file or a folder above
it. Checked for every stage, foreach stages expanded over params.yaml's ``recursions``:

- every file of the closure is covered by a dep, and every code dep covers a file of the closure
  that no other dep covers (no stale dep, no dep shadowed by a package dep);
- every path option that the cmd passes is a dep (or, for what the stage writes, an output);
  every other dep is such a path or, for prepare, a param naming a file it reads
  (``stages/prepare.py`` ``RAW_INPUT_PARAMS``), spelled ``${param}``.

So removing any one dep line of dvc.yaml makes the check fail (``test_every_dep_line_counts``).
``python tests/test_dvc_deps.py`` prints each stage's closure.
"""

from __future__ import annotations

import ast
import functools
import itertools
import os
import posixpath
import re
import shlex
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path

import yaml

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("pipeline", "pph", "stages")
CLI = "pph"  # `python -m pph`
MAIN = "pph.__main__"
_TEMPLATE = re.compile(r"\$\{([^}]*)\}")
_LOADER = getattr(yaml, "CSafeLoader", yaml.SafeLoader)


# ---------------------------------------------------------------------------------------------
# import closure


def _module_file(root: Path, module: str) -> Path | None:
    parts = module.split(".")
    if parts[0] not in PACKAGES:
        return None
    base = root.joinpath(*parts)
    if (base / "__init__.py").is_file():
        return base / "__init__.py"
    if base.with_suffix(".py").is_file():
        return base.with_suffix(".py")
    return None


def _with_parents(root: Path, module: str) -> list[Path]:
    """The files that ``import module`` runs: each package ``__init__`` on the way, the module."""
    parts = module.split(".")
    files = [_module_file(root, ".".join(parts[: i + 1])) for i in range(len(parts))]
    return [f for f in files if f is not None]


@functools.cache
def _lazy_exports(init: Path) -> dict[str, str]:
    """``_EXPORTS = {"name": "submodule", ...}`` of a package ``__init__`` (PEP 562 lazy names)."""
    for node in ast.parse(init.read_text()).body:
        if isinstance(node, ast.Assign) and any(
            isinstance(t, ast.Name) and t.id == "_EXPORTS" for t in node.targets
        ):
            return {k: v for k, v in ast.literal_eval(node.value).items()}
    return {}


def _module_name(root: Path, file: Path) -> tuple[str, bool]:
    rel = file.relative_to(root).with_suffix("")
    is_pkg = rel.name == "__init__"
    parts = rel.parts[:-1] if is_pkg else rel.parts
    return ".".join(parts), is_pkg


@functools.cache
def imports_of(root: Path, file: Path) -> frozenset[Path]:
    """Files of ``pipeline``/``pph``/``stages`` that ``file`` imports anywhere in its body."""
    name, is_pkg = _module_name(root, file)
    package = name if is_pkg else name.rpartition(".")[0]
    found: list[Path] = []
    for node in ast.walk(ast.parse(file.read_text(), str(file))):
        if isinstance(node, ast.Import):
            for alias in node.names:
                found += _with_parents(root, alias.name)
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")[: len(package.split(".")) - node.level + 1]
                module = ".".join(base + ([node.module] if node.module else []))
            else:
                module = node.module or ""
            found += _with_parents(root, module)
            target = _module_file(root, module)
            for alias in node.names:
                sub = _module_file(root, f"{module}.{alias.name}")
                if sub is not None:
                    found.append(sub)
                elif target is not None and target.name == "__init__.py":
                    lazy = _lazy_exports(target).get(alias.name)
                    if lazy is not None:
                        found += _with_parents(root, f"{module}.{lazy}")
    return frozenset(found)


def closure(root: Path, modules: list[str]) -> set[str]:
    """Repository-relative paths of every file that importing ``modules`` can run."""
    return set(_closure(root, tuple(modules)))


@functools.cache
def _closure(root: Path, modules: tuple[str, ...]) -> frozenset[str]:
    todo = [f for m in modules for f in _with_parents(root, m)]
    seen: set[Path] = set()
    while todo:
        f = todo.pop()
        if f not in seen:
            seen.add(f)
            todo.extend(imports_of(root, f))
    return frozenset(f.relative_to(root).as_posix() for f in seen)


# ---------------------------------------------------------------------------------------------
# dvc.yaml, resolved as DVC does for this project (params.yaml is the only template source)


@dataclass
class Stage:
    name: str
    cmd: str
    deps: list[str]  # resolved paths
    raw_deps: list[str]  # as written in dvc.yaml
    outs: list[str]


def _lookup(ctx: dict, dotted: str):
    value = ctx
    for part in dotted.split("."):
        if not isinstance(value, dict) or part not in value:
            raise KeyError(f"${{{dotted}}}: not in params.yaml")
        value = value[part]
    return value


def _resolve(text: str, ctx: dict) -> str:
    return _TEMPLATE.sub(lambda m: str(_lookup(ctx, m.group(1).strip())), text)


def _paths(entries: list | None) -> list[str]:
    return [next(iter(e)) if isinstance(e, dict) else e for e in entries or []]


def load_stages(root: Path, dvc_text: str | None = None) -> list[Stage]:
    params = yaml.load((root / "params.yaml").read_text(), _LOADER)
    spec = yaml.load(dvc_text if dvc_text is not None else (root / "dvc.yaml").read_text(), _LOADER)
    stages = []
    for name, body in spec["stages"].items():
        if "foreach" in body:
            items = _lookup(params, _TEMPLATE.fullmatch(body["foreach"]).group(1))
            pairs = items.items() if isinstance(items, dict) else enumerate(items)
            instances = [
                (f"{name}@{k}", body["do"], {**params, "key": k, "item": v}) for k, v in pairs
            ]
        else:
            instances = [(name, body, params)]
        for sname, b, ctx in instances:
            raw = [str(d) for d in b.get("deps", [])]
            outs = [
                _resolve(o, ctx) for key in ("outs", "metrics", "plots") for o in _paths(b.get(key))
            ]
            stages.append(
                Stage(
                    sname,
                    _resolve(b["cmd"], ctx),
                    [posixpath.normpath(_resolve(d, ctx)) for d in raw],
                    raw,
                    [posixpath.normpath(o) for o in outs],
                )
            )
    return stages


def covers(dep: str, path: str) -> bool:
    return path == dep or path.startswith(dep.rstrip("/") + "/")


def command_of(cmd: str) -> tuple[str | None, list[str]]:
    """The ``pph`` sub-command of a stage's cmd and the arguments after it."""
    argv = shlex.split(cmd)
    for i in range(len(argv) - 2):
        if argv[i] == "-m" and argv[i + 1] == CLI:
            return argv[i + 2], argv[i + 3 :]
    return None, []


@functools.cache
def shared_options(root: Path) -> dict[str, ast.expr]:
    """The option aliases of ``pph/options.py`` (``DataOpt = Annotated[Path, ...]``), by name."""
    path = root / "pph" / "options.py"
    if not path.is_file():
        return {}
    return {
        node.targets[0].id: node.value
        for node in ast.parse(path.read_text()).body
        if isinstance(node, ast.Assign) and isinstance(node.targets[0], ast.Name)
    }


def _resolved(root: Path, ann: ast.expr | None) -> ast.expr | None:
    """An annotation, or the alias of ``pph/options.py`` it names (``opt.McOpt``, ``McOpt``)."""
    name = ann.attr if isinstance(ann, ast.Attribute) else getattr(ann, "id", None)
    return shared_options(root).get(name, ann) if name else ann


@functools.cache
def path_options(root: Path, command: str) -> dict[str, bool]:
    """``--option -> required`` for each ``Path`` option of ``stages/<command>.py``'s command
    (declared there or through a shared alias of ``pph/options.py``)."""
    tree = ast.parse((root / "stages" / f"{command}.py").read_text())
    fn = next(n for n in tree.body if isinstance(n, ast.FunctionDef) and n.name == "command")
    args = fn.args.args + fn.args.kwonlyargs
    defaults = [None] * (len(fn.args.args) - len(fn.args.defaults)) + fn.args.defaults
    defaults += fn.args.kw_defaults
    out = {}
    for arg, default in zip(args, defaults, strict=True):
        ann = _resolved(root, arg.annotation)
        if not (isinstance(ann, ast.Subscript) and ast.unparse(ann.value) == "Annotated"):
            continue
        kind, option = ann.slice.elts[0], ann.slice.elts[1]
        if "Path" not in ast.unparse(kind):
            continue
        names = [
            a.value
            for a in getattr(option, "args", [])
            if isinstance(a, ast.Constant) and str(a.value).startswith("--")
        ]
        required = isinstance(default, ast.Constant) and default.value is Ellipsis
        for n in names or ["--" + arg.arg.replace("_", "-")]:
            out[n] = required
    return out


@functools.cache
def _is_code(root: Path, path: str) -> bool:
    if path.split("/")[0] not in PACKAGES:
        return False
    p = root / path
    return p.suffix == ".py" or (p.is_dir() and any(p.rglob("*.py")))


def check(root: Path = ROOT, dvc_text: str | None = None) -> list[str]:
    """One line per problem, each naming its stage; empty when dvc.yaml is exact."""
    from stages.prepare import RAW_INPUT_PARAMS

    problems = []
    for st in load_stages(root, dvc_text):
        command, args = command_of(st.cmd)
        if command is None or not (root / "stages" / f"{command}.py").is_file():
            problems.append(f"{st.name}: cmd does not run `-m {CLI} <command>`: {st.cmd}")
            continue
        reached = closure(root, [MAIN, f"stages.{command}"])
        code = [d for d in st.deps if _is_code(root, d)]
        owners = {f: [d for d in code if covers(d, f)] for f in reached}
        missing = sorted(f for f, ds in owners.items() if not ds)
        if missing:
            problems.append(f"{st.name}: imports files no dep covers: {', '.join(missing)}")
        needed = {ds[0] for ds in owners.values() if len(ds) == 1}
        for d in code:
            if d not in needed:
                problems.append(
                    f"{st.name}: dep {d} covers no imported file that other deps "
                    "do not (stale or shadowed)"
                )
        options = path_options(root, command)
        inputs = []
        for opt, value in itertools.pairwise(args):
            if opt not in options:
                continue
            if any(covers(o, value) or covers(value, o) for o in st.outs):
                continue  # an output (a file, or the folder of several)
            inputs.append(value)
            if not any(covers(d, value) for d in st.deps):
                problems.append(f"{st.name}: cmd passes {opt} {value}, which no dep covers")
        raw_inputs = RAW_INPUT_PARAMS if command == "prepare" else ()
        for p in raw_inputs:
            if f"${{{p}}}" not in st.raw_deps:
                problems.append(f"{st.name}: reads the file that {p} names; list ${{{p}}}")
        for d, raw in zip(st.deps, st.raw_deps, strict=True):
            if _is_code(root, d) or any(covers(d, v) or covers(v, d) for v in inputs):
                continue
            if _TEMPLATE.fullmatch(raw) and _TEMPLATE.fullmatch(raw).group(1) in raw_inputs:
                continue
            problems.append(
                f"{st.name}: dep {raw} is neither imported code, nor a path the "
                "cmd passes, nor a raw input param"
            )
    return problems


# ---------------------------------------------------------------------------------------------
# tests


def test_dvc_yaml_lists_exactly_what_each_stage_uses():
    problems = check()
    assert not problems, "dvc.yaml deps are not exact:\n" + "\n".join(problems)


def _dep_lines(text: str) -> list[int]:
    """Indices of the list items of every ``deps:`` block of dvc.yaml."""
    lines, out, indent = text.splitlines(), [], None
    for i, line in enumerate(lines):
        stripped = line.lstrip()
        depth = len(line) - len(stripped)
        if stripped.startswith("deps:"):
            indent = depth
        elif indent is not None and stripped and not stripped.startswith("#"):
            if depth > indent and stripped.startswith("- "):
                out.append(i)
            elif depth <= indent:
                indent = None
    return out


def test_every_dep_line_counts():
    """Deleting any one dep line of dvc.yaml (code or data) makes the check fail."""
    text = (ROOT / "dvc.yaml").read_text()
    lines = text.splitlines(keepends=True)
    dep_lines = _dep_lines(text)
    assert len(dep_lines) > 100  # every stage's deps, found
    unnoticed = []
    for i in dep_lines:
        if not check(ROOT, "".join(lines[:i] + lines[i + 1 :])):
            unnoticed.append(f"line {i + 1}: {lines[i].strip()}")
    assert not unnoticed, "deleting these dep lines goes unnoticed:\n" + "\n".join(unnoticed)


def test_the_check_reads_imports_inside_functions():
    reached = closure(ROOT, [MAIN, "stages.train"])
    assert "pipeline/runtime/numerics.py" in reached and "pph/cli.py" in reached
    assert "pipeline/pseudo/search.py" in reached  # the online search
    assert "pph/data.py" in reached and "stages/prepare.py" not in reached
    assert "pipeline/synth/__init__.py" in reached  # pph.data.synth_config, inside the function
    assert "pipeline/pseudo/inference.py" not in reached  # inference is not in the trainer
    assert "pipeline/pseudo/search.py" in closure(ROOT, ["stages.filter"])  # via labelling


def test_prediction_code_lives_apart_from_training_code():
    """The baseline (mean shapes) depends on no network, training or pseudo-label code, and a
    model's evaluation on no pseudo-label code: editing a loss re-runs neither the baseline
    nor, through them, anything that only reads predictions (issue #42)."""
    baseline = closure(ROOT, [MAIN, "stages.baseline"])
    assert "pipeline/eval/baseline.py" in baseline
    heavy = ("pipeline/nets/", "pipeline/train/", "pipeline/pseudo/")
    assert not [p for p in baseline if p.startswith(heavy)]
    evaluate = closure(ROOT, [MAIN, "stages.evaluate"])
    assert "pipeline/nets/inference.py" in evaluate
    assert not [p for p in evaluate if p.startswith("pipeline/pseudo/")]
    for package in ("pipeline.pseudo", "pipeline.eval"):
        folder = ROOT / package.replace(".", "/")
        modules = [f"{package}.{f.stem}" for f in sorted(folder.glob("*.py"))
                   if f.stem != "__init__"]
        for module in modules:  # learning curves, which train, are pipeline.train.curve
            assert not [p for p in closure(ROOT, [module]) if p.startswith("pipeline/train/")], (
                module)


def test_cli_imports_are_followed_whatever_they_are(tmp_path):
    """``pph/cli.py``'s own imports (pipeline/runtime/numerics.py, say) count for every stage."""
    for pkg in PACKAGES:
        (tmp_path / pkg).mkdir()
        (tmp_path / pkg / "__init__.py").write_text("")
    (tmp_path / "pipeline" / "pinned.py").write_text("import os\n")
    (tmp_path / "pipeline" / "lib.py").write_text("def f():\n    from pipeline import pinned\n")
    (tmp_path / "pph" / "__main__.py").write_text("from pph.cli import app\n")
    (tmp_path / "pph" / "cli.py").write_text("from pipeline.lib import f\n")
    (tmp_path / "stages" / "work.py").write_text("import numpy\n")
    assert closure(tmp_path, [MAIN, "stages.work"]) == {
        "pipeline/__init__.py",
        "pipeline/lib.py",
        "pipeline/pinned.py",
        "pph/__init__.py",
        "pph/__main__.py",
        "pph/cli.py",
        "stages/__init__.py",
        "stages/work.py",
    }


def test_the_check_names_the_stage_and_each_missing_file():
    text = (ROOT / "dvc.yaml").read_text()
    broken = text.replace("      - pipeline/eval\n", "", 1)  # baseline's
    broken = broken.replace("      - pph/options.py\n", "", 1)  # prepare's
    problems = check(ROOT, broken)
    assert any(
        p.startswith("baseline: imports files no dep covers: pipeline/eval/__init__.py")
        for p in problems
    ), problems
    assert any(p.startswith("prepare: ") and "pph/options.py" in p for p in problems), problems
    assert all(p.split(":")[0] in ("prepare", "baseline") for p in problems), problems


def test_stage_path_options_are_required():
    """No stage command run by dvc.yaml has a default path (a recursion's, say): the cmd names
    every one (``--init``/``--labels``/``--targets``/``--model`` may be left out: r0, baseline)."""
    optional = {"--init", "--labels", "--targets", "--model", "--params"}
    commands = {command_of(st.cmd)[0] for st in load_stages(ROOT)}
    defaults = {
        f"{c} {o}"
        for c in sorted(commands)
        for o, required in path_options(ROOT, c).items()
        if not required and o not in optional
    }
    assert not defaults, f"path options with a default: {', '.join(sorted(defaults))}"


def test_a_stage_without_its_paths_is_an_error_naming_the_option(tmp_path):
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    res = subprocess.run(
        [sys.executable, "-m", CLI, "search", "-r", "r2"],
        cwd=tmp_path,
        env=env,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert res.returncode == 2, res.stderr
    assert "Missing option '--mc'" in res.stderr, res.stderr
    assert list(tmp_path.iterdir()) == []  # nothing read or written


if __name__ == "__main__":
    for st in load_stages(ROOT):
        cmd = command_of(st.cmd)[0]
        print(f"{st.name} ({cmd}):")
        for f in sorted(closure(ROOT, [MAIN, f"stages.{cmd}"])):
            print(f"  {f}")
