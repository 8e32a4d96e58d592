"""The benchmark plan as data (reports/benchmark/plan.yaml, pph.tools.bench_plan): the shipped
file loads and expands as documented, a mistake is one line naming the file, the experiment and
the field; and the runner (pph.tools.bench_queue): the DVC queue commands it gives, what it
skips, how it times each experiment, with DVC mocked."""

import re
from pathlib import Path

import pytest
import yaml
from typer.testing import CliRunner

from pipeline.errors import UserError
from pph.tools import bench_queue
from pph.tools.bench_plan import PLAN, SEED_KEYS, exp_command, load_plan, select
from pph.tools.benchmark import app

ROOT = Path(__file__).resolve().parents[1]


def test_the_shipped_plan_expands_its_seeds_and_anchors():
    loaded = load_plan(ROOT / PLAN)
    specs = {s.name: s for s in loaded.experiments}
    assert len(specs) == len(loaded.experiments) == 45
    assert loaded.profile == "benchmark" and loaded.reference == "bench-f10"
    # seed: K sets the four seed keys after the experiment's own keys
    assert specs["bench-no-search-seed1"].overrides == (
        "search.enabled=false", *(f"{k}=1" for k in SEED_KEYS))
    assert specs["bench-seed2"].overrides == tuple(f"{k}=2" for k in SEED_KEYS)
    assert specs["bench-f10"].overrides == () and specs["bench-f10"].seed == 0
    # an aliased list is the anchor's list
    assert specs["bench-finetune-f50"].overrides == specs["bench-finetune"].overrides == (
        "train.fresh_start_each_recursion=false", "train.recursion_epochs=20",
        "train.recursion_lr=0.0001")
    assert specs["bench-finetune-f05"].label == specs["bench-finetune"].label
    # a lever seed repeats its ablation's setting at its seed
    for s in loaded.experiments:
        if s.repeats:
            base = specs[s.repeats]
            assert s.overrides == (*base.overrides, *(f"{k}={s.seed}" for k in SEED_KEYS))
    assert specs["bench-f100"].targets == ("evaluate_r0",)
    # the label-choice arms: the 10 % budget for recursion 0, their seed's committed CSV
    arm = specs["bench-suggest-seed1"]
    assert arm.overrides[:2] == ("train.epochs=20", "data.extra_labeled="
                                 "reports/benchmark/suggest/seed1/suggested.csv")
    assert arm.overrides[2:] == tuple(f"{k}=1" for k in SEED_KEYS)


def test_plan_prints_two_lines_per_experiment_and_valid_dvc_lines():
    res = CliRunner().invoke(app, ["plan"])
    assert res.exit_code == 0, res.output
    lines = res.stdout.splitlines()
    specs = load_plan().experiments
    assert len(lines) == 2 * len(specs)
    for spec, head, cmd in zip(specs, lines[::2], lines[1::2], strict=True):
        assert head.startswith(f"# {spec.name}: {spec.label}")
        assert cmd.startswith(f"dvc exp run -n {spec.name} -S ")
        assert cmd.endswith(" ".join(spec.targets)) or not spec.targets


def _write_plan(tmp_path, edit):
    tree = yaml.safe_load((ROOT / PLAN).read_text())
    edit(tree)
    path = tmp_path / "plan.yaml"
    path.write_text(yaml.safe_dump(tree, sort_keys=False))
    return path


def _entry(tree, name):
    return next(e for e in tree["experiments"] if e["name"] == name)


BAD = [
    (lambda t: _entry(t, "bench-f10").update(labeled_fraction=1.5),
     r"experiment bench-f10: labeled_fraction: expected a number in \(0, 1\], got 1.5"),
    (lambda t: _entry(t, "bench-seed1").update(sed=1),
     r"experiment bench-seed1: sed: expected one of name, group"),
    (lambda t: _entry(t, "bench-no-mc").update(group="ablations"),
     r"experiment bench-no-mc: group: expected one of fraction, ablation, .*got 'ablations'"),
    (lambda t: _entry(t, "bench-no-mc").pop("label"),
     r"experiment bench-no-mc: label: expected a value \(required\)"),
    (lambda t: _entry(t, "bench-no-mc").update(overrides=["filter.use_mc"]),
     r"experiment bench-no-mc: overrides: expected section.key=value items, got 'filter.use_mc'"),
    (lambda t: _entry(t, "bench-no-mc").update(overrides="filter.use_mc=false"),
     r"experiment bench-no-mc: overrides: expected a list of strings"),
    (lambda t: _entry(t, "bench-no-mc").update(overrides=["data.seed=3"]),
     r"experiment bench-no-mc: overrides: expected no data.seed \(give it as `seed:`\)"),
    (lambda t: _entry(t, "bench-no-mc").update(overrides=["a.b=1", "a.b=2"]),
     r"experiment bench-no-mc: overrides: expected each key once, got 'a.b'"),
    (lambda t: _entry(t, "bench-no-mc").update(seed=-1),
     r"experiment bench-no-mc: seed: expected an integer >= 0, got -1"),
    (lambda t: _entry(t, "bench-no-mc").update(name="bench-f10"),
     r"experiment bench-f10: name: expected a name no other experiment has"),
    (lambda t: _entry(t, "bench-no-mc").update(name="no mc"),
     r"experiments\[18\]: name: expected a DVC experiment name"),
    (lambda t: _entry(t, "bench-r5-seed1").update(overrides=["recursions.r4.prev=r3"]),
     r"experiment bench-r5-seed1: repeats: expected the labeled_fraction and overrides of "
     r"bench-r5"),
    (lambda t: _entry(t, "bench-r5-seed1").update(repeats="bench-nothing"),
     r"experiment bench-r5-seed1: repeats: expected an ablation listed before it"),
    (lambda t: _entry(t, "bench-r5-seed1").pop("repeats"),
     r"experiment bench-r5-seed1: repeats: expected an ablation's name exactly when group is "
     r"lever-seed"),
    (lambda t: t.update(reference="bench-f11"),
     r"plan.yaml: reference: expected the name of an experiment of the plan, got 'bench-f11'"),
    (lambda t: t.update(r0_epochs={0.1: "20"}), r"plan.yaml: r0_epochs: expected"),
    (lambda t: t.update(experimentz=[]), r"plan.yaml: experimentz: unknown field"),
]


