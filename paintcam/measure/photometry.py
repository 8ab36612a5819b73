"""Grey levels to paint intensity: a photo of the wall, warped into the canvas frame, made a measured canvas.

**In.** The photo's values warped into the canvas frame (float32, 0-255, BGR (h, w, 3) or gray (h, w); row 0
at the bottom; NaN outside the photo) on a grid whose pixel ``[0, 0]`` has its lower-left corner at
``origin_mm`` and ``px_per_mm`` pixels per mm; a mask of the pixels known to be bare wall
(:func:`unpainted_mask`: the margin between the picture and the markers, minus the markers and the wedge);
optionally the same shot of the bare wall (the flat-field reference), warped the same way; the layout and the
calibrated stroke the wedge was sprayed with.

**Out.** Intensity (float32 in [0, 1], 0 bare, 1 saturated; NaN kept) on the same grid, and the
:class:`Photometry` details: the flat field, the wedge's fit (the saturated reflectance, the gun's real dose
and width), the clipping.

The chain and its assumptions:

1. :func:`linearise`: the camera encodes with the **sRGB transfer function** (or a tone table the user
   measured), and luminance is Rec. 709 luma of the linear channels. A phone's "vivid" tone curve, HDR or
   local contrast breaks this: use a camera's plain JPEG or a raw developed linearly.
2. :func:`flat_field`: the bare wall's luminance (light times lens falloff times the wall's white) is
   **smooth**: a degree-4 polynomial in log luminance, fitted robustly (Tukey biweight) to the bare margin
   ring, holds over the picture. Or, better, a photo of the bare wall from the same pose under the same light
   (:func:`flat_field_from_bare`), rescaled to this photo's exposure on the ring.
3. :func:`to_intensity`: **linear coverage**: ``rho = lum / bare`` (the reflectance relative to the bare
   wall) and ``I = (1 - rho) / (1 - rho_sat)``. Paint over a bare-wall fraction ``I`` of the surface with
   reflectance ``rho_sat`` gives exactly this; real films only roughly, and the wedge tests it.
4. :func:`fit_wedge`: the wedge was sprayed by **the same real gun** as the picture, after the same
   calibration, so its bursts say how the gun really is. Its saturating steps (2.5 and 4 times the dose that
   saturates) read ``rho_sat``, the "1" of the intensity scale: if they do not read alike, they did not
   saturate (a gun weaker than about half its calibration) and the photo cannot be measured. Its
   other steps, each fitted with a Gaussian (centre, width, height), give the gun's real dose factor (the
   measured over the calibrated centre intensity, least squares through the origin), its sigma factor and
   its offset; their residuals against the line test the linear coverage model.

The markers' paper and the wedge are not bare wall; nor is the spray that a stroke throws beyond the
picture's edge (give :func:`unpainted_mask` a clearance of the largest stroke's reach if the plan paints to
the edge).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import cv2
import numpy as np
from scipy.optimize import least_squares

from ..base import InputError
from ..plan import Stroke
from .layout import Layout

__all__ = ["LUMA_BGR", "Photometry", "WedgeFit", "crop_to_picture", "fit_wedge", "flat_field", "flat_field_from_bare",
           "linearise", "measure_intensity", "srgb_decode", "srgb_encode", "to_intensity", "unpainted_mask"]

LUMA_BGR = (0.0722, 0.7152, 0.2126)   # Rec. 709 luma weights, in OpenCV's channel order
CLIP_LEVEL = 254.5                     # a warped value at or above this was 255 in the photo
MAX_CLIPPED = 0.01                     # more of the bare wall clipped than this: over-exposed
MIN_BARE_LEVEL = 25.0                  # the bare wall darker than this (of 255): under-exposed
SATURATION_SPREAD = 0.03               # the saturating steps' reflectances differ by more: not saturated
MAX_RHO_SAT = 0.6                      # saturated paint reflecting more than this of the bare wall: no paint


def srgb_encode(linear: np.ndarray) -> np.ndarray:
    """Linear [0, 1] -> sRGB-encoded [0, 1] (IEC 61966-2-1)."""
    x = np.clip(np.asarray(linear, dtype=np.float64), 0.0, 1.0)
    return np.where(x <= 0.0031308, 12.92 * x, 1.055 * np.power(x, 1.0 / 2.4) - 0.055)


def srgb_decode(encoded: np.ndarray) -> np.ndarray:
    """sRGB-encoded [0, 1] -> linear [0, 1] (IEC 61966-2-1); NaN stays NaN."""
    v = np.asarray(encoded, dtype=np.float64)
    return np.where(v <= 0.04045, v / 12.92, np.power((np.maximum(v, 0.0) + 0.055) / 1.055, 2.4))


def linearise(values: np.ndarray, curve: str | tuple[np.ndarray, np.ndarray] = "srgb") -> np.ndarray:
    """Photo values (0-255; (h, w) gray, (h, w, 1) or (h, w, 3) BGR) -> linear luminance (float32, 1 = 255 white).

    ``curve``: ``"srgb"`` (the sRGB transfer function, per channel), ``"linear"`` (values / 255), or a tone
    table ``(codes, linear)``: increasing codes 0-255 and the linear value of each (interpolated). The
    channels are then combined as Rec. 709 luma. NaN stays NaN.
    """
    v = np.asarray(values, dtype=np.float64)
    if not (v.ndim == 2 or (v.ndim == 3 and v.shape[2] in (1, 3))):
        raise InputError(f"photometry: the photo's values must be (h, w) gray or (h, w, 3) BGR, got {v.shape}")
    if isinstance(curve, str):
        if curve == "srgb":
            lin = srgb_decode(v / 255.0)
        elif curve == "linear":
            lin = v / 255.0
        else:
            raise InputError(f"photometry: unknown tone curve '{curve}'; known: srgb, linear, or a (codes, linear) "
                             "table")
    else:
        codes, linear = (np.asarray(a, dtype=np.float64).ravel() for a in curve)
        if len(codes) < 2 or len(codes) != len(linear) or np.any(np.diff(codes) <= 0) or np.any(np.diff(linear) < 0):
            raise InputError("photometry: the tone table must be two arrays of the same length (at least 2): "
                             "increasing codes and non-decreasing linear values")
        lin = np.where(np.isfinite(v), np.interp(np.nan_to_num(v), codes, linear), np.nan)
    if lin.ndim == 3:
        lin = lin[..., 0] if lin.shape[2] == 1 else lin @ np.asarray(LUMA_BGR)
    return lin.astype(np.float32)


def _legendre(t: np.ndarray, degree: int) -> np.ndarray:
    """Legendre polynomials 0..degree at ``t`` (n,) -> (n, degree + 1): a well-conditioned basis on [-1, 1]."""
    out = np.empty((len(t), degree + 1))
    out[:, 0] = 1.0
    if degree >= 1:
        out[:, 1] = t
    for n in range(1, degree):
        out[:, n + 1] = ((2 * n + 1) * t * out[:, n] - n * out[:, n - 1]) / (n + 1)
    return out


def flat_field(lum: np.ndarray, unpainted: np.ndarray, degree: int = 4) -> np.ndarray:
    """The bare wall's luminance everywhere on ``lum``'s grid: a 2-D polynomial of total degree ``degree`` in
    log luminance, fitted to the ``unpainted`` pixels robustly (iteratively reweighted, Tukey's biweight, so
    that a stray spot or a shadow does not bend it). float32, same shape as ``lum``."""
    lum = np.asarray(lum, dtype=np.float64)
    mask = np.asarray(unpainted, dtype=bool)
    if lum.ndim != 2 or mask.shape != lum.shape:
        raise InputError(f"flat field: the luminance {lum.shape} and the unpainted mask {mask.shape} must be one "
                         "2-D grid")
    if not (isinstance(degree, int) and 0 <= degree <= 8):
        raise InputError(f"flat field: degree must be an integer within 0-8, got {degree!r}")
    with np.errstate(invalid="ignore"):
        mask = mask & np.isfinite(lum) & (lum > 1e-4)
    terms = [(a, b) for a in range(degree + 1) for b in range(degree + 1 - a)]
    h, w = lum.shape
    rows, cols = np.nonzero(mask)
    if len(rows) < 10 * len(terms):
        raise InputError(f"flat field: only {len(rows)} bare-wall pixels in the photo, too few for a degree-{degree} "
                         "fit: the photo must show the margin around the picture (or give a bare-wall photo)")
    if len(rows) > 60000:                       # a regular subsample is plenty for a smooth surface
        keep = np.linspace(0, len(rows) - 1, 60000).astype(np.int64)
        rows, cols = rows[keep], cols[keep]
    tx, ty = 2.0 * (cols + 0.5) / w - 1.0, 2.0 * (rows + 0.5) / h - 1.0
    lx, ly = _legendre(tx, degree), _legendre(ty, degree)
    basis = np.stack([lx[:, a] * ly[:, b] for a, b in terms], axis=1)
    z = np.log(lum[rows, cols])
    wts = np.ones_like(z)
    coef = np.zeros(len(terms))
    for _ in range(10):
        sw = np.sqrt(wts)
        coef = np.linalg.lstsq(basis * sw[:, None], z * sw, rcond=None)[0]
        res = z - basis @ coef
        scale = max(1.4826 * float(np.median(np.abs(res - np.median(res)))), 1e-4)
        u = res / (4.685 * scale)
        new = np.where(np.abs(u) < 1.0, (1.0 - u * u) ** 2, 0.0)
        if np.allclose(new, wts, atol=1e-4):
            break
        wts = new
    gx = _legendre(2.0 * (np.arange(w) + 0.5) / w - 1.0, degree)
    gy = _legendre(2.0 * (np.arange(h) + 0.5) / h - 1.0, degree)
    c = np.zeros((degree + 1, degree + 1))
    for (a, b), k in zip(terms, coef):
        c[b, a] = k
    return np.exp(gy @ c @ gx.T).astype(np.float32)


def _nan_blur(a: np.ndarray, sigma_px: float) -> np.ndarray:
    """Gaussian smoothing that ignores NaN (normalised by the smoothed validity); NaN where ``a`` is NaN."""
    a = np.asarray(a, dtype=np.float32)
    ok = np.isfinite(a)
    if sigma_px <= 0:
        return a.copy()
    num = cv2.GaussianBlur(np.where(ok, a, 0.0).astype(np.float32), (0, 0), sigma_px)
    den = cv2.GaussianBlur(ok.astype(np.float32), (0, 0), sigma_px)
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(ok, num / den, np.nan).astype(np.float32)


def flat_field_from_bare(bare_lum: np.ndarray, smooth_px: float = 1.0, lum: np.ndarray | None = None,
                         unpainted: np.ndarray | None = None) -> np.ndarray:
    """The bare wall's luminance from a photo of the bare wall (same pose, same light), warped to the same grid
    and linearised: smoothed lightly (Gaussian of ``smooth_px``, NaN-aware) to lower its noise. With ``lum`` and
    ``unpainted``, rescaled to ``lum``'s exposure: by the median ratio over the bare ring (a camera's automatic
    exposure differs from shot to shot). float32; NaN outside the bare photo."""
    bare = _nan_blur(bare_lum, smooth_px)
    if lum is not None and unpainted is not None:
        lum = np.asarray(lum, dtype=np.float32)
        if lum.shape != bare.shape or np.shape(unpainted) != bare.shape:
            raise InputError(f"flat field: the bare photo {bare.shape}, the photo {lum.shape} and the mask "
                             f"{np.shape(unpainted)} must be on one grid")
        with np.errstate(invalid="ignore", divide="ignore"):
            ratio = lum / bare
        good = np.asarray(unpainted, bool) & np.isfinite(ratio) & (bare > 1e-4)
        if good.sum() < 100:
            raise InputError("flat field: the photo and the bare-wall photo share fewer than 100 bare-wall pixels")
        bare = bare * np.float32(np.median(ratio[good]))
    return bare


@dataclass(frozen=True)
class WedgeFit:
    """The step wedge, measured. Per step (the layout's order):

    - ``expected``: its centre intensity under the calibration (dwell x calibrated peak rate, capped at 1);
    - ``measured``: its centre intensity from the photo (the fitted Gaussian's height for the unsaturated
      steps, the mean over the centre for the saturating ones; capped at 1);
    - ``sigma_mm``: the fitted Gaussian's sigma (NaN for the saturating steps);
    - ``centre_mm``: the fitted burst centre (canvas mm);
    - ``residual``: measured minus ``min(1, dose_factor x calibrated)``: the linear model's misfit;
    - ``anchor``: True for the saturating steps (they set ``rho_sat``).

    ``rho_sat``: saturated paint's reflectance over the bare wall's (the "1" of the scale); ``dose_factor``:
    the real gun's centre intensity over the calibrated one (least squares through the origin over the
    unsaturated steps); ``sigma_factor``: its fitted sigma over the calibrated one (weighted mean);
    ``offset_mm``: the mean shift of the burst centres from their places; ``rms_residual``: the RMS of the
    unsaturated steps' residuals (intensity).
    """

    expected: tuple[float, ...]
    measured: tuple[float, ...]
    sigma_mm: tuple[float, ...]
    centre_mm: tuple[tuple[float, float], ...]
    residual: tuple[float, ...]
    anchor: tuple[bool, ...]
    rho_sat: float
    dose_factor: float
    sigma_factor: float
    offset_mm: tuple[float, float]
    rms_residual: float

    def as_dict(self) -> dict[str, Any]:
        return {"rho_sat": self.rho_sat, "dose_factor": self.dose_factor, "sigma_factor": self.sigma_factor,
                "offset_mm": list(self.offset_mm), "rms_residual": self.rms_residual,
                "steps": [{"expected": e, "measured": m, "sigma_mm": None if math.isnan(s) else s,
                           "centre_mm": list(c), "residual": r, "anchor": a}
                          for e, m, s, c, r, a in zip(self.expected, self.measured, self.sigma_mm, self.centre_mm,
                                                      self.residual, self.anchor)]}


def _window(ratio: np.ndarray, x0: float, y0: float, ppm: float, cx: float, cy: float, half_mm: float):
    """The grid around (cx, cy), ``half_mm`` each way: (values, x mm, y mm) 2-D arrays; NaN beyond the grid."""
    h, w = ratio.shape
    i0, i1 = math.floor((cx - half_mm - x0) * ppm), math.ceil((cx + half_mm - x0) * ppm)
    j0, j1 = math.floor((cy - half_mm - y0) * ppm), math.ceil((cy + half_mm - y0) * ppm)
    vals = np.full((j1 - j0, i1 - i0), np.nan)
    a0, a1, b0, b1 = max(i0, 0), min(i1, w), max(j0, 0), min(j1, h)
    if a0 < a1 and b0 < b1:
        vals[b0 - j0:b1 - j0, a0 - i0:a1 - i0] = ratio[b0:b1, a0:a1]
    xs = x0 + (np.arange(i0, i1) + 0.5) / ppm
    ys = y0 + (np.arange(j0, j1) + 0.5) / ppm
    xx, yy = np.meshgrid(xs, ys)
    return vals, xx, yy


def fit_wedge(ratio_strip: np.ndarray, strip_origin_mm: tuple[float, float], px_per_mm: float, layout: Layout,
              wedge_stroke: Stroke, blur_mm: float | None = None) -> WedgeFit:
    """Measure the step wedge from ``ratio_strip``: the photo's luminance over the flat field (``R / R_bare``)
    on a canvas-frame grid around the wedge (row 0 at the bottom; pixel ``[0, 0]``'s lower-left corner at
    ``strip_origin_mm``; ``px_per_mm``). ``wedge_stroke``: the calibrated stroke the wedge was sprayed with.

    Each step is located (the darkest spot within the stroke's radius + 4 mm of its place), normalised by the
    local bare level (the median over a ring just beyond the stroke's reach), then: the saturating steps give
    ``rho_sat`` (the mean over the centre), the others a Gaussian fit (height, centre, sigma) of
    ``(1 - rho) / (1 - rho_sat)`` within 1.5 calibrated sigmas of the centre, where the truncation does not
    reach. ``blur_mm``: the blur of the measurement (Gaussian sigma, mm) that the fit takes off; default the
    canvas pixel's box (``1 / (sqrt(12) px_per_mm)``: the photo averaged over each canvas pixel).
    """
    ratio = np.asarray(ratio_strip, dtype=np.float64)
    ppm = float(px_per_mm)
    if ratio.ndim != 2:
        raise InputError(f"wedge: the ratio strip must be a 2-D array, got shape {ratio.shape}")
    if not (math.isfinite(ppm) and ppm > 0):
        raise InputError(f"wedge: px_per_mm must be a positive number, got {px_per_mm}")
    if not layout.wedge:
        raise InputError("wedge: the layout has no wedge")
    x0, y0 = (float(v) for v in strip_origin_mm)
    s0, r0 = wedge_stroke.sigma_mm, wedge_stroke.radius_mm
    blur = 1.0 / (math.sqrt(12.0) * ppm) if blur_mm is None else float(blur_mm)
    search = r0 + 4.0
    ring_in = 1.3 * r0 + 1.0 / ppm
    ring_out = ring_in + max(3.0, r0)
    uncapped = [st.dwell_s * wedge_stroke.peak_rate_per_s for st in layout.wedge]
    anchor = [e >= 2.0 for e in uncapped]
    if not any(anchor):
        raise InputError("wedge: the layout has no saturating step (twice the calibrated saturating dose or more): "
                         "nothing anchors I = 1")
    located, local = [], []
    for k, st in enumerate(layout.wedge):
        vals, xx, yy = _window(ratio, x0, y0, ppm, st.x_mm, st.y_mm, search + ring_out)
        rr = (xx - st.x_mm) ** 2 + (yy - st.y_mm) ** 2
        if not np.all(np.isfinite(vals[rr <= search**2])):
            raise InputError(f"wedge: step {k + 1} (at {st.x_mm:.1f}, {st.y_mm:.1f} mm) is not wholly in the photo's "
                             "strip: the photo must show the whole wedge")
        dark = cv2.GaussianBlur(np.nan_to_num(1.0 - vals).astype(np.float32), (0, 0), max(0.5, s0 * ppm))
        j, i = np.unravel_index(np.argmax(np.where(rr <= search**2, dark, -np.inf)), dark.shape)
        cx, cy = float(xx[j, i]), float(yy[j, i])
        bare = 1.0
        for _ in range(3):                      # the darkness's centroid about the peak, above the local bare
            rr = (xx - cx) ** 2 + (yy - cy) ** 2
            ring = (rr >= ring_in**2) & (rr <= ring_out**2) & np.isfinite(vals)
            if ring.sum() < 8:
                raise InputError(f"wedge: step {k + 1} (at {st.x_mm:.1f}, {st.y_mm:.1f} mm): too little bare wall "
                                 "around it in the photo's strip")
            bare = float(np.median(vals[ring]))
            core = rr <= (1.2 * s0) ** 2
            wt = np.maximum(1.0 - vals[core] / bare, 0.0)
            if not np.all(np.isfinite(wt)) or wt.sum() <= 0:
                break
            cx, cy = float(np.sum(wt * xx[core]) / wt.sum()), float(np.sum(wt * yy[core]) / wt.sum())
        rr = (xx - cx) ** 2 + (yy - cy) ** 2
        if not np.all(np.isfinite(vals[rr <= (1.3 * r0) ** 2])):
            raise InputError(f"wedge: step {k + 1} (at {st.x_mm:.1f}, {st.y_mm:.1f} mm) is not wholly in the photo's "
                             "strip: the photo must show the whole wedge")
        located.append((cx, cy))
        local.append((vals / bare, xx, yy))

    centre_r = max(0.6 * s0, 0.75 / ppm)
    rhos = {}
    for k in (k for k in range(len(uncapped)) if anchor[k]):
        vals, xx, yy = local[k]
        cx, cy = located[k]
        rhos[k] = float(np.mean(vals[(xx - cx) ** 2 + (yy - cy) ** 2 <= centre_r**2]))
    darkest = min(rhos.values())     # a step short of saturation reads lighter; the saturated ones read alike
    rho_sat = float(np.mean([v for v in rhos.values() if v <= darkest + 0.01]))
    names = ", ".join(f"{k + 1}: {v:.3f}" for k, v in rhos.items())
    if rho_sat > MAX_RHO_SAT:
        raise InputError(f"wedge: the saturating steps read {names} of the bare wall's reflectance: no saturated "
                         "paint there (was the wedge sprayed, and is the strip at its place?)")
    if max(rhos.values()) - min(rhos.values()) > SATURATION_SPREAD:
        raise InputError(f"wedge: the saturating steps are not saturated (their reflectances over the bare wall, "
                         f"step {names}, should be equal): the gun lays less than about half its calibrated dose "
                         "(or the paint does not saturate): calibrate the gun again")

    measured, sigmas, centres, amps = [], [], [], {}
    for k, e in enumerate(uncapped):
        vals, xx, yy = local[k]
        cx, cy = located[k]
        if anchor[k]:
            measured.append(min(1.0, (1.0 - rhos[k]) / (1.0 - rho_sat)))
            sigmas.append(float("nan"))
            centres.append((cx, cy))
            continue
        inten = (1.0 - vals) / (1.0 - rho_sat)
        fit_r = max(1.5 * s0, 2.0 / ppm)
        sel = (xx - cx) ** 2 + (yy - cy) ** 2 <= fit_r**2
        iv, ix, iy = inten[sel], xx[sel], yy[sel]

        def model(p, ix=ix, iy=iy):
            a, mx, my, s = p
            var = s * s + blur * blur
            return np.minimum(1.0, a * s * s / var * np.exp(-((ix - mx) ** 2 + (iy - my) ** 2) / (2.0 * var)))

        a0 = max(float(np.mean(iv[(ix - cx) ** 2 + (iy - cy) ** 2 <= max(0.5 * s0, 0.75 / ppm) ** 2])), 0.01)
        p0 = np.array([a0, cx, cy, s0])
        lo = np.array([0.0, cx - s0, cy - s0, 0.3 * s0])
        hi = np.array([50.0, cx + s0, cy + s0, 3.0 * s0])
        sol = least_squares(lambda p: model(p) - iv, np.clip(p0, lo + 1e-9, hi - 1e-9), bounds=(lo, hi),
                            x_scale=np.array([max(a0, 0.05), s0, s0, s0]))
        a, mx, my, s = (float(v) for v in sol.x)
        amps[k] = a
        measured.append(min(1.0, a))
        sigmas.append(s)
        centres.append((mx, my))

    lin = [k for k in amps if uncapped[k] < 1.0]
    if not lin:
        raise InputError("wedge: the layout has no unsaturated step (below the calibrated saturating dose): "
                         "nothing measures the gun's dose")
    e = np.array([uncapped[k] for k in lin])
    m = np.array([amps[k] for k in lin])
    dose = float(e @ m / (e @ e))
    wts = m * m
    sigma_factor = float(np.sum(wts * np.array([sigmas[k] for k in lin])) / np.sum(wts) / s0)
    residual = tuple(float(measured[k] - min(1.0, dose * uncapped[k])) for k in range(len(uncapped)))
    rms = float(np.sqrt(np.mean([residual[k] ** 2 for k in lin])))
    off = np.mean([np.subtract(centres[k], (st.x_mm, st.y_mm)) for k, st in enumerate(layout.wedge)], axis=0)
    return WedgeFit(expected=tuple(min(1.0, v) for v in uncapped), measured=tuple(float(v) for v in measured),
                    sigma_mm=tuple(float(v) for v in sigmas), centre_mm=tuple((float(a), float(b)) for a, b in centres),
                    residual=residual, anchor=tuple(anchor), rho_sat=rho_sat, dose_factor=dose,
                    sigma_factor=sigma_factor, offset_mm=(float(off[0]), float(off[1])), rms_residual=rms)


def to_intensity(lum: np.ndarray, bare: np.ndarray, fit: WedgeFit | float) -> np.ndarray:
    """Intensity under the linear coverage model: ``I = (1 - lum / bare) / (1 - rho_sat)``, clipped to [0, 1];
    float32, NaN kept. ``fit``: a :class:`WedgeFit` or ``rho_sat`` itself."""
    rho_sat = fit.rho_sat if isinstance(fit, WedgeFit) else float(fit)
    if not 0.0 <= rho_sat < 1.0:
        raise InputError(f"photometry: rho_sat must be within [0, 1), got {rho_sat}")
    with np.errstate(invalid="ignore", divide="ignore"):
        rho = np.asarray(lum, dtype=np.float32) / np.asarray(bare, dtype=np.float32)
        return np.clip((1.0 - rho) / np.float32(1.0 - rho_sat), 0.0, 1.0).astype(np.float32)


def _grid_mm(shape: tuple[int, int], origin_mm: tuple[float, float], ppm: float) -> tuple[np.ndarray, np.ndarray]:
    h, w = shape
    return origin_mm[0] + (np.arange(w) + 0.5) / ppm, origin_mm[1] + (np.arange(h) + 0.5) / ppm


def unpainted_mask(layout: Layout, shape: tuple[int, int], origin_mm: tuple[float, float], px_per_mm: float,
                   clearance_mm: float = 3.0) -> np.ndarray:
    """The pixels of a canvas-frame grid (``shape`` (h, w), row 0 at the bottom, pixel ``[0, 0]``'s lower-left
    corner at ``origin_mm``) that are bare wall: outside the picture, the markers' paper (the black square and
    its quiet zone) and the wedge's bursts (their reach, widened by 30 % and the 3 mm a gun may be off), each by
    ``clearance_mm`` more (default 3 mm: a gun's offset; more if the plan's strokes reach beyond the picture)."""
    xs, ys = _grid_mm(shape, origin_mm, float(px_per_mm))
    xx, yy = np.meshgrid(xs, ys)
    c = float(clearance_mm)
    out = ~((xx > -c) & (xx < layout.width_mm + c) & (yy > -c) & (yy < layout.height_mm + c))
    name = layout.dictionary
    modules = (cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, name)).markerSize + 2
               if hasattr(cv2.aruco, name) else 6)
    for m in layout.markers:
        half = m.size_mm / 2 + m.size_mm / modules + c
        out &= ~((np.abs(xx - m.x_mm) < half) & (np.abs(yy - m.y_mm) < half))
    reach = 1.3 * layout.wedge_diameter_mm / 2 + 3.0 + c
    for st in layout.wedge:
        out &= (xx - st.x_mm) ** 2 + (yy - st.y_mm) ** 2 > reach * reach
    return out


def crop_to_picture(array: np.ndarray, origin_mm: tuple[float, float], px_per_mm: float,
                    layout: Layout) -> np.ndarray:
    """The picture's part ``[0, width_mm] x [0, height_mm]`` of a canvas-frame grid aligned with its pixels."""
    ppm = float(px_per_mm)
    i0, j0 = -origin_mm[0] * ppm, -origin_mm[1] * ppm
    if abs(i0 - round(i0)) > 1e-6 or abs(j0 - round(j0)) > 1e-6:
        raise InputError(f"photometry: the grid's origin {origin_mm} mm is not on the picture's pixel grid at "
                         f"{ppm:g} px/mm")
    i0, j0 = round(i0), round(j0)
    w, h = round(layout.width_mm * ppm), round(layout.height_mm * ppm)
    if i0 < 0 or j0 < 0 or i0 + w > array.shape[1] or j0 + h > array.shape[0]:
        raise InputError("photometry: the grid does not cover the whole picture")
    return array[j0:j0 + h, i0:i0 + w]


@dataclass(frozen=True)
class Photometry:
    """How a photo was measured: ``bare`` (the flat field: the bare wall's luminance on the grid), ``method``
    (``"polynomial"`` or ``"bare photo"``), ``flat_rms`` (the RMS of log(lum / bare) over the bare ring: how
    well the flat field fits there), ``clipped_fraction`` (of the bare ring at 255), ``wedge``."""

    bare: np.ndarray = field(repr=False)
    method: str
    flat_rms: float
    clipped_fraction: float
    wedge: WedgeFit

    def as_dict(self) -> dict[str, Any]:
        return {"flat_field": self.method, "flat_rms": self.flat_rms, "clipped_fraction": self.clipped_fraction,
                "wedge": self.wedge.as_dict()}


def _check_exposure(values: np.ndarray, unpainted: np.ndarray, what: str) -> float:
    top = values if values.ndim == 2 else np.max(values, axis=2)
    with np.errstate(invalid="ignore"):
        ring = top[unpainted & np.isfinite(top)]
    if ring.size == 0:
        raise InputError(f"{what}: shows none of the bare wall around the picture")
    clipped = float(np.mean(ring >= CLIP_LEVEL))
    if clipped > MAX_CLIPPED:
        raise InputError(f"{what}: over-exposed: {100 * clipped:.0f} % of the bare wall is at 255 (clipped): take it "
                         "again with less exposure (the bare wall should read about 200-240)")
    level = float(np.median(ring))
    if level < MIN_BARE_LEVEL:
        raise InputError(f"{what}: under-exposed: the bare wall reads only {level:.0f} of 255: take it again with "
                         "more exposure (the bare wall should read about 200-240)")
    return clipped


def measure_intensity(values: np.ndarray, unpainted: np.ndarray, *, layout: Layout, origin_mm: tuple[float, float],
                      px_per_mm: float, wedge_stroke: Stroke, bare_values: np.ndarray | None = None,
                      curve: str | tuple[np.ndarray, np.ndarray] = "srgb", degree: int = 4,
                      smooth_px: float = 1.0) -> tuple[np.ndarray, Photometry]:
    """A warped photo -> intensity on its grid (float32 in [0, 1], NaN outside the photo) and the details.

    ``values``: the photo warped to a canvas-frame grid (0-255, (h, w) or (h, w, 3) BGR, row 0 at the bottom,
    pixel ``[0, 0]``'s lower-left corner at ``origin_mm``, ``px_per_mm``), covering the picture, the margin
    and the wedge; ``unpainted``: its bare-wall pixels (:func:`unpainted_mask`); ``bare_values``: the bare
    wall's photo on the same grid (then the flat field is that photo, else the polynomial of ``degree``);
    ``wedge_stroke``: the calibrated stroke the wedge was sprayed with. :func:`crop_to_picture` cuts the
    picture out of the result.
    """
    values = np.asarray(values, dtype=np.float32)
    mask = np.asarray(unpainted, dtype=bool)
    if mask.shape != values.shape[:2]:
        raise InputError(f"photometry: the unpainted mask {mask.shape} and the photo {values.shape[:2]} must be "
                         "one grid")
    clipped = _check_exposure(values, mask, "photo")
    lum = linearise(values, curve)
    if bare_values is not None:
        bare_values = np.asarray(bare_values, dtype=np.float32)
        if bare_values.shape != values.shape:
            raise InputError(f"photometry: the bare-wall photo {bare_values.shape} and the photo {values.shape} must "
                             "be one grid")
        _check_exposure(bare_values, mask, "bare-wall photo")
        bare = flat_field_from_bare(linearise(bare_values, curve), smooth_px, lum, mask)
        method = "bare photo"
    else:
        bare = flat_field(lum, mask, degree)
        method = "polynomial"
    with np.errstate(invalid="ignore", divide="ignore"):
        ratio = lum / bare
        logr = np.log(ratio[mask & np.isfinite(ratio) & (ratio > 0)])
    flat_rms = float(np.sqrt(np.mean((logr - np.median(logr)) ** 2))) if logr.size else float("nan")
    ppm = float(px_per_mm)
    xs = [st.x_mm for st in layout.wedge]
    ys = [st.y_mm for st in layout.wedge]
    r0 = wedge_stroke.radius_mm
    pad = (r0 + 4.0) + (1.3 * r0 + max(3.0, r0)) + 2.0 / ppm + 1.0     # fit_wedge's search and bare ring
    i0 = max(0, math.floor((min(xs) - pad - origin_mm[0]) * ppm))
    i1 = min(values.shape[1], math.ceil((max(xs) + pad - origin_mm[0]) * ppm))
    j0 = max(0, math.floor((min(ys) - pad - origin_mm[1]) * ppm))
    j1 = min(values.shape[0], math.ceil((max(ys) + pad - origin_mm[1]) * ppm))
    strip = ratio[j0:j1, i0:i1] if i0 < i1 and j0 < j1 else np.empty((0, 0))
    fit = fit_wedge(strip, (origin_mm[0] + i0 / ppm, origin_mm[1] + j0 / ppm), ppm, layout, wedge_stroke)
    return to_intensity(lum, bare, fit), Photometry(bare, method, flat_rms, clipped, fit)
