"""Image files for prediction: the size from the header, a pixel limit checked before any
decoding, and decoding at 1/f of the resolution (OpenCV's reduced modes) where the crop allows.

:func:`image_header` reads width, height, format and EXIF orientation without decoding
(Pillow's lazy open); :func:`check_pixels` refuses a file over the limit in one line;
:func:`decode_for` decodes a file at the largest reduction that leaves its crop
:data:`DECODE_OVERSAMPLE` times the model's input (:func:`reduction_factor`) and returns a
:class:`DecodedImage` that knows which source pixels each decoded pixel covers.
:func:`read_image` decodes at full size; :func:`as_rgb` normalises in-memory arrays. The
OpenCV calls themselves are :mod:`pipeline.ops.image_io`'s, shared with the data readers.
"""

from __future__ import annotations

import io
import warnings
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

import cv2
import numpy as np

from pipeline.errors import DataError
from pipeline.ops.image_io import bgr_to_rgb, imdecode

IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff", ".webp", ".ppm", ".pgm")

#: The most pixels (width x height, read from the file's header before decoding) an image file
#: may have. A JPEG is decoded at 1/f whatever its size, but other formats (PNG, TIFF, BMP,
#: WebP) are decoded whole inside OpenCV first, and any image whose crop needs full resolution
#: (a small ``--bbox``) is decoded at full size, through a copy OpenCV's Python binding makes:
#: about 6 bytes per pixel for colour, 2 for grey, at the peak (48 MP colour, measured: 276 MB
#: for the decode). 500 MP is then about 3 GB besides the ~0.5 GB of ``pph predict`` itself;
#: OpenCV's own ceiling is 2**30 pixels. Phone and camera photos (12-200 MP) are far below it.
MAX_PIXELS = 500_000_000

#: The decode reductions OpenCV offers (``cv2.IMREAD_REDUCED_*``).
REDUCTION_FACTORS = (1, 2, 4, 8)

#: :meth:`PPHPredictor.read` reduces a file only as far as leaves its crop this many times the
#: model's input size (so every network pixel averages at least 4 x 4 decoded pixels). With 1
#: (the crop just the input size) the decoded pixels' edges cut the network's by up to half,
#: and the trained 64 px model's keypoints moved by up to 0.95 network px against a full-size
#: decode; with 4, by at most 0.38 (a +-1 grey level noise on its input moves them by up to
#: 0.53). A photo of 2048 px or more (at 64 px) is decoded at 1/8 either way.
DECODE_OVERSAMPLE = 4

_COLOUR_FLAGS = {
    1: cv2.IMREAD_COLOR,
    2: cv2.IMREAD_REDUCED_COLOR_2,
    4: cv2.IMREAD_REDUCED_COLOR_4,
    8: cv2.IMREAD_REDUCED_COLOR_8,
}
_GREY_FLAGS = {
    1: cv2.IMREAD_GRAYSCALE,
    2: cv2.IMREAD_REDUCED_GRAYSCALE_2,
    4: cv2.IMREAD_REDUCED_GRAYSCALE_4,
    8: cv2.IMREAD_REDUCED_GRAYSCALE_8,
}
# Pillow modes of single-channel files: decoded grey (a third of the memory), then RGB
_GREY_MODES = frozenset({"1", "L", "LA", "La", "I;16", "I;16B", "I;16L", "I;16N"})
# the formats whose grey decode is known to equal a channel of the colour decode
_GREY_FORMATS = frozenset({"PNG", "JPEG", "MPO", "PPM", "BMP"})


def reduction_factor(side: int, size: int) -> int:
    """The largest decode reduction ``f`` in :data:`REDUCTION_FACTORS` that leaves a crop of
    ``side`` source pixels at least ``size`` pixels long (``side / f >= size``); 1 when the
    crop is already shorter than twice ``size``."""
    q = int(side) // int(size)  # side / f >= size  <=>  f <= side // size, f an integer
    if q < 2:
        return 1
    return min(REDUCTION_FACTORS[-1], 1 << (q.bit_length() - 1))

@dataclass(frozen=True)
class ImageHeader:
    """What a file's header says, read without decoding its pixels (Pillow's lazy open)."""

    width: int  # as stored, before the EXIF orientation
    height: int
    format: str  # Pillow's name: PNG, JPEG, TIFF, ...
    mode: str  # Pillow's mode: L, RGB, RGBA, I;16, P, ...
    orientation: int = 1  # EXIF orientation, 1 when absent or unknown; 5-8 swap the axes

    @property
    def pixels(self) -> int:
        return self.width * self.height

    @property
    def shape(self) -> tuple[int, int]:
        """``(H, W)`` of the decoded image (OpenCV applies the EXIF orientation)."""
        if self.orientation in (5, 6, 7, 8):
            return self.width, self.height
        return self.height, self.width

    @property
    def grey(self) -> bool:
        return self.mode in _GREY_MODES and self.format in _GREY_FORMATS


