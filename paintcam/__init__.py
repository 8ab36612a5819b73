"""paintcam: from a gray-scale picture to spray-painting robot programs.

The pipeline is a chain of stages, one sub-package each, in this order (``docs/architecture.md``):

- :mod:`paintcam.calibrate`: scanned bursts and videos -> a spray profile;
- :mod:`paintcam.plan`: image + spray profile -> target -> Plan (tool-paths in mm, dwell in s per point);
- :mod:`paintcam.motion`: Plan + machine -> jerk-limited Motion, checked on the robot's cell;
- :mod:`paintcam.post`: Motion's moves -> robot-neutral Program -> RAPID, KRL, URScript, G-code;
- :mod:`paintcam.verify`: program files -> read back -> controller model -> simulated canvas, compared;
- :mod:`paintcam.job`: the commands as functions, and the job folder's files;

on the ground floor :mod:`paintcam.base` (errors, shipped data, atomic writes), and at the edge
:mod:`paintcam.cli` (options, progress, :mod:`paintcam.summaries`). Each stage's ``__init__`` is its face:
its contract (in, out, units, frame) and its public names. A stage imports only the faces of the stages
below it; ``lint-imports`` checks that (the contracts in ``pyproject.toml``).
"""

from __future__ import annotations

__version__ = "0.1.0"
