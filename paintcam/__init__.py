"""paintcam: from a gray-scale picture to spray-painting robot programs.

The pipeline is a chain of pure stages (see ``docs/architecture.md``):
image -> :mod:`paintcam.target` -> :mod:`paintcam.planner` (paths + dwell) -> :mod:`paintcam.canvas`.
"""

from __future__ import annotations

__version__ = "0.1.0"
