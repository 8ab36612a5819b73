"""G-code (``postprocessors/gcode``) -> :class:`~paintcam.verify.readers.Readback`: the dialect of DESIGN.md
section 4 that paintcam emits."""

from __future__ import annotations

import re
from pathlib import Path

from .readback import Readback, ReadbackBuilder, ReadError, _error

__all__ = ["read_gcode"]


_WORD = re.compile(r"([A-Za-z])\s*([-+]?(?:\d+\.?\d*|\.\d+))")


def _gcode_file(path: Path, b: ReadbackBuilder, pos: list[float], state: dict, folder: Path, depth: int) -> None:
    b.files.append(str(path))
    try:
        text = path.read_text(encoding="ascii")
    except (OSError, UnicodeDecodeError) as exc:
        raise ReadError(f"{path}: cannot read ({exc})") from None
    for lineno, raw in enumerate(text.splitlines(), start=1):
        line = re.sub(r"\([^)]*\)", "", raw).split(";", 1)[0].strip()
        if not line or line == "%":
            continue
        m = re.fullmatch(r"o<([a-z0-9_]+)>\s*(call|sub|endsub)", line, flags=re.I)
        if m:
            name, verb = m.group(1).lower(), m.group(2).lower()
            if verb == "call":
                if depth > 4:
                    raise _error(path, lineno, raw, "subroutine calls nest too deep")
                sub = folder / f"{name}.ngc"
                if not sub.is_file():
                    raise _error(path, lineno, raw, f"calls {sub.name}, which is not beside it")
                _gcode_file(sub, b, pos, state, folder, depth + 1)
            continue
        words = _WORD.findall(line)
        if "".join(f"{a}{v}" for a, v in words).replace(" ", "") != line.replace(" ", ""):
            raise _error(path, lineno, raw, "not G-code paintcam emits")
        motion = None
        new = list(pos)
        dwell = None
        for letter, value in words:
            letter = letter.upper()
            val = float(value)
            if letter == "G":
                g = round(val, 1)
                if g in (0, 1):
                    motion = int(g)
                    state["mode"] = int(g)
                elif g == 4:
                    motion = 4
                elif g in (21, 90, 94, 17, 64):
                    pass
                else:
                    raise _error(path, lineno, raw, f"G{value} is not in paintcam's dialect")
            elif letter in "XYZ":
                new["XYZ".index(letter)] = val
            elif letter == "F":
                state["feed"] = val / 60.0
            elif letter == "P":
                dwell = val
            elif letter == "M":
                mm = int(val)
                if mm == 3:
                    b.spray(True)
                elif mm == 5:
                    b.spray(False)
                elif mm in (2, 30):
                    state["ended"] = True
                else:
                    raise _error(path, lineno, raw, f"M{value} is not in paintcam's dialect")
            else:
                raise _error(path, lineno, raw, f"word {letter} is not in paintcam's dialect")
        if motion == 4:
            if dwell is None:
                raise _error(path, lineno, raw, "G4 without P")
            b.dwell_at(dwell)
            continue
        if new != pos or motion in (0, 1):
            mode = motion if motion is not None else state.get("mode")
            if mode is None:
                raise _error(path, lineno, raw, "a move before any G0 or G1")
            if mode == 1 and state.get("feed") is None:
                raise _error(path, lineno, raw, "G1 before any F")
            pos[:] = new
            b.move((pos[0], pos[1], pos[2]), float("nan") if mode == 0 else state["feed"])


def read_gcode(paths: list[Path]) -> Readback:
    """G-code of DESIGN.md section 4: G0/G1 X Y Z F (mm/min), M3/M5, G4 P (s), o<name> call of a part file
    in the same folder. ``paths``: the main file (part files are read where it calls them)."""
    b = ReadbackBuilder()
    pos = [0.0, 0.0, 0.0]
    state: dict = {}
    _gcode_file(paths[0], b, pos, state, paths[0].parent, 0)
    if not state.get("ended"):
        raise ReadError(f"{paths[0]}: ends without M2 or M30")
    return b.build()
