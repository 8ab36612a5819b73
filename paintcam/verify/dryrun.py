"""The dry run: a program read back -> the canvas it paints -> compared with the target, the plan and the
executed motion.

The controller model: every move runs at its programmed speed from start to end (rapid and joint moves at
the machine's speed along their direction), dwells stand still, and the spray switches where the program
switches it; the paint follows each command after the valve delay the job was planned with. Each move's
time is spread along it in pieces of at most half a pixel and convolved with the stroke of the layer whose
standoff the move is at. Canvas frame, mm, s.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ..plan import Stroke, convolve, mm_to_px, quality, splat, stroke_kernel
from .readers.readback import Readback

__all__ = ["Simulated", "compare", "machine_speed", "row_times", "simulate"]


def machine_speed(cell, direction: np.ndarray) -> np.ndarray:
    """The machine's speed along unit ``direction`` (n, 3): per axis on a gantry, the TCP limit on a robot."""
    lim = np.asarray(cell.limits.speed_mm_s, float)
    if cell.limits.isotropic:
        return np.full(len(direction), lim[0])
    with np.errstate(divide="ignore"):
        per_axis = np.where(np.abs(direction) > 1e-12, lim / np.abs(direction), np.inf)
    return per_axis.min(axis=1)


def row_times(rb: Readback, cell) -> np.ndarray:
    """Time (s) of every row: a move's length over its speed, a dwell's time; row 0 takes none."""
    d = np.diff(rb.xyz_mm, axis=0, prepend=rb.xyz_mm[:1])
    length = np.linalg.norm(d, axis=1)
    u = np.divide(d, length[:, None], out=np.zeros_like(d), where=length[:, None] > 0)
    speed = rb.speed_mm_s.copy()
    rapid = np.isnan(speed)
    if rapid.any():
        speed[rapid] = machine_speed(cell, u[rapid])
    t = np.divide(length, speed, out=np.zeros_like(length), where=speed > 0)
    t = np.where(rb.is_dwell, rb.dwell_s, t)
    t[0] = 0.0
    return t


@dataclass(frozen=True)
class Simulated:
    canvas: np.ndarray          # float32, canvas frame
    time_s: float               # the program's run time
    spray_time_s: float         # time the paint is on
    unmatched_spray_s: float    # paint on at a standoff no layer has (deposited with the nearest layer's stroke)
    per_layer_s: tuple[float, ...] = ()


def simulate(rb: Readback, strokes: list[Stroke], shape: tuple[int, int], px_per_mm: float, cell,
             valve_on_delay_s: float = 0.0, valve_off_delay_s: float = 0.0) -> Simulated:
    """The canvas the program paints. ``strokes``: the plan's layers in painting order (their standoffs
    pick the stroke of every move); ``shape``: (rows, cols) of the canvas grid."""
    dt = row_times(rb, cell)
    t_end = np.cumsum(dt)
    t_start = t_end - dt
    total = float(t_end[-1]) if len(t_end) else 0.0
    # the commands switch at the start of a row; the paint follows after the valve delay
    state = rb.spray.astype(np.int8)
    change = np.diff(state, prepend=0)
    on_t = t_start[change == 1] + valve_on_delay_s
    off_t = t_start[change == -1] + valve_off_delay_s
    if len(off_t) < len(on_t):
        off_t = np.append(off_t, total + valve_off_delay_s)
    # cumulative paint-on time F(t), piecewise linear through the intervals' ends
    on_t, off_t = on_t[: len(off_t)], off_t[: len(on_t)]
    knots_t = np.column_stack([on_t, off_t]).ravel()
    knots_f = np.column_stack([np.concatenate([[0.0], np.cumsum(off_t - on_t)[:-1]]),
                               np.cumsum(off_t - on_t)]).ravel()

    def paint_on(t: np.ndarray) -> np.ndarray:
        if len(knots_t) == 0:
            return np.zeros_like(t)
        return np.interp(t, knots_t, knots_f, left=0.0, right=float(knots_f[-1]))

    on_time = paint_on(t_end) - paint_on(t_start)
    rows = np.flatnonzero(on_time > 0)
    p1 = rb.xyz_mm[rows]
    p0 = rb.xyz_mm[np.maximum(rows - 1, 0)]
    length = np.linalg.norm((p1 - p0)[:, :2], axis=1)
    pieces = np.maximum(1, np.ceil(length * px_per_mm * 2.0)).astype(np.int64)
    rep = np.repeat(np.arange(len(rows)), pieces)
    first = np.concatenate([[0], np.cumsum(pieces)[:-1]]) if len(rows) else np.zeros(0, np.int64)
    j = np.arange(len(rep)) - first[rep]
    n = pieces[rep]
    ta = t_start[rows][rep] + dt[rows][rep] * j / n
    tb = t_start[rows][rep] + dt[rows][rep] * (j + 1) / n
    weight = paint_on(tb) - paint_on(ta)
    frac = (j + 0.5) / n
    pts = p0[rep] + (p1 - p0)[rep] * frac[:, None]
    standoffs = np.array([s.standoff_mm for s in strokes])
    canvas = np.zeros(shape, np.float32)
    unmatched = 0.0
    per_layer = []
    if len(strokes):
        nearest = np.argmin(np.abs(pts[:, 2:3] - standoffs[None, :]), axis=1)
        far = np.abs(pts[:, 2] - standoffs[nearest]) > 0.5
        unmatched = float(weight[far].sum())
        for k, stroke in enumerate(strokes):
            sel = nearest == k
            per_layer.append(float(weight[sel].sum()))
            if not sel.any():
                continue
            grid = splat(mm_to_px(pts[sel, :2], px_per_mm), weight[sel], shape)
            canvas = np.minimum(canvas + convolve(grid, stroke_kernel(stroke, px_per_mm)), 1.0)
    return Simulated(canvas, total, float(weight.sum()), unmatched, tuple(per_layer))


@dataclass(frozen=True)
class Comparison:
    figures: dict[str, Any] = field(default_factory=dict)


def _rmse(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.sqrt(np.mean((a.astype(np.float64) - b) ** 2)))


def _largest(a: np.ndarray, b: np.ndarray, px_per_mm: float) -> dict[str, Any]:
    diff = a.astype(np.float64) - b
    i = int(np.argmax(np.abs(diff)))
    r, c = np.unravel_index(i, diff.shape)
    # canvas grids: row 0 is the bottom edge (y = 0)
    return {"value": float(diff[r, c]), "xy_mm": [float((c + 0.5) / px_per_mm), float((r + 0.5) / px_per_mm)]}


def compare(sim: Simulated, target: np.ndarray, planned: np.ndarray, executed: np.ndarray | None,
            px_per_mm: float, plan_paint_s: float, executed_time_s: float | None) -> dict[str, Any]:
    """Figures of the program's canvas against the target, the plan's canvas and the executed motion's."""
    q = quality(sim.canvas, target).as_dict()
    out: dict[str, Any] = {
        "time_s": sim.time_s,
        "spray_time_s": sim.spray_time_s,
        "plan_paint_time_s": plan_paint_s,
        "executed_time_s": executed_time_s,
        "quality": q,
        "rmse_vs_target": q["rmse"],
        "rmse_vs_plan": _rmse(sim.canvas, planned),
        "largest_deviation_vs_plan": _largest(sim.canvas, planned, px_per_mm),
        "unmatched_spray_s": sim.unmatched_spray_s,
    }
    if executed is not None:
        out["rmse_vs_executed"] = _rmse(sim.canvas, executed)
        out["largest_deviation_vs_executed"] = _largest(sim.canvas, executed, px_per_mm)
    return out
