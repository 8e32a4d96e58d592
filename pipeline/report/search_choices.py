"""Which plane the search's eq. 6 picks per keypoint, and whether an exploratory candidate won
it in the last round: the statistics of a run's targets and their Markdown table."""

from __future__ import annotations

from typing import Any

import numpy as np

from pipeline.report.study import cell


def plane_choice_stats(categories: list[str], chosen_plane: list[np.ndarray],
                       chosen_candidate: list[np.ndarray],
                       planes_per_category: dict[str, int]) -> dict[str, Any]:
    """How the search's eq. 6-7 choices fall, from a ``targets`` artifact's columns.

    Per keypoint: ``chosen_plane`` (local plane, -1 none) and ``chosen_candidate`` of its
    plane in the last round (0 reference, > 0 an exploratory candidate won). Returns the share
    of keypoints without a plane, the share whose plane was won by an exploratory candidate,
    and per category the share of keypoints choosing each plane (sums to 1 - no-plane), the
    categories in name order (as ``benchmark.json`` stores them, so a table rendered from the
    JSON reads the same).
    """
    plane = np.concatenate([np.asarray(p) for p in chosen_plane]) if chosen_plane else np.empty(0)
    cand = (np.concatenate([np.asarray(c) for c in chosen_candidate]) if chosen_candidate
            else np.empty(0))
    with_plane = plane >= 0
    out: dict[str, Any] = {
        "no_plane": float((~with_plane).mean()) if plane.size else None,
        "exploratory_win": float((cand[with_plane] > 0).mean()) if with_plane.any() else None,
        "plane_share": {},
    }
    cats = np.asarray(categories)
    for cat, n_planes in sorted(planes_per_category.items()):
        rows = np.flatnonzero(cats == cat)
        if len(rows) == 0:
            continue
        p = np.concatenate([np.asarray(chosen_plane[i]) for i in rows])
        out["plane_share"][cat] = [round(float((p == j).mean()), 4) for j in range(n_planes)]
    return out


def diagnostics_markdown(diag: dict[str, dict]) -> str:
    """The search's choices per recursion of one run (from :func:`plane_choice_stats`)."""
    lines = ["| recursion | kp without plane | plane won by an exploratory candidate "
             "(last round) | plane shares per category |", "|---|---|---|---|"]
    for r, d in diag.items():
        shares = "; ".join(f"{c}: " + " ".join(f"{v:.2f}" for v in s)
                           for c, s in d["plane_share"].items())
        lines.append(f"| {r} | {cell(d['no_plane'], pct=True)} | "
                     f"{cell(d['exploratory_win'], pct=True)} | {shares} |")
    return "\n".join(lines)