def image_header(data: bytes | str | Path) -> ImageHeader | None:
    """The size, format and mode of an image file's bytes (or path) from its header only;
    None when Pillow does not know the format (OpenCV may still decode it)."""
    from PIL import Image

    if isinstance(data, str | Path):
        data = Path(data).read_bytes()
    limit = Image.MAX_IMAGE_PIXELS
    Image.MAX_IMAGE_PIXELS = None  # the size is checked by check_pixels, not by a warning
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            with Image.open(io.BytesIO(data)) as im:
                width, height = im.size
                fmt, mode = str(im.format or ""), str(im.mode)
                orientation = _orientation(im)
    except Exception:  # Pillow's plugins raise many kinds on foreign bytes
        return None
    finally:
        Image.MAX_IMAGE_PIXELS = limit
    if width < 1 or height < 1:
        return None
    return ImageHeader(int(width), int(height), fmt, mode, orientation)


def _orientation(im: Any) -> int:
    """The EXIF orientation of an open Pillow image, from what the header holds: never
    ``getexif()`` without EXIF data at hand (for a PNG it would decode the whole image)."""
    try:
        if im.format == "TIFF":
            value = im.tag_v2.get(0x0112, 1)
        elif "exif" in im.info:
            value = im.getexif().get(0x0112, 1)
        else:
            return 1
        return int(value) if int(value) in range(1, 9) else 1
    except Exception:  # malformed EXIF: no orientation
        return 1


def check_pixels(
    path: str | Path, width: int, height: int, max_pixels: int | None, option: str = "max_pixels"
) -> None:
    """Raise :class:`DataError` (one line: the file, its size, the limit, the option that sets
    it) for an image of more than ``max_pixels`` pixels; None: no limit."""
    if max_pixels is None or width * height <= max_pixels:
        return
    raise DataError(
        f"{path}: {width} x {height} pixels ({width * height / 1e6:.1f} MP) is over the pixel "
        f"limit; expected at most {max_pixels} pixels ({max_pixels / 1e6:g} MP), set by {option}"
    )


def _read_bytes(path: Path) -> bytes:
    try:
        return path.read_bytes()
    except FileNotFoundError:
        raise DataError(f"{path}: file not found") from None
    except OSError as exc:
        raise DataError(f"{path}: cannot read ({exc.strerror or type(exc).__name__})") from None


