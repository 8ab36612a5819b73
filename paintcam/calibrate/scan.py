"""Scan analysis (paper §3.1): a scanned sheet of bursts -> one Gaussian fit per burst.

Per sheet:
1. Linearise the gray (gamma or tone curve) and fit the paper white as a smooth quadratic field over the
   paper (robustly: what is darker than it is left out), which flattens uneven lighting. Intensity
   ``I = 1 - linear / white``; a burst of ``duration_s`` reads ``duration_s * S(r)``.
2. Mask outlier spots (non-adhesion, dirt): pixels far from their neighbourhood's median.
3. Find the bursts: connected regions of the lightly smoothed intensity above 15 % of the darkest one.
   A region that touches the sheet's edge, or holds two separate maxima (touching bursts), is skipped
   with a warning.
4. Fit them (below), then fit the paper white again on the paper alone: every burst's disc out to where
   its fit takes the paper (``max(edge + sigma, 3.5 sigma)``) and every other painted region grown to
   about 3.5 sigma are left out. The first white took in the bursts' faint tails and sagged under them
   where they fill much of the sheet. The bursts are fitted again against the new white.

Per burst:
5. Barycentre ``O``: the intensity-weighted centroid within 2 sigma of itself (iterated).
6. Radial profiles ``rho(r, gamma)`` along axes through ``O``, gamma in [0, pi), sampled every half
   pixel, so many axes that at 2.5 sigma their samples lie about a pixel apart (a multiple of 36); the
   mean profile per radius is the outlier-clipped mean over both half-axes of every gamma.
7. A Gaussian (peak, sigma, background) fitted to the mean profile by least squares, uncertainties from
   the covariance. The profile's *edge* is where it first sinks below the noise (3 x the profile's scatter
   far out, or 1 % of the peak); the fit uses the points inside the edge and the paper beyond
   ``max(edge + sigma, 3.5 sigma)``, so a hard truncation does not bend it. Suggested truncation: 2 sigma
   if the edge is within 2.5 sigma, else 3.
8. Anisotropy: a Gaussian per 5-degree sector of axes gives ``sigma(gamma)``; ``1 / sigma^2 = A + B cos 2gamma + C sin 2gamma``
   is an ellipse's, whence its major and minor sigma, the ellipticity ``1 - minor / major`` and the major
   axis' angle (degrees counter-clockwise from the sheet's +X, +Y up).
"""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass, field

import numpy as np
from scipy import ndimage

from ..base import InputError
from ..plan import load_gray
from .fit import GaussFit, barycentre, find_spots, fit_gaussian, local_median, majority, robust_std
from .manifest import ScanEntry

__all__ = ["BurstFit", "ScanResult", "analyse_scan", "load_scan"]

N_AXES = 36
STEP_PX = 0.5


@dataclass(frozen=True)
class BurstFit:
    """One burst: lengths in mm, intensities as read (peak / duration is the rate)."""

    centre_mm: tuple[float, float]        # on the sheet: origin bottom-left, +Y up
    fit: GaussFit                         # of the mean profile, r in mm
    radii_mm: np.ndarray                  # the mean profile ...
    profile: np.ndarray                   # ... its values (intensity)
    profile_err: np.ndarray               # ... and their standard errors
    axes_deg: np.ndarray                  # the gammas
    axis_sigma_mm: np.ndarray             # sigma along each (nan where the fit failed)
    sigma_major_mm: float
    sigma_minor_mm: float
    ellipticity: float
    ellipticity_err: float
    axis_angle_deg: float
    edge_mm: float
    spots: int

    @property
    def edge_sigmas(self) -> float:
        return self.edge_mm / self.fit.sigma

    @property
    def truncation_suggested(self) -> float:
        return 2.0 if self.edge_sigmas < 2.5 else 3.0


