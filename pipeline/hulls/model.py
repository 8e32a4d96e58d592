"""The in-memory hull set and its global indexing (paper, sec. 3.3).

A hull set holds, per category ``z``, its ordered keypoints (``k_z``) and its planes, each an
ordered polygon over the category's keypoint names. Over all categories, in file order:

- the global keypoint vector has ``k = sum_z k_z`` entries, category ``z`` owning the slice
  :meth:`HullSet.keypoint_slice`;
- the global plane list has ``P = sum_z s_z`` entries, category ``z`` owning
  :meth:`HullSet.plane_slice`; segmentation class ``p + 1`` is global plane ``p`` and class 0 the
  shared background, so there are ``P + 1`` classes.

Structural rules (checked by :func:`pipeline.hulls.io.parse_hulls`): names unique, each plane has
at least 3 distinct known keypoints, and every keypoint lies in at least one plane. The
geometric rule (planes meet only along shared edges) needs a 3D template and lives in
:mod:`pipeline.hulls.check`.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import numpy as np

from pipeline.errors import UserError


class HullError(UserError):
    """A hull file or hull set that breaks the format or the PPH rules."""


class UnknownCategoryError(HullError):
    """A category asked for that the hull set does not have."""


@dataclass(frozen=True)
class CategoryHull:
    """One category: ``keypoints`` in the category's order, ``planes`` name -> ordered polygon."""

    name: str
    keypoints: tuple[str, ...]
    planes: dict[str, tuple[str, ...]]

    @property
    def num_keypoints(self) -> int:
        return len(self.keypoints)

    @property
    def plane_names(self) -> tuple[str, ...]:
        return tuple(self.planes)

    @property
    def num_planes(self) -> int:
        return len(self.planes)

    def keypoint_index(self, name: str) -> int:
        return self.keypoints.index(name)

    def local_planes(self, width: int | None = None) -> np.ndarray:
        """``(s_z, V)`` int64 local keypoint indices of each polygon, padded with -1.

        ``width`` pads to at least that many columns (to stack categories).
        """
        index = {k: i for i, k in enumerate(self.keypoints)}
        v = max(len(p) for p in self.planes.values())
        v = max(v, width or 0)
        out = np.full((self.num_planes, v), -1, dtype=np.int64)
        for row, poly in enumerate(self.planes.values()):
            out[row, : len(poly)] = [index[k] for k in poly]
        return out

    def plane_membership(self) -> np.ndarray:
        """``(s_z, k_z)`` bool: whether keypoint i is a vertex of plane p."""
        member = np.zeros((self.num_planes, self.num_keypoints), dtype=bool)
        for row, poly in enumerate(self.local_planes()):
            member[row, poly[poly >= 0]] = True
        return member


@dataclass(frozen=True)
class HullSet:
    """Categories in a fixed order, with the global keypoint and plane indexing."""

    name: str
    categories: dict[str, CategoryHull]

    @property
    def category_names(self) -> tuple[str, ...]:
        return tuple(self.categories)

    def category_index(self, category: str) -> int:
        try:
            return self.category_names.index(category)
        except ValueError:
            raise HullError(
                f"hull set {self.name!r}: unknown category {category!r}; "
                f"expected one of {', '.join(self.category_names)}"
            ) from None

    def __getitem__(self, category: str) -> CategoryHull:
        self.category_index(category)
        return self.categories[category]

    @cached_property
    def _keypoint_offsets(self) -> dict[str, int]:
        offsets, total = {}, 0
        for name, cat in self.categories.items():
            offsets[name] = total
            total += cat.num_keypoints
        return offsets

    @cached_property
    def _plane_offsets(self) -> dict[str, int]:
        offsets, total = {}, 0
        for name, cat in self.categories.items():
            offsets[name] = total
            total += cat.num_planes
        return offsets

    @property
    def num_keypoints(self) -> int:
        """Global keypoint count ``k = sum_z k_z``."""
        return sum(c.num_keypoints for c in self.categories.values())

    @property
    def num_planes(self) -> int:
        """Global plane count ``P = sum_z s_z``."""
        return sum(c.num_planes for c in self.categories.values())

    @property
    def num_classes(self) -> int:
        """Segmentation classes: one per (category, plane) plus the shared background."""
        return self.num_planes + 1

    def keypoint_slice(self, category: str) -> slice:
        start = self._keypoint_offsets[self[category].name]
        return slice(start, start + self.categories[category].num_keypoints)

    def plane_slice(self, category: str) -> slice:
        start = self._plane_offsets[self[category].name]
        return slice(start, start + self.categories[category].num_planes)

    def class_offset(self, category: str) -> int:
        """Global planes before ``category``: its local plane p is class ``offset + p + 1``."""
        return self.plane_slice(category).start

    def class_mask(self, category: str) -> np.ndarray:
        """``(k,)`` bool: the paper's subset selection vector zeta_z."""
        mask = np.zeros(self.num_keypoints, dtype=bool)
        mask[self.keypoint_slice(category)] = True
        return mask

    @cached_property
    def max_plane_vertices(self) -> int:
        return max(len(p) for c in self.categories.values() for p in c.planes.values())

    def global_planes(self) -> np.ndarray:
        """``(P, V)`` int64 global keypoint indices of every plane, padded with -1."""
        rows = []
        for name, cat in self.categories.items():
            local = cat.local_planes(self.max_plane_vertices)
            rows.append(np.where(local >= 0, local + self.keypoint_slice(name).start, -1))
        return np.concatenate(rows, axis=0)

    def plane_category(self) -> np.ndarray:
        """``(P,)`` int64 category index of every global plane."""
        return np.concatenate(
            [
                np.full(c.num_planes, i, dtype=np.int64)
                for i, c in enumerate(self.categories.values())
            ]
        )

    def keypoint_category(self) -> np.ndarray:
        """``(k,)`` int64 category index of every global keypoint."""
        return np.concatenate(
            [
                np.full(c.num_keypoints, i, dtype=np.int64)
                for i, c in enumerate(self.categories.values())
            ]
        )

    def class_names(self) -> list[str]:
        """Segmentation class names: ``background`` then ``category/plane``."""
        return ["background"] + [
            f"{name}/{plane}" for name, cat in self.categories.items() for plane in cat.planes
        ]

    def keypoint_names(self) -> list[str]:
        """Global keypoint names ``category/keypoint``."""
        return [f"{name}/{k}" for name, cat in self.categories.items() for k in cat.keypoints]

    def to_global(self, category: str, local: np.ndarray, fill: float = 0.0) -> np.ndarray:
        """Scatter ``(..., k_z, D)`` local values into ``(..., k, D)`` global ones."""
        local = np.asarray(local)
        out = np.full((*local.shape[:-2], self.num_keypoints, local.shape[-1]), fill, local.dtype)
        out[..., self.keypoint_slice(category), :] = local
        return out

    def select(self, categories: list[str] | tuple[str, ...]) -> HullSet:
        """The sub-set with only ``categories``, in the given order."""
        unknown = [c for c in categories if c not in self.categories]
        if unknown:
            raise UnknownCategoryError(
                f"{unknown[0]!r} is not in hull set {self.name!r} "
                f"(has {', '.join(self.category_names)})"
            )
        return HullSet(self.name, {c: self[c] for c in categories})
