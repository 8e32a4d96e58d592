"""Reading a recursion's ``mc`` artifact aligned with the unlabeled samples (shared by the
``filter``, ``search`` and ``report`` stages)."""

from __future__ import annotations

from pathlib import Path
from typing import NamedTuple

import numpy as np

from pipeline.data.prepared import PreparedData
from pipeline.hulls import HullSet
from pipeline.pseudo.io import align, decode_maps, read_artifact


class MCRows(NamedTuple):
    keypoints_2d: list[np.ndarray]  # (k_z, 2) pixels per sample
    keypoints_3d: list[np.ndarray]  # (k_z, 3)
    labels: np.ndarray  # (N, H, W) uint8
    certain: np.ndarray  # (N, H, W) bool


def read_mc(directory: Path, unl: PreparedData, hulls: HullSet) -> MCRows:
    table, _ = read_artifact(directory, "mc")
    idx = align(table, unl, directory)
    col = {
        n: table.column(n) for n in ("keypoints_2d", "keypoints_3d", "labels_png", "certain_png")
    }

    def get(name: str) -> list:
        return [col[name][int(i)].as_py() for i in idx]

    kp2 = [np.asarray(v, np.float32).reshape(-1, 2) for v in get("keypoints_2d")]
    kp3 = [np.asarray(v, np.float32).reshape(-1, 3) for v in get("keypoints_3d")]
    for i, cat in enumerate(unl.categories):
        k = hulls[cat].num_keypoints
        if kp2[i].shape != (k, 2) or kp3[i].shape != (k, 3):
            from pipeline.errors import DataError

            raise DataError(
                f"{directory}: row {unl.sample_ids[i]}: keypoints do not match {k} "
                f"keypoints of {cat}"
            )
    labels = decode_maps(get("labels_png"), unl, "labels_png", directory)
    certain = decode_maps(get("certain_png"), unl, "certain_png", directory).astype(bool)
    return MCRows(kp2, kp3, labels, certain)
