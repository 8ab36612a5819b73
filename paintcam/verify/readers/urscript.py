"""URScript (``postprocessors/ur_script``) -> :class:`~paintcam.verify.readers.Readback`, for ``paintcam verify``.

Reads exactly the subset the ur_script template emits, one statement per line:

- ``def NAME():`` ... ``end``: the main program (the first file) and, in a split program, one function per
  part file ``NAME.script`` beside it, read where the main calls it with ``NAME()``;
- ``global FEATURE = p[x, y, z, rx, ry, rz]``: the canvas frame in the robot base (m, rotation vector);
- ``set_tcp(p[...])``; ``textmsg("...")``; ``# comments``;
- ``movep|movel(pose_trans(FEATURE, p[x, y, z, rx, ry, rz]), a=A, v=V, r=R)``: a move in the canvas frame
  (m) at the tool speed V (m/s); ``movej(...)`` the same at joint speed: its tool speed is NaN;
- ``set_standard_digital_out(n, True|False)`` (or the configurable or tool output): the spray; one output
  throughout. A switch between moves applies from the next move on (rows after it), as the controller
  executes it when the robot enters the previous move's blend;
- ``sleep(t)``: a dwell of t seconds.

Anything else is a :class:`~paintcam.verify.readers.ReadError` naming the file and line. Lengths come back in mm,
speeds in mm/s.
"""

from __future__ import annotations

import math
import re
from pathlib import Path

from .readback import Readback, ReadbackBuilder, ReadError

__all__ = ["read_urscript"]

_NUM = r"[-+]?(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?"
_POSE = rf"p\[\s*({_NUM})\s*,\s*({_NUM})\s*,\s*({_NUM})\s*,\s*({_NUM})\s*,\s*({_NUM})\s*,\s*({_NUM})\s*\]"
_NAME = r"[A-Za-z][A-Za-z0-9_]*"
_SPRAY_FUNCTIONS = ("set_standard_digital_out", "set_configurable_digital_out", "set_tool_digital_out")

_DEF = re.compile(rf"def\s+({_NAME})\s*\(\s*\)\s*:")
_END = re.compile(r"end")
_GLOBAL = re.compile(rf"global\s+({_NAME})\s*=\s*{_POSE}")
_TCP = re.compile(rf"set_tcp\(\s*{_POSE}\s*\)")
_MOVE = re.compile(rf"(movep|movel|movej)\(\s*pose_trans\(\s*({_NAME})\s*,\s*{_POSE}\s*\)\s*,"
                   rf"\s*a\s*=\s*({_NUM})\s*,\s*v\s*=\s*({_NUM})\s*,\s*r\s*=\s*({_NUM})\s*\)")
_SPRAY = re.compile(rf"({'|'.join(_SPRAY_FUNCTIONS)})\(\s*(\d+)\s*,\s*(True|False)\s*\)")
_SLEEP = re.compile(rf"sleep\(\s*({_NUM})\s*\)")
_TEXTMSG = re.compile(r'textmsg\(\s*"[^"\\]*"\s*\)')
_CALL = re.compile(rf"({_NAME})\(\s*\)")
_MAX_DEPTH = 4


def _error(path: Path, lineno: int, line: str, what: str) -> ReadError:
    return ReadError(f"{path}:{lineno}: {what}: {line.strip()[:80]!r}")


class _Reader:
    def __init__(self, folder: Path) -> None:
        self.b = ReadbackBuilder()
        self.folder = folder
        self.features: set[str] = set()
        self.output: tuple[str, int] | None = None
        self.active: list[str] = []   # the functions being read (a call to one of them is recursion)

    def file(self, path: Path, name: str | None, depth: int) -> None:
        """Read one file: a single ``def`` block (named ``name`` if given), comments around it."""
        self.b.files.append(str(path))
        try:
            text = path.read_text(encoding="ascii")
        except (OSError, UnicodeDecodeError) as exc:
            raise ReadError(f"{path}: cannot read ({exc})") from None
        inside: str | None = None
        done = False
        last = 0
        for lineno, raw in enumerate(text.splitlines(), start=1):
            last = lineno
            line = raw.strip()
            if not line or line.startswith("#"):
                continue
            if done:
                raise _error(path, lineno, raw, "a statement after the program's end")
            if inside is None:
                m = _DEF.fullmatch(line)
                if not m:
                    raise _error(path, lineno, raw, "expected 'def NAME():' before any statement")
                if name is not None and m.group(1) != name:
                    raise _error(path, lineno, raw, f"defines {m.group(1)}(), not {name}() as the file name says")
                inside = m.group(1)
                self.active.append(inside)
                continue
            if _END.fullmatch(line):
                self.active.pop()
                done = True
                continue
            self.statement(path, lineno, raw, line, depth)
        if inside is None:
            raise ReadError(f"{path}: holds no 'def NAME():' program")
        if not done:
            raise ReadError(f"{path}:{last}: 'def {inside}():' has no 'end'")

    def statement(self, path: Path, lineno: int, raw: str, line: str, depth: int) -> None:
        m = _MOVE.fullmatch(line)
        if m:
            verb, feature = m.group(1), m.group(2)
            if feature not in self.features:
                raise _error(path, lineno, raw, f"a move in '{feature}', which no 'global {feature} = p[...]' set")
            x, y, z = (float(m.group(k)) * 1000.0 for k in (3, 4, 5))
            v = float(m.group(10))
            if verb != "movej" and not v > 0:
                raise _error(path, lineno, raw, f"{verb} at speed v = {m.group(10)}")
            self.b.move((x, y, z), math.nan if verb == "movej" else v * 1000.0, float(m.group(11)) * 1000.0)
            return
        m = _SPRAY.fullmatch(line)
        if m:
            out = (m.group(1), int(m.group(2)))
            if self.output is None:
                self.output = out
            elif out != self.output:
                raise _error(path, lineno, raw, f"a second output; the spray is {self.output[0]}({self.output[1]}, ...)")
            self.b.spray(m.group(3) == "True")
            return
        m = _SLEEP.fullmatch(line)
        if m:
            t = float(m.group(1))
            if not t > 0:
                raise _error(path, lineno, raw, "a sleep of no time")
            if not self.b.xyz:
                raise _error(path, lineno, raw, "a sleep before the first move")
            self.b.dwell_at(t)
            return
        m = _GLOBAL.fullmatch(line)
        if m:
            self.features.add(m.group(1))
            return
        if _TCP.fullmatch(line) or _TEXTMSG.fullmatch(line):
            return
        m = _CALL.fullmatch(line)
        if m:
            callee = m.group(1)
            if callee in self.active:
                raise _error(path, lineno, raw, f"{callee}() calls itself")
            if depth >= _MAX_DEPTH:
                raise _error(path, lineno, raw, "calls nest too deep")
            part = self.folder / f"{callee}.script"
            if not part.is_file():
                raise _error(path, lineno, raw, f"calls {callee}(), but {part.name} is not beside it")
            self.file(part, callee, depth + 1)
            return
        raise _error(path, lineno, raw, "not URScript paintcam emits")


def read_urscript(paths: list[Path]) -> Readback:
    """The program of ``paths[0]`` (the main ``.script``); the parts it calls are read from its folder."""
    main = Path(paths[0])
    r = _Reader(main.parent)
    r.file(main, None, 0)
    return r.b.build()
