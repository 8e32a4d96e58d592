"""``pph predict IMAGE_OR_DIR... --model M --category C --out DIR``: a thin wrapper over
:func:`pipeline.predict.load_model` and :meth:`PPHPredictor.predict`.

Writes ``DIR/predictions.parquet`` (one row per image, schema ``image-predictions`` v2),
``DIR/<stem>.json`` and ``DIR/<stem>.png`` per image. Each file is decoded at the reduction its
crop allows (:meth:`PPHPredictor.read`), after its header's size is checked against
``--max-pixels``. A missing or unreadable input, one over the pixel limit, or one that
``--bbox`` misses (or asks a crop far larger than), stops the run with one line naming the file
and exit code 2 (``--on-error stop``, the default) or is reported in one line and skipped
(``--on-error skip``).
"""

from __future__ import annotations

import json
import sys
from enum import StrEnum
from pathlib import Path
from typing import TYPE_CHECKING, Annotated

import typer
from tqdm import tqdm

from pipeline.errors import DataError, UserError
from pph.options import user_errors

if TYPE_CHECKING:
    from pipeline.predict import DecodedImage, PPHPredictor

#: ``--max-pixels``' default: :data:`pipeline.predict.MAX_PIXELS` (not imported here, so that
#: ``pph --help`` does not load torch); tests/test_predict.py checks that they agree.
DEFAULT_MAX_PIXELS = 500_000_000


class OnError(StrEnum):
    stop = "stop"
    skip = "skip"


def expand_inputs(inputs: list[Path]) -> list[Path]:
    """Files as given; directories -> their image files (sorted, not recursive)."""
    from pipeline.predict import IMAGE_SUFFIXES

    out: list[Path] = []
    for p in inputs:
        if p.is_dir():
            out += sorted(
                f for f in p.iterdir() if f.is_file() and f.suffix.lower() in IMAGE_SUFFIXES
            )
        else:
            out.append(p)
    return out


def parse_bbox(text: str | None) -> tuple[float, float, float, float] | None:
    if text is None:
        return None
    parts = text.split(",")
    try:
        values = tuple(float(v) for v in parts)
    except ValueError:
        values = ()
    if len(values) != 4:  # the order of the corners is checked by pipeline.predict.window_for
        raise UserError(f"--bbox: expected four numbers x0,y0,x1,y1, got {text!r}")
    return values  # type: ignore[return-value]


def unique_stems(paths: list[Path]) -> list[str]:
    """Output names: the file stem, suffixed ``-2``, ``-3``... when two inputs share it."""
    seen: dict[str, int] = {}
    names = []
    for p in paths:
        n = seen.get(p.stem, 0) + 1
        seen[p.stem] = n
        names.append(p.stem if n == 1 else f"{p.stem}-{n}")
    return names


def read_in_box(
    path: Path,
    predictor: PPHPredictor,
    box: tuple[float, ...] | None,
    enlarge: float | None,
    max_pixels: int | None = DEFAULT_MAX_PIXELS,
    reduce: bool = True,
) -> DecodedImage:
    """The image at ``path``, decoded at the reduction its crop allows, checked against
    ``--max-pixels`` (from the header, before decoding) and ``--bbox``: a file over the
    limit, or a box it cannot use (outside this image, or a crop far larger than it), is that
    file's error, so ``--on-error skip`` skips the image as it does an unreadable one."""
    return predictor.read(path, box, enlarge, max_pixels, reduce, option="--max-pixels")


