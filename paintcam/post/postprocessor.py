"""Program -> program files: a Jinja template and a TOML profile per target (``postprocessors/<target>/``).

A target is data, not Python (STYLE.md 6): ``profile.toml`` declares units, number precision, file
extensions, controller limits (lines and points per file, blend), the identifier rules of the language and
the target's own options (I/O signal, tool and frame names); the templates place strings that this module
has already converted and rounded. A folder given with ``--post-dir`` adds targets or overrides shipped
ones; a profile with ``extends = "<target>"`` inherits that target's profile and may inherit its
templates with ``{% extends "<target>/<file>" %}``.

Every option of a profile is declared once, in :data:`FIELDS` (type, default, meaning); an unknown key, a
wrong type or a missing template variable is an error that names itself. Templates render with
``StrictUndefined``.

Before a line is written, the pre-flight checks (:func:`preflight`) refuse any speed, position or standoff
outside the cell's declared limits. Files are written to a temporary folder and moved into place whole.
"""

from __future__ import annotations

import math
import re
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ..base import InputError, data_dir, write_folder
from ..motion import Controller, controller_from_table
from . import orient
from .fit import FitSettings
from .program import Program, ProgramSettings

__all__ = ["FIELDS", "Emitted", "Flow", "Line", "flow_value", "Profile", "advisories", "emit", "identifier", "known_targets", "load_profile",
           "preflight", "render", "write_programs"]


class PostError(InputError):
    """A post-processor (profile or template) is wrong: the message names the file, key or line."""


# -- the profile ------------------------------------------------------------------------------------------

# key -> (type, default, meaning). Keys are "section.name" in the TOML file.
FIELDS: dict[str, tuple[type, Any, str]] = {
    "target.name": (str, "", "the target's name (its folder's name)"),
    "target.description": (str, "", "one line shown by paintcam post --help"),
    "target.language": (str, "", "the language, for the reader: gcode, abb_rapid, kuka_krl or ur_script"),
    "files.main": (list, [], "templates of one module: [[extension, template]], e.g. [['.src', 'program.src.j2']]"),
    "units.length": (str, "mm", "positions and blends: mm or m"),
    "units.speed": (str, "mm/s", "speeds: mm/s, mm/min or m/s"),
    "precision.length": (int, 3, "decimals of positions and blends, in units.length"),
    "precision.speed": (int, 2, "decimals of speeds, in units.speed"),
    "precision.time": (int, 3, "decimals of dwell times (s)"),
    "precision.angle": (int, 6, "decimals of orientations (quaternion, degrees, radians)"),
    "precision.trim_zeros": (bool, False, "drop trailing zeros (12.300 -> 12.3)"),
    "limits.max_lines": (int, 0, "most lines per file; longer programs are split into parts (0: no limit)"),
    "limits.max_moves": (int, 0, "most moves (points) per file (0: no limit)"),
    "limits.blend_mm": (float, 1.0, "largest blend (zone, approximation) radius, mm"),
    "limits.blend_fraction": (float, 0.4, "blend at most this fraction of the shorter neighbouring segment"),
    "limits.switch_blend_mm": (float, -1.0, "blend at a corner where the spray switches, mm (-1: limits.blend_mm; "
                               "0: an exact stop there, so the controller's blend arc takes no paint along)"),
    "limits.merge_speed_tolerance": (float, 0.01, "straight moves in a row whose speeds differ by at most this "
                                      "fraction become one move (0: never)"),
    "limits.chord_mm": (float, 0.2, "moves merged for the controller pass within this of the points they replace, mm"),
    "limits.min_speed_mm_s": (float, 0.01, "slowest speed the controller takes, mm/s"),
    "limits.min_move_time_s": (float, 0.0, "the shortest move the controller runs at its programmed speed (its "
                               "interpolation or look-ahead cycle), s; shorter ones are reported (0: no check)"),
    "limits.max_speed_mm_s": (float, 5000.0, "fastest speed the controller takes, mm/s"),
    "names.max_length": (int, 32, "longest identifier (module, routine) the language allows"),
    "names.first": (str, "A-Za-z", "characters an identifier may start with (a regex class)"),
    "names.chars": (str, "A-Za-z0-9_", "characters an identifier may hold (a regex class)"),
    "names.case": (str, "keep", "identifiers in upper, lower or keep case"),
    "names.reserved": (list, [], "reserved words the identifiers must avoid (compared case-insensitively)"),
    "names.part_suffix": (str, "_{:03d}", "the suffix of part k's identifier (a Python format)"),
    "comments.chars": (str, "A-Za-z0-9 _.,:;/+=#%@-", "characters comments may hold; others become '_'"),
    "comments.max_length": (int, 78, "longest comment"),
    "flow.output": (str, "", "the analog output the flow command goes to, in the target's own terms (G-code: "
                    "the M67 E number; RAPID: the signal name; KRL: the $ANOUT index; URScript: the standard "
                    "analog output's number); empty: the target takes no flow mode"),
    "flow.scale": (float, 1.0, "the value written at full command (e.g. 10 for a 0-10 V output in volts)"),
    "flow.resolution": (float, 0.0, "the output's smallest step, in its own units (a 12-bit 0-10 V output: "
                        "10/4095); commands are rounded to it (0: the precision's)"),
    "flow.precision": (int, 4, "decimals of the written value"),
    "flow.max_per_move": (int, 0, "most flow commands one move may carry (RAPID TriggL: 8 triggers; 0: no limit)"),
    "flow.cuts_moves": (bool, False, "a command along a move cuts it into pieces the controller plans as moves of "
                        "their own (G-code: M67 before each G1 piece); the fit cuts them itself and times the pieces"),
    "options": (dict, {}, "the target's own template variables (signal, tool and frame names ...)"),
    "choices": (dict, {}, "the values an option may take, e.g. travel = ['LIN', 'PTP'] (checked on load)"),
}
SECTIONS = sorted({k.split(".")[0] for k in FIELDS})