@pytest.mark.parametrize(("edit", "message"), BAD)
def test_a_bad_plan_is_one_line_naming_file_experiment_and_field(tmp_path, edit, message):
    path = _write_plan(tmp_path, edit)
    with pytest.raises(UserError) as info:
        load_plan(path)
    text = str(info.value)
    assert "\n" not in text and text.startswith(f"{path}: ")
    assert re.search(message, text), text


def test_a_setting_the_config_refuses_names_the_plan_and_the_experiment(tmp_path):
    path = _write_plan(tmp_path, lambda t: _entry(t, "bench-no-mc").update(
        overrides=["filter.use_mcc=false"]))
    loaded = load_plan(path)
    spec = next(s for s in loaded.experiments if s.name == "bench-no-mc")
    with pytest.raises(UserError, match=rf"^{re.escape(str(path))}: experiment bench-no-mc: "
                                        r".*filter\.use_mcc"):
        exp_command(spec, loaded)
    with pytest.raises(UserError, match=r"unknown experiment bench-nope"):
        select(loaded, ["bench-nope"])


def test_a_broken_plan_stops_the_cli_with_one_line(tmp_path, monkeypatch):
    (tmp_path / "reports" / "benchmark").mkdir(parents=True)
    (tmp_path / PLAN).write_text("profile: benchmark\nexperiments: [\n")
    monkeypatch.chdir(tmp_path)
    for args in (["plan"], ["run", "--dry-run"]):
        res = CliRunner().invoke(app, args)
        assert res.exit_code == 2
        assert res.stderr.strip().splitlines() == [
            f"error: {PLAN}: line 3 is not valid YAML"], res.stderr


class FakeDVC:
    """DVC's queue, scripted: ``states`` is what dvc.api.exp_show says at each look; every
    command is recorded; ``dvc queue logs -f`` takes ``step`` seconds of the fake clock."""

    def __init__(self, states, step=100.0):
        self.looks, self.calls, self.now, self.step = list(states), [], 0.0, step

    def states(self):
        return self.looks.pop(0) if len(self.looks) > 1 else self.looks[0]

    def run(self, argv, **_):
        self.calls.append(list(argv))
        if argv[:3] == ["dvc", "queue", "logs"]:
            self.now += self.step
        return type("Proc", (), {"returncode": 0})()

    def clock(self):
        return self.now


def _commands(*names):
    return [(n, ["dvc", "exp", "run", "-n", n, "-S", f"x.y={i}"]) for i, n in enumerate(names)]


def _run(fake, commands, timings):
    lines = []
    code = bench_queue.run_plan(commands, lines.append, run=fake.run, states=fake.states,
                                clock=fake.clock, sleep=lambda s: None,
                                on_time=lambda n, s: timings.__setitem__(n, s))
    return code, lines


def test_run_queues_each_experiment_starts_one_worker_and_times_each():
    fake = FakeDVC([
        {},  # before: nothing queued
        {"a": ("Running", "t1"), "b": ("Queued", "t2")},
        {"a": ("Success", "e1"), "b": ("Running", "t2")},  # after a's log ends
        {"a": ("Success", "e1"), "b": ("Running", "t2")},
        {"a": ("Success", "e1"), "b": ("Success", "e2")},
    ])
    timings = {}
    code, _ = _run(fake, _commands("a", "b"), timings)
    assert code == 0
    assert fake.calls == [
        ["dvc", "exp", "run", "--queue", "-n", "a", "-S", "x.y=0"],
        ["dvc", "exp", "run", "--queue", "-n", "b", "-S", "x.y=1"],
        ["dvc", "queue", "start", "-j", "1"],
        ["dvc", "queue", "logs", "-f", "t1"],
        ["dvc", "queue", "logs", "-f", "t2"],
    ]
    assert not any("checkout" in c or c[0] == "git" for c in fake.calls)
    assert timings == {"a": 100.0, "b": 100.0}


