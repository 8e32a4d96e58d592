"""Config sections -> the data library's arguments: the run's hull set and the synthetic dataset.

Apart from :mod:`pph.build` (model and training) so that ``prepare`` does not import the
training code (and its dvc.yaml deps stay the data code).
"""

from __future__ import annotations

from pipeline.args.sections import DataSection
from pipeline.errors import UserError
from pipeline.hulls import HullSet, UnknownCategoryError, load_hulls
from pph.config import Config

# What params.yaml gives the PASCAL3D+ paths while the source is synthetic, and
# data.extra_labeled while no samples are added: DVC stops on a dependency that does not
# exist, and this file always does (docs/pascal3d.md).
NO_RAW_INPUT = "data/README.md"


def build_hulls(data: DataSection) -> HullSet:
    """The hull set ``data.hulls`` names, restricted to ``data.categories`` when given."""
    try:
        return load_hulls(data.hulls, data.categories)
    except UnknownCategoryError as exc:
        raise UserError(f"data.categories: {exc}") from None


def synth_config(cfg: Config):
    """``data.synth`` and ``data.image_size`` as a :class:`pipeline.synth.SynthConfig` (both
    checked when the params were read)."""
    from pipeline.synth import SynthConfig

    return SynthConfig(image_size=cfg.data.image_size, **cfg.data.synth.model_dump())