@dataclass(frozen=True)
class Profile:
    """A loaded profile: ``values`` (every FIELDS key), ``options``, where it came from, and the template
    search folders (its own first, then those of the profile it extends)."""

    name: str
    values: dict[str, Any]
    options: dict[str, Any]
    source: Path
    template_dirs: tuple[Path, ...]
    controller: Controller = field(default_factory=Controller)   # [controller]: the model paintcam verify runs the program through

    def __getitem__(self, key: str) -> Any:
        return self.values[key]


def _flatten(table: dict, where: str) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for section, body in table.items():
        if section == "extends":
            continue
        if section in ("options", "choices", "controller"):
            if not isinstance(body, dict):
                raise PostError(f"{where}: [{section}] must be a table")
            out[section] = body
            continue
        if section not in SECTIONS:
            raise PostError(f"{where}: unknown section [{section}]; valid: {', '.join('[' + s + ']' for s in SECTIONS)}, "
                            "extends")
        if not isinstance(body, dict):
            raise PostError(f"{where}: '{section}' must be a table [{section}]")
        for key, value in body.items():
            full = f"{section}.{key}"
            if full not in FIELDS:
                valid = sorted(k.split(".", 1)[1] for k in FIELDS if k.startswith(section + "."))
                raise PostError(f"{where}: unknown key '{full}'; valid keys of [{section}]: {', '.join(valid)}")
            out[full] = value
    return out


def _check_type(where: str, key: str, value: Any, kind: type) -> Any:
    if kind is float and isinstance(value, int) and not isinstance(value, bool):
        value = float(value)
    if kind is int and isinstance(value, bool) or not isinstance(value, kind):
        raise PostError(f"{where}: '{key}' must be {kind.__name__}, not {type(value).__name__} {value!r}")
    if kind is float and not math.isfinite(value):
        raise PostError(f"{where}: '{key}' must be finite, not {value!r}")
    return value


def _search_dirs(post_dir: str | Path | None) -> list[Path]:
    dirs = []
    if post_dir is not None:
        p = Path(post_dir)
        if not p.is_dir():
            raise InputError(f"--post-dir '{p}': not a folder")
        dirs.append(p)
    dirs.append(data_dir("postprocessors"))
    return dirs


def known_targets(post_dir: str | Path | None = None) -> list[str]:
    names = set()
    for d in _search_dirs(post_dir):
        names |= {p.parent.name for p in d.glob("*/profile.toml")}
    return sorted(names)


def _raw(target: str, dirs: list[Path], skip: int = 0) -> tuple[dict, Path, int]:
    for i, d in enumerate(dirs[skip:], start=skip):
        f = d / target / "profile.toml"
        if f.is_file():
            try:
                return tomllib.loads(f.read_text(encoding="utf-8")), f, i
            except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
                raise PostError(f"{f}: not valid TOML ({exc})") from None
            except OSError as exc:
                raise PostError(f"{f}: cannot be read ({exc})") from None
    raise PostError(f"unknown target '{target}'; known: {', '.join(known_targets(dirs[0] if len(dirs) > 1 else None))}")


