"""Faults: nothing lost, nothing half-written.

* A stage killed (SIGKILL) after a seeded random delay within its runtime leaves its output
  path absent or holding a complete artifact (identical to the uninterrupted run's, stages
  being deterministic), and re-running it succeeds, byte-identical, with no leftovers; so
  does one killed mid-write, at either rename of an atomic directory swap (a hook in the
  stage's process, not a race with a fast machine).
* Training killed after a per-epoch resume checkpoint continues from it and ends with
  exactly the weights (and curve) of an uninterrupted run.
* A full disk (``ENOSPC`` while writing inside ``atomic_path``/``atomic_dir``) leaves neither
  the target nor a temporary file; a previous artifact stays intact.
* Leftovers of a dead writer are removed by the next write and ignored by DVC meanwhile.
"""

from __future__ import annotations

import errno
import json
import random
import shutil
import subprocess
import sys
import time
from pathlib import Path

import pyarrow as pa
import pytest
import torch

import pipeline.data.parquet as parquet_io
from pipeline.data.parquet import read_table, write_table
from pipeline.nets.checkpoint import load_checkpoint, save_checkpoint
from pipeline.pseudo.store import read_artifact, write_part
from pipeline.runtime.atomic import atomic_dir, remove_leftovers, write_bytes, write_text

ROOT = Path(__file__).resolve().parents[1]
INPUTS = {  # what each stage reads, copied from the fixture's run directory
    "prepare": (),
    "train": ("data/prepared",),
    "infer": ("data/prepared", "models/r0"),
    "search": ("data/prepared", "data/r1/mc", "data/r1/filtered"),
}


def copy_inputs(src_root: Path, dest: Path, *paths: str) -> None:
    for rel in paths:
        (dest / rel).parent.mkdir(parents=True, exist_ok=True)
        if (src_root / rel).is_dir():
            shutil.copytree(src_root / rel, dest / rel)
        else:
            shutil.copy2(src_root / rel, dest / rel)


def tree(path: Path) -> dict[str, bytes]:
    """Relative path -> bytes of every file of a file or directory artifact."""
    if path.is_file():
        return {path.name: path.read_bytes()}
    return {str(p.relative_to(path)): p.read_bytes() for p in sorted(path.rglob("*"))
            if p.is_file()}


def leftovers(path: Path) -> list[str]:
    """Temporary siblings of ``path`` (``.<name>.tmp-*``, ``.<name>.old-*``) and, for a
    directory, inside it."""
    found = [p.name for p in path.parent.glob(f".{path.name}.*")]
    if path.is_dir():
        found += [str(p.relative_to(path)) for p in path.rglob(".*")]
    return found


def kill_after(argv: list[str], cwd: Path, env: dict, delay: float) -> bool:
    """Run ``argv``; SIGKILL it after ``delay`` seconds. True if it was killed."""
    proc = subprocess.Popen(argv, cwd=cwd, env=env, stdout=subprocess.DEVNULL,
                            stderr=subprocess.DEVNULL)
    try:
        proc.wait(timeout=delay)
        return False
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.wait()
        return True


# ---------------------------------------------------------------------------------------------
# killed stages


@pytest.mark.parametrize(("stage", "seed", "previous"), [
    ("prepare", 11, False),  # as under DVC, which removes outputs before running a stage
    ("infer", 12, True),  # over a previous artifact (atomic_dir swaps directories)
    ("search", 13, True),
])
def test_killed_stage_leaves_no_partial_artifact_and_recovers(tiny_pipeline, tmp_path, stage,
                                                              seed, previous):
    tiny = tiny_pipeline
    copy_inputs(tiny.root, tmp_path, *INPUTS[stage])
    rel = tiny.out[stage]
    out, reference = tmp_path / rel, tree(tiny.root / rel)
    if previous:
        copy_inputs(tiny.root, tmp_path, rel)
    delay = random.Random(seed).uniform(0.05, 0.95) * tiny.seconds[stage]

    kill_after(tiny.argv(stage), tmp_path, tiny.env, delay)
    assert not out.exists() or tree(out) == reference, f"{rel}: half-written after the kill"
    metrics = tmp_path / "reports/r1/search.json"
    if stage == "search" and metrics.exists():
        json.loads(metrics.read_text())

    res = tiny.run(stage, cwd=tmp_path)
    assert res.returncode == 0, res.stderr[-2000:]
    assert tree(out) == reference  # recovered, and deterministic
    assert leftovers(out) == []
    if stage == "prepare":
        for split in ("train", "test"):
            read_table(out / f"{split}.parquet", "prepared", 1)
    else:
        read_artifact(out, {"infer": "mc", "search": "targets"}[stage])


