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
    peak_rate_per_s = 0.3           # peak rate at reference_standoff_mm (at full flow command)
    reference_standoff_mm = 100.0
    [flow]                          # optional: a flow regulator driven by an analog command (FlowLaw)
    law = "linear"                  # or "table" (commands = [...], rates = [...])
    zero_command = 0.05             # linear: the rate is peak * (c - zero_command) / (1 - zero_command)
    min_command = 0.2               # the least command (0-1 of the output) the regulator works at
    lag_s = 0.05                    # the regulator's dead time: the rate follows the command this late

The flow changes the rate, not the pattern: the stroke's sigma is the cone's at every command (atomising
air held constant, the usual set-up of a regulated gun: an assumption, checked by ``paintcam calibrate``,
which fits sigma at every command of a flow burst series and reports the spread).
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from ..base import ProfileError, check_text, data_dir

__all__ = ["FLOW_TABLE_LAWS", "FlowLaw", "SprayProfile", "Stroke", "corrected_profile_text", "known_profiles",
           "load_profile", "profile_path", "stroke_kernel"]

FLOW_LAWS = ("constant_peak", "constant_flow")
FLOW_TABLE_LAWS = ("linear", "table")


@dataclass(frozen=True)
class FlowLaw:
    """A flow regulator: the analog command ``c`` (0-1 of the output's range) -> the deposition rate as a
    fraction ``q`` of the rate at ``c = 1`` (the profile's peak rate), monotone increasing above
    ``min_command``; below it the regulator does not work (the planner never commands less, the spray is
    off instead). ``lag_s``: the rate follows the command this much later (a dead time; the program sends
    each command that much early).

    ``linear``: ``q = (c - zero_command) / (1 - zero_command)``. ``table``: ``q`` interpolated linearly in
    ``commands`` (increasing, the last 1.0) -> ``rates`` (increasing, the last 1.0).
    """

    law: str = "linear"
    zero_command: float = 0.0
    min_command: float = 0.2
    lag_s: float = 0.0
    commands: tuple[float, ...] = ()
    rates: tuple[float, ...] = ()

    def _table(self) -> tuple[np.ndarray, np.ndarray]:
        if self.law == "table":
            return np.asarray(self.commands, float), np.asarray(self.rates, float)
        c = np.array([self.zero_command, 1.0])
        return c, (c - self.zero_command) / (1.0 - self.zero_command)

    def rate(self, command: np.ndarray | float) -> np.ndarray:
        """Rate fraction ``q`` at ``command`` (0 below ``min_command``: the regulator is shut)."""
        c = np.asarray(command, dtype=np.float64)
        xs, ys = self._table()
        q = np.interp(c, xs, ys)
        return np.where(c >= self.min_command - 1e-12, q, 0.0)

    def command(self, rate: np.ndarray | float) -> np.ndarray:
        """The command giving rate fraction ``rate`` (clipped to [min_rate, 1]); the inverse of :meth:`rate`."""
        xs, ys = self._table()
        q = np.clip(np.asarray(rate, dtype=np.float64), self.min_rate, 1.0)
        return np.interp(q, ys, xs)

    @property
    def min_rate(self) -> float:
        """The least rate fraction the regulator gives (at ``min_command``)."""
        xs, ys = self._table()
        return float(np.interp(self.min_command, xs, ys))

    def problems(self) -> list[str]:
        out = []
        if self.law not in FLOW_TABLE_LAWS:
            out.append(f"flow.law must be one of {', '.join(FLOW_TABLE_LAWS)}, not '{self.law}'")
            return out
        if not 0.0 < self.min_command < 1.0:
            out.append(f"flow.min_command must be within (0, 1) of the output, not {self.min_command:g}")
        if not 0.0 <= self.lag_s <= 2.0:
            out.append(f"flow.lag_s must be within 0-2 s, not {self.lag_s:g}")
        if self.law == "linear":
            if not 0.0 <= self.zero_command < self.min_command:
                out.append("flow.zero_command must be >= 0 and below flow.min_command")
        else:
            c, q = np.asarray(self.commands, float), np.asarray(self.rates, float)
            if len(c) < 2 or len(c) != len(q):
                out.append("flow.commands and flow.rates must be lists of the same length, at least 2")
            elif (np.any(np.diff(c) <= 0) or np.any(np.diff(q) <= 0) or abs(c[-1] - 1.0) > 1e-9
                  or abs(q[-1] - 1.0) > 1e-9 or c[0] < 0 or q[0] < 0):
                out.append("flow.commands and flow.rates must increase, start at >= 0 and end at 1.0")
            elif c[0] > self.min_command:
                out.append("flow.commands must start at or below flow.min_command")
        return out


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
    # [flow]: the gun's flow regulator (None: an on/off valve only, so only speed modulation)
    flow: FlowLaw | None = None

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
_FLOW_KEYS = {"flow.law": str, "flow.zero_command": float, "flow.min_command": float, "flow.lag_s": float,
              "flow.commands": list, "flow.rates": list, "flow.source": str}


