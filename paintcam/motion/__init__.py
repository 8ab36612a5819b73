"""Stage 3, the motion: a :class:`~paintcam.plan.Plan` and a machine in, a checked :class:`Motion` out.

**In.** A plan (paths in mm, dwell in s per point, canvas frame) and :class:`MotionSettings`: the machine's
:class:`Limits` (speed in mm/s, acceleration in mm/s², jerk in mm/s³, per axis on a gantry or isotropic at
the TCP of a robot), the valve delays (s) and the loop's iterations. A :class:`Cell` (:func:`load_cell`,
a TOML file, docs/cells.md; :func:`default_gantry` without one) gives the limits, the kinematics (a URDF
for Pinocchio) and the safety envelope.

**Out.** A :class:`Motion`: per layer a :class:`LayerMotion`, the route (a 3-D polyline in the canvas frame,
z the standoff, mm) and its exact jerk-limited time law (constant-jerk phases along the arc length, chained
Ruckig trajectories), with the spray on-times; never faster than the plan at any point.
:func:`execute` re-times it so that the canvas it paints (sampled every 4 ms) matches the plan's, and
returns that canvas and the figures (:class:`Execution`); :func:`moves` gives a layer's move rows (the
vertices plus a point at every spray command), what the programs are built from. Flow mode (a plan with
flows, ``MotionSettings.flow`` its :class:`FlowLaw`): run-ins and run-outs, one window per constant-speed
stretch, no re-timing (the executed flow follows the speed), and the rows carry the flow command and the
speed they aim at. :func:`time_moves` is a controller's own time law (``controller``), with
:func:`position_at` and :func:`time_at_distance` to sample and invert it. :func:`check_motion`
checks every target of the motion on the cell (reach, joint limits, manipulability, joint speed) and
returns the findings; :func:`reach_map` maps reachability over the canvas.

Inside: ``trajectory`` (route, windows, Ruckig, sampling), ``execution`` (the executed canvas and the
loop), ``cell`` (the cell file and the checks). This stage imports only :mod:`paintcam.plan` and
:mod:`paintcam.base`.
"""

from __future__ import annotations

from .cell import (
    BLOCKING_FINDINGS,
    REACH_CODES,
    Cell,
    Finding,
    check_motion,
    check_standoffs,
    default_gantry,
    load_cell,
    reach_figure,
    reach_map,
    reachable,
)
from .controller import (
    STOP_REASONS,
    Controller,
    MoveTiming,
    controller_from_table,
    position_at,
    sample_timing,
    time_at_distance,
    time_moves,
)
from ..plan import FlowLaw
from .execution import Execution, execute
from .trajectory import (
    KIND_NAMES,
    LayerMotion,
    Limits,
    Motion,
    MotionSettings,
    Samples,
    executed_canvas,
    executed_dwell,
    layer_deposit,
    moves,
    plan_motion,
    sample,
    validate_limits,
)

__all__ = [
    "KIND_NAMES",
    "BLOCKING_FINDINGS",
    "REACH_CODES",
    "STOP_REASONS",
    "Cell",
    "Controller",
    "Execution",
    "Finding",
    "FlowLaw",
    "LayerMotion",
    "Limits",
    "Motion",
    "MotionSettings",
    "MoveTiming",
    "Samples",
    "check_motion",
    "check_standoffs",
    "controller_from_table",
    "default_gantry",
    "execute",
    "executed_canvas",
    "executed_dwell",
    "layer_deposit",
    "load_cell",
    "moves",
    "plan_motion",
    "position_at",
    "reach_figure",
    "reach_map",
    "reachable",
    "sample",
    "sample_timing",
    "time_at_distance",
    "time_moves",
    "validate_limits",
]