def load_profile(target: str, post_dir: str | Path | None = None) -> Profile:
    """The profile of ``target``: the user's folder first, then the shipped ones; ``extends`` chains."""
    if not re.fullmatch(r"[A-Za-z0-9_-]+", target):
        raise InputError(f"--target '{target}': a target is a folder name (letters, digits, _ and -)")
    dirs = _search_dirs(post_dir)
    chain: list[tuple[dict, Path]] = []
    name, skip = target, 0
    while True:
        raw, src, idx = _raw(name, dirs, skip)
        chain.append((raw, src))
        base = raw.get("extends")
        if base is None:
            break
        if not isinstance(base, str):
            raise PostError(f"{src}: 'extends' must be a target name")
        # a user's profile may extend the shipped one of the same name
        skip = idx + 1 if base == name else 0
        name = base
        if len(chain) > 8:
            raise PostError(f"{src}: 'extends' loops ({' -> '.join(str(s) for _, s in chain)})")
    values = {k: (v[1] if not isinstance(v[1], (list, dict)) else type(v[1])(v[1])) for k, v in FIELDS.items()}
    options: dict[str, Any] = {}
    choices: dict[str, list] = {}
    declared: dict[str, Path] = {}
    controller_table: dict[str, Any] = {}
    for raw, src in reversed(chain):   # base first, the user's last
        flat = _flatten(raw, str(src))
        for key, value in flat.items():
            if key == "controller":
                controller_table.update(value)
                continue
            if key == "choices":
                for ck, cv in value.items():
                    if not isinstance(cv, list) or not cv:
                        raise PostError(f"{src}: 'choices.{ck}' must list the values option '{ck}' may take")
                    choices[ck] = cv
                continue
            if key == "options":
                for ok, ov in value.items():
                    if ok in options and type(options[ok]) is not type(ov) and not (
                            isinstance(options[ok], float) and isinstance(ov, int)):
                        raise PostError(f"{src}: 'options.{ok}' must be {type(options[ok]).__name__} "
                                        f"(as {declared[ok]} declares it), not {type(ov).__name__} {ov!r}")
                    if isinstance(ov, float) and not math.isfinite(ov):
                        raise PostError(f"{src}: 'options.{ok}' must be finite, not {ov!r}")
                    if ok not in options:
                        declared[ok] = src
                    options[ok] = float(ov) if isinstance(options.get(ok), float) else ov
                continue
            values[key] = _check_type(str(src), key, value, FIELDS[key][0])
    src = chain[0][1]
    for ck, allowed in choices.items():
        if ck not in options:
            raise PostError(f"{src}: 'choices.{ck}' names no option of [options]")
        if options[ck] not in allowed:
            raise PostError(f"{src}: 'options.{ck}' is {options[ck]!r}; it must be one of "
                            f"{', '.join(repr(a) for a in allowed)}")
    _validate(values, src)
    values["target.name"] = target
    try:
        controller = controller_from_table(controller_table, str(src)) if controller_table else Controller()
    except (TypeError, ValueError) as exc:
        raise PostError(str(exc)) from None
    if values["target.language"] == "kuka_krl" and controller_table and not 1 <= controller.lookahead_moves <= 5:
        raise PostError(f"{src}: [controller] lookahead_moves = {controller.lookahead_moves}: the program sets "
                        "$ADVANCE to it, which KRL takes from 1 to 5")
    # templates: "<target>/<template>" under each profile's root, or "<template>" in the folders of the
    # profiles it extends (a variant under another name uses its base's templates)
    dirs = [s.parent.parent for _, s in chain] + [s.parent for _, s in chain]
    return Profile(target, values, options, src, tuple(dict.fromkeys(dirs)), controller)


def _validate(v: dict[str, Any], src: Path) -> None:
    def bad(key: str, what: str) -> PostError:
        return PostError(f"{src}: '{key}' {what}, not {v[key]!r}")

    if v["units.length"] not in ("mm", "m"):
        raise bad("units.length", "must be mm or m")
    if v["units.speed"] not in ("mm/s", "mm/min", "m/s"):
        raise bad("units.speed", "must be mm/s, mm/min or m/s")
    for key in ("precision.length", "precision.speed", "precision.time", "precision.angle"):
        if not 0 <= v[key] <= 9:
            raise bad(key, "must be 0 to 9 decimals")
    for key in ("limits.max_lines", "limits.max_moves"):
        if v[key] < 0:
            raise bad(key, "must be >= 0 (0: no limit)")
    if v["limits.max_lines"] and v["limits.max_lines"] < 50:
        raise bad("limits.max_lines", "must be at least 50 (a part's header and footer need room)")
    for key in ("limits.blend_mm", "limits.min_speed_mm_s", "limits.max_speed_mm_s"):
        if v[key] < 0 or (key != "limits.blend_mm" and v[key] == 0):
            raise bad(key, "must be positive")
    if not 0 <= v["limits.merge_speed_tolerance"] <= 0.1:
        raise bad("limits.merge_speed_tolerance", "must be within 0 to 0.1")
    if not 0 <= v["limits.blend_fraction"] <= 0.5:
        raise bad("limits.blend_fraction", "must be within 0 to 0.5")
    if v["names.case"] not in ("upper", "lower", "keep"):
        raise bad("names.case", "must be upper, lower or keep")
    if v["names.max_length"] < 8:
        raise bad("names.max_length", "must be at least 8")
    for key in ("limits.chord_mm", "limits.min_move_time_s", "flow.resolution"):
        if v[key] < 0:
            raise bad(key, "must be >= 0")
    if v["limits.switch_blend_mm"] < 0 and v["limits.switch_blend_mm"] != -1:
        raise bad("limits.switch_blend_mm", "must be >= 0, or -1 (limits.blend_mm)")
    if v["limits.min_speed_mm_s"] > v["limits.max_speed_mm_s"]:
        raise bad("limits.min_speed_mm_s", f"must not exceed limits.max_speed_mm_s ({v['limits.max_speed_mm_s']:g})")
    if v["flow.scale"] <= 0:
        raise bad("flow.scale", "must be positive")
    if not 0 <= v["flow.precision"] <= 9:
        raise bad("flow.precision", "must be 0 to 9 decimals")
    for key in ("flow.max_per_move", "comments.max_length"):
        if v[key] < 0:
            raise bad(key, "must be >= 0")
    if not all(isinstance(w, str) for w in v["names.reserved"]):
        raise bad("names.reserved", "must be a list of strings")
    for key in ("names.first", "names.chars", "comments.chars"):
        try:
            re.compile(f"[{v[key]}]")
        except re.error:
            raise bad(key, "must be the inside of a regex character class, such as A-Za-z0-9_") from None
    try:
        v["names.part_suffix"].format(1)
    except (ValueError, IndexError, KeyError):
        raise bad("names.part_suffix", "must be a Python format of the part's number, such as _{:03d}") from None
    files = v["files.main"]
    if not files or not all(isinstance(f, list) and len(f) == 2 and all(isinstance(s, str) for s in f) for f in files):
        raise PostError(f"{src}: 'files.main' must list [extension, template] pairs, e.g. [['.ngc', 'program.ngc.j2']]")
    if v["target.language"] not in ("gcode", "abb_rapid", "kuka_krl", "ur_script"):
        raise bad("target.language", "must be gcode, abb_rapid, kuka_krl or ur_script (the reader to use)")


