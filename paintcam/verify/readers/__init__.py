"""Program files -> :class:`Readback`: the motion a controller would run, for ``paintcam verify``.

Our own parsers for the subset paintcam emits (one per language); anything else in a file is an error that
names the file and line, since a program we cannot read back is a program we cannot vouch for.

A :class:`Readback` is a list of rows in execution order. Row i is one move from row i - 1's point to
row i's (``xyz_mm``, canvas frame; z is the standoff) at ``speed_mm_s`` (NaN: a rapid or joint move, whose
speed is the machine's), or a dwell of ``dwell_s`` where the point does not change; ``spray[i]`` is the
spray command in force during row i. Row 0 is where the program starts. Lengths in mm, speeds in mm/s, s.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

from ...base import InputError
from .readback import Readback, ReadbackBuilder, ReadError

__all__ = ["READERS", "ReadError", "Readback", "ReadbackBuilder", "read_program", "reader"]


# language -> "module:function"; each reader lives in its own module beside this one, imported when needed
READERS: dict[str, str] = {"gcode": "paintcam.verify.readers.gcode:read_gcode",
                           "abb_rapid": "paintcam.verify.readers.rapid:read_rapid",
                           "kuka_krl": "paintcam.verify.readers.krl:read_krl",
                           "ur_script": "paintcam.verify.readers.urscript:read_urscript"}


def reader(language: str) -> Callable[[list[Path]], Readback]:
    import importlib

    module, func = READERS[language].split(":")
    return getattr(importlib.import_module(module), func)


def _language_of(path: Path) -> str:
    return {".ngc": "gcode", ".nc": "gcode", ".gcode": "gcode", ".mod": "abb_rapid", ".src": "kuka_krl",
            ".script": "ur_script"}.get(path.suffix.lower(), "")


def read_program(paths: list[str | Path], language: str | None = None) -> Readback:
    """Read a program: its main file (the first, or the only one given; the parts are found beside it).
    ``language``: gcode, abb_rapid, kuka_krl or ur_script (default: from the main file's extension)."""
    files = [Path(p) for p in paths]
    if not files:
        raise InputError("no program file given")
    for f in files:
        if not f.is_file():
            raise InputError(f"program '{f}': no such file")
    lang = language or _language_of(files[0])
    if lang not in READERS:
        raise InputError(f"program '{files[0]}': cannot tell its language from the extension "
                         f"'{files[0].suffix}'; paintcam reads {', '.join(sorted(READERS))}")
    rb = reader(lang)(files)
    if len(rb.xyz_mm) == 0:
        raise InputError(f"program '{files[0]}': holds no moves")
    return rb
