"""How far the real gun was from its calibration, from a measured canvas against the plan that painted it.

The model (an assumption, and the one :mod:`paintcam.measure.synth` makes): the real gun lays the calibrated
stroke's pattern scaled in rate by a ``dose_factor`` and in width by a ``sigma_factor`` (its truncation
radius scaling with sigma), shifted as a whole by ``offset_mm`` (a TCP or frame error). Paint adds
linearly and saturates at 1, as in :func:`paintcam.plan.simulate`.

:func:`fit_gun` finds the three from the plan's layers and the measured intensity:
- the offset by phase correlation of the measured canvas against the calibrated simulation (sub-pixel);
- the sigma factor by a golden-section search on 0.7-1.4;
- the dose factor, at each sigma, in closed form: the least-squares scale of the simulated deposit onto
  the measured one over the pixels that neither saturates (the clamp at 1 is not linear).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import cv2
import numpy as np

from ..plan import Plan, SprayProfile, mm_to_px, simulate, stroke_kernel
from ..plan import deposit as paint
from .synth import Gun, real_stroke

__all__ = ["GunFit", "corrected_profile", "fit_gun", "paint_with", "plan_with_gun"]


def corrected_profile(profile: SprayProfile, dose_factor: float, sigma_factor: float) -> SprayProfile:
    """``profile`` for a gun that lays ``dose_factor`` x its rate and ``sigma_factor`` x its sigma at every
    standoff (the same change :func:`paintcam.plan.corrected_profile_text` makes to its file)."""
    return dataclasses.replace(profile, name=f"{profile.name}-corrected",
                               peak_rate_per_s=profile.peak_rate_per_s * dose_factor,
                               sigma_at_0_mm=profile.sigma_at_0_mm * sigma_factor, slope=profile.slope * sigma_factor)


def plan_with_gun(plan: Plan, gun: Gun, layers: int | None = None, calibrated: SprayProfile | None = None) -> Plan:
    """``plan`` as ``gun`` paints it: every layer's stroke made :func:`real_stroke`, its paths shifted by the
    gun's offset; only the first ``layers`` layers when given.

    ``calibrated``: the profile the gun's factors are relative to, when the plan was made with another (a
    corrected one): the real stroke is then the calibrated one at the layer's standoff, made real. Without
    it, the plan's own strokes are the calibrated ones."""
    dx, dy = gun.offset_mm
    out = []
    for layer in plan.layers[:layers]:
        paths = dataclasses.replace(layer.paths, xy=layer.paths.xy + np.array([dx, dy]))
        stroke = layer.stroke if calibrated is None else calibrated.stroke_at(layer.stroke.standoff_mm)
        out.append(dataclasses.replace(layer, stroke=real_stroke(stroke, gun), paths=paths))
    return dataclasses.replace(plan, layers=tuple(out))


def _pad_px(plan: Plan, gun: Gun) -> int:
    """A margin (px) wide enough for every stroke that reaches the canvas from outside it."""
    reach = max((la.stroke.radius_mm * gun.sigma_factor for la in plan.layers), default=0.0)
    return int(math.ceil((reach + max(abs(gun.offset_mm[0]), abs(gun.offset_mm[1]))) * plan.px_per_mm)) + 2


def _padded(plan: Plan, pad: int) -> Plan:
    """``plan`` on a canvas ``pad`` px wider on every side (its paths moved with the origin): a point outside
    the canvas still paints the canvas's edge, which the canvas-sized splat would drop whole."""
    shift = np.array([pad, pad]) / plan.px_per_mm
    layers = tuple(dataclasses.replace(la, paths=dataclasses.replace(la.paths, xy=la.paths.xy + shift))
                   for la in plan.layers)
    return dataclasses.replace(plan, width_px=plan.width_px + 2 * pad, height_px=plan.height_px + 2 * pad,
                               layers=layers)


def paint_with(plan: Plan, gun: Gun, layers: int | None = None, start: np.ndarray | None = None,
               calibrated: SprayProfile | None = None) -> np.ndarray:
    """The canvas (float32, canvas frame) that ``gun`` paints with ``plan``'s first ``layers`` layers
    (all: None), on ``start`` (bare: None); ``calibrated``: as in :func:`plan_with_gun`. Paint from points
    the offset moves off the canvas still lands on its edge."""
    pad = _pad_px(plan, gun)
    canvases = simulate(_padded(plan_with_gun(plan, gun, layers, calibrated), pad))
    h, w = plan.shape
    canvas = canvases[-1][pad:pad + h, pad:pad + w] if canvases else np.zeros(plan.shape, np.float32)
    return canvas if start is None else np.minimum(canvas + start, 1.0).astype(np.float32)


@dataclass(frozen=True)
class GunFit:
    """The fitted gun and how well it explains the measurement (RMSE over the pixels used)."""

    dose_factor: float
    sigma_factor: float
    offset_mm: tuple[float, float]
    rmse_calibrated: float       # the measurement against the plan painted by the calibrated gun
    rmse_fitted: float           # ... by the fitted gun
    pixels: int

    @property
    def gun(self) -> Gun:
        return Gun(self.dose_factor, self.sigma_factor, self.offset_mm)

    def as_dict(self) -> dict:
        return {"dose_factor": self.dose_factor, "sigma_factor": self.sigma_factor,
                "offset_mm": list(self.offset_mm), "rmse_calibrated": self.rmse_calibrated,
                "rmse_fitted": self.rmse_fitted, "pixels": self.pixels}