def test_run_skips_what_dvc_holds_and_reports_a_failure():
    """Resuming a sweep: a queued or running experiment is not queued again (only followed),
    one done from this commit is skipped; one running before this command gets no time; a
    failed one makes the exit status 1 and gets no time."""
    fake = FakeDVC([
        {"a": ("Running", "t1"), "b": ("Queued", "t2"), "c": ("Success", "e3")},
        {"a": ("Running", "t1"), "b": ("Queued", "t2"), "d": ("Queued", "t4")},
        {"a": ("Success", "e1"), "b": ("Running", "t2"), "d": ("Queued", "t4")},
        {"a": ("Success", "e1"), "b": ("Running", "t2"), "d": ("Queued", "t4")},
        {"a": ("Success", "e1"), "b": ("Failed", "t2"), "d": ("Running", "t4")},
        {"a": ("Success", "e1"), "b": ("Failed", "t2"), "d": ("Running", "t4")},
        {"a": ("Success", "e1"), "b": ("Failed", "t2"), "d": ("Success", "e4")},
    ])
    timings = {}
    code, lines = _run(fake, _commands("a", "b", "c", "d"), timings)
    assert code == 1
    queued = [c for c in fake.calls if c[:3] == ["dvc", "exp", "run"]]
    assert [c[5] for c in queued] == ["d"]
    assert [c[-1] for c in fake.calls if c[:3] == ["dvc", "queue", "logs"]] == ["t1", "t2",
                                                                               "t4"]
    assert timings == {"d": 100.0}
    assert any("a: success (no wall time" in line for line in lines)
    assert any("c: already run from this commit" in line for line in lines)
    assert lines[-1] == "error: not run: b (failed)"


def test_a_refused_queue_line_stops_with_its_status():
    class Refusing(FakeDVC):
        def run(self, argv, **kw):
            self.calls.append(list(argv))
            return type("Proc", (), {"returncode": 255})()

    fake = Refusing([{}])
    with pytest.raises(bench_queue.QueueError, match=r"dvc exp run --queue -n a` failed "
                                                     r"\(exit 255\)") as info:
        _run(fake, _commands("a", "b"), {})
    assert info.value.code == 255 and len(fake.calls) == 1


def test_dry_run_prints_the_queue_and_runs_nothing():
    fake = FakeDVC([{}])
    lines = []
    assert bench_queue.run_plan(_commands("a"), lines.append, dry_run=True, run=fake.run,
                                states=fake.states) == 0
    assert fake.calls == []
    assert lines == ["[1/1] a: dvc exp run --queue -n a -S x.y=0", "dvc queue start -j 1"]


def test_cli_run_only_dry_run_and_an_unknown_name():
    res = CliRunner().invoke(app, ["run", "--only", "bench-f100", "--dry-run"])
    assert res.exit_code == 0, res.output
    lines = res.stderr.splitlines()
    assert lines[0].startswith("[1/1] bench-f100: dvc exp run --queue -n bench-f100 -S ")
    assert lines[0].endswith(" evaluate_r0") and lines[1] == "dvc queue start -j 1"
    res = CliRunner().invoke(app, ["run", "--only", "bench-nope", "--dry-run"])
    assert res.exit_code == 2 and "unknown experiment bench-nope" in res.stderr


def test_timings_are_merged_into_the_record(tmp_path):
    path = tmp_path / "timings.json"
    bench_queue.write_timing("a", 12.34, path)
    bench_queue.write_timing("b", 5.0, path)
    bench_queue.write_timing("a", 20.0, path)
    assert bench_queue.read_timings(path) == {"a": 20.0, "b": 5.0}


def test_experiment_states_looks_again_while_the_worker_sets_a_task_up(monkeypatch):
    """exp_show can fail while a task starts (its workspace half made, its executor info file
    not yet written): looked at again, and only the last failure is raised."""
    import dvc.api
    from dvc.exceptions import NotDvcRepoError

    rows = [{"Experiment": None, "typ": "baseline", "rev": "abc"},
            {"Experiment": "bench-f05", "typ": "branch_commit", "rev": "d7fe4bb",
             "State": "Running"}]
    failures = [FileNotFoundError("REV.run"), NotDvcRepoError("tmp")]

    def exp_show():
        if failures:
            raise failures.pop(0)
        return rows

    monkeypatch.setattr(dvc.api, "exp_show", exp_show)
    assert bench_queue.experiment_states(wait_s=0) == {"bench-f05": ("Running", "d7fe4bb")}
    failures[:] = [FileNotFoundError("REV.run")] * 2
    with pytest.raises(FileNotFoundError):
        bench_queue.experiment_states(tries=2, wait_s=0)
