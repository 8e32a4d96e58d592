"""Running a stage on several processes: torchrun's environment, DDP, and sample shards.

Nothing here schedules anything: processes are started by ``torchrun`` (one per GPU or CPU
slot, one or several nodes) or by the user (separate ``--shard-index I --shard-count N``
processes). This module reads the standard variables torchrun sets (``RANK``, ``WORLD_SIZE``,
``LOCAL_RANK``; ``MASTER_ADDR``/``MASTER_PORT`` are read by ``torch.distributed`` itself) and
initialises a process group only when ``WORLD_SIZE > 1``: gloo on CPU, NCCL on CUDA. A plain
``python -m pph ...`` sees ``WORLD_SIZE`` unset and runs exactly as before.

**Training** (:func:`pipeline.train.engine.train`). Every rank computes the same global batches with
:func:`pipeline.train.engine.epoch_batches` (same seed, same epoch) and takes its slice
``index[rank::world_size]`` of each (:func:`local_slice`): the global batch (``train.batch_size``,
which must be a multiple of the world size) and the order of samples are those of a
single-process run, and every rank's slice mixes labeled and unlabeled samples like the whole
batch. Gradients are averaged by :class:`~torch.nn.parallel.DistributedDataParallel`.
BatchNorm: per-rank statistics over the local slice by default (DDP's ``broadcast_buffers``
keeps the running statistics of rank 0 on every rank, so the checkpoint written by rank 0 is the
one every rank used); ``train.sync_batchnorm`` converts to :class:`torch.nn.SyncBatchNorm`
(statistics over the global batch) on CUDA, where PyTorch supports it (not on CPU/gloo).
Random draws inside a step (dropout, lifter augmentation) come from
``torch.manual_seed(seed * 100003 + epoch + RANK_SEED_STRIDE * rank)``, so a fixed world size
gives the same weights on every run; rank 0 of any world size draws what a single process draws.

Equality with one process: for a fixed world size the result is deterministic (bit-identical
reruns on CPU with a fixed ``train.num_threads``). It is *not* bit-identical to the
single-process result, and not only through the order of the float reduction: each rank's
BatchNorm sees ``B / N`` samples, each rank's losses are masked means over its own slice (the
average of per-rank means differs from the mean over the global batch when the slices hold
different numbers of keypoints or pixels), and each rank draws its own dropout masks. The test
compares the two within a tolerance (``tests/test_distributed.py``).

**Pseudo-labelling shards** (``infer``, ``filter``, ``search``). The unlabeled samples are
sorted by ``sample_id``; sorted position ``i`` belongs to group ``i // group_size`` and group
``g`` to shard ``g mod N`` (:func:`shard_positions`). ``filter`` and ``search`` use groups of
one sample; ``infer`` uses groups of ``infer.batch_size`` samples, i.e. the fixed global MC
batches, assigned whole to shards, so a batch's tensors (and their floats) are the same in any
run. Random draws are keyed by the sample (search noise from ``(seed, sample_id)``) or by the
global batch number (MC-dropout masks from ``(seed, batch)``), never by the shard, so a
sample's result is the same whichever shard processes it, and the merged artifact is
byte-identical to a single-process one (:func:`pipeline.pseudo.store.merge_shards`).
:func:`run_sharded` is the one sequence of these stages (single process, shard, merge,
torchrun barriers).
"""

from __future__ import annotations

import os
import sys
from collections.abc import Callable
from datetime import timedelta
from pathlib import Path
from typing import Any, NamedTuple, Protocol, TypeVar

import numpy as np

from pipeline.runtime.fingerprint import fingerprint

RANK_SEED_STRIDE = 1_000_003  # keeps the per-rank training seeds apart across epochs


class DistEnv(NamedTuple):
    """Where this process stands in a torchrun job (``(0, 1, 0)`` for a plain process)."""

    rank: int
    world_size: int
    local_rank: int

    @property
    def is_main(self) -> bool:
        return self.rank == 0

    @property
    def distributed(self) -> bool:
        return self.world_size > 1


def _int_env(name: str, default: int) -> int:
    raw = os.environ.get(name, "")
    if raw == "":
        return default
    try:
        return int(raw)
    except ValueError:
        from pipeline.errors import UserError

        raise UserError(f"environment variable {name}={raw!r}: expected an integer") from None


def from_env() -> DistEnv:
    """Read ``RANK``, ``WORLD_SIZE`` and ``LOCAL_RANK`` (as set by torchrun)."""
    world = _int_env("WORLD_SIZE", 1)
    rank = _int_env("RANK", 0)
    local = _int_env("LOCAL_RANK", rank if world > 1 else 0)
    if world < 1 or not 0 <= rank < world:
        from pipeline.errors import UserError

        raise UserError(f"RANK={rank}, WORLD_SIZE={world}: expected 0 <= RANK < WORLD_SIZE")
    return DistEnv(rank, world, local)


