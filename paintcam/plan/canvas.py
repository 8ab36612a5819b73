"""Canvas simulation: dwell-weighted path points convolved with the stroke, linear deposition.

Grid convention (canvas frame, row 0 = bottom): pixel ``[j, i]`` has its centre at
``x = (i + 0.5) / px_per_mm``, ``y = (j + 0.5) / px_per_mm``. A path point between pixel centres is
spread over its four neighbours with bilinear weights (:func:`splat`), whose adjoint is bilinear sampling
(:func:`gather`). Deposition is ``I = I_start + conv(splat(dwell), S)``, clamped at 1 (saturation).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

__all__ = [
    "TOLERANCE",
    "Quality",
    "convolve",
    "deposit",
    "gather",
    "mm_to_px",
    "quality",
    "splat",
    "splat_matrix",
]

TOLERANCE = 1.0 / 255.0  # one gray level: over-paint is I > T + TOLERANCE


def mm_to_px(xy_mm: np.ndarray, px_per_mm: float) -> np.ndarray:
    """Canvas mm -> continuous pixel coordinates (column, row), pixel centres at integers."""
    return np.asarray(xy_mm, dtype=np.float64) * px_per_mm - 0.5


def _bilinear(uv: np.ndarray, shape: tuple[int, int]):
    """Flat indices (4, n) and weights (4, n) of the bilinear stencil; outside pixels get weight 0."""
    h, w = shape
    u, v = uv[:, 0], uv[:, 1]
    i0 = np.floor(u).astype(np.int64)
    j0 = np.floor(v).astype(np.int64)
    fu = u - i0
    fv = v - j0
    idx = np.empty((4, len(u)), dtype=np.int64)
    wts = np.empty((4, len(u)), dtype=np.float64)
    for k, (di, dj, wt) in enumerate(((0, 0, (1 - fu) * (1 - fv)), (1, 0, fu * (1 - fv)),
                                      (0, 1, (1 - fu) * fv), (1, 1, fu * fv))):
        ii, jj = i0 + di, j0 + dj
        inside = (ii >= 0) & (ii < w) & (jj >= 0) & (jj < h)
        idx[k] = np.where(inside, jj * w + ii, 0)
        wts[k] = np.where(inside, wt, 0.0)
    return idx, wts


def splat(uv: np.ndarray, values: np.ndarray, shape: tuple[int, int]) -> np.ndarray:
    """Spread ``values`` at continuous pixel positions ``uv`` (n, 2: column, row) onto a float32 grid."""
    if len(uv) == 0:
        return np.zeros(shape, dtype=np.float32)
    idx, wts = _bilinear(uv, shape)
    flat = np.bincount(idx.ravel(), weights=(wts * values[None, :]).ravel(), minlength=shape[0] * shape[1])
    return flat.reshape(shape).astype(np.float32)


def gather(grid: np.ndarray, uv: np.ndarray) -> np.ndarray:
    """Bilinear samples of ``grid`` at ``uv`` (n, 2): the adjoint of :func:`splat`."""
    if len(uv) == 0:
        return np.zeros(0)
    idx, wts = _bilinear(uv, grid.shape)
    return (grid.ravel()[idx] * wts).sum(axis=0)


def convolve(grid: np.ndarray, kernel: np.ndarray) -> np.ndarray:
    """Zero-padded convolution of ``grid`` with a symmetric odd-sized ``kernel`` (same shape out).

    Computed in the kernel's precision: float32 (fast, the default) or float64 (exact checks).
    """
    return cv2.filter2D(grid.astype(kernel.dtype, copy=False), -1, kernel, borderType=cv2.BORDER_CONSTANT)


def splat_matrix(uv: np.ndarray, shape: tuple[int, int]):
    """Sparse (pixels x points) matrix of the bilinear splat: ``splat(uv, v) == (M @ v).reshape(shape)``."""
    from scipy.sparse import csr_matrix

    idx, wts = _bilinear(uv, shape)
    cols = np.broadcast_to(np.arange(len(uv)), idx.shape)
    return csr_matrix((wts.ravel(), (idx.ravel(), cols.ravel())), shape=(shape[0] * shape[1], len(uv)))


def deposit(uv: np.ndarray, dwell_s: np.ndarray, kernel: np.ndarray, shape: tuple[int, int]) -> np.ndarray:
    """Intensity laid by dwelling ``dwell_s`` (s) at each point ``uv`` with a stroke sampled as ``kernel``."""
    return convolve(splat(uv, dwell_s, shape), kernel)


@dataclass(frozen=True)
class Quality:
    """Canvas against target. ``gop``: sum of over-painting, sum of max(I - T, 0) over pixels."""

    rmse: float
    psnr_db: float
    ssim: float
    overpaint_fraction: float
    mean_positive_excess: float
    gop: float

    def as_dict(self) -> dict[str, float | None]:
        """Plain floats for JSON; an infinite PSNR (a perfect canvas) becomes None."""
        return {k: float(v) if math.isfinite(v) else None for k, v in self.__dict__.items()}


def quality(canvas: np.ndarray, target: np.ndarray) -> Quality:
    """RMSE, PSNR, SSIM (data range 1), over-paint fraction (I > T + 1/255), mean positive excess and GOP.

    The mean positive excess is the mean of max(I - T, 0) over all pixels.
    """
    from skimage.metrics import structural_similarity

    c = canvas.astype(np.float64)
    t = target.astype(np.float64)
    diff = c - t
    mse = float(np.mean(diff * diff))
    rmse = math.sqrt(mse)
    psnr = float("inf") if mse == 0 else 10.0 * math.log10(1.0 / mse)
    win = min(7, min(c.shape))
    win -= 1 - win % 2  # odd, as SSIM needs
    ssim = float(structural_similarity(c, t, data_range=1.0, win_size=win)) if win >= 3 else float("nan")
    excess = np.maximum(diff, 0.0)
    return Quality(
        rmse=rmse,
        psnr_db=psnr,
        ssim=ssim,
        overpaint_fraction=float(np.mean(diff > TOLERANCE)),
        mean_positive_excess=float(excess.mean()),
        gop=float(excess.sum()),
    )