# -- names and numbers ------------------------------------------------------------------------------------

def identifier(text: str, profile: Profile, room: int = 0) -> str:
    """A valid identifier of the profile's language built from a user's string (a job name): characters
    outside ``names.chars`` become '_', a bad first character gets a 'p' in front, reserved words get
    '_job' after them, and the result leaves ``room`` characters for a suffix within ``names.max_length``."""
    v = profile.values
    # the case first, so that a lower-case-only language keeps "Demo" as "demo", not "_emo"
    s = {"upper": text.upper(), "lower": text.lower(), "keep": text}[v["names.case"]]
    s = re.sub(f"[^{v['names.chars']}]", "_", s) or "job"
    s = re.sub("_+", "_", s).strip("_") or "job"
    if not re.match(f"[{v['names.first']}]", s):
        s = {"upper": "P", "lower": "p", "keep": "p"}[v["names.case"]] + s
    s = s[: max(1, v["names.max_length"] - room - 4)]
    if s.lower() in {w.lower() for w in v["names.reserved"]}:
        s += "_JOB" if v["names.case"] == "upper" else "_job"
    return s[: v["names.max_length"] - room]


def _comment(text: str, profile: Profile) -> str:
    v = profile.values
    return re.sub(f"[^{v['comments.chars']}]", "_", str(text))[: v["comments.max_length"]]


def _fmt(x: float, decimals: int, trim: bool) -> str:
    s = f"{round(x, 9) + 0.0:.{decimals}f}"   # float noise first (see _lines)
    if s.startswith("-") and float(s) == 0.0:
        s = s[1:]
    if trim and "." in s:
        s = s.rstrip("0").rstrip(".")
        if s in ("", "-"):
            s = "0"
    return s


_LENGTH = {"mm": 1.0, "m": 1e-3}
_SPEED = {"mm/s": 1.0, "mm/min": 60.0, "m/s": 1e-3}


@dataclass
class Line:
    """One instruction as a template sees it: ``op`` and strings already in the profile's units and
    precision (``x y z`` position, ``v`` speed, ``r`` blend, ``t`` dwell, ``text`` comment), ``n`` the
    move's number in its file (1-based), ``v_new`` whether the speed differs from the previous move's in
    this file, and the raw values in mm, mm/s and s."""

    op: str
    x: str = ""
    y: str = ""
    z: str = ""
    v: str = ""
    r: str = ""
    t: str = ""
    text: str = ""
    n: int = 0
    v_new: bool = True
    kind: str = ""
    xyz_mm: tuple = ()
    speed_mm_s: float = 0.0
    blend_mm: float = 0.0
    time_s: float = 0.0
    flows: list[Flow] = field(default_factory=list)


@dataclass
class Flow:
    """A flow command along a move as a template sees it: ``at`` (distance from the move's start, in
    units.length, formatted), ``value`` (the output's value, formatted: command x flow.scale, rounded to
    flow.resolution), ``to_end`` (distance left to the move's end point, formatted, for targets whose triggers
    count back from the end), and the raw ``at_mm``, ``to_end_mm``, ``command`` (0-1)."""

    at: str
    value: str
    to_end: str
    at_mm: float
    to_end_mm: float
    command: float


def flow_value(command: float, profile: Profile, least: float = 0.0) -> float:
    """The value written for ``command`` (0-1): scaled to the output and rounded to its resolution, never
    below ``least`` (the regulator's least working command) if the command is not (rounded down there, the
    regulator would shut)."""
    scale = profile["flow.scale"]
    v = command * scale
    res = profile["flow.resolution"]
    if res <= 0:
        return v
    out = round(v / res) * res
    if command >= least > 0 and out < least * scale - 1e-12:
        out = math.ceil(least * scale / res - 1e-9) * res
    return out