# Runs a stage (``python -c KILL_AT_RENAME <name> <n> pph-args...``) whose atomic writes die
# (SIGKILL) at the n-th rename that involves an output called <name>: a deterministic kill in
# the middle of the write, whatever the machine's speed. Only pipeline.runtime.atomic's view
# of ``os`` is replaced; every other rename in the process is the real one.
KILL_AT_RENAME = """
import os, runpy, signal, sys
from pathlib import Path
import pipeline.runtime.atomic as atomic

name, n = sys.argv[1], int(sys.argv[2])
calls = []

class DyingOs:
    def __getattr__(self, attr):
        return getattr(os, attr)

    def replace(self, src, dst):
        if name in (Path(src).name, Path(dst).name):
            calls.append((src, dst))
            if len(calls) == n:
                os.kill(os.getpid(), signal.SIGKILL)
        return os.replace(src, dst)

atomic.os = DyingOs()
sys.argv = ["pph", *sys.argv[3:]]
runpy.run_module("pph", run_name="__main__")
"""


def killed_at_rename(argv: list[str], cwd: Path, env: dict, out: Path, n: int) -> int:
    """Run the stage of ``argv`` (``python -m pph ...``) so that it is killed at the ``n``-th
    rename involving ``out``; its return code."""
    assert argv[1:3] == ["-m", "pph"], argv
    wrapped = [argv[0], "-c", KILL_AT_RENAME, out.name, str(n), *argv[3:]]
    return subprocess.run(wrapped, cwd=cwd, env=env, stdout=subprocess.DEVNULL,
                          stderr=subprocess.DEVNULL, timeout=300).returncode


@pytest.mark.parametrize(("rename", "kept"), [
    (1, True),  # complete in its temporary, the previous artifact not yet moved aside
    (2, False),  # the previous moved aside, the new one not yet in place
])
def test_stage_killed_while_writing_keeps_the_previous_artifact(tiny_pipeline, tmp_path,
                                                                 rename, kept):
    tiny, stage = tiny_pipeline, "prepare"  # writes a directory over its previous one
    copy_inputs(tiny.root, tmp_path, *INPUTS[stage], tiny.out[stage])
    out = tmp_path / tiny.out[stage]
    reference = tree(out)
    assert killed_at_rename(tiny.argv(stage), tmp_path, tiny.env, out, rename) == -9
    assert leftovers(out)  # killed with its temporary (and the moved-aside previous) in place
    if kept:
        assert tree(out) == reference
    else:
        assert not out.exists()  # DVC sees a missing output and re-runs the stage
    res = tiny.run(stage, cwd=tmp_path)
    assert res.returncode == 0, res.stderr[-2000:]
    assert tree(out) == reference and leftovers(out) == []


def test_train_killed_after_a_checkpoint_resumes_to_identical_weights(tiny_pipeline, tmp_path):
    tiny = tiny_pipeline
    copy_inputs(tiny.root, tmp_path, *INPUTS["train"])
    out, resume = tmp_path / tiny.out["train"], tmp_path / ".pph-resume" / "r0.pt"
    with open(tmp_path / "killed.log", "w") as log:
        proc = subprocess.Popen(tiny.argv("train"), cwd=tmp_path, env=tiny.env, stdout=log,
                                stderr=subprocess.STDOUT)
        deadline = time.monotonic() + 240
        while not resume.exists():  # written (atomically) at the end of epoch 1
            assert proc.poll() is None, (tmp_path / "killed.log").read_text()[-2000:]
            assert time.monotonic() < deadline, "no resume checkpoint after 240 s"
            time.sleep(0.01)
        time.sleep(random.Random(14).uniform(0.0, 0.3))
        assert proc.poll() is None, "training finished before it could be killed"
        proc.kill()
        proc.wait()
    assert not out.exists()  # the model is written once, at the end
    state = load_checkpoint(resume)
    assert 1 <= state["epoch"] < 4

    res = tiny.run("train", cwd=tmp_path)
    assert res.returncode == 0, res.stderr[-2000:]
    resumed = [line for line in res.stdout.splitlines() if line.startswith("resuming r0")]
    assert resumed and int(resumed[0].split()[-1]) == state["epoch"]
    got = load_checkpoint(out)["model"]
    want = load_checkpoint(tiny.root / tiny.out["train"])["model"]
    assert got.keys() == want.keys()
    for key, value in want.items():
        assert got[key].dtype == value.dtype and torch.equal(got[key], value), key
    curve = "reports/r0/train_log.csv"
    assert (tmp_path / curve).read_bytes() == (tiny.root / curve).read_bytes()
    assert not resume.exists() and list(resume.parent.iterdir()) == []
    assert leftovers(out) == []


# ---------------------------------------------------------------------------------------------
# out of disk


