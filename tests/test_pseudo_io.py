"""Typed access to the pseudo-label artifacts (:mod:`pipeline.pseudo.io`): each writer's rows
come back from its reader in the order of the samples asked for, writing what was read gives
the same bytes, a staged part merges to the single-process bytes, and malformed rows are
refused with the artifact, row and field named."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from pipeline.data.prepared import PreparedData
from pipeline.errors import DataError
from pipeline.hulls import HullSet, load_hulls
from pipeline.pseudo.io import (
    FilteredRows,
    MCRows,
    TargetRows,
    merge_shards,
    read_artifact,
    read_filtered,
    read_mc,
    read_pseudo_for_training,
    read_targets,
    write_filtered,
    write_mc,
    write_part,
    write_targets,
)
from pipeline.runtime.distributed import Shard

SIZE = 16
HULLS: HullSet = load_hulls("synthetic")
IDS = ["u/car/3", "u/sofa/1", "u/car/0", "u/chair/7", "u/sofa/2"]  # not sorted
CATEGORIES = ["car", "sofa", "car", "chair", "sofa"]


def samples(order: list[int]) -> PreparedData:
    """The samples ``IDS[order]`` as prepared data (only ids, categories and sizes matter)."""
    n, k = len(order), HULLS.num_keypoints
    zeros = np.zeros
    return PreparedData(
        [IDS[i] for i in order], [CATEGORIES[i] for i in order],
        np.asarray([HULLS.category_index(CATEGORIES[i]) for i in order], np.int64),
        ["train"] * n, zeros(n, bool), zeros((n, SIZE, SIZE, 3), np.uint8),
        zeros((n, k, 2), np.float32), zeros((n, k), bool), zeros((n, k), bool),
        zeros((n, k, 3), np.float32), zeros((n, SIZE, SIZE), np.uint8), np.ones(n, np.float32),
    )


def keypoints(rng: np.random.Generator, dim: int) -> list[np.ndarray]:
    return [rng.normal(20, 5, (HULLS[c].num_keypoints, dim)).astype(np.float32)
            for c in CATEGORIES]


def mc_rows(seed: int = 0) -> MCRows:
    """Values the artifact stores exactly: float16 p-values, mean probabilities k / 255."""
    rng = np.random.default_rng(seed)
    shape = (len(IDS), SIZE, SIZE)
    return MCRows(
        IDS, CATEGORIES, keypoints(rng, 2), keypoints(rng, 3),
        rng.integers(0, 20, shape).astype(np.uint8), rng.random(shape) < 0.7,
        rng.random(shape).astype(np.float16).astype(np.float32),
        rng.integers(0, 256, shape).astype(np.float32) / np.float32(255),
    )


def filtered_rows(seed: int = 0) -> FilteredRows:
    rng = np.random.default_rng(seed)
    shape = (len(IDS), SIZE, SIZE)
    return FilteredRows(
        IDS, CATEGORIES, rng.choice([0, 3, 255], shape).astype(np.uint8),
        rng.choice([0, 4, 255], shape).astype(np.uint8),
        rng.choice([-1, 1], len(IDS)).astype(np.int8),
        [rng.random(len(HULLS[c].local_planes())) < 0.5 for c in CATEGORIES],
        rng.random((len(IDS), 2)).astype(np.float32),
    )


def target_rows(seed: int = 0) -> TargetRows:
    rng = np.random.default_rng(seed)
    k = [HULLS[c].num_keypoints for c in CATEGORIES]
    iou = [np.where(rng.random(n) < 0.3, np.nan, rng.random(n)).astype(np.float32) for n in k]
    return TargetRows(
        IDS, CATEGORIES, keypoints(rng, 2),
        [rng.integers(-1, 5, n).astype(np.int16) for n in k],
        [rng.integers(-1, 8, n).astype(np.int16) for n in k], iou,
        [rng.random(n) < 0.5 for n in k],
    )


def take(rows, order: list[int]):
    """The rows ``order`` of ``rows`` (arrays indexed, lists picked)."""
    return type(rows)(*(field[order] if isinstance(field, np.ndarray)
                        else [field[i] for i in order] for field in rows))


def assert_rows_equal(got, expected) -> None:
    """Every field of ``got`` equals ``expected``'s (values, NaN included, and dtypes)."""
    for name, have, want in zip(expected._fields, got, expected, strict=True):
        assert len(have) == len(want), name
        for a, b in zip(have, want, strict=True):
            a, b = np.asarray(a), np.asarray(b)
            assert a.dtype == b.dtype, name
            assert np.array_equal(a, b, equal_nan=a.dtype.kind == "f"), name