def _lines(program: Program, profile: Profile) -> list[Line]:
    """Format every instruction. A move's speed is recomputed from the rounded positions and the move's
    time, so that the time of every emitted move is the time the motion takes there. Spray switches with no
    move or dwell between them take no time: only the last of such a run is kept, and none if it switches to
    the state already in force (a target synchronises one output with the move before it)."""
    v = profile.values
    lf, sf = _LENGTH[v["units.length"]], _SPEED[v["units.speed"]]
    pl, ps, pt, trim = v["precision.length"], v["precision.speed"], v["precision.time"], v["precision.trim_zeros"]
    q = 10.0 ** pl
    out: list[Line] = []
    prev = None
    vmin, vmax = v["limits.min_speed_mm_s"], v["limits.max_speed_mm_s"]
    least = float(program.meta.get("flow", {}).get("min_command", 0.0))   # flow mode: the regulator's least
    state = settled = False   # the spray state after the kept lines; in force before the current run of switches
    for ins in program.instructions:
        op = ins.op
        if op in ("SprayOn", "SprayOff"):
            if not (out and out[-1].op in ("SprayOn", "SprayOff")):
                settled = state
            while out and out[-1].op in ("SprayOn", "SprayOff"):
                out.pop()
            state = op == "SprayOn"
            if state != settled:
                out.append(Line(op))
            continue
        if op in ("MoveL", "MoveJ"):
            # rounded, in profile units; float noise first (241.31249999999997 and 241.3125000000001 are one
            # coordinate of one straight line: rounded apart, they would put a 1 um kink into it, which a
            # controller blends as a corner)
            xr = tuple(round(round(c * lf, 9) * q) / q for c in ins.xyz_mm)
            speed = ins.speed_mm_s
            if prev is not None and ins.time_s > 0:
                speed = math.dist(xr, prev) / lf / ins.time_s
            speed = min(max(speed, vmin), vmax)
            length = math.dist(xr, prev) / lf if prev is not None else 0.0
            flows = [Flow(_fmt(a * lf, pl, trim), _fmt(flow_value(c, profile, least), v["flow.precision"], trim),
                          _fmt(max(length - a, 0.0) * lf, pl, trim), a, max(length - a, 0.0), c)
                     for a, c in getattr(ins, "flow", ())]
            out.append(Line(op, *(_fmt(c, pl, trim) for c in xr), v=_fmt(speed * sf, ps, trim),
                            r=_fmt(ins.blend_mm * lf, pl, trim), kind=ins.kind, xyz_mm=ins.xyz_mm,
                            speed_mm_s=speed, blend_mm=ins.blend_mm, time_s=ins.time_s, flows=flows))
            prev = xr
        elif op == "Dwell":
            if round(ins.time_s, pt) > 0:   # a dwell shorter than the precision is left out
                out.append(Line(op, t=_fmt(ins.time_s, pt, trim), time_s=ins.time_s))
        elif op == "Comment":
            out.append(Line(op, text=_comment(ins.text, profile)))
        else:
            out.append(Line(op))
    return out


def _number_moves(lines: list[Line]) -> None:
    n, last_v = 0, None
    for ln in lines:
        if ln.op in ("MoveL", "MoveJ"):
            n += 1
            ln.n = n
            if ln.op == "MoveL":
                # a travel move (G0, PTP) does not change the straight moves' modal speed
                ln.v_new = ln.v != last_v
                last_v = ln.v


# -- pre-flight --------------------------------------------------------------------------------------------

@dataclass(frozen=True)
class Finding:
    kind: str
    move: int
    xyz_mm: tuple[float, float, float]
    detail: str

    def __str__(self) -> str:
        x, y, z = self.xyz_mm
        return f"{self.kind} at move {self.move} ({x:.1f}, {y:.1f}, {z:.1f}) mm: {self.detail}"


