"""Across distances: the cone sigma(d), the peak rate(d) and its flow law, and the fitted SprayProfile.

- Cone: ``sigma = sigma_at_0_mm + slope * d``, weighted least squares over the scans (weights from each
  scan's sigma uncertainty, floored at 0.5 % of sigma so that no scan dominates); the residual is the
  RMS misfit in mm. At least two distinct distances are needed; with two the line is exact and no
  residual checks it.
- Flow law: ``constant_peak`` predicts the same peak rate at every distance; ``constant_flow`` predicts
  ``peak * sigma^2`` constant (the same ink per second, spread wider). Each has one free constant; both
  are fitted to the log of the peak rates (sigma from the cone), and the law with the smaller RMS log
  residual is chosen. The free exponent ``beta`` of ``peak ~ sigma^-beta`` (0 or 2) is reported too.
- The profile's standoff range is the calibrated distances, widened by 10 % of their span on each side
  (a little extrapolation along a straight cone is safe; farther is refused by ``SprayProfile``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..base import InputError
from ..plan import SprayProfile

__all__ = ["ConeFit", "FlowLawFit", "fit_cone", "fit_flow_law", "make_profile", "profile_toml"]

MARGIN = 0.10


@dataclass(frozen=True)
class ConeFit:
    sigma_at_0_mm: float
    slope: float
    sigma_at_0_mm_err: float
    slope_err: float
    residual_mm: float | None       # RMS misfit; None with two distances (the line is exact)
    distances_mm: tuple[float, ...]

    def sigma_mm(self, d: float | np.ndarray) -> float | np.ndarray:
        return self.sigma_at_0_mm + self.slope * d

    def as_dict(self) -> dict:
        return {"sigma_at_0_mm": self.sigma_at_0_mm, "slope": self.slope,
                "sigma_at_0_mm_err": self.sigma_at_0_mm_err, "slope_err": self.slope_err,
                "residual_mm": self.residual_mm, "distances_mm": list(self.distances_mm)}


@dataclass(frozen=True)
class FlowLawFit:
    law: str
    constant_peak_rms: float         # RMS log residual (about the relative misfit)
    constant_flow_rms: float
    exponent: float                  # beta in peak ~ sigma^-beta
    exponent_err: float
    peak_rate_per_s: float           # at reference_standoff_mm, by the chosen law
    reference_standoff_mm: float
    decided: bool                    # False: sigma varies too little to tell the laws apart

    def as_dict(self) -> dict:
        return {"law": self.law, "constant_peak_rms": self.constant_peak_rms,
                "constant_flow_rms": self.constant_flow_rms, "exponent": self.exponent,
                "exponent_err": self.exponent_err, "peak_rate_per_s": self.peak_rate_per_s,
                "reference_standoff_mm": self.reference_standoff_mm, "decided": self.decided}


def fit_cone(distances_mm: list[float], sigmas_mm: list[float], errs_mm: list[float], where: str) -> ConeFit:
    """Weighted straight line through (distance, sigma). ``where`` names the manifest in errors."""
    d, s = np.asarray(distances_mm, float), np.asarray(sigmas_mm, float)
    distinct = sorted({round(v, 6) for v in d})
    if len(distinct) < 2:
        raise InputError(f"{where}: too few distances for the cone fit: every scan is at {distinct[0]:g} mm; "
                         "scan bursts at three or more distance_mm")
    e = np.maximum(np.asarray(errs_mm, float), 0.005 * s)
    wgt = 1.0 / e
    design = np.stack([np.ones_like(d), d], axis=1)
    coef, *_ = np.linalg.lstsq(design * wgt[:, None], s * wgt, rcond=None)
    resid = s - design @ coef
    cov = np.linalg.inv((design * wgt[:, None]).T @ (design * wgt[:, None]))
    if len(distinct) > 2 and len(d) > 2:
        chi2 = float(((resid * wgt) ** 2).sum()) / (len(d) - 2)
        cov = cov * max(chi2, 1.0)
        residual: float | None = float(math.sqrt(np.mean(resid**2)))
    else:
        residual = None
    if coef[1] <= 0:
        raise InputError(f"{where}: sigma does not grow with distance (slope {coef[1]:.4g}): check distance_mm "
                         "and px_per_mm of the scans")
    return ConeFit(float(coef[0]), float(coef[1]), float(math.sqrt(cov[0, 0])), float(math.sqrt(cov[1, 1])),
                   residual, tuple(distinct))


def fit_flow_law(distances_mm: list[float], peaks: list[float], cone: ConeFit) -> FlowLawFit:
    """Constant peak or constant flow, whichever fits the log peak rates better (see the module doc)."""
    d = np.asarray(distances_mm, float)
    logp = np.log(np.asarray(peaks, float))
    logs = np.log(np.asarray(cone.sigma_mm(d), float))
    ref = float(0.5 * (d.min() + d.max()))
    log_sref = math.log(float(cone.sigma_mm(ref)))
    # constant peak: log p = c; constant flow: log p = c - 2 log sigma
    c_peak = float(logp.mean())
    c_flow = float((logp + 2.0 * logs).mean())
    rms_peak = float(np.sqrt(np.mean((logp - c_peak) ** 2)))
    rms_flow = float(np.sqrt(np.mean((logp - c_flow + 2.0 * logs) ** 2)))
    if np.ptp(logs) > 1e-9 and len(d) >= 2:
        beta, intercept = np.polyfit(logs, logp, 1)
        resid = logp - (beta * logs + intercept)
        spread = float(((logs - logs.mean()) ** 2).sum())
        beta_err = float(math.sqrt((resid @ resid) / max(1, len(d) - 2) / spread)) if len(d) > 2 else math.inf
        beta = -float(beta)
    else:
        beta, beta_err = math.nan, math.inf
    law = "constant_flow" if rms_flow < rms_peak else "constant_peak"
    peak_ref = math.exp(c_flow - 2.0 * log_sref) if law == "constant_flow" else math.exp(c_peak)
    decided = bool(np.ptp(logs) > math.log(1.3))
    return FlowLawFit(law, rms_peak, rms_flow, beta, beta_err, peak_ref, ref, decided)


def make_profile(name: str, cone: ConeFit, flow: FlowLawFit, truncation_sigma: float) -> SprayProfile:
    lo, hi = min(cone.distances_mm), max(cone.distances_mm)
    margin = MARGIN * (hi - lo)
    lo = max(lo - margin, 0.0)
    while cone.sigma_mm(lo) <= 0.05 * cone.sigma_mm(hi):  # a cone through sigma <= 0 near the nozzle
        lo = 0.5 * (lo + min(cone.distances_mm))
    def g6(x: float) -> float:  # as profile_toml writes it, so the report and the file agree exactly
        return float(f"{x:.6g}")

    return SprayProfile(name=name, truncation_sigma=truncation_sigma, standoff_min_mm=g6(lo),
                        standoff_max_mm=g6(hi + margin), sigma_at_0_mm=g6(cone.sigma_at_0_mm), slope=g6(cone.slope),
                        law=flow.law, peak_rate_per_s=g6(flow.peak_rate_per_s),
                        reference_standoff_mm=g6(flow.reference_standoff_mm))


def _q(text: str) -> str:
    return '"' + text.replace("\\", "\\\\").replace('"', '\\"') + '"'


def profile_toml(p: SprayProfile, description: str, source: str, notes: list[str]) -> str:
    """The profile in the format of ``paintcam.plan.spray`` (``load_profile`` reads it back)."""
    lines = [f"# {n}" for n in notes]
    lines += [
        f"name = {_q(p.name)}",
        f"description = {_q(description)}",
        f"source = {_q(source)}",
        f"truncation_sigma = {p.truncation_sigma:.1f}",
        f"standoff_min_mm = {p.standoff_min_mm:.6g}",
        f"standoff_max_mm = {p.standoff_max_mm:.6g}",
        "",
        "[cone]  # sigma_mm = sigma_at_0_mm + slope * standoff_mm",
        f"sigma_at_0_mm = {p.sigma_at_0_mm:.6g}",
        f"slope = {p.slope:.6g}",
        "",
        "[rate]",
        f"law = {_q(p.law)}",
        f"peak_rate_per_s = {p.peak_rate_per_s:.6g}",
        f"reference_standoff_mm = {p.reference_standoff_mm:.6g}",
    ]
    return "\n".join(lines) + "\n"