@user_errors
def command(
    inputs: Annotated[list[Path], typer.Argument(help="images or directories of images")],
    model: Annotated[Path, typer.Option(help="checkpoint written by pph train")] = ...,
    category: Annotated[str, typer.Option(help="category of every image (hull set name)")] = ...,
    out: Annotated[Path, typer.Option(help="output directory")] = ...,
    bbox: Annotated[
        str | None, typer.Option(help="x0,y0,x1,y1 box in source pixels (default: whole image)")
    ] = None,
    enlarge: Annotated[
        float | None, typer.Option(help="crop side / longer box side (default: checkpoint's)")
    ] = None,
    mc: Annotated[int, typer.Option(help="MC-dropout passes for certainty (0: off)")] = 0,
    alpha: Annotated[float, typer.Option(help="Welch test significance level")] = 0.05,
    batch_size: Annotated[int, typer.Option(help="images per batch")] = 16,
    device: Annotated[str, typer.Option(help="cpu, cuda or auto")] = "cpu",
    on_error: Annotated[
        OnError, typer.Option(help="bad file, box or size: stop or skip")
    ] = OnError.stop,
    max_pixels: Annotated[
        int,
        typer.Option(
            help="refuse (or skip) an image of more pixels than this, from its header; 0: no limit"
        ),
    ] = DEFAULT_MAX_PIXELS,
    reduce: Annotated[
        bool,
        typer.Option(
            help="decode each file at the reduction (1/2, 1/4, 1/8) its crop allows; "
            "--no-reduce: full size"
        ),
    ] = True,
    figures: Annotated[bool, typer.Option(help="write a PNG per image")] = True,
    progress: Annotated[bool, typer.Option(help="progress bar")] = True,
) -> None:
    """Predict 2D/3D keypoints, visibility and planar segmentation of images."""
    from pipeline.predict import check_options, load_model, record, write_table_of
    from pipeline.report.figures import save_png
    from pipeline.report.prediction import figure
    from pipeline.runtime.atomic import write_text

    box = parse_bbox(bbox)
    if batch_size < 1:
        raise UserError(f"--batch-size: expected >= 1, got {batch_size}")
    if max_pixels < 0:
        raise UserError(
            f"--max-pixels: expected a pixel count >= 0 (0: no limit), got {max_pixels}"
        )
    check_options(mc=mc, alpha=alpha, enlarge=enlarge, prefix="--")
    if device not in ("auto", "cpu", "cuda"):
        raise UserError(f"--device: expected cpu, cuda or auto, got {device!r}")
    if device != "cpu":
        import torch

        if device == "cuda" and not torch.cuda.is_available():
            raise UserError("--device: cuda requested but no CUDA device is available")
        device = "cuda" if torch.cuda.is_available() else "cpu"
    paths = expand_inputs(inputs)
    if not paths:
        raise UserError("no input images (directories hold no image files)")
    predictor = load_model(model, device=device)  # predict() checks the category
    names = unique_stems(paths)
    chunks = []
    skipped = 0
    # the with-block closes the bar before any error line is printed
    with tqdm(total=len(paths), desc="predict", disable=not progress, unit="img") as bar:
        for start in range(0, len(paths), batch_size):
            batch, sources, stems = [], [], []
            for path, stem in zip(
                paths[start : start + batch_size], names[start : start + batch_size], strict=True
            ):
                try:
                    batch.append(
                        read_in_box(path, predictor, box, enlarge, max_pixels or None, reduce)
                    )
                except DataError as exc:
                    if on_error is OnError.stop:
                        raise
                    bar.write(f"skipped: {exc}", file=sys.stderr)  # above the bar
                    skipped += 1
                    continue
                sources.append(str(path))
                stems.append(stem)
            if batch:
                res = predictor.predict(
                    batch,
                    category,
                    None if box is None else [box] * len(batch),
                    enlarge=enlarge,
                    mc=mc,
                    alpha=alpha,
                    batch_size=batch_size,
                )
                for i, (src, stem) in enumerate(zip(sources, stems, strict=True)):
                    write_text(
                        out / f"{stem}.json", json.dumps(record(res, i, src), indent=1) + "\n"
                    )
                    if figures:
                        save_png(out / f"{stem}.png", figure(predictor, res, i, batch[i], src))
                chunks.append((res, sources))
            bar.update(min(batch_size, len(paths) - start))
    if not chunks:
        raise DataError(f"no readable images among {len(paths)} input(s)")
    extra = {
        "model": str(model),
        "hulls": predictor.hulls.name,
        "category": category,
        "image_size": predictor.image_size,
        "bbox": list(box) if box else None,
        "mc": mc,
        "max_pixels": max_pixels or None,
        "reduce": reduce,
    }
    n = write_table_of(out / "predictions.parquet", chunks, extra)
    typer.echo(
        f"wrote {out / 'predictions.parquet'} ({n} image{'' if n == 1 else 's'}, {skipped} skipped)"
    )
