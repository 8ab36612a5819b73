"""Stage 1: image file -> target intensity map on the canvas grid.

Intensity ``T = 1 - gray`` (gray in [0, 1]: 0 black, 1 white), so dark means paint. The returned array is in
the canvas frame: row 0 is the *bottom* edge (+Y up); the image's top row becomes the last row. This is
the only place where the image's row order is converted.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from ..base import InputError, Picture, ResourceError, available_memory_bytes, check_image_file, decode_image

__all__ = ["missing", "Target", "canvas_region", "check_memory", "estimate_memory_bytes", "load_gray", "make_target",
           "target_shape"]

# Peak memory of planning, per canvas pixel, measured with benchmarks/scale.py (see docs/benchmarks.md)
# and rounded up: float32/float64 maps for the canvas, the iteration target, deposits, the solver.
BYTES_PER_PIXEL = 400


@dataclass(frozen=True)
class Target:
    """Target intensity on the canvas grid.

    ``intensity``: float32 array (height_px, width_px) in [0, 1], row 0 = bottom edge (canvas frame).
    Pixel ``[j, i]`` covers x in [i, i+1) / px_per_mm and y in [j, j+1) / px_per_mm (mm).
    """

    intensity: np.ndarray
    px_per_mm: float

    @property
    def width_mm(self) -> float:
        return self.intensity.shape[1] / self.px_per_mm

    @property
    def height_mm(self) -> float:
        return self.intensity.shape[0] / self.px_per_mm


def load_gray(path: str | Path | Picture) -> np.ndarray:
    """Read PNG, JPEG or TIFF (also BMP, GIF, WebP, PNM; 8 or 16 bit or float; gray, RGB or RGBA) as float
    gray in [0, 1], row 0 = top, turned as its EXIF orientation says. ``path`` may also be a picture that
    :func:`paintcam.base.read_image` has read.

    Every picture goes through :func:`paintcam.base.decode_image` (size from the header before decoding,
    no NaN or infinite pixels). Alpha is composited on white. Raises :class:`InputError` naming the file and
    what is wrong.
    """
    if isinstance(path, Picture):
        picture = path
    else:
        path = check_image_file(path)
        try:
            with open(path, "rb") as fh:
                data = fh.read()
        except OSError as exc:
            raise InputError(f"image '{path}': cannot be read ({exc.strerror})") from None
        picture = decode_image(data, path)
    path, img = Path(picture.source), picture.pixels
    if img.dtype == np.uint8:
        values = img.astype(np.float32) / 255.0
    elif img.dtype == np.uint16:
        values = img.astype(np.float32) / 65535.0
    elif img.dtype in (np.float32, np.float64):
        values = img.astype(np.float32)  # finite: decode_image refuses NaN and infinity
        lo, hi = float(values.min()), float(values.max())
        if lo < -1e-3 or hi > 1.0 + 1e-3:
            # a float picture in another scale (0-255, or HDR) would be clipped to white or black in silence
            raise InputError(f"image '{path}': float pixels range {lo:g} to {hi:g}; paintcam reads float "
                             "pictures as 0 (black) to 1 (white): rescale it, or save it as 8- or 16-bit")
        values = np.clip(values, 0.0, 1.0)
    else:
        raise InputError(f"image '{path}': pixel type {img.dtype} is not supported (use 8- or 16-bit)")
    if values.ndim == 2:
        return values
    channels = values.shape[2]
    if channels == 1:
        return values[:, :, 0]
    if channels not in (3, 4):
        raise InputError(f"image '{path}': {channels} channels; expected gray, RGB or RGBA")
    b, g, r = values[:, :, 0], values[:, :, 1], values[:, :, 2]
    gray = 0.299 * r + 0.587 * g + 0.114 * b  # ITU-R BT.601 luma
    if channels == 4:
        alpha = values[:, :, 3]
        gray = alpha * gray + (1.0 - alpha)  # composite on white paper
    return gray.astype(np.float32)


def canvas_shape(image_shape: tuple[int, int], width_mm: float, px_per_mm: float) -> tuple[int, int]:
    """(height_px, width_px) of the canvas for an image of ``image_shape`` (rows, cols)."""
    rows, cols = image_shape
    width_px = max(1, round(width_mm * px_per_mm))
    height_px = max(1, round(width_mm * rows / cols * px_per_mm))
    return height_px, width_px


def estimate_memory_bytes(height_px: int, width_px: int) -> int:
    """Rough peak memory of planning a canvas of this size (bytes)."""
    return int(height_px) * int(width_px) * BYTES_PER_PIXEL + 200 * 2**20


def _available_bytes() -> int:
    return available_memory_bytes()


def check_memory(height_px: int, width_px: int) -> None:
    """Refuse, before any work, a canvas whose planning would not fit in the memory available."""
    need = estimate_memory_bytes(height_px, width_px)
    have = _available_bytes()
    if need > 0.9 * have:
        raise ResourceError(
            f"canvas {width_px}x{height_px} px needs about {need / 2**30:.1f} GiB to plan, but only "
            f"{have / 2**30:.1f} GiB is available; lower --width-mm or --px-per-mm"
        )


def target_shape(image_shape: tuple[int, int], width_mm: float, px_per_mm: float) -> tuple[int, int]:
    """(height_px, width_px) of the canvas :func:`make_target` makes, the inputs checked (not the memory)."""
    for name, value in (("--width-mm", width_mm), ("--px-per-mm", px_per_mm)):
        if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
            raise InputError(f"{name} must be a positive finite number, not {value!r}")
    height_px, width_px = canvas_shape(image_shape, width_mm, px_per_mm)
    if height_px < 2 or width_px < 2:
        raise InputError(f"canvas would be {width_px}x{height_px} px; raise --width-mm or --px-per-mm")
    return height_px, width_px


def make_target(gray: np.ndarray, width_mm: float, px_per_mm: float = 1.0) -> Target:
    """Resample ``gray`` (row 0 = top, values in [0, 1]) onto the canvas grid and convert to intensity.

    ``width_mm``: canvas width; the height follows the picture's aspect ratio. ``px_per_mm``: grid density.
    """
    height_px, width_px = target_shape(gray.shape, width_mm, px_per_mm)
    check_memory(height_px, width_px)
    rows, cols = gray.shape
    if (rows, cols) == (height_px, width_px):
        resampled: np.ndarray = gray.astype(np.float32)
    else:
        shrinking = height_px * width_px < rows * cols
        interp = cv2.INTER_AREA if shrinking else cv2.INTER_CUBIC
        resampled = cv2.resize(gray.astype(np.float32), (width_px, height_px), interpolation=interp)
    intensity = np.clip(1.0 - resampled, 0.0, 1.0)
    intensity = np.ascontiguousarray(np.flipud(intensity), dtype=np.float32)  # row 0 = bottom
    intensity.setflags(write=False)
    return Target(intensity, float(px_per_mm))


def canvas_region(gray: np.ndarray, shape: tuple[int, int], region: tuple[int, int, int, int]) -> np.ndarray:
    """The target's intensity on ``region`` (rows ``y0:y1``, columns ``x0:x1`` of the canvas frame, row 0 at
    the bottom) of a canvas of ``shape`` (height, width), as :func:`make_target` would give it, without
    making the whole canvas: an enlarged picture is resampled by ``cv2.remap`` at the points
    ``cv2.resize`` samples (bicubic, the border replicated; within 3e-5 of it, remap's interpolation
    table); a reduced one (area
    averaging) is reduced whole and cut, since it is smaller than the picture already held."""
    height_px, width_px = shape
    y0, y1, x0, x1 = region
    rows, cols = gray.shape
    g = gray.astype(np.float32)
    if (rows, cols) == (height_px, width_px):
        resampled = g[height_px - y1:height_px - y0, x0:x1]
    elif height_px * width_px < rows * cols:
        resampled = cv2.resize(g, (width_px, height_px), interpolation=cv2.INTER_AREA)[height_px - y1:height_px - y0,
                                                                                          x0:x1]
    else:
        sx, sy = cols / width_px, rows / height_px
        mx = ((np.arange(x0, x1, dtype=np.float64) + 0.5) * sx - 0.5).astype(np.float32)
        my = ((np.arange(height_px - y1, height_px - y0, dtype=np.float64) + 0.5) * sy - 0.5).astype(np.float32)
        resampled = cv2.remap(g, np.broadcast_to(mx[None, :], (len(my), len(mx))).copy(),
                              np.broadcast_to(my[:, None], (len(my), len(mx))).copy(), cv2.INTER_CUBIC,
                              borderMode=cv2.BORDER_REPLICATE)
    intensity = np.clip(1.0 - resampled, 0.0, 1.0)
    return np.ascontiguousarray(np.flipud(intensity), dtype=np.float32)


def missing(target: Target, canvas: np.ndarray) -> Target:
    """What ``canvas`` (the paint already on the wall: float, canvas frame, the target's grid) still misses of
    ``target``: ``max(T - I, 0)``, the target of a plan that never adds paint where the wall has enough."""
    if canvas.shape != target.intensity.shape:
        raise InputError(f"canvas of {canvas.shape[1]}x{canvas.shape[0]} px against a target of "
                         f"{target.intensity.shape[1]}x{target.intensity.shape[0]} px")
    out = np.maximum(target.intensity - np.clip(canvas, 0.0, 1.0), 0.0).astype(np.float32)
    out.setflags(write=False)
    return Target(out, target.px_per_mm)
