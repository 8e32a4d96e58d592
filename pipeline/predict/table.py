"""The results of ``pph predict`` as data: one JSON-able record per image and the Parquet table
of all of them (schema ``image-predictions``)."""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

if TYPE_CHECKING:
    from pipeline.predict.predictor import PredictionResult


TABLE_SCHEMA_NAME = "image-predictions"
TABLE_SCHEMA_VERSION = 2  # 2: map_scale, the maps on a grid of f source pixels


def _table_schema():
    import pyarrow as pa

    return pa.schema(
        [
            ("source", pa.string()),
            ("category", pa.string()),
            ("width", pa.int32()),
            ("height", pa.int32()),
            ("crop", pa.list_(pa.int32())),  # x0, y0, side (source pixels)
            ("keypoint_names", pa.list_(pa.string())),
            ("keypoints_2d", pa.list_(pa.float32())),  # k_z * 2, source pixels
            ("visibility", pa.list_(pa.bool_())),
            ("depth_direction", pa.int8()),
            ("keypoints_3d", pa.list_(pa.float32())),  # k_z * 3, camera frame, source px
            ("keypoints_3d_lifted", pa.list_(pa.float32())),  # k_z * 3, lifter x, y, z
            ("canonical_3d", pa.list_(pa.float32())),  # k_z * 3, canonical frame
            ("map_scale", pa.int32()),  # f: source pixels per pixel of the two maps
            ("segmentation_png", pa.binary()),  # (ceil(H/f), ceil(W/f)) uint8 class map
            ("certain_png", pa.binary()),  # (ceil(H/f), ceil(W/f)) 0/1, null without --mc
        ]
    )


def map_scale_of(result: PredictionResult, i: int) -> int:
    """``result.map_scale[i]``; 1 for a result built without it (the maps in source pixels)."""
    return int(result.map_scale[i]) if i < len(result.map_scale) else 1


def _class_counts(labels: np.ndarray, rows: int = 1024) -> np.ndarray:
    """``np.bincount`` of a uint8 map, ``rows`` rows at a time (bincount copies its input as
    int64: 8 bytes per pixel at once otherwise)."""
    counts = np.zeros(256, np.int64)
    for r in range(0, labels.shape[0], rows):
        counts += np.bincount(labels[r : r + rows].ravel(), minlength=256)[:256]
    return counts


def record(result: PredictionResult, i: int, source: str) -> dict[str, Any]:
    """Image ``i`` as plain JSON-able data (no pixel maps; ``segmentation_pixels`` counts map
    pixels, each ``map_scale`` x ``map_scale`` source pixels)."""
    win = result.windows[i]
    h, w = result.image_shapes[i]
    rec: dict[str, Any] = {
        "source": source,
        "category": result.categories[i],
        "width": int(w),
        "height": int(h),
        "crop": [int(win.x0), int(win.y0), int(win.side)],
        "keypoint_names": result.keypoint_names[i],
        "keypoints_2d": np.round(result.keypoints_2d[i], 4).tolist(),
        "visibility": result.visibility[i].astype(bool).tolist(),
        "depth_direction": int(result.depth_direction[i]),
        "keypoints_3d": np.round(result.keypoints_3d[i], 4).tolist(),
        "keypoints_3d_lifted": np.round(result.keypoints_3d_lifted[i], 4).tolist(),
        "canonical_3d": np.round(result.canonical_3d[i].astype(np.float64), 6).tolist(),
        "map_scale": map_scale_of(result, i),
    }
    if result.segmentation[i] is not None:
        counts = _class_counts(result.segmentation[i])
        rec["segmentation_pixels"] = {str(c): int(v) for c, v in enumerate(counts) if v}
    if result.certain is not None:
        cert = result.certain[i]
        rec["certain_fraction"] = float(np.count_nonzero(cert) / max(1, cert.size))
    return rec


def write_table_of(
    path: str | Path, results: list[tuple[PredictionResult, list[str]]], extra: dict[str, Any]
) -> int:
    """Write the Parquet table of ``(result, sources)`` chunks; returns the row count."""
    import pyarrow as pa

    from pipeline.data.parquet import write_table
    from pipeline.data.png import encode_png

    schema = _table_schema()
    cols: dict[str, list] = {f.name: [] for f in schema}
    for res, sources in results:
        for i, src in enumerate(sources):
            rec = record(res, i, src)
            for key in (
                "source",
                "category",
                "width",
                "height",
                "crop",
                "keypoint_names",
                "visibility",
                "depth_direction",
                "map_scale",
            ):
                cols[key].append(rec[key])
            cols["keypoints_2d"].append(res.keypoints_2d[i].reshape(-1).astype(np.float32))
            cols["keypoints_3d"].append(res.keypoints_3d[i].reshape(-1).astype(np.float32))
            cols["keypoints_3d_lifted"].append(
                res.keypoints_3d_lifted[i].reshape(-1).astype(np.float32)
            )
            cols["canonical_3d"].append(res.canonical_3d[i].reshape(-1).astype(np.float32))
            seg = res.segmentation[i]
            cols["segmentation_png"].append(None if seg is None else encode_png(seg))
            cert = None if res.certain is None else res.certain[i]
            cols["certain_png"].append(None if cert is None else encode_png(cert.astype(np.uint8)))
    table = pa.Table.from_arrays(
        [pa.array(cols[f.name], type=f.type) for f in schema], schema=schema
    )
    write_table(path, table, TABLE_SCHEMA_NAME, TABLE_SCHEMA_VERSION, extra)
    return table.num_rows