@dataclass(frozen=True)
class ScanResult:
    entry: ScanEntry
    bursts: tuple[BurstFit, ...]
    noise: float                  # robust std of the paper's intensity (texture and sensor noise)
    lighting: float               # (max - min) / median of the fitted paper white over the sheet
    warnings: tuple[str, ...] = field(default=())

    def _mean(self, values: list[float], errs: list[float]) -> tuple[float, float]:
        n = len(values)
        mean = float(np.mean(values))
        err = math.sqrt(sum(e * e for e in errs)) / n
        if n > 1:
            err = max(err, float(np.std(values, ddof=1)) / math.sqrt(n))
        return mean, err

    @property
    def sigma_mm(self) -> tuple[float, float]:
        """Mean over the bursts and its standard error (mm)."""
        return self._mean([b.fit.sigma for b in self.bursts], [b.fit.sigma_err for b in self.bursts])

    @property
    def peak_rate_per_s(self) -> tuple[float, float]:
        t = self.entry.duration_s
        return self._mean([b.fit.peak / t for b in self.bursts], [b.fit.peak_err / t for b in self.bursts])

    @property
    def ellipticity(self) -> tuple[float, float]:
        return self._mean([b.ellipticity for b in self.bursts], [b.ellipticity_err for b in self.bursts])

    @property
    def axis_angle_deg(self) -> float:
        z = np.mean([np.exp(2j * math.radians(b.axis_angle_deg)) for b in self.bursts])
        return math.degrees(np.angle(z) / 2.0) % 180.0

    @property
    def truncation_suggested(self) -> float:
        return majority([b.truncation_suggested for b in self.bursts])

    def as_dict(self) -> dict:
        s, se = self.sigma_mm
        p, pe = self.peak_rate_per_s
        e, ee = self.ellipticity
        return {
            "file": self.entry.file, "distance_mm": self.entry.distance_mm, "duration_s": self.entry.duration_s,
            "px_per_mm": self.entry.px_per_mm, "sigma_mm": s, "sigma_mm_err": se, "peak_rate_per_s": p,
            "peak_rate_per_s_err": pe, "ellipticity": e, "ellipticity_err": ee,
            "axis_angle_deg": self.axis_angle_deg, "truncation_suggested": self.truncation_suggested,
            "noise": self.noise, "lighting_variation": self.lighting,
            "bursts": [{
                "centre_mm": list(b.centre_mm), "sigma_mm": b.fit.sigma, "sigma_mm_err": b.fit.sigma_err,
                "peak_intensity": b.fit.peak, "peak_intensity_err": b.fit.peak_err,
                "peak_rate_per_s": b.fit.peak / self.entry.duration_s, "background": b.fit.background,
                "fit_rms": b.fit.rms, "sigma_major_mm": b.sigma_major_mm, "sigma_minor_mm": b.sigma_minor_mm,
                "ellipticity": b.ellipticity, "ellipticity_err": b.ellipticity_err,
                "axis_angle_deg": b.axis_angle_deg, "edge_mm": b.edge_mm, "edge_sigmas": b.edge_sigmas,
                "truncation_suggested": b.truncation_suggested, "outlier_spots": b.spots,
            } for b in self.bursts],
        }


def load_scan(entry: ScanEntry) -> np.ndarray:
    """The scan as gray in [0, 1] (fraction of full scale), row 0 = top; errors name the file."""
    return load_gray(entry.path)


def _paper_white(lin: np.ndarray, step: int, paint: np.ndarray | None = None) -> tuple[np.ndarray, float]:
    """A quadratic fitted to the paper (iteratively leaving out what is darker): (field, residual std).

    ``paint`` (bool, the sheet's shape) marks what is known not to be paper: it is left out from the start.
    """
    h, w = lin.shape
    rows, cols = np.mgrid[0:h:step, 0:w:step]
    y, x = rows.ravel() / h - 0.5, cols.ravel() / w - 0.5
    basis = np.stack([np.ones_like(x), x, y, x * x, x * y, y * y], axis=1)
    v = lin[::step, ::step].ravel()
    paper = np.ones(v.size, bool) if paint is None else ~paint[::step, ::step].ravel()
    keep = paper.copy()
    scale = robust_std(v)
    for _ in range(6):
        coef, *_ = np.linalg.lstsq(basis[keep], v[keep], rcond=None)
        resid = v - basis @ coef
        scale = max(robust_std(resid[keep]), 1e-6)
        keep = paper & (resid > -3.0 * scale)  # the paint is darker; never drop the bright side
        keep &= resid < 5.0 * scale
    ry, rx = np.mgrid[0:h, 0:w]
    y, x = ry / h - 0.5, rx / w - 0.5
    white = coef[0] + coef[1] * x + coef[2] * y + coef[3] * x * x + coef[4] * x * y + coef[5] * y * y
    return white, scale


