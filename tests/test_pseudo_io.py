"""Typed access to the pseudo-label artifacts (:mod:`pipeline.pseudo.io`): each writer's rows
come back from its reader in the order of the samples asked for, writing what was read gives
the same bytes, a staged part merges to the single-process bytes, and malformed rows are
refused with the artifact, row and field named."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from pipeline.data.parquet import write_table
from pipeline.data.prepared import PreparedData, image_digests
from pipeline.errors import DataError
from pipeline.hulls import HullSet, load_hulls
from pipeline.pseudo.io import (
    FilteredRows,
    MCRows,
    TargetRows,
    read_filtered,
    read_mc,
    read_pseudo_for_training,
    read_targets,
    write_filtered,
    write_mc,
    write_targets,
)
from pipeline.pseudo.store import merge_shards, read_artifact, write_part
from pipeline.runtime.distributed import Shard

SIZE = 16
HULLS: HullSet = load_hulls("synthetic")
IDS = ["u/car/3", "u/sofa/1", "u/car/0", "u/chair/7", "u/sofa/2"]  # not sorted
CATEGORIES = ["car", "sofa", "car", "chair", "sofa"]


def images(order: list[int]) -> np.ndarray:
    """A distinct image per sample ``IDS[i]``: a constant ``10 i`` with one pixel ``i + 1``."""
    out = np.repeat(10 * np.asarray(order, np.uint8), SIZE * SIZE * 3).reshape(-1, SIZE, SIZE, 3)
    out[:, 3, 5, 1] = np.asarray(order, np.uint8) + 1
    return out


ALL = list(range(len(IDS)))


def samples(order: list[int]) -> PreparedData:
    """The samples ``IDS[order]`` as prepared data (only ids, categories, images and sizes
    matter)."""
    n, k = len(order), HULLS.num_keypoints
    zeros = np.zeros
    return PreparedData(
        [IDS[i] for i in order], [CATEGORIES[i] for i in order],
        np.asarray([HULLS.category_index(CATEGORIES[i]) for i in order], np.int64),
        ["train"] * n, zeros(n, bool), images(order),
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
    write(tmp_path / "a", rows, samples(ALL), EXTRA)
    order = [3, 0, 4, 2]  # a subset, in another order than written
    assert_rows_equal(read(tmp_path / "a", samples(order)), take(rows, order))
    write(tmp_path / "b", read(tmp_path / "a", samples(ALL)), samples([4, 2, 0, 1, 3]), EXTRA)
    assert part(tmp_path / "b") == part(tmp_path / "a")
    table, extra = read_artifact(tmp_path / "a", kind)
    assert table.column("sample_id").to_pylist() == sorted(IDS) and extra == EXTRA


@pytest.mark.parametrize("kind, make, write, read", CASES, ids=[c[0] for c in CASES])
def test_staged_parts_merge_to_the_single_process_bytes(tmp_path, kind, make, write, read):
    rows = make(1)
    write(tmp_path / "single", rows, samples(ALL), EXTRA)
    out = tmp_path / "merged"
    for index in (1, 0):
        mine = [i for i in range(len(IDS)) if i % 2 == index]
        write(out, take(rows, mine), samples(mine), EXTRA, Shard(index, 2, staged=True, key="k"))
    assert not out.exists()
    merge_shards(out, kind, 2, "k")
    assert part(out) == part(tmp_path / "single")


def test_read_pseudo_for_training_global_targets_and_labels(tmp_path):
    targets, filtered = target_rows(2), filtered_rows(2)
    targets = targets._replace(targets=[np.abs(t) for t in targets.targets])
    write_targets(tmp_path / "targets", targets, samples(ALL), {})
    write_filtered(tmp_path / "filtered", filtered, samples(ALL), {})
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
    write_targets(tmp_path / "nan", bad, samples(ALL), {})
    with pytest.raises(DataError, match="targets_2d: non-finite pseudo-targets"):
        read_pseudo_for_training(tmp_path / "filtered", tmp_path / "nan", samples(order), HULLS)


def test_readers_refuse_missing_samples_and_wrong_keypoint_counts(tmp_path):
    write_mc(tmp_path / "mc", take(mc_rows(), [0, 1, 2, 3]), samples(ALL), {})
    with pytest.raises(DataError, match="1 unlabeled samples missing"):
        read_mc(tmp_path / "mc", samples(list(range(5))), HULLS)

    table, _ = read_artifact(write_targets(tmp_path / "t", target_rows(), samples(ALL), {}),
                             "targets")
    columns = table.to_pydict()
    columns["targets_2d"][0] = columns["targets_2d"][0][:-2]  # one keypoint short
    write_part(tmp_path / "t", "targets", columns, {})
    first = sorted(IDS)[0]
    with pytest.raises(DataError, match=f"row {first}: field targets_2d: expected 12 keypoints "
                                        "of car, got 11"):
        read_targets(tmp_path / "t", samples(list(range(5))), HULLS)


@pytest.mark.parametrize("kind, make, write, read", CASES, ids=[c[0] for c in CASES])
def test_readers_refuse_rows_made_from_other_images(tmp_path, kind, make, write, read):
    """Sample ids are the same under every data.seed; the image digest is what tells a row of
    another data preparation apart."""
    write(tmp_path / "a", make(), samples(ALL), EXTRA)
    order = [3, 0, 4]
    other = samples(order)
    other.images[2, 7, 7, 0] ^= 1  # one pixel of IDS[4] differs
    with pytest.raises(DataError, match=f"a: field image_digest: 1 of 3 samples were made from "
                                        f"other images .*first {IDS[4]}"):
        read(tmp_path / "a", other)
    read(tmp_path / "a", samples(order))  # the same images: accepted
    with pytest.raises(ValueError, match="not in the data given"):
        write(tmp_path / "b", make(), samples([0, 1, 2]), EXTRA)


def test_an_artifact_of_the_previous_schema_is_refused_but_diffable(tmp_path):
    """v2 artifacts (no image_digest) stop the readers with the version named; ``pph labels
    diff`` reads them (``oldest=2``) to compare them with today's."""
    table, extra = read_artifact(write_targets(tmp_path / "t", target_rows(), samples(ALL), {}),
                                 "targets")
    (tmp_path / "v2").mkdir()
    write_table(tmp_path / "v2" / "part-00000.parquet", table.drop_columns(["image_digest"]),
                "targets", 2, extra)
    with pytest.raises(DataError, match=r"field pph\.schema_version: expected 3, got 2"):
        read_targets(tmp_path / "v2", samples(ALL), HULLS)
    old, _ = read_artifact(tmp_path / "v2", "targets", oldest=2)
    assert old.schema.names == [n for n in table.schema.names if n != "image_digest"]
    assert old.drop_columns(["iou"]).equals(table.drop_columns(["image_digest", "iou"]))  # NaN
    (tmp_path / "v2" / "part-00001.parquet").write_bytes(
        (tmp_path / "t" / "part-00000.parquet").read_bytes())
    with pytest.raises(DataError, match="parts of different schema versions"):
        read_artifact(tmp_path / "v2", "targets", oldest=2)


def test_image_digests_tell_every_pixel_apart():
    base = images(ALL)
    digests = image_digests(base)
    assert len(set(digests)) == len(IDS) and all(len(d) == 16 for d in digests)
    flipped = base.copy()
    flipped[1, 15, 15, 2] ^= 128
    assert [a == b for a, b in zip(image_digests(flipped), digests, strict=True)] == [
        True, False, True, True, True]
    # the shape is digested too: the same bytes as one 32 x 8 image are another image
    assert image_digests(base[:1].reshape(1, 32, 8, 3)) != digests[:1]


def test_a_current_part_without_image_digests_is_refused(tmp_path):
    """A part that says v3 must hold the column v3 added (it is not taken for a v2 part)."""
    table, extra = read_artifact(write_mc(tmp_path / "mc", mc_rows(), samples(ALL), {}), "mc")
    write_table(tmp_path / "mc" / "part-00000.parquet", table.drop_columns(["image_digest"]),
                "mc", 3, extra)
    for oldest in (2, 3):
        with pytest.raises(DataError, match="column image_digest: missing"):
            read_artifact(tmp_path / "mc", "mc", oldest=oldest)