def _decode_rgb(
    raw: np.ndarray, path: Path, factor: int, grey: bool, jpeg: bool = True
) -> np.ndarray:
    """Decode at ``1/factor`` as ``(h, w, 3)`` uint8 RGB, grey files through a one-channel
    decode; :class:`DataError` naming the file when nothing decodes.

    A JPEG (``jpeg``) is scaled by libjpeg while it is decoded. Any other format is decoded
    whole by OpenCV and shrunk by a bilinear resize, exact only at 1/2 (a 2 x 2 mean; at 1/8
    it would keep 4 of 64 pixels): so it is decoded at 1/2 and area averaged the rest of the
    way (``(H // f, W // f)``, the ``"uniform"`` grid of :class:`DecodedImage`).
    """
    step = factor if jpeg else min(factor, 2)
    img = imdecode(raw, _GREY_FLAGS[step]) if grey else None
    if img is None or img.ndim != 2:
        img = imdecode(raw, _COLOUR_FLAGS[step])  # grey, RGBA, 16-bit files come out 8-bit BGR
    if img is None:
        unchanged = imdecode(raw, cv2.IMREAD_UNCHANGED)  # decodes float TIFFs, which COLOR does not
        why = "not a readable image (corrupt or not an image file)"
        if unchanged is not None and unchanged.dtype not in (np.uint8, np.uint16):
            why = f"{unchanged.dtype} pixels are not supported; expected an 8- or 16-bit image"
        raise DataError(f"{path}: {why}")
    if step < factor:
        k = factor // step
        size = (max(1, img.shape[1] // k), max(1, img.shape[0] // k))
        img = cv2.resize(img, size, interpolation=cv2.INTER_AREA)
    return bgr_to_rgb(img)  # a colour image in place: no second full-size copy


def read_image(path: str | Path, max_pixels: int | None = MAX_PIXELS) -> np.ndarray:
    """Read any image OpenCV decodes as ``(H, W, 3)`` uint8 RGB (grey, RGBA, 16 bit converted),
    at full resolution (:func:`decode_for` decodes only what a crop needs).

    Raises :class:`DataError` (one line naming the file) when missing, not decodable, or of
    more than ``max_pixels`` pixels by its header (checked before decoding; None: no limit).
    """
    return decode_for(path, None, 1, max_pixels).pixels


Grid = Literal["block", "uniform"]


@dataclass(frozen=True)
class DecodedImage:
    """An image file decoded at ``1/factor`` of its resolution (:meth:`PPHPredictor.read`).

    ``grid`` says which source pixels each decoded pixel stands for: ``"block"`` (libjpeg's
    scaling, ``ceil(W / f)`` columns, column ``c`` averaging source columns ``c*f ..
    min(c*f+f, W) - 1``) or ``"uniform"`` (OpenCV's decode-then-resize, ``W // f`` columns of
    ``W / (W // f)`` source pixels each). With ``factor == 1`` both are the source itself.
    """

    pixels: np.ndarray  # (h, w, 3) uint8 RGB
    source_shape: tuple[int, int]  # (H, W) of the file, after its EXIF orientation
    factor: int = 1
    grid: Grid = "block"
    path: str = ""

    @property
    def shape(self) -> tuple[int, int, int]:
        """The source's ``(H, W, 3)``: what the crop window is computed on."""
        return (*self.source_shape, 3)

    def edges(self, axis: int) -> np.ndarray:
        """``(n + 1,)`` float64 source-pixel edges of the decoded pixels along ``axis`` (0 rows,
        1 columns): decoded pixel ``j`` covers ``[e[j], e[j + 1])``, source pixel ``i``
        covering ``[i, i + 1)``."""
        n, full = self.pixels.shape[axis], self.source_shape[axis]
        j = np.arange(n + 1, dtype=np.float64)
        if self.grid == "uniform":
            return j * (full / n)
        return np.minimum(j * self.factor, full)

    @property
    def extent(self) -> tuple[float, float, float, float]:
        """matplotlib's ``imshow`` extent of ``pixels`` in source pixel coordinates (centres
        at integers), with every decoded pixel drawn the same size."""
        h, w = self.pixels.shape[:2]
        if self.grid == "uniform":
            sx, sy = self.source_shape[1] / w, self.source_shape[0] / h
        else:
            sx = sy = float(self.factor)
        return (-0.5, w * sx - 0.5, h * sy - 0.5, -0.5)


def _grid_of(decoded: tuple[int, ...], shape: tuple[int, int], factor: int) -> Grid | None:
    """Which grid a ``decoded`` ``(h, w)`` at ``1/factor`` of ``shape`` ``(H, W)`` is on."""
    (h, w), (big_h, big_w) = decoded[:2], shape
    if (h, w) == (-(-big_h // factor), -(-big_w // factor)):
        return "block"
    if (h, w) == (big_h // factor, big_w // factor):
        return "uniform"
    return None

def as_rgb(img: np.ndarray, where: str = "image") -> np.ndarray:
    """An in-memory uint8 ``(H, W)``, ``(H, W, 1|3|4)`` array in grey / RGB(A) order -> RGB."""
    img = np.asarray(img)
    if img.dtype != np.uint8:
        raise DataError(f"{where}: expected uint8 pixels, got {img.dtype}")
    if img.ndim == 3 and img.shape[2] == 1:
        img = img[..., 0]
    if img.ndim == 2:
        return np.repeat(img[..., None], 3, axis=2)
    if img.ndim == 3 and img.shape[2] in (3, 4):
        return np.ascontiguousarray(img[..., :3])
    raise DataError(
        f"{where}: unsupported image shape {img.shape}; expected (H, W) or (H, W, 1|3|4)"
    )


def decode_for(
    path: str | Path,
    side_of: Callable[[tuple[int, int]], float] | None,
    min_side: int,
    max_pixels: int | None = MAX_PIXELS,
    option: str = "max_pixels",
) -> DecodedImage:
    """Decode the file at ``path`` for a crop of ``side_of(shape)`` source pixels (``shape``
    the source's ``(H, W)``): at ``1/f``, ``f`` the largest reduction that leaves the crop at
    least ``min_side`` pixels (:func:`reduction_factor`); ``side_of`` None: at full size.

    The size comes from the header first: a file of more than ``max_pixels`` pixels (None: no
    limit) is refused before anything is decoded, the message naming ``option``. Raises
    :class:`DataError` (one line naming the file) for that and a missing or undecodable file;
    ``side_of`` may raise for a crop the image cannot have.
    """
    path = Path(path)
    data = _read_bytes(path)
    header = image_header(data)
    factor = 1
    if header is not None:
        check_pixels(path, header.width, header.height, max_pixels, option)
        if side_of is not None:  # the side of the window does not depend on the orientation
            factor = reduction_factor(side_of(header.shape), min_side)
            while factor > 1 and min(header.width, header.height) < 2 * factor:
                factor //= 2  # a sliver: nothing to gain, and no grid to place it on
    raw = np.frombuffer(data, np.uint8)
    grey = header is not None and header.grey
    jpeg = header is not None and header.format in ("JPEG", "MPO")
    pixels = _decode_rgb(raw, path, factor, grey, jpeg)
    shape: tuple[int, int] | None = None
    grid: Grid = "block"
    if header is not None and factor > 1:
        for candidate in (header.shape, header.shape[::-1]):  # EXIF orientation unread
            found = _grid_of(pixels.shape, candidate, factor)
            if found is not None:
                shape, grid = (int(candidate[0]), int(candidate[1])), found
                break
        if shape is None:  # a reduction we cannot place on the source: decode it whole
            del pixels
            factor, pixels = 1, _decode_rgb(raw, path, 1, grey)
    if shape is None:
        shape = (int(pixels.shape[0]), int(pixels.shape[1]))
        if header is None:  # a format Pillow does not read: checked once decoded
            check_pixels(path, shape[1], shape[0], max_pixels, option)
    return DecodedImage(pixels, shape, factor, grid, str(path))