def _paint_mask(shape: tuple[int, int], fits: list[BurstFit], regions: np.ndarray, reach_px: np.ndarray,
                ppm: float) -> np.ndarray:
    """Where there is paint: a disc around each fitted burst out to the radius its fit takes as paper
    (``max(edge + sigma, 3.5 sigma)``), and every other painted region grown by ``reach_px`` (per label)."""
    h, w = shape
    rows, cols = np.mgrid[0:h, 0:w]
    paint = np.zeros(shape, bool)
    for b in fits:
        cx, cy = b.centre_mm[0] * ppm - 0.5, h - b.centre_mm[1] * ppm - 0.5
        r = max(b.edge_mm + b.fit.sigma, 3.5 * b.fit.sigma) * ppm
        paint |= (cols - cx) ** 2 + (rows - cy) ** 2 <= r * r
    if regions.any():
        dist, (ir, ic) = ndimage.distance_transform_edt(regions == 0, return_indices=True)
        paint |= dist <= reach_px[regions[ir, ic]]
    return paint


def _two_maxima(smooth: np.ndarray, region: np.ndarray, min_px: float) -> bool:
    """Does ``region`` hold two maxima at least ``min_px`` apart with a clear dip between them?"""
    from skimage.feature import peak_local_max

    top = smooth[region].max()
    peaks = peak_local_max(np.where(region, smooth, 0.0), min_distance=max(2, int(min_px)),
                           threshold_abs=0.5 * top, exclude_border=False)
    for i in range(len(peaks)):
        for j in range(i + 1, len(peaks)):
            a, b = peaks[i], peaks[j]
            n = int(np.hypot(*(a - b))) + 2
            line = ndimage.map_coordinates(smooth, np.linspace(a, b, n).T, order=1)
            if line.min() < 0.85 * min(smooth[tuple(a)], smooth[tuple(b)]):
                return True
    return False


def _profiles(intensity: np.ndarray, cy: float, cx: float, reach_px: float,
              n_axes: int) -> tuple[np.ndarray, np.ndarray]:
    """rho(r, gamma): (n_axes, n) samples at signed radii r (px, both half-axes), nan off-sheet or masked."""
    r = np.arange(-math.floor(reach_px / STEP_PX), math.floor(reach_px / STEP_PX) + 1) * STEP_PX
    g = np.arange(n_axes) * math.pi / n_axes
    rows = cy - np.sin(g)[:, None] * r[None, :]  # +Y up on the sheet: a row lower is a y higher
    cols = cx + np.cos(g)[:, None] * r[None, :]
    rho = ndimage.map_coordinates(intensity, [rows.ravel(), cols.ravel()], order=1, cval=np.nan,
                                  mode="constant").reshape(rows.shape)
    return r, rho


