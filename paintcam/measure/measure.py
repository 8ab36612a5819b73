"""A photo of the wall -> the measured canvas: registration, then photometry, on the job's grid.

The photo is warped (:func:`~paintcam.measure.register.warp_to_canvas`) onto a grid that covers the picture,
its margin, the markers and the wedge, ``k`` times finer than the job's (``k`` = the photo's own px/mm over
the job's, 1-4), measured there (:func:`~paintcam.measure.photometry.measure_intensity`), and the picture's
part smoothed at a fifth of the finest stroke's sigma (the paint holds no finer detail; noise and JPEG do) and
averaged down ``k x k`` to the job's grid (intensity is linear in the reflectance under the coverage model,
so the average is the coarse pixel's intensity).
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ..base import InputError, write_npz
from ..plan import Stroke
from .layout import Layout
from .photometry import Photometry, _nan_blur, crop_to_picture, measure_intensity, unpainted_mask
from .register import Registration, photo_scale_px_per_mm, register, warp_to_canvas

__all__ = ["FORMAT", "Measured", "measure_photo", "measured_figures", "read_measured"]

FORMAT = "paintcam-measured-1"
# paint on the wall has no detail finer than the finest stroke (a Gaussian of its sigma): smoothing the
# measurement at a fifth of that sigma widens real detail by 2 % and takes out part of the sensor noise and
# JPEG. Measured against the simulated wall (1600 x 1200 px photos, RMSE at 0 / 0.2 / 0.3 / 0.5): cameraman
# 240 mm 0.0070 / 0.0062 / 0.0075 / 0.0131, moon 400 mm 0.0080 / 0.0056 / 0.0047 / 0.0048, coins 300 mm
# 0.0083 / 0.0068 / 0.0083 / 0.0154: more smoothing helps a smooth picture and hurts a detailed one
SMOOTH_SIGMA = 0.2


@dataclass(frozen=True)
class Measured:
    """The measured canvas: ``intensity`` (float32 (h, w), canvas frame, row 0 at the bottom, on the job's grid
    of ``px_per_mm``; NaN where the photo did not show the wall), how it was registered and measured."""

    intensity: np.ndarray = field(repr=False)
    px_per_mm: float
    registration: Registration
    photometry: Photometry
    measure_px_per_mm: float      # the finer grid the photo was measured on
    source: str = ""

    def figures(self) -> dict[str, Any]:
        seen = np.isfinite(self.intensity)
        return {"photo": self.source, "registration": self.registration.as_dict(),
                "photometry": self.photometry.as_dict(), "wedge": self.photometry.wedge.as_dict(),
                "measure_px_per_mm": self.measure_px_per_mm, "unseen_fraction": float(1.0 - seen.mean()),
                "mean_intensity": float(self.intensity[seen].mean()) if seen.any() else None}

    def write(self, path: str | Path, figures: dict[str, Any] | None = None) -> Path:
        """``path`` (.npz): ``intensity``, ``px_per_mm``, ``format`` and ``meta`` (the figures, JSON)."""
        meta = json.dumps(figures if figures is not None else self.figures(), allow_nan=False, default=float)
        return write_npz(path, {"format": np.array(FORMAT), "intensity": self.intensity.astype(np.float32),
                                "px_per_mm": np.array(self.px_per_mm), "meta": np.array(meta)})


def read_measured(path: str | Path) -> tuple[np.ndarray, float]:
    """The intensity (float32, canvas frame) and px/mm of a ``measured.npz`` (:meth:`Measured.write`)."""
    try:
        with np.load(path, allow_pickle=False) as z:
            if "format" not in z or str(z["format"]) != FORMAT:
                raise InputError(f"measured canvas '{path}': not a {FORMAT} file (write it with paintcam measure)")
            intensity = np.asarray(z["intensity"], np.float32)
            ppm = float(z["px_per_mm"])
    except (OSError, ValueError, KeyError) as exc:
        raise InputError(f"measured canvas '{path}': cannot be read ({exc})") from None
    if intensity.ndim != 2 or not (math.isfinite(ppm) and ppm > 0):
        raise InputError(f"measured canvas '{path}': not a 2-D intensity with a positive px/mm")
    finite = intensity[np.isfinite(intensity)]
    if finite.size and (finite.min() < -1e-6 or finite.max() > 1 + 1e-6):
        raise InputError(f"measured canvas '{path}': intensities outside 0-1")
    return intensity, ppm


def measured_figures(path: str | Path) -> dict[str, Any]:
    """The figures a ``measured.npz`` was written with (registration, photometry, the gun): {} if none."""
    try:
        with np.load(path, allow_pickle=False) as z:
            return dict(json.loads(str(z["meta"]))) if "meta" in z else {}
    except (OSError, ValueError, KeyError) as exc:
        raise InputError(f"measured canvas '{path}': cannot be read ({exc})") from None


def _grid(layout: Layout, ppm: float) -> tuple[tuple[float, float], tuple[int, int]]:
    """A grid aligned with the picture's pixels that covers the layout's extent plus 2 mm."""
    x0, y0, x1, y1 = layout.extent_mm()
    i0, j0 = math.floor((x0 - 2.0) * ppm), math.floor((y0 - 2.0) * ppm)
    i1, j1 = math.ceil((x1 + 2.0) * ppm), math.ceil((y1 + 2.0) * ppm)
    return (i0 / ppm, j0 / ppm), (j1 - j0, i1 - i0)


def _down(a: np.ndarray, k: int, shape: tuple[int, int]) -> np.ndarray:
    """``k x k`` block means (NaN if any of the block is NaN) onto ``shape``."""
    h, w = shape
    blocks = a[:h * k, :w * k].reshape(h, k, w, k)
    return blocks.mean(axis=(1, 3)).astype(np.float32)


def measure_photo(photo: np.ndarray, layout: Layout, shape: tuple[int, int], px_per_mm: float, wedge_stroke: Stroke,
                  bare_photo: np.ndarray | None = None, bound_mm: float = 0.5, source: str = "",
                  clearance_mm: float = 2.0, smooth_sigma: float = SMOOTH_SIGMA,
                  curve: str | tuple[np.ndarray, np.ndarray] = "srgb") -> Measured:
    """Measure ``photo`` (uint8, gray or BGR, row 0 at the top) of a wall laid out as ``layout``, onto the job's
    grid ``shape`` (h, w) at ``px_per_mm``. ``wedge_stroke``: the calibrated stroke the wedge was sprayed with;
    ``bare_photo``: the same shot of the bare wall (the flat field); ``bound_mm``: the registration's bound;
    ``smooth_sigma``: the measured intensity is smoothed with a Gaussian of this fraction of the wedge (the
    finest) stroke's sigma (0: not at all); ``curve``: the camera's tone curve (``"srgb"``, ``"linear"`` or a
    table of codes 0-255 and linear values, :func:`~paintcam.measure.photometry.linearise`)."""
    h, w = shape
    if abs(w / px_per_mm - layout.width_mm) > 1.0 / px_per_mm or abs(h / px_per_mm - layout.height_mm) > 1.0 / px_per_mm:
        raise InputError(f"markers: the layout is for a {layout.width_mm:g} x {layout.height_mm:g} mm picture, the job's "
                         f"canvas is {w / px_per_mm:g} x {h / px_per_mm:g} mm; write the markers for this job again")
    reg = register(photo, layout, bound_mm)
    scale = photo_scale_px_per_mm(reg, (layout.width_mm / 2, layout.height_mm / 2))
    k = int(min(4, max(1, round(scale / px_per_mm))))
    ppm = px_per_mm * k
    origin, grid = _grid(layout, ppm)
    values = warp_to_canvas(photo, reg, grid, ppm, origin)
    bare_values = None
    if bare_photo is not None:
        bare_reg = register(bare_photo, layout, bound_mm)
        bare_values = warp_to_canvas(bare_photo, bare_reg, grid, ppm, origin)
    mask = unpainted_mask(layout, grid, origin, ppm, clearance_mm) & np.all(
        np.isfinite(values.reshape(grid[0], grid[1], -1)), axis=2)
    intensity, phot = measure_intensity(values, mask, layout=layout, origin_mm=origin, px_per_mm=ppm,
                                        wedge_stroke=wedge_stroke, bare_values=bare_values, curve=curve)
    picture = crop_to_picture(intensity, origin, ppm, layout)
    if smooth_sigma > 0:
        picture = _nan_blur(picture, smooth_sigma * wedge_stroke.sigma_mm * ppm)
    canvas = _down(picture, k, shape)
    return Measured(canvas, float(px_per_mm), reg, phot, float(ppm), source)
