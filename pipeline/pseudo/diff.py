"""Content diff of two versions of a recursion's pseudo-labels and 2D pseudo-targets.

``dvc diff`` says which files of ``data/<rK>/{filtered,targets}`` changed; this module says
what changed inside them. A version is the pair of tables of one recursion, as read by
:func:`pipeline.pseudo.store.read_artifact` (schema v2 or v3; see that module for the columns:
v3 adds ``image_digest``, which is not compared). Samples are matched by ``sample_id``; a
sample's category is its ``category`` column. Every count below is given overall and per category.

- ``samples``: rows of A (``a``) and of B (``b``); ``added`` (in B only), ``removed`` (in A
  only) and ``common`` (in both).
- ``targets``, over the category-local keypoints of the common samples: ``keypoints_compared``;
  ``keypoints_changed``, those whose 2D target moved by more than ``tol_px`` pixels (Euclidean
  distance), plus those finite in one version only (also counted apart as
  ``keypoints_finiteness_changed``); ``displacement_mean_px`` / ``displacement_max_px`` over
  the changed keypoints with a finite displacement (``None`` when there are none).
- ``pixels``, over the pseudo-label maps of the common samples (255 = uncertain):
  ``compared``; ``label_changed``, pixels certain in both versions whose class differs;
  ``became_uncertain`` (certain in A, 255 in B), ``became_certain`` (the reverse) and their sum
  ``certainty_changed``. ``label_changed`` and ``certainty_changed`` are disjoint.
- ``direction_changed``: common samples whose chosen depth direction (+1 predicted, -1
  reversed) differs.
- ``image_changed``: common samples whose ``image_digest`` differs, i.e. whose labels were made
  from another image (data prepared with other settings): their label and target changes
  compare different images. ``None`` when a version predates the digests (schema v2).

JSON form (:func:`as_dict`, schema ``pph.labels_diff`` version 1)::

    {"schema": "pph.labels_diff", "version": 1,
     "a": {"rev": "HEAD~1" | null, "recursion": "r1"},      # added by `pph labels diff`;
     "b": {"rev": null, "recursion": "r1"},                 # rev null = the workspace
     "tol_px": 0.001,
     "categories": ["car", "chair"],                        # sorted, union of A and B
     "overall": COUNTS,
     "per_category": {"car": COUNTS, "chair": COUNTS},
     "samples_added": ["chair_0002", ...], "samples_removed": [...]}   # sorted ids

    COUNTS = {"samples": {"a", "b", "added", "removed", "common"},
              "targets": {"keypoints_compared", "keypoints_changed",
                          "keypoints_finiteness_changed",
                          "displacement_mean_px", "displacement_max_px"},   # floats or null
              "pixels": {"compared", "label_changed", "certainty_changed",
                         "became_uncertain", "became_certain"},
              "direction_changed": int, "image_changed": int | null}

All counts are integers; displacements are pixels rounded to 6 decimals.
"""

from __future__ import annotations

from typing import Any, NamedTuple

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc

from pipeline import UNCERTAIN
from pipeline.data.parquet import check_columns
from pipeline.data.png import decode_png
from pipeline.errors import DataError, UserError
from pipeline.pseudo.store import V2_SCHEMAS

JSON_SCHEMA = "pph.labels_diff"
JSON_VERSION = 1
_PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"


class LabelsVersion(NamedTuple):
    """One version of a recursion: its ``filtered`` and ``targets`` tables (any row order)."""

    filtered: pa.Table
    targets: pa.Table
    name: str = "version"  # names the version in error messages, e.g. "HEAD~1:r1"


class SampleCounts(NamedTuple):
    a: int
    b: int
    added: int
    removed: int
    common: int


class TargetCounts(NamedTuple):
    keypoints_compared: int
    keypoints_changed: int
    keypoints_finiteness_changed: int
    displacement_mean_px: float | None
    displacement_max_px: float | None


class PixelCounts(NamedTuple):
    compared: int
    label_changed: int
    certainty_changed: int
    became_uncertain: int
    became_certain: int


