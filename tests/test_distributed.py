"""Beyond one process: 2-rank CPU ``torchrun`` of train, infer and search; separate shards.

On a tiny synthetic dataset (40 train images, 32 x 32), with every stage run as
``python -m pph`` / ``python -m torch.distributed.run --nproc_per_node 2 -m pph``
subprocesses (gloo on 127.0.0.1, a free port per launch):

* ``train`` on 2 ranks is deterministic (identical weights and curve on two runs); it equals,
  to float tolerance, a single-process emulation of its math (the mean of the gradients of
  the two slices ``batch[r::2]``, per-slice BatchNorm with rank 0's running statistics,
  per-rank dropout streams), and differs from the 1-process run only as much as those
  per-rank statistics make it (checked loosely: same loss within 10 %).
* ``infer`` and ``search`` on 2 ranks merge into artifacts byte-identical to one process's
  (and identical metrics files); the staging directory is gone afterwards.
* ``filter`` as separate ``--shard-index I --shard-count 2`` processes and ``--merge``: the
  same; a missing or stale shard is refused with one line.
* :func:`pipeline.runtime.distributed.run_sharded` (in process): which of a stage's part and
  merge run for each combination of shard options, and the combinations refused.
"""

from __future__ import annotations

import math
import os
import re
import socket
import subprocess
import sys
from pathlib import Path
from typing import NamedTuple

import numpy as np
import pytest
import torch
from defaults import committed_params

from pipeline.errors import UserError
from pipeline.runtime.distributed import (
    DistEnv,
    Shard,
    ShardOptions,
    resolve_shard,
    run_sharded,
    shard_positions,
)

ROOT = Path(__file__).resolve().parents[1]
PARAMS = committed_params()
SETS = (
    "data.n_train_per_category=8", "data.n_test_per_category=4", "data.labeled_fraction=0.25",
    "data.image_size=32", "train.epochs=1", "train.steps_per_epoch=3", "train.batch_size=8",
    "train.num_threads=1", "infer.n_dropout=4", "search.n_candidates=4",
)
SEARCH_SETS = ("search.sigma=0.05",)  # larger noise: some keypoints move on this tiny model
PREPARED = "data/prepared/train.parquet"


def free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def stage_args(stage: str, *args: str, sets: tuple[str, ...] = ()) -> list[str]:
    argv = ["-m", "pph", stage, "--params", str(PARAMS)]
    for s in SETS + sets:
        argv += ["--set", s]
    return [*argv, "--no-progress", *args] if stage != "prepare" else [*argv, *args]


class Runner:
    def __init__(self, root: Path):
        self.root = root
        self.env = {**os.environ, "PYTHONPATH": str(ROOT), "GLOO_SOCKET_IFNAME": "lo",
                    "OMP_NUM_THREADS": "1"}
        for name in ("RANK", "WORLD_SIZE", "LOCAL_RANK", "MASTER_ADDR", "MASTER_PORT"):
            self.env.pop(name, None)

    def run(self, argv: list[str], ok: bool = True) -> subprocess.CompletedProcess:
        res = subprocess.run(argv, cwd=self.root, env=self.env, capture_output=True, text=True,
                             timeout=300)
        if ok:
            assert res.returncode == 0, f"{argv[2:5]} failed:\n{res.stdout[-2000:]}\n" \
                                        f"{res.stderr[-3000:]}"
        return res

    def one(self, stage: str, *args: str, sets: tuple[str, ...] = (),
            ok: bool = True) -> subprocess.CompletedProcess:
        return self.run([sys.executable, *stage_args(stage, *args, sets=sets)], ok)

    def two(self, stage: str, *args: str, sets: tuple[str, ...] = ()):
        launcher = [sys.executable, "-m", "torch.distributed.run", "--nnodes", "1",
                    "--nproc_per_node", "2", "--master_addr", "127.0.0.1",
                    "--master_port", str(free_port())]
        return self.run([*launcher, *stage_args(stage, *args, sets=sets)])


def train_args(name: str) -> tuple[str, ...]:
    return ("-r", "r0", "--data", PREPARED, "--out", f"models/{name}/model.pt",
            "--curve", f"reports/{name}/train_log.csv")


def infer_args(name: str) -> tuple[str, ...]:
    return ("-r", "r1", "--model", "models/r0/model.pt", "--data", PREPARED,
            "--out", f"data/{name}/mc")


def filter_args(name: str) -> tuple[str, ...]:
    return ("-r", "r1", "--mc", "data/r1/mc", "--data", PREPARED, "--out",
            f"data/{name}/filtered", "--metrics-out", f"reports/{name}/filter.json")


