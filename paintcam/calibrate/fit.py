"""Small robust fitting pieces shared by the scan and video analyses."""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass

import numpy as np
from scipy import ndimage
from scipy.optimize import OptimizeWarning, curve_fit

__all__ = ["GaussFit", "barycentre", "find_spots", "fit_gaussian", "gaussian", "local_median", "majority",
           "robust_std"]


def robust_std(values: np.ndarray) -> float:
    """1.4826 x the median absolute deviation: the std of the bulk, blind to a few outliers."""
    v = np.asarray(values, dtype=np.float64)
    v = v[np.isfinite(v)]
    if v.size == 0:
        return 0.0
    return float(1.4826 * np.median(np.abs(v - np.median(v))))


def majority(votes: list[float]) -> float:
    """The most common value; a tie goes to the larger (a 3-sigma truncation keeps more of the stroke)."""
    return max(set(votes), key=lambda v: (votes.count(v), v))


def gaussian(r: np.ndarray, peak: float, sigma: float, background: float) -> np.ndarray:
    return background + peak * np.exp(-0.5 * (np.asarray(r) / sigma) ** 2)


@dataclass(frozen=True)
class GaussFit:
    """``background + peak * exp(-r^2 / 2 sigma^2)``, with one-sigma uncertainties from the fit's covariance.

    ``sigma`` is in the unit of ``r``; ``peak`` and ``background`` in the unit of the data; ``rms`` is the
    root-mean-square residual of the points fitted.
    """

    peak: float
    sigma: float
    background: float
    peak_err: float
    sigma_err: float
    background_err: float
    rms: float

    def __call__(self, r: np.ndarray) -> np.ndarray:
        return gaussian(r, self.peak, self.sigma, self.background)


def fit_gaussian(r: np.ndarray, y: np.ndarray, err: np.ndarray | None, peak0: float, sigma0: float,
                 background: float | None = None) -> GaussFit | None:
    """Least-squares Gaussian through (r, y); ``background`` given = held fixed. None if the fit fails.

    ``err`` weighs the points (relative weights: the covariance is scaled by the residual, so the
    uncertainties reflect the scatter actually seen).
    """
    ok = np.isfinite(y) & np.isfinite(r)
    if err is not None:
        ok &= np.isfinite(err) & (err > 0)
    r, y = np.asarray(r)[ok], np.asarray(y)[ok]
    sig = None if err is None else np.asarray(err)[ok]
    n_par = 2 if background is not None else 3
    if r.size < n_par + 2:
        return None
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", OptimizeWarning)
        try:
            if background is None:
                p, cov = curve_fit(gaussian, r, y, p0=(peak0, sigma0, 0.0), sigma=sig, maxfev=4000)
                b = p[2]
            else:
                b = background
                p, cov = curve_fit(lambda x, a, s: gaussian(x, a, s, b), r, y, p0=(peak0, sigma0), sigma=sig,
                                   maxfev=4000)
        except (RuntimeError, ValueError):
            return None
    if not np.all(np.isfinite(p)) or p[1] == 0:
        return None
    errs = np.sqrt(np.clip(np.diag(cov), 0.0, None)) if np.all(np.isfinite(cov)) else np.full(len(p), math.inf)
    rms = float(np.sqrt(np.mean((y - gaussian(r, p[0], p[1], b)) ** 2)))
    return GaussFit(float(p[0]), abs(float(p[1])), float(b), float(errs[0]), float(errs[1]),
                    float(errs[2]) if background is None else 0.0, rms)


def local_median(image: np.ndarray, size: int) -> np.ndarray:
    """The median of each ``size`` x ``size`` square (edges repeated), as ``ndimage.median_filter(mode="nearest")``.

    Quantised to 4096 levels of the image's range (a sheet's: about 3e-4, a tenth of its noise or less) for a
    sliding-histogram median, whose cost grows with ``size`` and not ``size**2``: at 8 px/mm a 6 mm window
    is 49 px, some 50 times faster.
    """
    a = np.asarray(image, dtype=np.float64)
    lo, hi = (float(a.min()), float(a.max())) if a.size else (0.0, 0.0)
    if size < 9 or not (math.isfinite(lo) and math.isfinite(hi)) or hi <= lo:
        return ndimage.median_filter(a, size=size, mode="nearest")
    from skimage.filters import rank

    scale = 4095.0 / (hi - lo)
    pad = size // 2
    q = np.pad(np.round((a - lo) * scale).astype(np.uint16), pad, mode="edge")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)  # "bad performance with 4096 bins": still the fast path
        med = rank.median(q, footprint=np.ones((size, size), bool))
    return lo + med[pad:-pad, pad:-pad] / scale


def find_spots(intensity: np.ndarray, noise: float, window_px: int) -> np.ndarray:
    """Boolean mask of outlier spots: pixels that stand out from their neighbourhood's median.

    Specks of dirt differ from the median of a ``window_px`` square by more than 6 x ``noise``;
    non-adhesion spots (paint that did not stick, lighter than the paint around) by more than 4 x
    ``noise`` below it. The mask is grown by one pixel to take their rims.
    """
    k = max(3, window_px | 1)
    local = local_median(intensity, k)
    resid = intensity - local
    noise = max(noise, 1e-4)
    # paint that did not stick is lighter than the paint around it: a lower bar where there is paint
    spots = (resid > 6.0 * noise) | (resid < -np.where(local > 4.0 * noise, 4.0, 6.0) * noise)
    return ndimage.binary_dilation(spots, iterations=1) if spots.any() else spots


def barycentre(intensity: np.ndarray, cy: float, cx: float, radius: float) -> tuple[float, float]:
    """The intensity-weighted centroid (row, col) within ``radius`` px of itself, iterated from (cy, cx).

    A window centred on the stroke is symmetric about it, so the noise and tails outside do not pull it;
    nan pixels (masked) count for nothing.
    """
    h, w = intensity.shape
    rows, cols = np.mgrid[0:h, 0:w]
    for _ in range(5):
        near = ((rows - cy) ** 2 + (cols - cx) ** 2 <= radius * radius) & np.isfinite(intensity)
        wgt = np.where(near, np.clip(np.nan_to_num(intensity), 0.0, None), 0.0)
        total = wgt.sum()
        if total <= 0:
            break
        cy, cx = float((wgt * rows).sum() / total), float((wgt * cols).sum() / total)
    return cy, cx