def device_for(device: str, env: DistEnv) -> str:
    """``cuda`` becomes ``cuda:LOCAL_RANK`` (one GPU per process); ``cpu`` stays."""
    if device == "cuda" and env.distributed:
        import torch

        if env.local_rank >= torch.cuda.device_count():
            from pipeline.errors import UserError

            raise UserError(
                f"LOCAL_RANK={env.local_rank} but only {torch.cuda.device_count()} CUDA "
                "devices are visible (torchrun --nproc_per_node must not exceed the GPUs)"
            )
        torch.cuda.set_device(env.local_rank)
        return f"cuda:{env.local_rank}"
    return device


def init(env: DistEnv, device: str = "cpu", timeout_s: float = 1800.0) -> bool:
    """Initialise the default process group when ``WORLD_SIZE > 1`` (idempotent).

    Backend NCCL for a CUDA ``device``, gloo otherwise. Returns whether a group is active.
    """
    if not env.distributed:
        return False
    import torch.distributed as dist

    if dist.is_initialized():
        return True
    backend = "nccl" if device.startswith("cuda") else "gloo"
    dist.init_process_group(backend, timeout=timedelta(seconds=timeout_s))
    return True


def _group():
    """``torch.distributed`` when a process group is initialised, else None.

    A group exists only after :func:`init` imported ``torch.distributed``, so a process that
    never did (the torch-free ``filter`` and ``search`` stages) does not import torch here:
    that import alone costs about 1.7 s.
    """
    dist = sys.modules.get("torch.distributed")
    if dist is None or not dist.is_available() or not dist.is_initialized():
        return None
    return dist


def shutdown() -> None:
    """Destroy the process group if one was initialised."""
    dist = _group()
    if dist is not None:
        dist.destroy_process_group()


def rank_and_world() -> tuple[int, int]:
    """``(rank, world_size)`` of the initialised process group, ``(0, 1)`` without one."""
    dist = _group()
    if dist is not None:
        return dist.get_rank(), dist.get_world_size()
    return 0, 1


def barrier() -> None:
    """Wait for every rank (no-op without a process group)."""
    dist = _group()
    if dist is not None and dist.get_world_size() > 1:
        if dist.get_backend() == "nccl":
            import torch

            dist.barrier(device_ids=[torch.cuda.current_device()])
        else:
            dist.barrier()


def mean_over_ranks(values: dict[str, float]) -> dict[str, float]:
    """Average a dict of floats over the ranks, in rank order (deterministic); identity
    without a process group. Every rank must call it."""
    _, world = rank_and_world()
    if world == 1:
        return dict(values)
    import torch.distributed as dist

    gathered: list[Any] = [None] * world
    dist.all_gather_object(gathered, dict(values))
    keys = sorted(set().union(*(g.keys() for g in gathered)))
    return {k: sum(float(g.get(k, 0.0)) for g in gathered) / world for k in keys}


def local_slice(index: np.ndarray, rank: int, world: int) -> np.ndarray:
    """This rank's part of a global batch: ``index[rank::world]``."""
    return index[rank::world]


def wrap_ddp(model, device: str, sync_batchnorm: bool = False):
    """Wrap ``model`` in DistributedDataParallel (the caller keeps ``model`` for its state).

    ``sync_batchnorm`` converts BatchNorm layers to SyncBatchNorm in place (CUDA only; the
    parameter objects are kept, so an optimizer built on ``model`` stays valid).
    """
    import torch
    from torch.nn.parallel import DistributedDataParallel

    dev = torch.device(device)
    if sync_batchnorm:
        if dev.type != "cuda":
            from pipeline.errors import UserError

            raise UserError(
                "train.sync_batchnorm: SyncBatchNorm needs CUDA devices (PyTorch has no CPU "
                "implementation); set it to false for CPU/gloo runs"
            )
        torch.nn.SyncBatchNorm.convert_sync_batchnorm(model)
    ids = [dev.index] if dev.type == "cuda" else None
    return DistributedDataParallel(model, device_ids=ids, output_device=dev.index if ids else None)


class _HasSamples(Protocol):
    """Samples with ids that can be subset by position (e.g. PreparedData)."""

    sample_ids: list[str]

    def subset(self, index: np.ndarray) -> Any: ...


_Samples = TypeVar("_Samples", bound=_HasSamples)


class ShardOptions(NamedTuple):
    """A sharded stage's ``--shard-index I``, ``--shard-count N`` and ``--merge`` options."""

    index: int | None = None
    count: int | None = None
    merge: bool = False


