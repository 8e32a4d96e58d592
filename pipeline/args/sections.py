"""The sections of params.yaml, one pydantic model each, and :class:`Config`, the whole file.

Every field is required: params.yaml is the only source of default values. A range sits on
its field (pydantic's constraints, :mod:`pipeline.args.base`), so a value no stage can run with
stops when the file is read, before DVC runs the stages in front of its use. The model section
is :class:`~pipeline.args.model.ModelArgs` less what the data fixes (checked together when the
stages build it); ``data.synth`` is :class:`~pipeline.args.synth.SynthConfig`'s knobs.
"""

from __future__ import annotations

from typing import Annotated, Literal

import annotated_types as at

from pipeline.args.base import (
    Fraction,
    NonNegative,
    NonNegativeInt,
    PositiveInt,
    Section,
    Seed,
    Words,
    distinct,
    required_section,
)
from pipeline.args.model import ModelArgs
from pipeline.args.synth import SynthSection
from pipeline.errors import UserError


class Pascal3DSection(Section):
    """C3DPO's pre-processed PASCAL3D+ (used when ``data.source == pascal3d``)."""

    train_json: str
    val_json: str
    image_root: str
    bbox_enlarge: Annotated[float, at.Gt(0), Words("a factor")]
    missing_images: Literal["stop", "skip"]


class DataSection(Section):
    source: Literal["synthetic", "pascal3d"]
    hulls: str
    categories: Annotated[list[str], distinct("category")]  # empty: every category of the hulls
    image_size: Annotated[
        int, at.Ge(16), at.Le(4096), at.MultipleOf(16), Words(why="the backbone's stride, 16")]
    n_train_per_category: int
    n_test_per_category: int
    labeled_fraction: Annotated[float, at.Gt(0), at.Le(1), Words("a value")]
    # a CSV of training sample ids labeled too (pph suggest's suggested.csv); the stand-in
    # data/README.md (pph.data.NO_RAW_INPUT): none
    extra_labeled: str
    seed: Seed
    synth: SynthSection
    pascal3d: Pascal3DSection


# ModelArgs less the fields the data fixes (keypoint and class counts, image size,
# with_segmentation: pph.build.build_model_args) and its two C3DPO settings that keep their
# library defaults; the types here, the ranges when ModelArgs is built (they depend on each other)
ModelSection = required_section(
    "ModelSection", ModelArgs,
    ("num_keypoints", "num_seg_classes", "image_size", "with_segmentation",
     "inplane_equivariance", "canonical_rotation_angle"),
    constraints=False,
)


class TrainSection(Section):
    epochs: PositiveInt  # recursion 0
    recursion_epochs: PositiveInt  # recursions r > 0 (from scratch or fine-tuning the previous)
    steps_per_epoch: Annotated[int, at.Ge(0), Words(why="0: one pass over the samples")]
    batch_size: PositiveInt
    unlabeled_fraction: Fraction  # share of each batch drawn from the unlabeled pool (r > 0)
    lr: NonNegative  # recursion 0 (and a fresh start)
    recursion_lr: NonNegative  # fine-tuning in recursions r > 0 (the paper leaves it open)
    weight_decay: NonNegative
    lr_decay_epochs: list[NonNegativeInt]
    lr_schedule: Literal["constant", "cosine"]  # pipeline.train.engine.lr_at
    w_2d: NonNegative  # w_2d .. w_canon: pipeline.train.losses.LossWeights
    w_seg: NonNegative
    w_reproj: NonNegative
    w_canon: NonNegative
    w_unlabeled: NonNegative
    balance_unlabeled_seg: bool  # pipeline.train.losses.Criterion.loss_seg_balanced
    seed: Seed
    num_threads: PositiveInt
    device: Literal["auto", "cpu", "cuda"]
    amp: bool  # mixed precision (CUDA only; ignored on CPU)
    sync_batchnorm: bool  # torchrun on CUDA: BatchNorm statistics over the global batch
    full_labels_no_segmentation: bool  # the 100 %-label model has no T_S (paper)
    fresh_start_each_recursion: bool


class InferSection(Section):
    n_dropout: Annotated[int, at.Ge(2), Words(why="the Welch test needs two passes or more")]
    alpha: Annotated[float, at.Gt(0), at.Lt(1), Words("a level")]  # the first recursion's level
    # recursion K uses alpha * alpha_decay ** (K - 1) (1: a fixed level)
    alpha_decay: Annotated[float, at.Gt(0), at.Le(1), Words("a factor")]
    batch_size: PositiveInt
    seed: Seed


class FilterSection(Section):
    use_mc: bool
    use_visibility: bool
    use_agreement: bool
    occlusion_threshold: Fraction
    # diagnostic, not the method: the ground-truth segmentation replaces the search's labels
    # ("search") or both label maps ("all"; pipeline.pseudo.labelling.with_oracle_labels)
    oracle_labels: Literal["none", "search", "all"]


class SearchSection(Section):
    enabled: bool
    n_candidates: PositiveInt
    sigma: NonNegative  # normalised image coordinates
    n_rounds: PositiveInt  # 1: the paper's single step; > 1 iterates from the previous targets
    seed: Seed
    online: bool  # also search inside train@rK's steps (pipeline.train.online)
    online_every: PositiveInt  # with online: every k-th step of an epoch searches (1: every)
    online_start_epoch: NonNegativeInt  # with online: the first epoch (0-based) that searches


class EvaluateSection(Section):
    batch_size: PositiveInt


class ReportSection(Section):
    gallery_samples: NonNegativeInt


class RecursionSection(Section):
    prev: str


class Config(Section):
    data: DataSection
    model: ModelSection
    train: TrainSection
    infer: InferSection
    filter: FilterSection
    search: SearchSection
    evaluate: EvaluateSection
    report: ReportSection
    recursions: dict[str, RecursionSection]  # {} : recursion 0 only
    # How dvc.yaml starts the stages that can run distributed (train, infer, filter, search):
    # ``python`` (one process) or e.g. ``torchrun --nproc_per_node 8`` (docs/scaling.md).
    launcher: str

    def recursion_names(self) -> list[str]:
        """``r0`` then the configured recursions in chain order (each one's ``prev`` first);
        a :class:`UserError` for a chain that never reaches r0."""
        order, seen = ["r0"], {"r0"}
        pending = dict(self.recursions)
        while pending:
            ready = [k for k, v in pending.items() if v.prev in seen]
            if not ready:
                raise UserError(f"recursions: broken prev chain at {', '.join(pending)}")
            for k in sorted(ready):
                order.append(k)
                seen.add(k)
                del pending[k]
        return order
