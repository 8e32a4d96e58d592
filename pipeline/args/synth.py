"""The procedural generator's knobs (:class:`SynthConfig`) and the ``data.synth`` section that
params.yaml gives them (:data:`SynthSection`: the same fields and ranges, none defaulted)."""

from __future__ import annotations

from typing import Annotated

import annotated_types as at
from pydantic import AfterValidator, Strict

from pipeline.args.base import NonNegative, Section, Words, ordered, required_section


def _pair(*limits: object) -> object:
    """A ``[low, high]`` range (a list in YAML, a tuple here) of numbers within ``limits``."""
    item = Annotated[(float, *limits)]
    return Annotated[tuple[item, item], Strict(False), AfterValidator(ordered)]


class SynthConfig(Section):
    """Every knob of the generator. Angles in degrees, sizes as fractions of the image side,
    ranges as (low, high)."""

    image_size: Annotated[int, at.Ge(8), at.Le(4096)] = 64  # square images, pixels
    # camera elevation above the object
    elevation_range: _pair(at.Ge(-90), at.Le(90), Words("degrees")) = (0.0, 40.0)
    max_tilt: NonNegative = 10.0  # in-plane rotation uniform in [-max_tilt, max_tilt]
    # larger keypoint-box side / image side
    fill_range: _pair(at.Gt(0), at.Le(4), Words("a fraction")) = (0.55, 0.85)
    translation_jitter: NonNegative = 0.08  # box centre offset, uniform +- this * image side
    # probability of pushing the object partly off the image
    truncation_prob: Annotated[float, at.Ge(0), at.Le(1), Words("a probability")] = 0.1
    # fraction of the box pushed off
    truncation_range: _pair(at.Ge(0), at.Lt(1), Words("a fraction")) = (0.15, 0.4)
    shape_scale: NonNegative = 1.0  # std of the shape coefficients (0: the templates)
    colour_jitter: NonNegative = 0.1  # per-instance multiplicative colour jitter (std)
    light_jitter: NonNegative = 0.35  # per-image jitter of the light direction
    noise_std_range: _pair(at.Ge(0)) = (1.0, 5.0)  # Gaussian pixel noise, 0..255 levels
    blur_sigma_range: _pair(at.Ge(0)) = (0.35, 0.8)  # Gaussian blur sigma, pixels
    visibility_tol: NonNegative = 1.0  # depth tolerance of the visibility test, pixel units
    chunk_size: Annotated[int, at.Ge(1)] = 256  # samples generated per vectorised chunk


# data.synth: the knobs less the image size (data.image_size) and the chunking (not a setting)
SynthSection = required_section("SynthSection", SynthConfig, ("image_size", "chunk_size"))