class Shard(NamedTuple):
    """Which part of the samples a process handles, and what it does.

    ``count == 1 and not staged``: a plain single-process run (writes the artifact directly).
    ``staged``: write part ``index`` into the staging directory (separate processes, or one
    rank of torchrun). ``merge_only``: merge the staged parts into the artifact, no compute.
    ``key``: the run key (:func:`run_key`) a staged part carries and a merge checks.
    """

    index: int = 0
    count: int = 1
    staged: bool = False
    merge_only: bool = False
    torchrun: bool = False
    key: str = ""

    @property
    def single(self) -> bool:
        return not self.staged and not self.merge_only

    @property
    def label(self) -> str:
        """`` (shard I of N)`` for a staged part, empty for a single process (log lines)."""
        return "" if self.single else f" (shard {self.index} of {self.count})"

    def select(self, data: _Samples) -> _Samples:
        """This process's samples of ``data``: all of it, in its order, for a single process;
        else shard ``index``'s samples by :func:`shard_positions` (groups of one)."""
        if self.single:
            return data
        return data.subset(shard_positions(data.sample_ids, self.index, self.count))


def resolve_shard(options: ShardOptions, env: DistEnv, key: str = "") -> Shard:
    """The :class:`Shard` of a stage from its ``--shard-index/--shard-count/--merge`` options
    and torchrun's environment (under torchrun each rank is a shard and rank 0 merges)."""
    from pipeline.errors import UserError

    shard_index, shard_count, merge = options
    explicit = shard_index is not None or shard_count is not None or merge
    if env.distributed:
        if explicit:
            raise UserError(
                f"--shard-index/--shard-count/--merge cannot be combined with torchrun "
                f"(WORLD_SIZE={env.world_size}): under torchrun every rank is one shard and "
                "rank 0 merges"
            )
        return Shard(env.rank, env.world_size, staged=True, torchrun=True, key=key)
    if merge:
        if shard_index is not None:
            raise UserError("--merge takes --shard-count N only (it merges every shard)")
        if shard_count is None or shard_count < 1:
            raise UserError("--merge needs --shard-count N (the number of shards to merge)")
        return Shard(0, shard_count, merge_only=True, key=key)
    if not explicit:
        return Shard(key=key)
    if shard_index is None or shard_count is None:
        raise UserError("--shard-index I and --shard-count N go together")
    if shard_count < 1 or not 0 <= shard_index < shard_count:
        raise UserError(
            f"--shard-index {shard_index} --shard-count {shard_count}: expected 0 <= I < N"
        )
    return Shard(shard_index, shard_count, staged=True, key=key)


def shard_positions(sample_ids: list[str], index: int, count: int, group: int = 1) -> np.ndarray:
    """Positions into ``sample_ids`` of shard ``index`` of ``count``, in sample_id order.

    Sorted position ``i`` is in group ``i // group``; group ``g`` goes to shard ``g % count``.
    ``group`` > 1 keeps fixed runs of consecutive sorted samples together (infer's batches).
    """
    if count < 1 or not 0 <= index < count or group < 1:
        raise ValueError(f"shard_positions: bad shard {index}/{count} or group {group}")
    order = np.argsort(np.asarray(sample_ids, dtype=object), kind="stable")
    groups = np.arange(len(order)) // group
    return order[groups % count == index]


def run_key(stage: str, config: dict, inputs: list[Path], **facts: Any) -> str:
    """A digest of what a shard's result depends on (stage, resolved config, input files and
    stage facts), stored in each staged part so that a merge refuses parts of another run."""
    return fingerprint({"stage": stage, "config": config, **facts}, inputs)[:32]


def run_sharded(
    options: ShardOptions,
    key: str,
    part: Callable[[Shard], None],
    merge: Callable[[Shard], None],
) -> None:
    """Run a sharded stage (infer, filter, search) in this process.

    ``part(shard)`` computes this process's samples and writes them: the artifact itself for a
    single process (``shard.single``), else the staged part ``shard.index``. ``merge(shard)``
    merges the ``shard.count`` staged parts into the artifact (and writes what is computed from
    the whole artifact). The sequence: a single process or a separate shard process runs
    ``part`` only; ``--merge`` runs ``merge`` only; under torchrun every rank runs ``part``,
    waits for all, rank 0 runs ``merge`` and every rank waits for it (a gloo group, formed
    here and used only for these barriers, whatever device the stage computes on).
    """
    env = from_env()
    shard = resolve_shard(options, env, key)
    init(env, "cpu")
    try:
        if not shard.merge_only:
            part(shard)
            if not shard.torchrun:
                return
            barrier()  # every shard is staged
        if env.is_main:
            merge(shard)
        barrier()  # no rank exits before the artifact is merged
    finally:
        shutdown()