def _offset_px(measured: np.ndarray, model: np.ndarray, valid: np.ndarray) -> tuple[float, float]:
    """The shift (px, canvas frame) that best lays ``model`` onto ``measured``: phase correlation."""
    a = np.where(valid, measured, 0.0).astype(np.float64)
    b = np.where(valid, model, 0.0).astype(np.float64)
    win = cv2.createHanningWindow(a.shape[::-1], cv2.CV_64F)
    (sx, sy), _ = cv2.phaseCorrelate(b - b[valid].mean(), a - a[valid].mean(), win)
    return float(sx), float(sy)


def _shifted(a: np.ndarray, dx_px: float, dy_px: float) -> np.ndarray:
    """``a`` moved by (dx, dy) px (bilinear; row 0 at the bottom, so +dy is +rows): the deposit of paths moved
    by that much, since the deposit is a convolution."""
    m = np.array([[1.0, 0.0, dx_px], [0.0, 1.0, dy_px]])
    return cv2.warpAffine(a, m, a.shape[::-1], flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT)


def fit_gun(plan: Plan, measured: np.ndarray, layers: int | None = None, valid: np.ndarray | None = None,
            start: np.ndarray | None = None) -> GunFit:
    """Fit :class:`Gun` to ``measured`` (float, canvas frame, NaN where unknown), painted by ``plan``'s first
    ``layers`` layers on ``start``. ``valid``: the pixels to use (default: every finite one).

    The offset moves the deposit as a whole (a convolution commutes with a shift), so at each sigma the
    deposit is computed once and shifted: the offset is refined from the phase correlation's by a simplex
    search, and the dose follows in closed form at every trial."""
    from scipy.optimize import minimize

    ppm = plan.px_per_mm
    measured = np.asarray(measured, np.float64)
    ok = np.isfinite(measured) if valid is None else (valid & np.isfinite(measured))
    base = np.zeros(plan.shape) if start is None else np.asarray(start, np.float64)
    meas = np.where(ok, measured, 0.0)

    pad = _pad_px(plan, Gun(1.0, 1.4, (5.0, 5.0)))   # the widest gun searched, 5 mm off
    big = _padded(plan, pad)
    h, w = plan.shape

    def deposit(sigma_factor: float) -> np.ndarray:
        """The layers' paint at the gun's sigma, unshifted and at the calibrated rate, summed without the
        clamp (so that the dose enters linearly), on the padded canvas."""
        total = np.zeros(big.shape)
        for layer in plan_with_gun(big, Gun(1.0, sigma_factor), layers).layers:
            if len(layer.paths):
                total += paint(mm_to_px(layer.paths.xy, ppm), layer.deposit_dwell_s,
                               stroke_kernel(layer.stroke, ppm), big.shape)
        return total

    def crop(a: np.ndarray) -> np.ndarray:
        return a[pad:pad + h, pad:pad + w]

    def dose_for(d: np.ndarray) -> tuple[float, float]:
        use = ok & (meas < 0.97) & (d > 1e-3)
        g = 1.0
        for _ in range(3):   # the clamp at 1: keep the pixels the fitted gun leaves unsaturated
            sel = use & (base + g * d < 0.97)
            den = float((d[sel] ** 2).sum())
            if den <= 0:
                break
            g = float((d[sel] * (meas[sel] - base[sel])).sum() / den)
        model = np.minimum(base + g * d, 1.0)
        return g, float(np.sqrt(np.mean((model[ok] - meas[ok]) ** 2)))

    calibrated = crop(deposit(1.0))
    rmse_cal = float(np.sqrt(np.mean((np.minimum(base + calibrated, 1.0)[ok] - meas[ok]) ** 2)))
    shift0 = np.array(_offset_px(meas, np.minimum(base + calibrated, 1.0), ok))
    results: dict[float, tuple[float, float, np.ndarray]] = {}

    def at_sigma(s: float) -> tuple[float, float, np.ndarray]:
        """(rmse, dose, shift px) at sigma factor ``s``, the shift refined by a simplex from the last best."""
        if s not in results:
            d = deposit(s)
            best = min(results.values(), key=lambda r: r[0])[2] if results else shift0
            res = minimize(lambda v: dose_for(crop(_shifted(d, v[0], v[1])))[1], best, method="Nelder-Mead",
                           options={"xatol": 0.01, "fatol": 1e-7, "initial_simplex": best + np.array(
                               [[0, 0], [0.5, 0], [0, 0.5]])})
            g, rmse = dose_for(crop(_shifted(d, *res.x)))
            results[s] = (rmse, g, np.asarray(res.x))
        return results[s]

    lo, hi = 0.7, 1.4
    phi = (math.sqrt(5) - 1) / 2
    a, b = hi - phi * (hi - lo), lo + phi * (hi - lo)
    for _ in range(12):
        if at_sigma(a)[0] < at_sigma(b)[0]:
            hi, b = b, a
            a = hi - phi * (hi - lo)
        else:
            lo, a = a, b
            b = lo + phi * (hi - lo)
    s = (lo + hi) / 2
    rmse, g, shift = at_sigma(s)
    return GunFit(g, s, (float(shift[0]) / ppm, float(shift[1]) / ppm), rmse_cal, rmse, int(ok.sum()))