def preflight(program: Program, cell, profile: Profile | None = None) -> list[Finding]:
    """Every move against the cell's declared limits: speed (per axis on a gantry, along the path on a
    robot, 0.1 % tolerance for rounding), position (gantry travel or the robot's envelope) and standoff
    (at least the safety minimum); and against the profile's controller speed range."""
    moves = program.moves
    if not moves:
        return []
    xyz = np.array([m.xyz_mm for m in moves])
    v = np.array([m.speed_mm_s for m in moves])
    out: list[Finding] = []

    def add(kind: str, idx: np.ndarray, detail) -> None:
        for i in idx[:20]:
            out.append(Finding(kind, int(i) + 1, tuple(float(c) for c in xyz[i]), detail(int(i))))

    d = np.diff(xyz, axis=0, prepend=xyz[:1])
    length = np.linalg.norm(d, axis=1)
    u = np.divide(d, length[:, None], out=np.zeros_like(d), where=length[:, None] > 0)
    lim = np.asarray(cell.limits.speed_mm_s, float)
    if cell.limits.isotropic:
        over = np.flatnonzero(v > lim[0] * 1.001)
        add("speed", over, lambda i: f"{v[i]:.1f} mm/s > the cell's {lim[0]:g} mm/s")
    else:
        axis_v = np.abs(u) * v[:, None]
        over = np.flatnonzero((axis_v > lim * 1.001).any(axis=1))
        add("speed", over, lambda i: f"axis speeds {np.round(axis_v[i], 1).tolist()} mm/s > {lim.tolist()} mm/s")
    box = cell.travel_mm if cell.kind == "gantry" else cell.envelope_mm
    if box is not None:
        lo, hi = np.array([b[0] for b in box]), np.array([b[1] for b in box])
        out_box = np.flatnonzero(((xyz < lo - 1e-6) | (xyz > hi + 1e-6)).any(axis=1))
        what = "axis travel" if cell.kind == "gantry" else "work envelope"
        add("position", out_box, lambda i: f"outside the cell's {what} {[list(b) for b in box]} mm")
    low = np.flatnonzero(xyz[:, 2] < cell.min_standoff_mm - 1e-6)
    add("standoff", low, lambda i: f"standoff {xyz[i, 2]:.2f} mm < the safety minimum {cell.min_standoff_mm:g} mm")
    if profile is not None:
        lo_v, hi_v = profile["limits.min_speed_mm_s"], profile["limits.max_speed_mm_s"]
        timed = np.array([m.time_s > 0 for m in moves])
        bad = np.flatnonzero(timed & ((v < lo_v * 0.999) | (v > hi_v * 1.001)))
        add("controller speed", bad, lambda i: f"{v[i]:.3f} mm/s outside the controller's {lo_v:g}-{hi_v:g} mm/s "
            f"(profile limits.min_speed_mm_s, max_speed_mm_s)")
    flowing = [i for i, m in enumerate(moves) if getattr(m, "flow", ())]
    if flowing and profile is not None and not profile["flow.output"]:
        add("flow", np.array(flowing[:1]), lambda i: f"target {profile.name} declares no flow output ([flow] "
            "output in its profile): it cannot run a --modulate flow program")
    low = float(program.meta.get("flow", {}).get("min_command", 0.0))
    most = profile["flow.max_per_move"] if profile is not None else 0
    for i in flowing:
        m = moves[i]
        cmds = [c for _, c in m.flow]
        if any(not (c == 0.0 or low - 1e-9 <= c <= 1.0 + 1e-9) for c in cmds):
            add("flow", np.array([i]), lambda i, cmds=cmds: f"flow command(s) {[round(c, 4) for c in cmds]} "
                f"outside 0 (off) and the regulator's {low:g}-1 of its range")
        if most and len(cmds) > most:
            add("flow", np.array([i]), lambda i, n=len(cmds): f"{n} flow commands on one move, more than the "
                f"target's {most} (profile flow.max_per_move)")
    return out


# -- rendering ---------------------------------------------------------------------------------------------

def _environment(profile: Profile):
    import jinja2

    loader = jinja2.FileSystemLoader([str(d) for d in profile.template_dirs])
    return jinja2.Environment(loader=loader, undefined=jinja2.StrictUndefined, keep_trailing_newline=True,
                              trim_blocks=True, lstrip_blocks=True, autoescape=False)


def _frames(program: Program, cell, profile: Profile) -> dict[str, Any]:
    """The canvas frame in the robot's base frame, and the tool's painting orientation in the canvas frame,
    in every notation (profile precision)."""
    v = profile.values
    lf, pa, pl, trim = _LENGTH[v["units.length"]], v["precision.angle"], v["precision.length"], v["precision.trim_zeros"]

    def notations(r: np.ndarray, t_mm: np.ndarray) -> dict[str, Any]:
        return {
            "xyz": [_fmt(c * lf, pl, trim) for c in t_mm],
            "quat": [_fmt(c, pa, trim) for c in orient.quaternion(r)],
            "abc": [_fmt(c, pa, trim) for c in orient.abc_deg(r)],
            "rotvec": [_fmt(c, pa, trim) for c in orient.rotvec(r)],
            "rpy": [_fmt(c, pa, trim) for c in orient.rpy_deg(r)],
        }

    if cell is not None and cell.kind == "robot":
        r_cb = orient.from_rpy_deg(*cell.base_rpy_deg)            # canvas <- base
        t_cb = np.asarray(cell.base_xyz_mm, float)
        r_bc, t_bc = r_cb.T, -r_cb.T @ t_cb                       # base <- canvas
    else:
        r_bc, t_bc = np.eye(3), np.zeros(3)
    tcp = np.asarray(cell.tcp_mm if cell is not None else (0.0, 0.0, 0.0), float)
    return {"canvas": notations(r_bc, t_bc), "tool": notations(orient.spray_down(), np.zeros(3)),
            "tcp": notations(np.eye(3), tcp)}