def search_args(name: str) -> tuple[str, ...]:
    return ("-r", "r1", "--mc", "data/r1/mc", "--labels", "data/gt/filtered", "--data", PREPARED,
            "--out", f"data/{name}/targets", "--metrics-out", f"reports/{name}/search.json")


def ground_truth_labels(root: Path) -> None:
    """``data/gt/filtered``: the r1 filtered artifact with every label map replaced by the
    ground-truth planar map, so that the search has planes to score and moves keypoints."""
    from pipeline.data.png import encode_png
    from pipeline.data.prepared import load_prepared
    from pipeline.pseudo.store import read_artifact, write_part
    from pph.config import load_config
    from pph.data import build_hulls

    cfg = load_config(PARAMS, list(SETS))
    hulls = build_hulls(cfg.data)
    prepared = load_prepared(root / PREPARED, hulls)
    gt = dict(zip(prepared.sample_ids, prepared.segmentation, strict=True))
    table, extra = read_artifact(root / "data/r1/filtered", "filtered")
    cols = {name: table.column(name).to_pylist() for name in table.schema.names}
    for name in cols:
        if name.endswith("_png"):
            cols[name] = [encode_png(gt[s]) for s in cols["sample_id"]]
    (root / "data/gt/filtered").mkdir(parents=True)
    write_part(root / "data/gt/filtered", "filtered", cols, extra)


@pytest.fixture(scope="module")
def run(tmp_path_factory) -> Runner:
    """prepare, a 1-process r0 model, its MC artifact and filtered labels (the references)."""
    r = Runner(tmp_path_factory.mktemp("pph-dist"))
    r.one("prepare", "--out", "data/prepared")
    r.one("train", *train_args("r0"))
    r.one("infer", *infer_args("r1"))
    r.one("filter", *filter_args("r1"))
    ground_truth_labels(r.root)
    return r


def same_bytes(a: Path, b: Path) -> bool:
    return a.read_bytes() == b.read_bytes()


def test_infer_two_ranks_merge_to_the_single_process_artifact(run):
    run.two("infer", *infer_args("r1d"))
    part = "part-00000.parquet"
    assert sorted(p.name for p in (run.root / "data/r1d/mc").iterdir()) == [part]
    assert same_bytes(run.root / "data/r1/mc" / part, run.root / "data/r1d/mc" / part)
    assert not any(p.name.startswith(".") for p in (run.root / "data/r1d").iterdir())


def test_search_two_ranks_merge_to_the_single_process_artifact(run):
    run.one("search", *search_args("r1"), sets=SEARCH_SETS)
    run.two("search", *search_args("r1d"), sets=SEARCH_SETS)
    part = "data/{}/targets/part-00000.parquet"
    assert same_bytes(run.root / part.format("r1"), run.root / part.format("r1d"))
    assert same_bytes(run.root / "reports/r1/search.json", run.root / "reports/r1d/search.json")
    from pipeline.pseudo.store import read_artifact

    table, _ = read_artifact(run.root / "data/r1/targets", "targets")
    moved = [m for row in table.column("moved").to_pylist() for m in row]
    assert any(moved), "no keypoint moved: the comparison would not see the search noise"


def test_filter_separate_shards_and_merge(run):
    from pipeline.pseudo.store import staging_dir

    out = run.root / "data/r1s/filtered"
    for i in (0, 1):
        run.one("filter", *filter_args("r1s"), "--shard-index", str(i), "--shard-count", "2")
    assert not out.exists()  # nothing at the output path before the merge
    assert sorted(p.name for p in staging_dir(out).iterdir()) == [
        "part-00000.parquet", "part-00001.parquet"]
    run.one("filter", *filter_args("r1s"), "--merge", "--shard-count", "2")
    part = "data/{}/filtered/part-00000.parquet"
    assert same_bytes(run.root / part.format("r1"), run.root / part.format("r1s"))
    assert same_bytes(run.root / "reports/r1/filter.json", run.root / "reports/r1s/filter.json")
    assert not staging_dir(out).exists()


