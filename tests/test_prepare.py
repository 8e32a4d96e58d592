"""The prepare stage: schema, labeled split (nested across fractions), determinism."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest
from defaults import committed_params

from pipeline.data.prepared import SCHEMA, SCHEMA_VERSION, load_prepared
from pipeline.data.split import choose_labeled
from pipeline.errors import UserError
from pipeline.hulls import load_hulls

ROOT = Path(__file__).resolve().parents[1]
SMALL = ["--set", "data.n_train_per_category=12", "--set", "data.n_test_per_category=4"]


def prepare(out: Path, *extra: str) -> subprocess.CompletedProcess:
    return subprocess.run(
        [
            sys.executable,
            "-m",
            "pph",
            "prepare",
            "--params",
            str(committed_params()),
            *SMALL,
            *extra,
            "--out",
            str(out),
        ],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=300,
    )


@pytest.fixture(scope="module")
def prepared(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("prepared")
    res = prepare(out)
    assert res.returncode == 0, res.stderr
    return out


def test_schema_and_metadata(prepared):
    for split in ("train", "test"):
        f = pq.ParquetFile(prepared / f"{split}.parquet")
        assert f.schema_arrow.remove_metadata().equals(SCHEMA)
        meta = f.schema_arrow.metadata
        assert meta[b"pph.schema"] == b"prepared"
        assert meta[b"pph.schema_version"] == str(SCHEMA_VERSION).encode()


def test_contents_are_consistent(prepared):
    hulls = load_hulls("synthetic")
    train = load_prepared(prepared / "train.parquet", hulls)
    test = load_prepared(prepared / "test.parquet", hulls)
    assert len(train) == 12 * 5 and len(test) == 4 * 5
    assert set(train.split) == {"train"} and test.is_labeled.all()
    assert len(set(train.sample_ids) | set(test.sample_ids)) == len(train) + len(test)
    for ci, cat in enumerate(hulls.category_names):
        rows = train.category_index == ci
        assert rows.sum() == 12
        assert train.is_labeled[rows].sum() == 2  # ceil(0.1 * 12)
        outside = ~hulls.class_mask(cat)
        assert not train.defined[rows][:, outside].any()
        seg = np.unique(train.segmentation[rows])
        sl = hulls.plane_slice(cat)
        assert set(seg.tolist()) <= {0, *range(sl.start + 1, sl.stop + 1)}
    np.testing.assert_allclose(train.keypoints_2d, train.keypoints_3d[..., :2], atol=1e-4)


def test_replace_gives_a_copy_with_the_named_fields(prepared):
    train = load_prepared(prepared / "train.parquet", load_hulls("synthetic"))
    flipped = train.replace(is_labeled=~train.is_labeled)
    assert len(flipped) == len(train) and (flipped.is_labeled == ~train.is_labeled).all()
    assert flipped.images is train.images and train.is_labeled.sum() == 10  # original kept
    with pytest.raises(ValueError, match="no field labels"):
        train.replace(labels=None)


def test_deterministic(prepared, tmp_path):
    res = prepare(tmp_path)
    assert res.returncode == 0, res.stderr
    for split in ("train", "test"):
        assert (tmp_path / f"{split}.parquet").read_bytes() == (
            prepared / f"{split}.parquet"
        ).read_bytes()


def test_labeled_subsets_are_nested():
    for cat in ("car", "sofa"):
        previous = np.zeros(200, bool)
        for frac in (0.05, 0.1, 0.5, 1.0):
            cur = choose_labeled(200, frac, 7, cat)
            assert cur.sum() == int(np.ceil(frac * 200))
            assert not (previous & ~cur).any()
            previous = cur


@pytest.mark.parametrize("fraction", [0.0, 1.5, -0.1])
def test_bad_labeled_fraction(fraction, tmp_path):
    with pytest.raises(UserError, match="labeled_fraction"):
        choose_labeled(10, fraction, 0, "car")
    res = prepare(tmp_path, "--set", f"data.labeled_fraction={fraction}")
    assert res.returncode == 2
    assert "labeled_fraction" in res.stderr and "Traceback" not in res.stderr
    assert not (tmp_path / "train.parquet").exists()


def test_show_writes_a_grid(prepared, tmp_path):
    import cv2

    out = tmp_path / "samples.png"
    res = subprocess.run(
        [
            sys.executable,
            "-m",
            "pph",
            "show",
            "--params",
            str(committed_params()),
            *SMALL,
            "--data",
            str(prepared / "train.parquet"),
            "--out",
            str(out),
            "--per-category",
            "2",
        ],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert res.returncode == 0, res.stderr
    img = cv2.imread(str(out))
    # 5 categories x (2 samples x 2 tiles) of 64 * 4 px, plus 2 px padding
    assert img.shape == (5 * 258 + 2, 4 * 258 + 2, 3)
    assert img.std() > 10


def test_pascal3d_without_its_paths_names_every_unset_one(tmp_path):
    res = prepare(tmp_path, "--set", "data.source=pascal3d", "--set", "data.hulls=pascal3d")
    assert res.returncode == 2 and res.stderr.strip().count("\n") == 0, res.stderr
    for key in ("train_json", "val_json", "image_root"):
        assert f"data.pascal3d.{key}" in res.stderr
    assert "profiles/pascal3d.yaml" in res.stderr and not (tmp_path / "train.parquet").exists()


def test_a_profile_given_as_params_is_said_to_be_an_overlay(tmp_path):
    res = subprocess.run([sys.executable, "-m", "pph", "prepare", "--params",
                          "profiles/pascal3d.yaml", "--out", str(tmp_path)], cwd=ROOT,
                         capture_output=True, text=True)
    assert res.returncode == 2 and res.stderr.strip().count("\n") == 0, res.stderr
    assert "missing key" in res.stderr and "is a profile, an overlay on params.yaml" in res.stderr
    assert "make repro PROFILE=pascal3d" in res.stderr


def test_extra_labeled_samples_join_the_labeled_set(prepared, tmp_path):
    """data.extra_labeled: the named training samples are labeled, nothing else changes."""
    hulls = load_hulls("synthetic")
    base = load_prepared(prepared / "train.parquet", hulls)
    unlabeled = [s for s, lab in zip(base.sample_ids, base.is_labeled, strict=True) if not lab]
    picks = unlabeled[::7][:5]
    listing = tmp_path / "suggested.csv"
    listing.write_text("rank,sample_id,score\n" + "".join(
        f"{i},{s},0.5\n" for i, s in enumerate(picks, 1)))
    out = tmp_path / "with-extra"
    res = prepare(out, "--set", f"data.extra_labeled={listing}")
    assert res.returncode == 0, res.stderr
    assert f"5 of them added by {listing}" in res.stdout
    got = load_prepared(out / "train.parquet", hulls)
    assert got.sample_ids == base.sample_ids
    added = got.is_labeled & ~base.is_labeled
    assert sorted(np.asarray(got.sample_ids)[added]) == sorted(picks)
    assert (got.is_labeled >= base.is_labeled).all()
    assert got.images.tobytes() == base.images.tobytes()
    assert (out / "test.parquet").read_bytes() == (prepared / "test.parquet").read_bytes()


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("rank,id\n1,train/car/00001\n", "expected a CSV with a sample_id column"),
        ("sample_id\ntrain/car/99999\n", "train/car/99999 is not a sample of the training split"),
        ("sample_id\n\n,\n", "line 3: field sample_id: expected a sample id"),
    ],
)
def test_a_bad_extra_labeled_file_is_one_line_and_writes_nothing(tmp_path, text, message):
    listing = tmp_path / "extra.csv"
    listing.write_text(text)
    out = tmp_path / "prepared"
    res = prepare(out, "--set", f"data.extra_labeled={listing}")
    assert res.returncode == 2, res.stderr
    errors = [line for line in res.stderr.splitlines() if line.startswith("error:")]
    assert len(errors) == 1 and str(listing) in errors[0] and message in errors[0], res.stderr
    assert not out.exists()