def _full_disk(path, data: bytes):
    """Write half of ``data`` to ``path``, then fail as a full disk does."""
    with open(path, "wb") as fh:
        fh.write(data[: len(data) // 2])
    raise OSError(errno.ENOSPC, "No space left on device", str(path))


def _table() -> pa.Table:
    return pa.table({"sample_id": ["a", "b"], "x": [1.0, 2.0]})


def _write_parquet(target: Path) -> None:
    write_table(target, _table(), "demo", 1, {})


def _write_checkpoint(target: Path) -> None:
    save_checkpoint(target, {"model": {"w": torch.ones(3)}})


def _write_artifact_dir(target: Path) -> None:  # as the infer/filter/search stages do
    with atomic_dir(target) as tmp:
        cols = {"sample_id": ["s0"], "category": ["car"], "image_digest": ["0" * 16],
                "targets_2d": [[1.0, 2.0]],
                "chosen_plane": [[0]], "chosen_candidate": [[0]], "iou": [[0.5]],
                "moved": [[True]]}
        write_part(tmp, "targets", cols, {})


WRITERS = {
    "parquet": ("model.parquet", _write_parquet),
    "checkpoint": ("model.pt", _write_checkpoint),
    "text": ("metrics.json", lambda p: write_text(p, "{}\n" * 1000)),
    "artifact_dir": ("targets", _write_artifact_dir),
}


@pytest.mark.parametrize("previous", [False, True])
@pytest.mark.parametrize("writer", sorted(WRITERS))
def test_out_of_disk_leaves_no_target_and_no_temporary(tmp_path, monkeypatch, writer, previous):
    name, write = WRITERS[writer]
    target = tmp_path / name
    if previous:
        write(target)
        before = tree(target)
    with monkeypatch.context() as m:
        m.setattr(parquet_io.pq, "write_table",
                  lambda table, where, **k: _full_disk(where, b"PAR1" + bytes(4096)))
        m.setattr(Path, "write_bytes", lambda self, data: _full_disk(self, data))
        m.setattr(Path, "write_text", lambda self, text, *a, **k: _full_disk(self, text.encode()))
        with pytest.raises(OSError) as info:
            write(target)
    assert info.value.errno == errno.ENOSPC
    if previous:
        assert tree(target) == before  # the previous artifact is intact
        assert sorted(p.name for p in tmp_path.iterdir()) == [name]
    else:
        assert list(tmp_path.iterdir()) == []  # no target, no temporary


# ---------------------------------------------------------------------------------------------
# leftovers of a killed writer


def test_next_write_removes_leftovers_of_dead_writers_only(tmp_path):
    dead = subprocess.Popen([sys.executable, "-c", "pass"])
    dead.wait()
    live = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(60)"])
    try:
        stale_file = tmp_path / f".x.bin.tmp-{dead.pid}-abc123"
        stale_file.write_bytes(b"half")
        in_flight = tmp_path / f".x.bin.tmp-{live.pid}-def456"
        in_flight.write_bytes(b"being written")
        stale_dir = tmp_path / f".mc.old-{dead.pid}"
        stale_dir.mkdir()
        (stale_dir / "part-00000.parquet").write_bytes(b"previous")
        other = tmp_path / f".y.bin.tmp-{dead.pid}-abc123"  # another artifact's: not ours
        other.write_bytes(b"y")

        write_bytes(tmp_path / "x.bin", b"new")
        assert not stale_file.exists() and in_flight.exists() and other.exists()
        assert remove_leftovers(tmp_path / "mc") == [stale_dir] and not stale_dir.exists()
        assert (tmp_path / "x.bin").read_bytes() == b"new"
    finally:
        live.kill()
        live.wait()


def test_dvc_ignores_write_leftovers(tmp_path):
    dvc = Path(sys.executable).with_name("dvc")
    if not dvc.exists():
        pytest.skip("dvc is not installed in this environment")
    subprocess.run([str(dvc), "init", "--no-scm", "-q"], cwd=tmp_path, check=True)
    shutil.copy(ROOT / ".dvcignore", tmp_path / ".dvcignore")
    ignored = ["data/r1/.mc.tmp-123-k2j4h5", "data/r1/.mc.old-123",
               "data/prepared/.train.parquet.tmp-9-abcdef", "models/r0/.model.pt.tmp-7-x1"]
    kept = ["data/r1/mc/part-00000.parquet", "data/prepared/train.parquet", "models/r0/model.pt"]
    res = subprocess.run([str(dvc), "check-ignore", "-d", "-n", *ignored, *kept], cwd=tmp_path,
                         capture_output=True, text=True, check=True)
    verdict = {line.split("\t")[1]: line.split("\t")[0] != "::"
               for line in res.stdout.splitlines()}
    assert verdict == {**dict.fromkeys(ignored, True), **dict.fromkeys(kept, False)}