def test_merge_refuses_missing_and_stale_shards(run, tmp_path):
    from pipeline.errors import DataError
    from pipeline.pseudo.store import merge_shards, read_artifact, staging_dir, write_shard

    table, extra = read_artifact(run.root / "data/r1/filtered", "filtered")
    cols = {name: table.column(name).to_pylist() for name in table.schema.names}
    out = tmp_path / "filtered"

    def shard(i: int, key: str = "k") -> None:
        rows = {name: values[i::2] for name, values in cols.items()}
        write_shard(out, "filtered", rows, extra, i, 2, key)

    shard(1)
    with pytest.raises(DataError, match="shard 0 of 2 missing"):
        merge_shards(out, "filtered", 2, "k")
    shard(0, key="other")
    with pytest.raises(DataError, match="from another run"):
        merge_shards(out, "filtered", 2, "k")
    with pytest.raises(DataError, match="expected 0 of 3"):
        merge_shards(out, "filtered", 3, "other")
    assert not out.exists()
    shard(0)
    merge_shards(out, "filtered", 2, "k")
    name = "part-00000.parquet"
    assert same_bytes(out / name, run.root / "data/r1/filtered" / name)
    assert sorted(p.name for p in out.iterdir()) == [name] and not staging_dir(out).exists()


def emulate_two_ranks(root: Path) -> dict[str, torch.Tensor]:
    """What 2-rank DDP computes, in one process: per step, the two slices ``batch[r::2]``
    forward and backward separately (own BatchNorm batch statistics, own dropout stream
    seeded as rank r), gradients averaged, one optimizer step; running statistics are rank
    0's (DDP broadcasts rank 0's buffers)."""
    from pipeline.data.prepared import load_prepared
    from pipeline.nets import build_model
    from pipeline.runtime import distributed
    from pipeline.train.engine import (
        epoch_batches,
        lr_at,
        make_optimizer,
        scale_unlabeled,
        to_tensors,
    )
    from pipeline.train.losses import Criterion, weighted_total
    from pipeline.train.trainset import labeled_trainset
    from pph.build import build_model_args, build_train_args
    from pph.config import load_config
    from pph.data import build_hulls

    cfg = load_config(PARAMS, list(SETS))
    hulls = build_hulls(cfg.data)
    data = labeled_trainset(load_prepared(root / PREPARED, hulls), hulls)
    args = build_train_args(cfg, "r0")
    torch.manual_seed(cfg.train.seed)
    model = build_model(build_model_args(cfg, hulls))
    optimizer = make_optimizer(model, args)
    params = [p for p in model.parameters() if p.requires_grad]
    criterion, world, cpu = Criterion(), 2, torch.device("cpu")
    for epoch in range(args.epochs):
        for group in optimizer.param_groups:
            group["lr"] = lr_at(args, epoch)
        states = []
        for rank in range(world):
            torch.manual_seed(args.seed * 100003 + epoch + distributed.RANK_SEED_STRIDE * rank)
            states.append(torch.get_rng_state())
        model.train()
        for index in epoch_batches(data.is_labeled, args.batch_size, args.unlabeled_fraction,
                                   args.seed, epoch, args.steps_per_epoch):
            grads, buffers = [torch.zeros_like(p) for p in params], None
            for rank in range(world):
                torch.set_rng_state(states[rank])
                images, targets = to_tensors(data, index[rank::world], cpu)
                terms = scale_unlabeled(criterion(model(images, targets.class_mask), targets),
                                        args.w_unlabeled)
                optimizer.zero_grad(set_to_none=True)
                weighted_total(terms, args.weights).backward()
                states[rank] = torch.get_rng_state()
                for g, p in zip(grads, params, strict=True):
                    if p.grad is not None:
                        g += p.grad / world
                if rank == 0:
                    buffers = {k: v.clone() for k, v in model.named_buffers()}
            with torch.no_grad():
                for k, v in model.named_buffers():
                    v.copy_(buffers[k])
            for g, p in zip(grads, params, strict=True):
                p.grad = g
            optimizer.step()
    return model.state_dict()


def test_train_two_ranks_deterministic_and_equal_to_its_emulation(run):
    run.two("train", *train_args("r0d"))
    run.two("train", *train_args("r0e"))
    load = lambda name: torch.load(run.root / f"models/{name}/model.pt", weights_only=True)  # noqa: E731
    one, two, again = load("r0"), load("r0d"), load("r0e")
    for k in two["model"]:
        assert torch.equal(two["model"][k], again["model"][k]), k
    curve = "reports/{}/train_log.csv"
    assert same_bytes(run.root / curve.format("r0d"), run.root / curve.format("r0e"))
    assert not (run.root / ".pph-resume" / "r0.pt").exists()

    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        emulated = emulate_two_ranks(run.root)
    finally:
        torch.set_num_threads(threads)
    for k, v in two["model"].items():
        torch.testing.assert_close(v, emulated[k], rtol=1e-6, atol=1e-8, msg=k)  # exact here

    # Against one process: not equal (per-rank BatchNorm, loss normalisation and dropout
    # draws), but the same training: the epoch's mean loss agrees within 10 %.
    import csv

    def loss(name: str) -> float:
        rows = list(csv.DictReader((run.root / f"reports/{name}/train_log.csv").open()))
        return float(rows[-1]["loss_total"])

    assert math.isclose(loss("r0"), loss("r0d"), rel_tol=0.1), (loss("r0"), loss("r0d"))
    differs = [k for k in one["model"] if not torch.equal(one["model"][k], two["model"][k])]
    assert differs  # documented: 2 ranks != 1 process bit for bit


