"""The job's marker layout on file: ``markers.json`` in the job folder (``paintcam markers`` writes it)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from ..base import InputError
from ..measure import Layout, default_layout
from .programs import _report

__all__ = ["LAYOUT_FILE", "job_layout"]

LAYOUT_FILE = "markers.json"


def job_layout(job: Path, report: dict[str, Any] | None = None) -> Layout:
    """The job's marker layout: ``markers.json`` in the job folder (``paintcam markers`` wrote it), else the
    default one for its canvas and its finest stroke."""
    import json

    f = job / LAYOUT_FILE
    if f.is_file():
        try:
            return Layout.from_dict(json.loads(f.read_text(encoding="utf-8")))
        except (OSError, ValueError, KeyError, TypeError) as exc:
            raise InputError(f"job '{job}': {LAYOUT_FILE} cannot be read ({exc}); write it again with "
                             "paintcam markers") from None
    report = report if report is not None else _report(job)
    layers = [la for la in report.get("layers", []) if la.get("diameter_mm")]
    if not layers:
        raise InputError(f"job '{job}': its report has no layers, so no wedge stroke; plan it first")
    finest = min(layers, key=lambda la: la["diameter_mm"])
    canvas = report["canvas"]
    return default_layout(canvas["width_mm"], canvas["height_mm"], finest["diameter_mm"], finest["peak_rate_per_s"])
