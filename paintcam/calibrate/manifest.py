"""The calibration manifest: one TOML file that lists a measurement campaign's scans, videos and flow bursts.

::

    name = "my-gun"                 # optional: the fitted profile's name (default: the manifest's folder)
    description = "HVLP, 2.5 bar"   # optional
    flow_law = "linear"             # optional, with [[flow]]: the regulator's law, "linear" or "table"
    flow_min_command = 0.2          # optional: the least command it works at (default: the lowest measured)
    flow_lag_s = 0.05               # optional: its dead time, from its data sheet (s; default 0)

    [[scan]]                        # one scanned sheet with one or more bursts of the same standoff,
                                    # sprayed at full flow (a regulator's command 1.0)
    file = "scan_100.png"           # PNG or TIFF, 8 or 16 bit; relative to the manifest
    distance_mm = 100               # nozzle to paper (mm)
    duration_s = 1.0                # how long each burst sprayed (s)
    px_per_mm = 2.0                 # scan resolution (300 dpi = 11.81)
    gamma = 2.2                     # optional: linear = gray ** gamma; or
    # tone_curve = [[0, 0], [0.5, 0.21], [1, 1]]   # (gray, linear) pairs, both in [0, 1], increasing
    paper_white = 0.92              # optional: bare paper's gray, fraction of full scale; default: measured

    [[video]]                       # optional: a film of one burst, for the linear range and saturation
    file = "video_200.avi"
    distance_mm = 200
    fps = 10.0
    px_per_mm = 1.0
    roi = [0, 0, 128, 128]          # optional: x, y, width, height in pixels (top-left origin)
    radii_mm = [5, 10, 15]          # optional: where to sample (default 5 ... 55 mm, the paper's)
    gamma = 1.0                     # optional, as for scans

    [[flow]]                        # optional: a sheet of bursts at one regulator command; every [[flow]]
    file = "flow_035.png"           # sheet at the same distance_mm
    distance_mm = 100
    duration_s = 4.0
    px_per_mm = 1.0
    command = 0.35                  # the regulator's command, 0-1 of its output range
    gamma = 2.2                     # optional, as for scans (tone_curve, paper_white too)

Every error names the manifest, the entry and the key.
"""

from __future__ import annotations

import itertools
import math
import tomllib
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from ..base import InputError

__all__ = ["FLOW_LAWS", "FlowEntry", "FlowSettings", "Manifest", "ScanEntry", "Tone", "VideoEntry", "load_manifest"]

DEFAULT_RADII_MM = tuple(float(r) for r in range(5, 60, 5))
FLOW_LAWS = ("linear", "table")   # as the profile's [flow] law (paintcam.plan.spray)
MAX_LAG_S = 2.0                   # as the profile's [flow] lag_s


@dataclass(frozen=True)
class Tone:
    """Gray (fraction of full scale) -> linear reflectance: ``gray ** gamma`` or a piecewise-linear curve."""

    gamma: float = 1.0
    curve: tuple[tuple[float, float], ...] = ()

    def linear(self, gray: np.ndarray) -> np.ndarray:
        g = np.clip(np.asarray(gray, dtype=np.float64), 0.0, 1.0)
        if self.curve:
            xs, ys = zip(*self.curve)
            return np.interp(g, xs, ys)
        return g if self.gamma == 1.0 else g**self.gamma


@dataclass(frozen=True)
class ScanEntry:
    file: str            # as written in the manifest (for messages)
    path: Path           # resolved against the manifest's folder
    distance_mm: float
    duration_s: float
    px_per_mm: float
    tone: Tone
    paper_white: float | None


@dataclass(frozen=True)
class VideoEntry:
    file: str
    path: Path
    distance_mm: float
    fps: float
    px_per_mm: float
    tone: Tone
    roi: tuple[int, int, int, int] | None
    radii_mm: tuple[float, ...]


@dataclass(frozen=True)
class FlowEntry:
    """A sheet of bursts at the regulator's ``command`` (0-1 of its output); analysed as a scan."""

    scan: ScanEntry
    command: float


@dataclass(frozen=True)
class FlowSettings:
    """The regulator's law to fit, its least working command (None: the lowest measured) and its dead time (s)."""

    law: str = "linear"
    min_command: float | None = None
    lag_s: float = 0.0


@dataclass(frozen=True)
class Manifest:
    path: Path
    name: str
    description: str
    scans: tuple[ScanEntry, ...]
    videos: tuple[VideoEntry, ...]
    flows: tuple[FlowEntry, ...] = ()
    flow: FlowSettings = FlowSettings()