def _mean_profile(r: np.ndarray, rho: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per |r|: the mean over both half-axes of every gamma, outliers (> 4 robust std) left out."""
    n_half = (len(r) - 1) // 2
    radii = r[n_half:]
    mean = np.full(len(radii), np.nan)
    err = np.full(len(radii), np.nan)
    for k in range(len(radii)):
        v = np.concatenate([rho[:, n_half + k], rho[:, n_half - k]]) if k else rho[:, n_half]
        v = v[np.isfinite(v)]
        if v.size < 4:
            continue
        s = robust_std(v)
        v = v[np.abs(v - np.median(v)) <= 4.0 * s + 1e-12]
        mean[k] = v.mean()
        err[k] = 1.0 / math.sqrt(v.size)
    # one scatter for all radii (the paper's noise), not each bin's own noisy estimate, which would weigh
    # the few samples near the centre too much
    spread = [robust_std(np.concatenate([rho[:, n_half + k], rho[:, n_half - k]]) - mean[k])
              for k in range(len(radii)) if np.isfinite(mean[k])]
    return radii, mean, err * max(float(np.median(spread)) if spread else 0.0, 1e-6)


def _edge(radii: np.ndarray, mean: np.ndarray, fit: GaussFit, floor: float, base: float) -> float:
    """First radius beyond sigma where the profile (3-point mean, above ``base``) is below ``floor``."""
    ok = np.isfinite(mean)  # a radius whose samples were all masked says nothing: skip it
    r = radii[ok]
    above = np.convolve(mean[ok] - base, np.ones(3) / 3.0, mode="same")
    beyond = np.flatnonzero((r > fit.sigma) & (above < floor))
    return float(r[beyond[0]]) if beyond.size else float(radii[-1])


def _fit_profile(radii: np.ndarray, mean: np.ndarray, err: np.ndarray, sigma0: float, noise_floor: float,
                 blur: float) -> tuple[GaussFit, float] | None:
    centre = mean[radii <= sigma0]  # a spot may hide the very centre: the fit extrapolates over it
    if not np.isfinite(centre).any():
        return None
    fit = fit_gaussian(radii, mean, err, float(np.nanmax(centre)), sigma0)
    if fit is None:
        return None
    edge = float(radii[-1])
    for _ in range(3):
        far = radii >= max(3.5 * fit.sigma, 1.5 * fit.sigma + 2.0)
        # the paper's level far out, measured, not the fit's background (which a hard edge can bend)
        if np.count_nonzero(np.isfinite(mean[far])) >= 5:
            scatter, base = 3.0 * float(np.nanstd(mean[far])), float(np.nanmedian(mean[far]))
        else:
            scatter, base = noise_floor, fit.background
        edge = _edge(radii, mean, fit, max(scatter, noise_floor, 0.01 * fit.peak), base)
        # a hard edge is smeared over ``blur`` (pixel, sampling): fit inside it, not across it
        use = (radii <= max(edge - blur, 1.5 * fit.sigma)) | (radii >= max(edge + fit.sigma, 3.5 * fit.sigma))
        again = fit_gaussian(radii[use], mean[use], err[use], fit.peak, fit.sigma)
        if again is None:
            break
        fit = again
    return fit, edge


def _ellipse(gammas: np.ndarray, sig: np.ndarray, sig_err: np.ndarray) -> tuple[float, float, float, float, float]:
    """sigma(gamma) -> (major, minor, ellipticity, its uncertainty, major-axis angle in degrees)."""
    ok = np.isfinite(sig) & np.isfinite(sig_err) & (sig > 0)
    if ok.sum() < 6:
        return math.nan, math.nan, math.nan, math.nan, math.nan
    g, y = gammas[ok], 1.0 / sig[ok] ** 2
    wgt = sig[ok] ** 3 / (2.0 * np.maximum(sig_err[ok], 1e-9))  # 1 / uncertainty of 1/sigma^2
    design = np.stack([np.ones_like(g), np.cos(2 * g), np.sin(2 * g)], axis=1)
    coef, *_ = np.linalg.lstsq(design * wgt[:, None], y * wgt, rcond=None)
    resid = (y - design @ coef) * wgt
    dof = max(1, len(y) - 3)
    cov = np.linalg.pinv((design * wgt[:, None]).T @ (design * wgt[:, None])) * float(resid @ resid) / dof

    def shape(c: np.ndarray) -> tuple[float, float, float]:
        a0, amp = c[0], math.hypot(c[1], c[2])
        inv_major, inv_minor = max(a0 - amp, 1e-12), a0 + amp
        return 1.0 / math.sqrt(inv_major), 1.0 / math.sqrt(inv_minor), 1.0 - math.sqrt(inv_major / inv_minor)

    major, minor, ell = shape(coef)
    jac = np.array([(shape(coef + h)[2] - ell) / 1e-7 for h in np.eye(3) * 1e-7])
    ell_err = math.sqrt(max(float(jac @ cov @ jac), 0.0))
    angle = math.degrees(0.5 * math.atan2(-coef[2], -coef[1])) % 180.0
    return major, minor, ell, ell_err, angle


def _fit_burst(intensity: np.ndarray, region: np.ndarray, others: np.ndarray, spots: np.ndarray,
               sigma0_px: float, noise: float, ppm: float) -> BurstFit | None:
    rows, cols = np.nonzero(region)
    wgt = np.clip(intensity[rows, cols], 0, None)
    cy, cx = float((wgt * rows).sum() / wgt.sum()), float((wgt * cols).sum() / wgt.sum())
    masked = np.where(others | spots, np.nan, intensity)
    cy, cx = barycentre(masked, cy, cx, 2.0 * sigma0_px)
    reach = 5.0 * sigma0_px + 3.0
    # enough axes that around 2.5 sigma their samples are about a pixel apart: every pixel counts
    per_sector = max(1, math.ceil(math.pi * 2.5 * sigma0_px / N_AXES))
    r, rho = _profiles(masked, cy, cx, reach, N_AXES * per_sector)
    radii, mean, err = _mean_profile(r, rho)
    found = _fit_profile(radii / ppm, mean, err, sigma0_px / ppm, 3.0 * noise / math.sqrt(2 * N_AXES), 2.0 / ppm)
    if found is None:
        return None
    fit, edge = found
    blur = 2.0 / ppm
    # sigma along each of N_AXES sectors (the mean of its axes): peak free, background held at the mean profile's
    with np.errstate(all="ignore"), warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        sectors = np.nanmean(rho.reshape(N_AXES, per_sector, -1), axis=1)
    r_mm = r / ppm
    inside = np.abs(r_mm) <= max(edge - blur, 1.5 * fit.sigma)
    axis_sig, axis_err = np.full(N_AXES, np.nan), np.full(N_AXES, np.nan)
    for j in range(N_AXES):
        f = fit_gaussian(r_mm[inside], sectors[j, inside], None, fit.peak, fit.sigma, background=fit.background)
        if f is not None and 0.2 * fit.sigma < f.sigma < 5.0 * fit.sigma:
            axis_sig[j], axis_err[j] = f.sigma, f.sigma_err
    gammas = np.arange(N_AXES) * math.pi / N_AXES
    major, minor, ell, ell_err, angle = _ellipse(gammas, axis_sig, axis_err)
    h = intensity.shape[0]
    near = (np.hypot(*np.mgrid[0:h, 0:intensity.shape[1]] - np.array([cy, cx])[:, None, None]) <= edge * ppm)
    n_spots = int(ndimage.label(spots & near)[1])
    return BurstFit(((cx + 0.5) / ppm, (h - cy - 0.5) / ppm), fit, radii / ppm, mean, err,
                    np.degrees(gammas), axis_sig, major, minor, ell, ell_err, angle, edge, n_spots)


def _lighting_warning(where: str, lighting: float, given: bool) -> list[str]:
    if lighting <= 0.05:
        return []
    varies = f"{where}: uneven lighting: the paper's white varies {100 * lighting:.0f} % across the sheet"
    if given:
        return [varies + " and paper_white is given, so it is not flattened; remove paper_white to flatten it"]
    return [varies + "; flattened with a quadratic fit to the paper"]


@dataclass(frozen=True)
class _Candidate:
    """A painted region to fit: its mask, the other bursts' (masked while fitting), a first sigma (px)."""

    region: np.ndarray
    others: np.ndarray
    sigma0_px: float
    at: str


def _fit_all(intensity: np.ndarray, candidates: list[_Candidate], spots: np.ndarray, noise: float, ppm: float,
             where: str) -> tuple[list[BurstFit], list[str]]:
    fits, warn = [], []
    for c in candidates:
        fit = _fit_burst(intensity, c.region, c.others, spots, c.sigma0_px, noise, ppm)
        if fit is None:
            warn.append(f"{where}: {c.at}: the Gaussian fit did not converge; skipped")
        else:
            fits.append(fit)
    return fits, warn


def analyse_scan(gray: np.ndarray, entry: ScanEntry) -> ScanResult:
    """Fit every burst on one scanned sheet. ``gray``: (rows, cols) in [0, 1], row 0 = top.

    Raises :class:`InputError` for a blank sheet, a saturated burst, or a sheet with no usable burst;
    warns (in the result) about uneven lighting, noisy paper, outlier spots, and skipped bursts.
    """
    where = f"scan '{entry.file}'"
    ppm = entry.px_per_mm
    warn: list[str] = []
    lin = entry.tone.linear(gray)
    h, w = lin.shape
    step = max(1, round(min(h, w) / 200))
    field_white, lin_noise = _paper_white(lin, step)
    median_white = float(np.median(field_white))
    if median_white <= 0.02:
        raise InputError(f"{where}: no paper white to measure against (the sheet is black)")
    white: np.ndarray | float = field_white
    if entry.paper_white is not None:
        white = float(entry.tone.linear(np.array(entry.paper_white)))
    intensity = 1.0 - lin / white
    noise = lin_noise / median_white
    window = max(7, round(6.0 * ppm) | 1)  # twice the largest spot (3 mm) that a median sees through
    spots = find_spots(intensity, noise, window)
    clean = np.where(spots, local_median(intensity, window), intensity)
    smooth = ndimage.gaussian_filter(clean, max(1.0, 0.5 * ppm))
    smooth_noise = robust_std(smooth - local_median(smooth, window)) or noise
    top = float(smooth.max())
    if top < max(8.0 * smooth_noise, 0.02):
        raise InputError(f"{where}: no burst found: the darkest spot is only {top:.3f} above the paper "
                         f"(noise {noise:.3f}); is the sheet blank?")
    threshold = 0.15 * top
    labels, n_labels = ndimage.label(smooth > threshold)
    min_area = max(20.0, math.pi * (2.0 * ppm) ** 2)
    objects = ndimage.find_objects(labels)
    index = np.arange(1, n_labels + 1)
    areas = ndimage.sum_labels(np.ones_like(labels), labels, index)
    peaks = ndimage.maximum(smooth, labels, index)
    # a first sigma per region: its area at 15 % of the top, for a Gaussian of its peak
    sigma0s = np.sqrt(areas / math.pi) / np.sqrt(2.0 * np.log(np.maximum(peaks / threshold, 1.5)))
    regions = [(k + 1, sl) for k, sl in enumerate(objects) if areas[k] >= min_area]
    if not regions:
        raise InputError(f"{where}: no burst found (only specks darker than the paper)")
    all_bursts = np.isin(labels, [k for k, _ in regions])
    candidates: list[_Candidate] = []
    for k, sl in regions:
        region = labels == k
        area, peak_here, sigma0 = areas[k - 1], float(peaks[k - 1]), float(sigma0s[k - 1])
        y0, x0 = sl[0].start, sl[1].start
        at = f"burst at ({(x0 + sl[1].stop) / 2 / ppm:.0f}, {(h - (y0 + sl[0].stop) / 2) / ppm:.0f}) mm"
        if y0 == 0 or x0 == 0 or sl[0].stop == h or sl[1].stop == w:
            warn.append(f"{where}: {at} touches the sheet's edge; skipped")
            continue
        if _two_maxima(smooth, region, 0.6 * sigma0):
            warn.append(f"{where}: {at}: two bursts touch (two maxima in one painted area); skipped: "
                        "spray them farther apart")
            continue
        core = region & (smooth > 0.5 * peak_here)
        clipped = np.count_nonzero(core & ((gray <= 2.0 / 255.0) | (intensity >= 0.97)))
        if clipped > max(3, 0.002 * area):
            raise InputError(f"{where}: {at} is saturated (the deposit is no longer linear in time: {clipped} px "
                             "black or at intensity >= 0.97); spray a shorter duration_s")
        others = ndimage.binary_dilation(all_bursts & ~region, iterations=max(1, round(sigma0)))
        candidates.append(_Candidate(region, others, sigma0, at))
    fits, failed = _fit_all(intensity, candidates, spots, noise, ppm, where)
    if entry.paper_white is None and fits:
        # Again with the paper white fitted to the paper alone. The first fit left out only what lay 3 residual
        # sigmas below it, so it took in the bursts' faint tails, and where the bursts fill much of the sheet
        # the quadratic sagged under them: sigma came out up to 6 % low on sheets only +-3 sigma wide.
        reach = np.concatenate([[0.0], 1.5 * sigma0s + 2.0])  # a region at 15 % grown to about 3.5 sigma
        paint = _paint_mask(lin.shape, fits, labels, reach, ppm)
        if np.count_nonzero(~paint[::step, ::step]) >= 60:
            field_white, lin_noise = _paper_white(lin, step, paint)
            median_white = float(np.median(field_white))
            white = field_white
            intensity = 1.0 - lin / white
            noise = lin_noise / median_white
            fits, failed = _fit_all(intensity, candidates, spots, noise, ppm, where)
        else:
            warn.append(f"{where}: hardly any bare paper around the bursts to measure its white against; the "
                        "fits may be biased: leave at least 1.5 sigma of paper around each burst's paint")
    warn += failed
    lighting = float((field_white.max() - field_white.min()) / median_white)
    warn[:0] = _lighting_warning(where, lighting, entry.paper_white is not None)
    if not fits:
        raise InputError(f"{where}: no usable burst: " + "; ".join(m.split(": ", 1)[1] for m in warn[-3:]))
    n_spots = sum(b.spots for b in fits)
    if n_spots:
        warn.append(f"{where}: masked {n_spots} outlier spot(s) (non-adhesion or dirt) before fitting")
    peak = float(np.mean([b.fit.peak for b in fits]))
    if noise > 0.05 * peak:
        warn.append(f"{where}: noisy paper (texture or scanner noise): the background scatters by {noise:.3f}, "
                    f"{100 * noise / peak:.0f} % of the bursts' peak; the fits are less certain")
    return ScanResult(entry, tuple(fits), noise, lighting, tuple(warn))
