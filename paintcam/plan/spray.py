"""Spray model: a stroke is a truncated Gaussian deposition rate; a profile maps standoff to strokes.

A stroke at nozzle standoff ``d`` deposits, at distance ``r`` from the nozzle axis,
``S(r) = peak_rate_per_s * exp(-r^2 / (2 sigma^2))`` intensity per second for ``r <= truncation_sigma * sigma``
and nothing beyond. Its *diameter* is twice the truncation radius.

A :class:`SprayProfile` is a TOML file (``calibration/<name>.toml``)::

    name = "paper-2015"
    truncation_sigma = 2.0          # 2 or 3
    standoff_min_mm = 10.0          # calibrated range of nozzle distances
    standoff_max_mm = 300.0
    [cone]                          # sigma_mm = sigma_at_0_mm + slope * standoff_mm
    sigma_at_0_mm = 0.25
    slope = 0.1
    [rate]
    law = "constant_peak"           # or "constant_flow": peak * sigma^2 stays constant
    peak_rate_per_s = 0.3           # peak rate at reference_standoff_mm
    reference_standoff_mm = 100.0
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from ..base import ProfileError, data_dir

__all__ = ["SprayProfile", "Stroke", "known_profiles", "load_profile", "stroke_kernel"]

FLOW_LAWS = ("constant_peak", "constant_flow")


@dataclass(frozen=True)
class Stroke:
    """One spray stroke: a Gaussian of ``sigma_mm`` truncated at ``truncation_sigma`` sigmas."""

    sigma_mm: float
    peak_rate_per_s: float
    truncation_sigma: float
    standoff_mm: float

    @property
    def radius_mm(self) -> float:
        """Truncation radius (mm): beyond it the stroke deposits nothing."""
        return self.truncation_sigma * self.sigma_mm

    @property
    def diameter_mm(self) -> float:
        return 2.0 * self.radius_mm

    @property
    def ink_rate(self) -> float:
        """Integral of the rate over the plane (intensity * mm^2 / s)."""
        k = self.truncation_sigma
        return self.peak_rate_per_s * 2.0 * math.pi * self.sigma_mm**2 * (1.0 - math.exp(-0.5 * k * k))


@dataclass(frozen=True)
class SprayProfile:
    """Standoff -> stroke, for one gun, fluid and pressure, within a calibrated standoff range."""

    name: str
    truncation_sigma: float
    standoff_min_mm: float
    standoff_max_mm: float
    sigma_at_0_mm: float
    slope: float
    law: str
    peak_rate_per_s: float
    reference_standoff_mm: float
    # [valve]: the shortest spray-on and spray-off the gun's valve makes (s; 0: any)
    min_on_s: float = 0.0
    min_off_s: float = 0.0

    def sigma_mm(self, standoff_mm: float) -> float:
        return self.sigma_at_0_mm + self.slope * standoff_mm

    def peak_rate_per_s_at(self, standoff_mm: float) -> float:
        if self.law == "constant_peak":
            return self.peak_rate_per_s
        ratio = self.sigma_mm(self.reference_standoff_mm) / self.sigma_mm(standoff_mm)
        return self.peak_rate_per_s * ratio * ratio

    def stroke_at(self, standoff_mm: float) -> Stroke:
        """The stroke at ``standoff_mm``; refuses standoffs outside the calibrated range."""
        lo, hi = self.standoff_min_mm, self.standoff_max_mm
        if not (lo <= standoff_mm <= hi):
            raise ProfileError(
                f"spray profile '{self.name}': standoff {standoff_mm:g} mm is outside its calibrated "
                f"range {lo:g}-{hi:g} mm"
            )
        return Stroke(self.sigma_mm(standoff_mm), self.peak_rate_per_s_at(standoff_mm),
                      self.truncation_sigma, standoff_mm)

    @property
    def diameter_range_mm(self) -> tuple[float, float]:
        k = 2.0 * self.truncation_sigma
        return k * self.sigma_mm(self.standoff_min_mm), k * self.sigma_mm(self.standoff_max_mm)

    def stroke_for_diameter(self, diameter_mm: float) -> Stroke:
        """The stroke whose diameter (twice the truncation radius) is ``diameter_mm``."""
        lo, hi = self.diameter_range_mm
        if not (lo - 1e-9 <= diameter_mm <= hi + 1e-9):
            raise ProfileError(
                f"stroke diameter {diameter_mm:g} mm is outside spray profile '{self.name}''s range "
                f"{lo:.4g}-{hi:.4g} mm (standoff {self.standoff_min_mm:g}-{self.standoff_max_mm:g} mm)"
            )
        sigma = diameter_mm / (2.0 * self.truncation_sigma)
        standoff = (sigma - self.sigma_at_0_mm) / self.slope
        standoff = min(max(standoff, self.standoff_min_mm), self.standoff_max_mm)
        return Stroke(sigma, self.peak_rate_per_s_at(standoff), self.truncation_sigma, standoff)


def known_profiles() -> list[str]:
    """Names of the profiles shipped under ``calibration/``."""
    return sorted(p.stem for p in data_dir("calibration").glob("*.toml"))


_FIELDS: dict[str, type] = {
    "name": str, "truncation_sigma": float, "standoff_min_mm": float, "standoff_max_mm": float,
    "cone.sigma_at_0_mm": float, "cone.slope": float, "rate.law": str, "rate.peak_rate_per_s": float,
    "rate.reference_standoff_mm": float,
}
_OPTIONAL = {"description", "source"}
_OPTIONAL_FLOATS = {"valve.min_on_s": 0.0, "valve.min_off_s": 0.0}


def _flatten(table: dict, prefix: str = "") -> dict:
    out = {}
    for key, value in table.items():
        if isinstance(value, dict):
            out.update(_flatten(value, f"{prefix}{key}."))
        else:
            out[f"{prefix}{key}"] = value
    return out


def load_profile(name_or_path: str | Path) -> SprayProfile:
    """Load a shipped profile by name (``paper-2015``) or any profile TOML by path."""
    path = Path(name_or_path)
    if not (path.suffix == ".toml" or path.exists()):
        path = data_dir("calibration") / f"{name_or_path}.toml"
        if not path.is_file():
            raise ProfileError(
                f"unknown spray profile '{name_or_path}'; known: {', '.join(known_profiles())} "
                "(or give the path of a profile .toml)"
            )
    try:
        raw = tomllib.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError) as exc:
        raise ProfileError(f"spray profile {path}: cannot be read ({exc})") from None
    except tomllib.TOMLDecodeError as exc:
        raise ProfileError(f"spray profile {path}: not valid TOML ({exc})") from None
    flat = _flatten(raw)
    unknown = sorted(set(flat) - set(_FIELDS) - _OPTIONAL - set(_OPTIONAL_FLOATS))
    if unknown:
        raise ProfileError(f"spray profile {path}: unknown key(s) {', '.join(unknown)}; valid: "
                           f"{', '.join([*_FIELDS, *_OPTIONAL_FLOATS])}")
    values: dict[str, Any] = {}
    for key, kind in _FIELDS.items():
        if key not in flat:
            raise ProfileError(f"spray profile {path}: missing key '{key}'")
        value: Any = flat[key]
        if kind is float and isinstance(value, int) and not isinstance(value, bool):
            value = float(value)
        if not isinstance(value, kind) or isinstance(value, bool):
            raise ProfileError(f"spray profile {path}: '{key}' must be a {kind.__name__}, not {value!r}")
        if isinstance(value, float) and not math.isfinite(value):
            raise ProfileError(f"spray profile {path}: '{key}' must be finite, not {value!r}")
        values[key.split(".")[-1]] = value
    for key in _OPTIONAL_FLOATS:
        if key in flat:
            value = flat[key]
            if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value) or value < 0:
                raise ProfileError(f"spray profile {path}: '{key}' must be a finite number of seconds >= 0, not {value!r}")
            values[key.split(".")[-1]] = float(value)
    profile = SprayProfile(**values)
    _check(profile, path)
    return profile


def _check(p: SprayProfile, path: Path) -> None:
    problems = []
    if p.law not in FLOW_LAWS:
        problems.append(f"rate.law must be one of {', '.join(FLOW_LAWS)}, not '{p.law}'")
    if not 1.0 <= p.truncation_sigma <= 4.0:
        problems.append(f"truncation_sigma must be within 1-4 (2 or 3 usual), not {p.truncation_sigma:g}")
    if not 0.0 <= p.standoff_min_mm < p.standoff_max_mm:
        problems.append("standoff_min_mm must be >= 0 and below standoff_max_mm")
    if p.slope <= 0.0:
        problems.append("cone.slope must be positive (a wider stroke farther away)")
    elif p.sigma_mm(p.standoff_min_mm) <= 0.0:
        problems.append("cone gives a non-positive sigma at standoff_min_mm")
    if p.peak_rate_per_s <= 0.0:
        problems.append("rate.peak_rate_per_s must be positive")
    if p.reference_standoff_mm <= 0.0:
        problems.append("rate.reference_standoff_mm must be positive")
    if problems:
        raise ProfileError(f"spray profile {path}: {'; '.join(problems)}")


def stroke_kernel(stroke: Stroke, px_per_mm: float, dtype: type = np.float32) -> np.ndarray:
    """The stroke's rate sampled on the canvas grid: a square array (intensity / s), odd size.

    Entry ``[dy + h, dx + h]`` is the rate at a pixel offset ``(dx, dy)`` from the nozzle axis; zero beyond
    the truncation radius.
    """
    sigma_px = stroke.sigma_mm * px_per_mm
    radius_px = stroke.radius_mm * px_per_mm
    h = math.floor(radius_px)
    d = np.arange(-h, h + 1, dtype=np.float64)
    r2 = d[None, :] ** 2 + d[:, None] ** 2
    k = stroke.peak_rate_per_s * np.exp(-r2 / (2.0 * sigma_px * sigma_px))
    k[r2 > radius_px * radius_px + 1e-9] = 0.0
    return k.astype(dtype)