_FLOW_TOP = ("flow_law", "flow_min_command", "flow_lag_s")
_TOP = {"name", "description", "scan", "video", "flow", *_FLOW_TOP}
MAX_PX_PER_MM = 200.0   # 5080 dpi: beyond any flatbed scanner's optical resolution, and a camera's at a sheet
_SCAN = {"file", "distance_mm", "duration_s", "px_per_mm", "gamma", "tone_curve", "paper_white"}
_VIDEO = {"file", "distance_mm", "fps", "px_per_mm", "roi", "radii_mm", "gamma", "tone_curve"}
_FLOW = _SCAN | {"command"}
_SCAN_REQUIRED = ("file", "distance_mm", "duration_s", "px_per_mm")
_FLOW_REQUIRED = (*_SCAN_REQUIRED, "command")
_VIDEO_REQUIRED = ("file", "distance_mm", "fps", "px_per_mm")


class _Where:
    """Builds messages that name the manifest and the entry."""

    def __init__(self, path: Path, what: str = ""):
        self.path, self.what = path, what

    def error(self, text: str) -> InputError:
        return InputError(f"manifest '{self.path}': {self.what}{text}")

    def number(self, table: dict, key: str, positive: bool = True) -> float:
        value = table[key]
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
            raise self.error(f"'{key}' must be a finite number, not {value!r}")
        if positive and value <= 0:
            raise self.error(f"'{key}' must be positive, not {value!r}")
        if key == "px_per_mm" and value > MAX_PX_PER_MM:
            # the fit's windows are millimetres wide: a resolution typed in dpi (or a slip) would ask for
            # windows of millions of pixels and all the memory there is
            raise self.error(f"'px_per_mm' is the resolution in pixels per mm (300 dpi = 11.81); "
                             f"{value!r} is more than {MAX_PX_PER_MM:g} ({MAX_PX_PER_MM * 25.4:,.0f} dpi)")
        return float(value)


def _keys(where: _Where, table: dict, valid: set[str], required: tuple[str, ...]) -> None:
    unknown = sorted(set(table) - valid)
    if unknown:
        raise where.error(f"unknown key(s) {', '.join(unknown)}; valid: {', '.join(sorted(valid))}")
    for key in required:
        if key not in table:
            raise where.error(f"missing key '{key}'")


def _file(where: _Where, table: dict, folder: Path) -> tuple[str, Path]:
    name = table["file"]
    if not isinstance(name, str) or not name:
        raise where.error(f"'file' must be a file name, not {name!r}")
    path = folder / name
    if not path.is_file():
        raise where.error(f"'{name}': no such file" + (" (it is a folder)" if path.exists() else ""))
    return name, path


def _tone(where: _Where, table: dict) -> Tone:
    if "gamma" in table and "tone_curve" in table:
        raise where.error("give either 'gamma' or 'tone_curve', not both")
    if "tone_curve" in table:
        curve = table["tone_curve"]
        ok = isinstance(curve, list) and len(curve) >= 2 and all(
            isinstance(p, list) and len(p) == 2 and all(isinstance(v, (int, float)) and not isinstance(v, bool)
                                                         and 0.0 <= v <= 1.0 for v in p) for p in curve)
        pairs = tuple((float(a), float(b)) for a, b in curve) if ok else ()
        if not ok or any(b[0] <= a[0] or b[1] <= a[1] for a, b in itertools.pairwise(pairs)):
            raise where.error("'tone_curve' must be two or more [gray, linear] pairs in [0, 1], both increasing")
        return Tone(curve=pairs)
    if "gamma" in table:
        gamma = where.number(table, "gamma")
        if not 0.2 <= gamma <= 5.0:
            raise where.error(f"'gamma' must be within 0.2-5 (2.2 is usual), not {gamma:g}")
        return Tone(gamma=gamma)
    return Tone()


def _scan(where: _Where, table: dict, folder: Path) -> ScanEntry:
    _keys(where, table, _SCAN, _SCAN_REQUIRED)
    name, path = _file(where, table, folder)
    white = None
    if "paper_white" in table:
        white = where.number(table, "paper_white")
        if white > 1.0:
            raise where.error(f"'paper_white' is a fraction of full scale (0-1], not {white:g} "
                              "(8-bit gray 235 is 0.92)")
    return ScanEntry(name, path, where.number(table, "distance_mm"), where.number(table, "duration_s"),
                     where.number(table, "px_per_mm"), _tone(where, table), white)