class DiffCounts(NamedTuple):
    samples: SampleCounts
    targets: TargetCounts
    pixels: PixelCounts
    direction_changed: int
    image_changed: int | None  # None: a version without image digests (schema v2)


class LabelsDiff(NamedTuple):
    """Result of :func:`diff_labels`: counts overall and per category, and the sample ids."""

    overall: DiffCounts
    per_category: dict[str, DiffCounts]  # sorted category names
    added: tuple[str, ...]  # sample ids in B only, sorted
    removed: tuple[str, ...]  # sample ids in A only, sorted
    tol_px: float


class _Rows(NamedTuple):
    """A checked version: both tables sorted by sample_id, row i the same sample in both."""

    name: str
    ids: np.ndarray  # (N,) str
    categories: np.ndarray  # (N,) str
    filtered: pa.Table
    targets: pa.Table
    digests: np.ndarray | None  # (N,) str image digests; None: written before them (v2)


def _check_table(table: pa.Table, schema: pa.Schema, where: str) -> pa.Table:
    """``table`` restricted to ``schema``'s columns (and ``image_digest`` where it has one),
    sorted by sample_id, without nulls."""
    if "image_digest" in table.schema.names:
        schema = schema.append(pa.field("image_digest", pa.string()))
    check_columns(table, schema, where)
    for fld in schema:
        if table.column(fld.name).null_count:
            raise DataError(f"{where}: column {fld.name}: null values (expected none)")
    table = table.select(schema.names).combine_chunks()
    return table.take(pc.sort_indices(table, [("sample_id", "ascending")]))


def _rows(version: LabelsVersion) -> _Rows:
    name = version.name
    # the columns compared are those of schema v2: image_digest is counted apart, where present
    filtered = _check_table(version.filtered, V2_SCHEMAS["filtered"], f"{name}: filtered")
    targets = _check_table(version.targets, V2_SCHEMAS["targets"], f"{name}: targets")
    ids = np.asarray(filtered.column("sample_id").to_pylist(), dtype=str)
    if len(ids) > 1 and (dup := ids[1:][ids[1:] == ids[:-1]]).size:
        raise DataError(f"{name}: filtered: column sample_id: duplicate {dup[0]!r}")
    tids = np.asarray(targets.column("sample_id").to_pylist(), dtype=str)
    if tids.shape != ids.shape or (tids != ids).any():
        first = np.setxor1d(ids, tids)[:1].tolist() or ["?"]
        raise DataError(
            f"{name}: filtered and targets: column sample_id: expected the same samples, "
            f"got {len(ids)} and {len(tids)} rows (first difference {first[0]!r})"
        )
    cats = np.asarray(filtered.column("category").to_pylist(), dtype=str)
    tcats = np.asarray(targets.column("category").to_pylist(), dtype=str)
    if (bad := np.flatnonzero(cats != tcats)).size:
        i = int(bad[0])
        raise DataError(f"{name}: sample {ids[i]}: column category: {cats[i]!r} in filtered, "
                        f"{tcats[i]!r} in targets")
    digests = None
    if "image_digest" in filtered.schema.names:
        digests = np.asarray(filtered.column("image_digest").to_pylist(), dtype=str)
    return _Rows(name, ids, cats, filtered, targets, digests)


def _png_size(data: bytes, where: str) -> tuple[int, int]:
    """``(H, W)`` from a PNG's IHDR chunk."""
    if len(data) < 24 or data[:8] != _PNG_SIGNATURE or data[12:16] != b"IHDR":
        raise DataError(f"{where}: not a decodable PNG image")
    return int.from_bytes(data[20:24], "big"), int.from_bytes(data[16:20], "big")


