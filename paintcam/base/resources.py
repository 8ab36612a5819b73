"""Where the data folders shipped with paintcam (``calibration/``, ``postprocessors/``) live.

In a source checkout they sit beside the package; in an installed wheel setuptools maps them into
``paintcam/_data/`` (see ``pyproject.toml``). One function resolves both.
"""

from __future__ import annotations

from pathlib import Path

__all__ = ["data_dir"]

_PACKAGE = Path(__file__).resolve().parents[1]   # paintcam/


def data_dir(name: str) -> Path:
    """Return the folder of shipped data ``name`` (``"calibration"``, ``"postprocessors"`` or ``"samples"``)."""
    for candidate in (_PACKAGE / "_data" / name, _PACKAGE.parent / name):
        if candidate.is_dir():
            return candidate
    raise FileNotFoundError(f"paintcam's '{name}' data folder is missing from this installation")
