"""Checks of values read from the user's files (TOML): each failure is one line naming the file and the key.

``where`` names the file (``"cell samples/x.toml"``), ``key`` the key as the user writes it
(``"axes.speed_mm_s"``); ``error`` is the error class the reader raises (:class:`InputError` or a
subclass, or :class:`ProfileError`). TOML has ``nan`` and ``inf``, and Python's ``bool`` is an ``int``:
:func:`number` refuses all three where a number belongs.
"""

from __future__ import annotations

import math
from typing import Any

from .errors import InputError, PaintcamError

__all__ = ["check_number", "check_numbers", "check_table", "check_text", "check_unknown"]

Error = type[PaintcamError]


def _bounds(low: float | None, high: float | None, low_open: bool, high_open: bool) -> str:
    if low == 0 and high is None:
        return "positive" if low_open else ">= 0"
    lo = None if low is None else (f"> {low:g}" if low_open else f">= {low:g}")
    hi = None if high is None else (f"< {high:g}" if high_open else f"<= {high:g}")
    return " and ".join(s for s in (lo, hi) if s)


def check_number(value: Any, key: str, where: str, *, low: float | None = None, high: float | None = None,
                 low_open: bool = False, high_open: bool = False, integer: bool = False,
                 error: Error = InputError) -> Any:
    """``value`` as a float (an int with ``integer``), finite, not a bool, within the bounds given
    (``low_open``/``high_open``: the bound itself excluded); else ``error`` naming ``where`` and ``key``."""
    kind = "a whole number" if integer else "a finite number"
    ok = isinstance(value, int) if integer else isinstance(value, (int, float))
    if isinstance(value, bool) or not ok or not math.isfinite(value):
        raise error(f"{where}: '{key}' must be {kind}, not {value!r}")
    if ((low is not None and (value < low or (low_open and value == low)))
            or (high is not None and (value > high or (high_open and value == high)))):
        raise error(f"{where}: '{key}' must be {_bounds(low, high, low_open, high_open)}, not {value!r}")
    return int(value) if integer else float(value)


def check_numbers(value: Any, key: str, where: str, n: int | None = None, *, min_len: int = 1,
                  low: float | None = None, high: float | None = None, low_open: bool = False,
                  high_open: bool = False, integer: bool = False, error: Error = InputError) -> tuple:
    """A TOML list of numbers (exactly ``n`` of them, else at least ``min_len``), each as :func:`check_number`."""
    size = f"{n}" if n is not None else f"{min_len} or more"
    if not isinstance(value, list) or (len(value) != n if n is not None else len(value) < min_len):
        raise error(f"{where}: '{key}' must be a list of {size} numbers, not {value!r}")
    try:
        return tuple(check_number(v, key, where, low=low, high=high, low_open=low_open, high_open=high_open,
                                  integer=integer, error=error) for v in value)
    except PaintcamError:
        bounds = _bounds(low, high, low_open, high_open)
        raise error(f"{where}: '{key}' must be a list of {size} {'whole' if integer else 'finite'} numbers"
                    f"{', each ' + bounds if bounds else ''}, not {value!r}") from None


def check_text(value: Any, key: str, where: str, *, choices: tuple[str, ...] | None = None, empty: bool = True,
               error: Error = InputError) -> str:
    """A TOML string (non-empty unless ``empty``; one of ``choices`` if given)."""
    if not isinstance(value, str) or (not empty and not value.strip()):
        raise error(f"{where}: '{key}' must be a {'' if empty else 'non-empty '}string, not {value!r}")
    if choices is not None and value not in choices:
        raise error(f"{where}: '{key}' must be one of {', '.join(choices)}, not {value!r}")
    return value


def check_table(value: Any, key: str, where: str, *, error: Error = InputError) -> dict:
    """A TOML table ``[key]``."""
    if not isinstance(value, dict):
        raise error(f"{where}: '{key}' must be a table [{key}], not {value!r}")
    return value


def check_unknown(table: dict, valid: set[str] | tuple[str, ...], where: str, prefix: str = "", *,
                  error: Error = InputError) -> None:
    """Refuse keys of ``table`` outside ``valid``, listing the valid ones (``prefix``: the table's name)."""
    unknown = sorted(set(table) - set(valid))
    if unknown:
        raise error(f"{where}: unknown key(s) {', '.join(prefix + k for k in unknown)}; valid: "
                    f"{', '.join(prefix + k for k in sorted(valid))}")