def _targets_diff(a: _Rows, b: _Rows, ia: np.ndarray, ib: np.ndarray, ids: np.ndarray,
                  cat: np.ndarray, n_cat: int, tol_px: float) -> dict[str, np.ndarray]:
    """Per-category keypoint counts and displacement sums/maxima of the common samples."""
    ta = a.targets.column("targets_2d").take(pa.array(ia))
    tb = b.targets.column("targets_2d").take(pa.array(ib))
    len_a = pc.list_value_length(ta).to_numpy(zero_copy_only=False)  # (C,) = 2 k_z
    len_b = pc.list_value_length(tb).to_numpy(zero_copy_only=False)
    if (bad := np.flatnonzero((len_a != len_b) | (len_a % 2 != 0))).size:
        i = int(bad[0])
        raise DataError(f"sample {ids[i]}: column targets_2d: {len_a[i]} values in {a.name}, "
                        f"{len_b[i]} in {b.name} (expected the same even count, k_z * 2)")
    xa = pc.list_flatten(ta).to_numpy(zero_copy_only=False).astype(np.float64).reshape(-1, 2)
    xb = pc.list_flatten(tb).to_numpy(zero_copy_only=False).astype(np.float64).reshape(-1, 2)
    kcat = np.repeat(cat, len_a // 2)  # (sum k_z,) category index of every keypoint
    fin_a, fin_b = np.isfinite(xa).all(1), np.isfinite(xb).all(1)
    both = fin_a & fin_b
    disp = np.where(both, np.hypot(*(xb - xa).T), 0.0)  # (sum k_z,) pixels
    moved = both & (disp > tol_px)
    fin_changed = fin_a != fin_b
    count = np.bincount  # per category, length n_cat
    peak = np.full(n_cat, -np.inf)
    np.maximum.at(peak, kcat[moved], disp[moved])
    return {
        "compared": count(kcat, minlength=n_cat),
        "changed": count(kcat[moved | fin_changed], minlength=n_cat),
        "finiteness": count(kcat[fin_changed], minlength=n_cat),
        "moved": count(kcat[moved], minlength=n_cat),
        "sum": count(kcat[moved], weights=disp[moved], minlength=n_cat),
        "max": peak,
    }


def _pixels_diff(a: _Rows, b: _Rows, ia: np.ndarray, ib: np.ndarray, ids: np.ndarray,
                 chunk: int) -> tuple[np.ndarray, ...]:
    """Per common sample ``(C,)``: pixels, label changes, became uncertain, became certain."""
    pa_ = a.filtered.column("pseudo_label_png").take(pa.array(ia)).to_pylist()
    pb_ = b.filtered.column("pseudo_label_png").take(pa.array(ib)).to_pylist()
    n = len(ids)
    label = np.zeros(n, np.int64)
    to_unc = np.zeros(n, np.int64)
    to_cert = np.zeros(n, np.int64)
    if n == 0:
        return np.zeros(0, np.int64), label, to_unc, to_cert
    shape = _png_size(pa_[0], f"{a.name}: filtered: row {ids[0]}: pseudo_label_png")
    pixels = np.full(n, shape[0] * shape[1], np.int64)
    differ = np.flatnonzero([x != y for x, y in zip(pa_, pb_, strict=True)])  # equal bytes: equal
    for start in range(0, len(differ), chunk):
        rows = differ[start:start + chunk]
        maps = [
            np.stack([decode_png(png[i], 1, shape, f"{v.name}: filtered: row {ids[i]}: "
                                                    "pseudo_label_png") for i in rows])
            for png, v in ((pa_, a), (pb_, b))
        ]
        la, lb = maps  # (n_chunk, H, W) uint8 each
        ua, ub = la == UNCERTAIN, lb == UNCERTAIN
        label[rows] = (~ua & ~ub & (la != lb)).sum(axis=(1, 2))
        to_unc[rows] = (~ua & ub).sum(axis=(1, 2))
        to_cert[rows] = (ua & ~ub).sum(axis=(1, 2))
    return pixels, label, to_unc, to_cert


def diff_labels(a: LabelsVersion, b: LabelsVersion, tol_px: float = 1e-3,
                chunk: int = 512) -> LabelsDiff:
    """Compare version ``b`` of a recursion's pseudo-labels and targets against version ``a``.

    Args:
        a, b: the two versions; within each, ``filtered`` and ``targets`` must hold the same
            samples with the same categories, and a common sample must have the same keypoint
            count (``targets_2d`` of length ``k_z * 2``) and map size in both versions.
        tol_px: a keypoint's target "moved" when it moved by more than this many pixels (>= 0).
        chunk: pseudo-label maps decoded and compared per batch (bounds memory).

    Returns:
        :class:`LabelsDiff`; see the module docstring for every count.
    """
    if not (np.isfinite(tol_px) and tol_px >= 0):
        raise UserError(f"tol: expected a finite number of pixels >= 0, got {tol_px}")
    ra, rb = _rows(a), _rows(b)
    ids, ia, ib = np.intersect1d(ra.ids, rb.ids, assume_unique=True, return_indices=True)
    added = np.setdiff1d(rb.ids, ra.ids, assume_unique=True)
    removed = np.setdiff1d(ra.ids, rb.ids, assume_unique=True)
    if (bad := np.flatnonzero(ra.categories[ia] != rb.categories[ib])).size:
        i = int(bad[0])
        raise DataError(f"sample {ids[i]}: column category: {ra.categories[ia[i]]!r} in {a.name}, "
                        f"{rb.categories[ib[i]]!r} in {b.name}")
    names = np.union1d(ra.categories, rb.categories)  # (Z,) sorted
    n_cat = len(names)
    cat = np.searchsorted(names, ra.categories[ia])  # (C,) category index of common samples

    def per_cat(values: np.ndarray | None = None, of: np.ndarray = cat) -> np.ndarray:
        return np.bincount(of, weights=values, minlength=n_cat).round().astype(np.int64)

    samples = np.stack([
        per_cat(of=np.searchsorted(names, ra.categories)),
        per_cat(of=np.searchsorted(names, rb.categories)),
        per_cat(of=np.searchsorted(names, rb.categories[np.isin(rb.ids, added)])),
        per_cat(of=np.searchsorted(names, ra.categories[np.isin(ra.ids, removed)])),
        per_cat(),
    ])  # (5, Z)
    kp = _targets_diff(ra, rb, ia, ib, ids, cat, n_cat, float(tol_px))
    pixels, label, to_unc, to_cert = _pixels_diff(ra, rb, ia, ib, ids, chunk)
    pix = np.stack([per_cat(pixels), per_cat(label), per_cat(to_unc + to_cert), per_cat(to_unc),
                    per_cat(to_cert)])  # (5, Z)
    dir_a = ra.filtered.column("direction").take(pa.array(ia)).to_numpy(zero_copy_only=False)
    dir_b = rb.filtered.column("direction").take(pa.array(ib)).to_numpy(zero_copy_only=False)
    direction = per_cat((dir_a != dir_b).astype(np.float64))  # (Z,)
    image = None
    if ra.digests is not None and rb.digests is not None:
        image = per_cat((ra.digests[ia] != rb.digests[ib]).astype(np.float64))  # (Z,)

    def counts(sel: slice | int) -> DiffCounts:
        n_moved = int(kp["moved"][sel].sum())
        peak = float(np.max(kp["max"][sel], initial=-np.inf))
        return DiffCounts(
            SampleCounts(*(int(v) for v in samples[:, sel].sum(axis=-1))),
            TargetCounts(
                int(kp["compared"][sel].sum()), int(kp["changed"][sel].sum()),
                int(kp["finiteness"][sel].sum()),
                float(kp["sum"][sel].sum()) / n_moved if n_moved else None,
                peak if n_moved else None,
            ),
            PixelCounts(*(int(v) for v in pix[:, sel].sum(axis=-1))),
            int(direction[sel].sum()),
            None if image is None else int(image[sel].sum()),
        )

    per_category = {str(name): counts(slice(z, z + 1)) for z, name in enumerate(names)}
    return LabelsDiff(counts(slice(None)), per_category, tuple(map(str, added)),
                      tuple(map(str, removed)), float(tol_px))


def _counts_dict(c: DiffCounts) -> dict[str, Any]:
    def px(v: float | None) -> float | None:
        return None if v is None else round(v, 6)

    t = c.targets
    return {
        "samples": c.samples._asdict(),
        "targets": {**t._asdict(), "displacement_mean_px": px(t.displacement_mean_px),
                    "displacement_max_px": px(t.displacement_max_px)},
        "pixels": c.pixels._asdict(),
        "direction_changed": c.direction_changed,
        "image_changed": c.image_changed,
    }


def as_dict(diff: LabelsDiff, a: dict[str, Any] | None = None,
            b: dict[str, Any] | None = None) -> dict[str, Any]:
    """The JSON form (module docstring); ``a``/``b`` describe the versions when given."""
    out: dict[str, Any] = {"schema": JSON_SCHEMA, "version": JSON_VERSION}
    if a is not None:
        out["a"] = a
    if b is not None:
        out["b"] = b
    out |= {
        "tol_px": diff.tol_px,
        "categories": list(diff.per_category),
        "overall": _counts_dict(diff.overall),
        "per_category": {k: _counts_dict(v) for k, v in diff.per_category.items()},
        "samples_added": list(diff.added),
        "samples_removed": list(diff.removed),
    }
    return out


TABLE_LEGEND = """\
A, B: samples of each version; added / removed: by sample_id; common: in both
moved: keypoints of common samples whose 2D target moved by more than tol (or is finite in
       one version only) / keypoints; mean_px, max_px: displacement of the moved ones
label: pixels certain in both versions whose class changed / pixels of common samples
certainty: pixels certain <-> uncertain (255); + became uncertain, - became certain
direction: common samples whose chosen depth direction flipped
image: common samples made from another image (data prepared otherwise); - not recorded"""


def format_table(diff: LabelsDiff, a_label: str = "A", b_label: str = "B",
                 max_ids: int = 5) -> str:
    """Plain-text report: one aligned row per category and ``all``, a legend, the ids."""
    header = ["category", "A", "B", "added", "removed", "common", "moved", "mean_px", "max_px",
              "label", "certainty", "direction", "image"]

    def fmt_px(v: float | None) -> str:
        return "-" if v is None else f"{v:.4f}"

    def row(name: str, c: DiffCounts) -> list[str]:
        s, t, p = c.samples, c.targets, c.pixels
        return [name, str(s.a), str(s.b), str(s.added), str(s.removed), str(s.common),
                f"{t.keypoints_changed}/{t.keypoints_compared}", fmt_px(t.displacement_mean_px),
                fmt_px(t.displacement_max_px), f"{p.label_changed}/{p.compared}",
                f"{p.certainty_changed} (+{p.became_uncertain} -{p.became_certain})",
                str(c.direction_changed), "-" if c.image_changed is None else str(c.image_changed)]

    rows = [header, *(row(k, v) for k, v in diff.per_category.items()), row("all", diff.overall)]
    widths = [max(len(r[j]) for r in rows) for j in range(len(header))]
    lines = [f"A: {a_label}   B: {b_label}   tol: {diff.tol_px:g} px", ""]
    for r in rows:
        cells = [r[0].ljust(widths[0])] + [v.rjust(w) for v, w in zip(r[1:], widths[1:],
                                                                        strict=True)]
        lines.append("  ".join(cells).rstrip())
    lines += ["", TABLE_LEGEND]
    if diff.overall.image_changed:
        lines.append(f"note: {diff.overall.image_changed} common samples were made from other "
                     "images in B than in A: their changes compare different images")
    for what, ids in (("added", diff.added), ("removed", diff.removed)):
        if ids:
            more = f" (+{len(ids) - max_ids} more)" if len(ids) > max_ids else ""
            lines.append(f"{what}: {', '.join(ids[:max_ids])}{more}")
    return "\n".join(lines) + "\n"