def test_shard_positions_rule():
    ids = [f"s{i:02d}" for i in (5, 3, 9, 0, 7, 1, 2)]
    order = sorted(range(len(ids)), key=ids.__getitem__)  # positions in sample_id order
    got = [shard_positions(ids, i, 3).tolist() for i in range(3)]
    assert got == [order[0::3], order[1::3], order[2::3]]
    groups = [shard_positions(ids, i, 2, group=2).tolist() for i in range(2)]
    assert groups == [order[0:2] + order[4:6], order[2:4] + order[6:]]
    assert sorted(np.concatenate(groups).tolist()) == list(range(len(ids)))


def test_train_refuses_a_batch_that_does_not_split(run):
    """The global batch must split evenly; checked before any process group is formed (so a
    plain process with torchrun's variables shows it)."""
    env = {**run.env, "RANK": "0", "WORLD_SIZE": "2", "LOCAL_RANK": "0"}
    res = subprocess.run([sys.executable, *stage_args("train", *train_args("odd"),
                                                       sets=("train.batch_size=7",))],
                         cwd=run.root, env=env, capture_output=True, text=True, timeout=300)
    assert res.returncode == 2 and "multiple of WORLD_SIZE=2" in res.stderr, res.stderr


@pytest.fixture
def plain_process(monkeypatch):
    """No torchrun variables: a plain process."""
    for name in ("RANK", "WORLD_SIZE", "LOCAL_RANK"):
        monkeypatch.delenv(name, raising=False)


@pytest.mark.parametrize("options, parts, merges", [
    ((), [Shard(key="k")], []),
    ((1, 2), [Shard(1, 2, staged=True, key="k")], []),
    ((0, 1), [Shard(0, 1, staged=True, key="k")], []),
    ((None, 3, True), [], [Shard(0, 3, merge_only=True, key="k")]),
])
def test_run_sharded_runs_part_or_merge(plain_process, options, parts, merges):
    calls: dict[str, list] = {"part": [], "merge": []}
    run_sharded(ShardOptions(*options), "k", calls["part"].append, calls["merge"].append)
    assert calls == {"part": parts, "merge": merges}


@pytest.mark.parametrize("options, message", [
    ((1, None), "--shard-index I and --shard-count N go together"),
    ((None, 2), "--shard-index I and --shard-count N go together"),
    ((2, 2), "--shard-index 2 --shard-count 2: expected 0 <= I < N"),
    ((0, 2, True), "--merge takes --shard-count N only"),
    ((None, None, True), "--merge needs --shard-count N"),
    ((None, 0, True), "--merge needs --shard-count N"),
])
def test_run_sharded_refuses_bad_shard_options(plain_process, options, message):
    from pipeline.errors import UserError
    def never(shard):
        raise AssertionError("ran despite bad options")

    with pytest.raises(UserError, match=re.escape(message)):
        run_sharded(ShardOptions(*options), "k", never, never)


def test_torchrun_ranks_are_the_shards():
    env = DistEnv(1, 3, 1)
    assert resolve_shard(ShardOptions(), env, "k") == Shard(1, 3, staged=True, torchrun=True,
                                                               key="k")
    with pytest.raises(UserError, match="cannot be combined with torchrun"):
        resolve_shard(ShardOptions(None, 3, True), env)


def test_shard_selects_its_samples_and_labels_its_lines():
    class Samples(NamedTuple):
        sample_ids: list[str]

        def subset(self, index):
            return Samples([self.sample_ids[i] for i in index])

    data = Samples(["c", "a", "d", "b", "e"])
    assert Shard(key="k").select(data) is data and Shard().label == ""
    staged = Shard(1, 2, staged=True)
    assert staged.select(data).sample_ids == [data.sample_ids[i]
                                              for i in shard_positions(data.sample_ids, 1, 2)]
    assert staged.select(data).sample_ids == ["b", "d"] and staged.label == " (shard 1 of 2)"