def _flatten(table: dict, prefix: str = "") -> dict:
    out = {}
    for key, value in table.items():
        if isinstance(value, dict):
            out.update(_flatten(value, f"{prefix}{key}."))
        else:
            out[f"{prefix}{key}"] = value
    return out


def profile_path(name_or_path: str | Path) -> Path:
    """The TOML file of a shipped profile's name (``paper-2015``), or the path given."""
    path = Path(name_or_path)
    if not (path.suffix == ".toml" or path.exists()):
        path = data_dir("calibration") / f"{name_or_path}.toml"
        if not path.is_file():
            raise ProfileError(
                f"unknown spray profile '{name_or_path}'; known: {', '.join(known_profiles())} "
                "(or give the path of a profile .toml)"
            )
    return path


def corrected_profile_text(text: str, dose_factor: float, sigma_factor: float, name: str, note: str) -> str:
    """A profile TOML ``text`` for a gun that lays ``dose_factor`` x the rate and ``sigma_factor`` x the sigma
    at every standoff: ``peak_rate_per_s`` times the one, the cone (``sigma_at_0_mm`` and ``slope``) times
    the other, renamed ``name``, with ``note`` on top. Everything else (the valve, the flow law) is kept."""
    import re

    def scale(key: str, factor: float, body: str) -> str:
        pattern = re.compile(rf"^(\s*{key}\s*=\s*)([-+0-9.eE]+)", re.M)
        if len(pattern.findall(body)) != 1:
            raise ProfileError(f"spray profile: cannot correct '{key}': it is not given once")
        return pattern.sub(lambda m: f"{m.group(1)}{float(m.group(2)) * factor:.6g}", body)

    out = scale("peak_rate_per_s", dose_factor, text)
    out = scale("sigma_at_0_mm", sigma_factor, out)
    out = scale("slope", sigma_factor, out)
    out, n = re.subn(r'^(\s*name\s*=\s*)".*"', lambda m: f'{m.group(1)}"{name}"', out, count=1, flags=re.M)
    if n != 1:
        raise ProfileError("spray profile: cannot rename it: no name key")
    return "".join(f"# {line}\n" for line in note.splitlines()) + out


def load_profile(name_or_path: str | Path) -> SprayProfile:
    """Load a shipped profile by name (``paper-2015``) or any profile TOML by path."""
    path = profile_path(name_or_path)
    try:
        raw = tomllib.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError) as exc:
        raise ProfileError(f"spray profile {path}: cannot be read ({exc})") from None
    except tomllib.TOMLDecodeError as exc:
        raise ProfileError(f"spray profile {path}: not valid TOML ({exc})") from None
    flat = _flatten(raw)
    unknown = sorted(set(flat) - set(_FIELDS) - _OPTIONAL - set(_OPTIONAL_FLOATS) - set(_FLOW_KEYS))
    if unknown:
        raise ProfileError(f"spray profile {path}: unknown key(s) {', '.join(unknown)}; valid: "
                           f"{', '.join([*_FIELDS, *sorted(_OPTIONAL), *_OPTIONAL_FLOATS, *_FLOW_KEYS])}")
    for key in ("description", "source", "flow.source"):
        if key in flat:
            check_text(flat[key], key, f"spray profile {path}", error=ProfileError)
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
    check_text(values["name"], "name", f"spray profile {path}", empty=False, error=ProfileError)
    for key in _OPTIONAL_FLOATS:
        if key in flat:
            value = flat[key]
            if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value) or value < 0:
                raise ProfileError(f"spray profile {path}: '{key}' must be a finite number of seconds >= 0, not {value!r}")
            values[key.split(".")[-1]] = float(value)
    values["flow"] = _flow_law(flat, path)
    profile = SprayProfile(**values)
    _check(profile, path)
    return profile


def _flow_law(flat: dict, path: Path) -> FlowLaw | None:
    """The ``[flow]`` table as a :class:`FlowLaw` (None without one); one line naming the key if wrong."""
    keys = [k for k in flat if k.startswith("flow.")]
    if not keys:
        return None
    args: dict[str, Any] = {}
    for key in keys:
        kind, value, name = _FLOW_KEYS[key], flat[key], key.split(".", 1)[1]
        if name == "source":
            continue
        if kind is float:
            if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
                raise ProfileError(f"spray profile {path}: '{key}' must be a finite number, not {value!r}")
            value = float(value)
        elif kind is list:
            if not isinstance(value, list) or not all(isinstance(v, int | float) and not isinstance(v, bool)
                                                      and math.isfinite(v) for v in value):
                raise ProfileError(f"spray profile {path}: '{key}' must be a list of finite numbers, not {value!r}")
            value = tuple(float(v) for v in value)
        elif not isinstance(value, kind):
            raise ProfileError(f"spray profile {path}: '{key}' must be a {kind.__name__}, not {value!r}")
        args[name] = value
    law = FlowLaw(**args)
    problems = law.problems()
    if problems:
        raise ProfileError(f"spray profile {path}: {'; '.join(problems)}")
    return law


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
