"""Piecewise planar hulls: the hull file format, global keypoint/plane indexing and validation."""

from pipeline.hulls.check import HullReport, PlaneReport, check_hulls
from pipeline.hulls.io import BUILTIN_HULL_SETS, dump_hulls, load_hulls, parse_hulls
from pipeline.hulls.model import CategoryHull, HullError, HullSet, UnknownCategoryError

__all__ = [
    "BUILTIN_HULL_SETS",
    "CategoryHull",
    "HullError",
    "HullReport",
    "HullSet",
    "PlaneReport",
    "UnknownCategoryError",
    "check_hulls",
    "dump_hulls",
    "load_hulls",
    "parse_hulls",
]