def _limits(cell, profile: Profile) -> dict[str, str]:
    """The cell's acceleration and jerk along the path (the smallest axis's on a gantry), in the profile's
    length unit per s^2 and s^3, and its speed in the profile's speed unit: for targets that take them."""
    v = profile.values
    lf, sf, pl, trim = _LENGTH[v["units.length"]], _SPEED[v["units.speed"]], v["precision.length"], v["precision.trim_zeros"]
    if cell is None:
        return {}
    lim = cell.limits
    # accel_m_s2, jerk_m_s3: for controllers that take them in SI whatever the position unit (KUKA's $ACC.CP
    # in m/s^2 beside positions in mm), to 1 mm/s^2 and 1 mm/s^3
    return {"speed": _fmt(min(lim.speed_mm_s) * sf, v["precision.speed"], trim),
            "accel": _fmt(min(lim.accel_mm_s2) * lf, pl, trim), "jerk": _fmt(min(lim.jerk_mm_s3) * lf, pl, trim),
            "accel_m_s2": _fmt(min(lim.accel_mm_s2) * 1e-3, 3, trim),
            "jerk_m_s3": _fmt(min(lim.jerk_mm_s3) * 1e-3, 3, trim)}


def _chunks(lines: list[Line], size: int, max_moves: int) -> list[list[Line]]:
    """Parts of at most ``size`` instructions and ``max_moves`` moves, cut between instructions but never
    before a spray switch, and where possible (within the part's last quarter) where the machine is quiet:
    after a spray-off or an exact stop, not inside a blended painting stroke."""
    def quiet_cut(cur: list[Line]) -> int:
        for j in range(len(cur) - 1, max(0, len(cur) - 1 - len(cur) // 4), -1):
            if j + 1 < len(cur) and cur[j + 1].op in ("SprayOn", "SprayOff"):
                continue
            if cur[j].op == "SprayOff" or (cur[j].op in ("MoveL", "MoveJ") and cur[j].blend_mm == 0.0):
                return j + 1
        return len(cur)

    parts, cur, moves = [], [], 0
    for ln in lines:
        is_move = ln.op in ("MoveL", "MoveJ")
        # a spray switch stays in the file of the move before it (a target may synchronise it with that move)
        if cur and ln.op not in ("SprayOn", "SprayOff") and (len(cur) >= size or (is_move and max_moves and moves >= max_moves)):
            k = quiet_cut(cur)
            parts.append(cur[:k])
            cur = cur[k:]
            moves = sum(c.op in ("MoveL", "MoveJ") for c in cur)
        cur.append(ln)
        moves += is_move
    if cur:
        parts.append(cur)
    return parts


@dataclass(frozen=True)
class Emitted:
    """Rendered files: name -> text, the main module's name first."""

    target: str
    files: dict[str, str]
    parts: int
    main: str = ""          # the file to load or to verify (the main module's first template's)
    findings: tuple = ()
    meta: dict = field(default_factory=dict)


def render(program: Program, profile: Profile, cell=None, job_name: str | None = None) -> Emitted:
    """Render ``program`` with ``profile``'s templates; split it into parts at the profile's limits."""
    import jinja2

    v = profile.values
    env = _environment(profile)
    suffix_room = len(v["names.part_suffix"].format(999))
    job = identifier(job_name or program.name, profile, room=suffix_room)
    lines = _lines(program, profile)
    frames = _frames(program, cell, profile)
    templates = []
    for ext, tname in v["files.main"]:
        full = f"{profile.name}/{tname}"
        try:
            try:
                templates.append((ext, env.get_template(full), full))
            except jinja2.TemplateNotFound:
                templates.append((ext, env.get_template(tname), tname))
        except jinja2.TemplateNotFound:
            raise PostError(f"{profile.source}: template '{tname}' (files.main) not found in "
                            f"{', '.join(str(d / profile.name) for d in profile.template_dirs)}") from None
        except jinja2.TemplateSyntaxError as exc:
            raise PostError(f"{exc.filename or full}: line {exc.lineno}: {exc.message}") from None
    context = {"program": program, "layers": program.layers, "opt": profile.options, "profile": v,
               "controller": profile.controller,
               "job": job, "frames": frames, "cell": _comment(cell.name if cell is not None else program.cell, profile),
               "valve_on_delay_s": program.valve_on_delay_s, "valve_off_delay_s": program.valve_off_delay_s,
               "time_s": _fmt(program.time_s, 1, False), "n_moves": len(program.moves),
               "limits": _limits(cell, profile)}

    def one(mode: str, name: str, body: list[Line], parts: list[str], index: int) -> dict[str, str]:
        _number_moves(body)
        out = {}
        for ext, tpl, full in templates:
            try:
                out[name + ext] = tpl.render(**context, mode=mode, name=name, body=body, parts=parts, index=index)
            except jinja2.UndefinedError as exc:
                raise PostError(f"{full}: {exc.message} (the template uses a variable that is not defined)") from None
            except jinja2.TemplateError as exc:
                raise PostError(f"{full}: {exc}") from None
            except (TypeError, ValueError, KeyError, AttributeError) as exc:
                raise PostError(f"{full}: {type(exc).__name__}: {exc}") from None
        return out

    def max_lines_of(files: dict[str, str]) -> int:
        return max(t.count("\n") + (0 if t.endswith("\n") else 1) for t in files.values())

    limit, max_moves = v["limits.max_lines"], v["limits.max_moves"]
    if (not limit or len(lines) < limit // 2) and (not max_moves or len(program.moves) <= max_moves):
        single = one("single", job, lines, [], 0)
        if not limit or max_lines_of(single) <= limit:
            return Emitted(profile.name, dict(sorted(single.items())), 1, main=job + v["files.main"][0][0])
    # split: parts of `size` instructions, shrunk until every file fits
    size = max(1, limit - 40) if limit else len(lines)
    for _ in range(8):
        chunks = _chunks(lines, size, max_moves)
        names = [job + v["names.part_suffix"].format(k + 1) for k in range(len(chunks))]
        files = one("main", job, [], names, 0)
        for k, (nm, body) in enumerate(zip(names, chunks), start=1):
            files.update(one("part", nm, body, names, k))
        worst = max_lines_of(files)
        if not limit or worst <= limit:
            return Emitted(profile.name, dict(sorted(files.items())), len(chunks), main=job + v["files.main"][0][0])
        if max_lines_of({k: t for k, t in files.items() if not k.startswith(job + v["names.part_suffix"][:1])}) > limit:
            raise PostError(f"{profile.source}: the main module alone needs {worst} lines, more than "
                            f"limits.max_lines = {limit}")
        # from the largest part as cut (the moves' limit may have cut shorter than ``size``)
        size = max(1, int(min(size, max(len(c) for c in chunks)) * (limit / worst) * 0.97))
    raise PostError(f"{profile.source}: could not split the program within limits.max_lines = {limit}")


def write_programs(folder: str | Path, emitted: Emitted) -> list[Path]:
    """Write every file of ``emitted`` into ``folder`` (replaced whole, :func:`paintcam.base.write_folder`):
    ``folder`` holds either the old complete programs or the new complete ones, never a half-written file."""
    return write_folder(folder, {name: text.encode("ascii") for name, text in emitted.files.items()})


def advisories(program: Program, profile: Profile) -> list[str]:
    """What the controller may not run as programmed, without refusing the program: moves shorter in time
    than ``limits.min_move_time_s`` (a controller that cannot plan them at speed slows down there, and the
    paint piles up)."""
    cycle = profile["limits.min_move_time_s"]
    if cycle <= 0:
        return []
    timed = [m for m in program.moves if m.time_s > 0]
    short = [m for m in timed if m.time_s < cycle and m.kind == "paint"]
    if not short:
        return []
    worst = max(short, key=lambda m: m.speed_mm_s)
    return [f"{profile.name}: {len(short):,} of {len(timed):,} moves ({100 * len(short) / len(timed):.1f} %) paint in "
            f"less than the controller's {1000 * cycle:g} ms (limits.min_move_time_s), up to {worst.speed_mm_s:.0f} mm/s; "
            "if it slows down there it over-paints: a lower --vmax-mm-s gives longer moves"]


def program_settings(profile: Profile, cell, switch_blend: bool = True) -> ProgramSettings:
    """How ``profile``'s target wants its moves built (blends, merges) on ``cell``; ``switch_blend``
    False: the blends at spray switches are like any other (before ``limits.switch_blend_mm``)."""
    switch = profile["limits.switch_blend_mm"] if switch_blend else -1.0
    return ProgramSettings(blend_mm=profile["limits.blend_mm"], blend_fraction=profile["limits.blend_fraction"],
                           travel_speed_mm_s=min(cell.limits.speed_mm_s) / 4.0,
                           merge_speed_tolerance=profile["limits.merge_speed_tolerance"],
                           switch_blend_mm=profile["limits.blend_mm"] if switch < 0 else switch)


def fit_settings(profile: Profile) -> FitSettings:
    """How :func:`~paintcam.post.fit_to_controller` fits a program to ``profile``'s controller."""
    res = profile["flow.resolution"] / profile["flow.scale"] if profile["flow.scale"] > 0 else 0.0
    return FitSettings(chord_mm=profile["limits.chord_mm"], min_speed_mm_s=profile["limits.min_speed_mm_s"],
                       max_speed_mm_s=profile["limits.max_speed_mm_s"], flow_per_move=profile["flow.max_per_move"],
                       flow_resolution=res,
                       flow_cut_blend_mm=profile["limits.blend_mm"] if profile["flow.cuts_moves"] else -1.0)


def emit(program: Program, target: str, cell, post_dir: str | Path | None = None,
         job_name: str | None = None) -> Emitted:
    """Profile, pre-flight checks, render: refuses to render a program with a finding; ``advisories``
    go into ``Emitted.meta["warnings"]``."""
    profile = load_profile(target, post_dir)
    findings = preflight(program, cell, profile)
    if findings:
        more = f" (and {len(findings) - 1} more)" if len(findings) > 1 else ""
        raise InputError(f"target {target}: pre-flight check failed: {findings[0]}{more}; nothing was written")
    emitted = render(program, profile, cell, job_name)
    emitted.meta["warnings"] = advisories(program, profile)
    emitted.meta["controller"] = profile.controller.as_dict()
    return emitted