def part(directory: Path) -> bytes:
    return (directory / "part-00000.parquet").read_bytes()


CASES = [  # (artifact kind, rows, writer, reader)
    ("mc", mc_rows, write_mc, lambda d, data: read_mc(d, data, HULLS, probabilities=True)),
    ("filtered", filtered_rows, write_filtered, read_filtered),
    ("targets", target_rows, write_targets, lambda d, data: read_targets(d, data, HULLS)),
]
EXTRA = {"recursion": "r1"}


@pytest.mark.parametrize("kind, make, write, read", CASES, ids=[c[0] for c in CASES])
def test_round_trip_in_the_order_asked_and_same_bytes(tmp_path, kind, make, write, read):
    rows = make()
    write(tmp_path / "a", rows, EXTRA)
    order = [3, 0, 4, 2]  # a subset, in another order than written
    assert_rows_equal(read(tmp_path / "a", samples(order)), take(rows, order))
    write(tmp_path / "b", read(tmp_path / "a", samples(list(range(len(IDS))))), EXTRA)
    assert part(tmp_path / "b") == part(tmp_path / "a")
    table, extra = read_artifact(tmp_path / "a", kind)
    assert table.column("sample_id").to_pylist() == sorted(IDS) and extra == EXTRA


@pytest.mark.parametrize("kind, make, write, read", CASES, ids=[c[0] for c in CASES])
def test_staged_parts_merge_to_the_single_process_bytes(tmp_path, kind, make, write, read):
    rows = make(1)
    write(tmp_path / "single", rows, EXTRA)
    out = tmp_path / "merged"
    for index in (1, 0):
        mine = [i for i in range(len(IDS)) if i % 2 == index]
        write(out, take(rows, mine), EXTRA, Shard(index, 2, staged=True, key="k"))
    assert not out.exists()
    merge_shards(out, kind, 2, "k")
    assert part(out) == part(tmp_path / "single")


def test_read_pseudo_for_training_global_targets_and_labels(tmp_path):
    targets, filtered = target_rows(2), filtered_rows(2)
    targets = targets._replace(targets=[np.abs(t) for t in targets.targets])
    write_targets(tmp_path / "targets", targets, {})
    write_filtered(tmp_path / "filtered", filtered, {})
    order = [4, 1, 2]
    global_targets, labels = read_pseudo_for_training(tmp_path / "filtered",
                                                      tmp_path / "targets", samples(order), HULLS)
    assert np.array_equal(labels, filtered.pseudo_labels[order])
    assert global_targets.shape == (3, HULLS.num_keypoints, 2)
    for row, i in enumerate(order):
        own = HULLS.keypoint_slice(CATEGORIES[i])
        assert np.array_equal(global_targets[row, own], targets.targets[i])
        assert np.isnan(np.delete(global_targets[row], np.arange(own.start, own.stop), 0)).all()
    bad = targets._replace(targets=[t * np.nan for t in targets.targets])
    write_targets(tmp_path / "nan", bad, {})
    with pytest.raises(DataError, match="targets_2d: non-finite pseudo-targets"):
        read_pseudo_for_training(tmp_path / "filtered", tmp_path / "nan", samples(order), HULLS)


def test_readers_refuse_missing_samples_and_wrong_keypoint_counts(tmp_path):
    write_mc(tmp_path / "mc", take(mc_rows(), [0, 1, 2, 3]), {})
    with pytest.raises(DataError, match="1 unlabeled samples missing"):
        read_mc(tmp_path / "mc", samples(list(range(5))), HULLS)

    table, _ = read_artifact(write_targets(tmp_path / "t", target_rows(), {}), "targets")
    columns = table.to_pydict()
    columns["targets_2d"][0] = columns["targets_2d"][0][:-2]  # one keypoint short
    write_part(tmp_path / "t", "targets", columns, {})
    first = sorted(IDS)[0]
    with pytest.raises(DataError, match=f"row {first}: field targets_2d: expected 12 keypoints "
                                        "of car, got 11"):
        read_targets(tmp_path / "t", samples(list(range(5))), HULLS)