def _video(where: _Where, table: dict, folder: Path) -> VideoEntry:
    _keys(where, table, _VIDEO, _VIDEO_REQUIRED)
    name, path = _file(where, table, folder)
    roi = None
    if "roi" in table:
        r = table["roi"]
        if not (isinstance(r, list) and len(r) == 4 and all(isinstance(v, int) and not isinstance(v, bool) for v in r)
                and r[0] >= 0 and r[1] >= 0 and r[2] > 0 and r[3] > 0):
            raise where.error(f"'roi' must be [x, y, width, height] in whole pixels (x, y >= 0), not {r!r}")
        roi = (r[0], r[1], r[2], r[3])
    radii = DEFAULT_RADII_MM
    if "radii_mm" in table:
        r = table["radii_mm"]
        if not (isinstance(r, list) and r and all(isinstance(v, (int, float)) and not isinstance(v, bool)
                                                  and math.isfinite(v) and v >= 0 for v in r)):
            raise where.error(f"'radii_mm' must be a list of radii >= 0 (mm), not {r!r}")
        radii = tuple(sorted(float(v) for v in r))
    return VideoEntry(name, path, where.number(table, "distance_mm"), where.number(table, "fps"),
                      where.number(table, "px_per_mm"), _tone(where, table), roi, radii)


def _flow(where: _Where, table: dict, folder: Path) -> FlowEntry:
    _keys(where, table, _FLOW, _FLOW_REQUIRED)
    command = where.number(table, "command", positive=False)
    if not 0.0 < command <= 1.0:
        raise where.error(f"'command' must be within (0, 1] of the regulator's output range, not {command:g}")
    return FlowEntry(_scan(where, {k: v for k, v in table.items() if k != "command"}, folder), command)


def _flow_settings(top: _Where, raw: dict, flows: tuple[FlowEntry, ...]) -> FlowSettings:
    given = [k for k in _FLOW_TOP if k in raw]
    if given and not flows:
        raise top.error(f"'{given[0]}' is given but there are no [[flow]] entries (bursts at several commands)")
    law = raw.get("flow_law", "linear")
    if law not in FLOW_LAWS:
        raise top.error(f"'flow_law' must be one of {', '.join(FLOW_LAWS)}, not {law!r}")
    min_command = None
    if "flow_min_command" in raw:
        min_command = top.number(raw, "flow_min_command")
        if min_command >= 1.0:
            raise top.error(f"'flow_min_command' must be within (0, 1) of the regulator's output, not {min_command:g}")
    lag_s = top.number(raw, "flow_lag_s", positive=False) if "flow_lag_s" in raw else 0.0
    if not 0.0 <= lag_s <= MAX_LAG_S:
        raise top.error(f"'flow_lag_s' must be within 0-{MAX_LAG_S:g} s (the regulator's dead time), not {lag_s:g}")
    return FlowSettings(law, min_command, lag_s)


def _one_distance(path: Path, flows: tuple[FlowEntry, ...]) -> None:
    """The law is the rate's ratio between commands at one standoff: every [[flow]] sheet at the first's."""
    for k, f in enumerate(flows, 1):
        if f.scan.distance_mm != flows[0].scan.distance_mm:
            raise _Where(path, f"[[flow]] {k} ").error(
                f"'distance_mm' is {f.scan.distance_mm:g} mm, but [[flow]] 1 is at {flows[0].scan.distance_mm:g} "
                "mm: shoot every flow burst at one distance")


def load_manifest(path: str | Path) -> Manifest:
    """Read and check a manifest; file paths in it are relative to its folder."""
    path = Path(path)
    top = _Where(path)
    if not path.is_file():
        raise top.error("no such file" if not path.exists() else "not a file")
    try:
        raw = tomllib.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError) as exc:
        raise top.error(f"cannot be read ({exc})") from None
    except tomllib.TOMLDecodeError as exc:
        raise top.error(f"not valid TOML ({exc})") from None
    _keys(top, raw, _TOP, ())
    folder = path.resolve().parent
    tables: dict[str, list[Any]] = {}
    for kind in ("scan", "video", "flow"):
        entries = raw.get(kind, [])
        if not isinstance(entries, list) or not all(isinstance(e, dict) for e in entries):
            raise top.error(f"'{kind}' must be a list of tables: write [[{kind}]]")
        tables[kind] = entries
    if not tables["scan"]:
        raise top.error("no [[scan]] entries: the calibration needs scanned bursts at three or more distances")
    scans = tuple(_scan(_Where(path, f"[[scan]] {k} "), t, folder) for k, t in enumerate(tables["scan"], 1))
    videos = tuple(_video(_Where(path, f"[[video]] {k} "), t, folder) for k, t in enumerate(tables["video"], 1))
    flows = tuple(_flow(_Where(path, f"[[flow]] {k} "), t, folder) for k, t in enumerate(tables["flow"], 1))
    _one_distance(path, flows)
    flow = _flow_settings(top, raw, flows)
    for key in ("name", "description"):
        if key in raw and not (isinstance(raw[key], str) and raw[key].strip()):
            raise top.error(f"'{key}' must be a non-empty string, not {raw[key]!r}")
    name = raw.get("name") or folder.name or "calibrated"
    return Manifest(path, name, raw.get("description", ""), scans, videos, flows, flow)
