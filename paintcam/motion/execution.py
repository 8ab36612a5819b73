"""Quality on the executed motion, and closing the loop (Plan + Motion -> re-timed Motion + figures).

The executed canvas comes from the sampled trajectory (:func:`paintcam.motion.executed_canvas`), never from
the planned dwell. The loop re-times the same route so that the executed canvas matches the planned one:

- the unknowns are one cruise pace per painting window (``q = 1 / speed``, s/mm, at least the machine's
  ``1 / vmax``) and one dwell per burst;
- a point's executed dwell is ``D q + B b + e``: half of each painting segment beside it at its window's
  pace, its burst, and ``e`` >= 0, the extra time the knots' speed changes cost (measured on the last
  trajectory, then held fixed);
- ``q`` and ``b`` minimise ``1/2 |sum_layers A (D q + B b + e) - planned canvas|^2 a + lambda sum (D q + B b + e)``
  (L-BFGS-B with bounds; ``A`` the layer's deposit operator, ``a`` a pixel's area in mm^2, ``lambda``
  ``MotionSettings.loop_time_weight`` in mm^2 per second of spray), the route is re-timed, ``e``
  re-measured, and so on. The best iterate is kept.

The price of time is there because the misfit alone does not fix the paces: a fine stroke's paint can stand
in for a coarse one's, and from the slow start (every window at its slowest point) the misfit alone moved
paint into the fine layers, which paint slowest. On the paper case (speed mode, the default gantry) the
loop without it laid 1.54 x the plan's paint in the 9 mm layer and ran 8,573 s for the plan's 5,761 s; at
``lambda`` 0.003 (the default) / 0.01 it runs 7,673 / 6,935 s, 0.0066 / 0.0075 from the plan's canvas
(0.0063 without) and 0.0510 from the target either way (0.0512 without). On coins, moon and rocket the
same: 10-13 / 19-21 % less time, as good or better against the target, over-paint up to 0.9 / 2.7 points
more. docs/motion.md has the table.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from ..plan import DepositOperator, Plan, mm_to_px, simulate, stroke_kernel
from .trajectory import (
    KIND_NAMES,
    PAINT,
    LayerMotion,
    Motion,
    MotionSettings,
    Route,
    executed_canvas,
    executed_dwell,
    layer_route,
    sample,
    time_route,
)

__all__ = ["Execution", "execute"]

Progress = Callable[[str, float], None]


@dataclass(frozen=True)
class Execution:
    """The motion that will run, its executed canvas, and its figures (``figures``: report.json's
    ``execution`` block)."""

    motion: Motion
    canvas: np.ndarray
    figures: dict[str, Any]


def _window_matrices(route: Route):
    """``D`` (points x windows): half of each painting segment's length to both its points, per window;
    ``B`` (points x bursts): one per burst vertex; the painting windows; the burst vertices."""
    from scipy.sparse import csr_matrix

    n = len(route.layer.paths)
    paint = route.kinds == PAINT
    seg = np.flatnonzero(paint)
    windows = np.unique(route.window[seg])
    col = np.searchsorted(windows, route.window[seg])
    rows, cols, vals = [], [], []
    for end in (0, 1):
        p = route.seg_points[seg, end]
        ok = p >= 0
        rows.append(p[ok])
        cols.append(col[ok])
        vals.append(0.5 * route.seg_len[seg][ok])
    d = csr_matrix((np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))), shape=(n, len(windows)))
    bv = np.flatnonzero(route.burst_point >= 0)
    b = csr_matrix((np.ones(len(bv)), (route.burst_point[bv], np.arange(len(bv)))), shape=(n, len(bv)))
    return d, b, windows, bv


def _figures(plan: Plan, motion: Motion, dt_s: float) -> dict[str, Any]:
    """Maxima measured on the sampled trajectory (4 ms by default) and the time split."""
    vmax = amax = jmax = cmax = 0.0
    axis = np.zeros((3, 3))  # rows: speed, acceleration, jerk; columns x, y, z
    paint_s = 0.0
    for lm in motion.layers:
        smp = sample(lm, dt_s)
        d = np.diff(lm.xyz_mm, axis=0)
        u = np.abs(d / np.linalg.norm(d, axis=1)[:, None])
        seg = np.clip(np.searchsorted(lm.s_mm, smp.s_mm, side="right") - 1, 0, len(u) - 1)
        for row, values in enumerate((smp.speed_mm_s, smp.accel_mm_s2, smp.jerk_mm_s3)):
            axis[row] = np.maximum(axis[row], np.max(np.abs(values)[:, None] * u[seg], axis=0))
        vmax = max(vmax, float(np.max(np.abs(smp.speed_mm_s))))
        amax = max(amax, float(np.max(np.abs(smp.accel_mm_s2))))
        jmax = max(jmax, float(np.max(np.abs(smp.jerk_mm_s3)))) if len(lm.j_mm_s3) else jmax
        paint_s += float(np.sum(lm.spray_on_s[:, 1] - lm.spray_on_s[:, 0]))
        cmax = max(cmax, _centripetal(lm))
    return {"time_s": motion.time_s, "spray_time_s": paint_s, "off_time_s": motion.time_s - paint_s,
            "max_speed_mm_s": vmax, "max_accel_mm_s2": amax, "max_jerk_mm_s3": jmax,
            "max_centripetal_mm_s2": cmax, "max_axis_speed_mm_s": axis[0].tolist(),
            "max_axis_accel_mm_s2": axis[1].tolist(), "max_axis_jerk_mm_s3": axis[2].tolist()}


def _centripetal(lm: LayerMotion) -> float:
    """The largest ``v^2 / R`` at a corner (R: the corner's blend radius, as in the motion's limit)."""
    from .trajectory import _corner_limit, _phase_state, _time_at

    if len(lm.xyz_mm) < 3:
        return 0.0
    lim1 = _corner_limit(lm.xyz_mm, 1.0)  # sqrt(R)
    inner = np.flatnonzero(np.isfinite(lim1) & (lim1 > 0))
    if len(inner) == 0:
        return 0.0
    t = _time_at(lm, lm.s_mm[inner])
    _, v, _, _ = _phase_state(lm, t)
    return float(np.max(v * v / (lim1[inner] ** 2)))


def execute(plan: Plan, settings: MotionSettings = MotionSettings(), loop: bool = True,
            progress: Progress | None = None) -> Execution:
    """The executed motion of ``plan`` under ``settings`` (re-timed by the loop unless ``loop`` is False)."""
    from scipy.optimize import minimize

    started = time.perf_counter()
    settings.check()
    planned = simulate(plan)[-1] if plan.layers else np.zeros(plan.shape, np.float32)
    layers = [layer for layer in plan.layers if len(layer.paths)]
    routes: list[Route] = []
    start = None
    for k, layer in enumerate(plan.layers):
        if not len(layer.paths):
            continue
        routes.append(layer_route(layer, settings, start, k))
        start = routes[-1].verts[-1]
    motions = [time_route(r) for r in routes]
    ppm = plan.px_per_mm

    def rmse_of(ms: list[LayerMotion]) -> float:
        m = Motion(tuple(ms), settings, tuple(routes))
        return float(np.sqrt(np.mean((executed_canvas(plan, m) - planned) ** 2)))

    open_rmse = rmse_of(motions) if layers else 0.0
    history = [open_rmse]
    best = (open_rmse, motions)
    flowing = any(la.flow is not None for la in layers)
    if loop and layers and settings.loop_iterations > 0 and not flowing:   # flow mode: the flow follows the speed
        ops = [DepositOperator(mm_to_px(la.paths.xy, ppm), stroke_kernel(la.stroke, ppm), plan.shape) for la in layers]
        mats = [_window_matrices(r) for r in routes]
        target = planned.astype(np.float64)
        # start: the paces the plan's own motion runs at (every window at its slowest point)
        xs, lo, sizes = [], [], []
        for r, lm, (d, b, win, bv) in zip(routes, motions, mats):
            xs.append(1.0 / np.minimum.reduceat(lm.speed_limit_mm_s, r.knots[:-1])[win])
            xs.append(lm.burst_s[bv])
            lo.append(1.0 / r.vmax[win])
            lo.append(np.zeros(len(bv)))
            sizes += [len(win), len(bv)]
        x = np.concatenate(xs)
        bounds_lo = np.concatenate(lo)
        cuts = np.cumsum(sizes)[:-1]
        excess = [executed_dwell(lm, r) - (d @ q + b @ bb)
                  for lm, r, (d, b, _, _), q, bb in zip(motions, routes, mats, *_split(x, cuts))]
        # Jacobi scaling: a window's column is about the sum of its points' columns (they overlap), so its
        # norm is about sum_i D_ij |a_i|; |a_i| = 1 / column_scale_i of the deposit operator
        norms = []
        ones = np.ones(plan.shape, dtype=np.float32)
        for op, (d, b, _, _) in zip(ops, mats):
            col = 1.0 / op.column_scale(ones)
            norms += [d.T @ col, b.T @ col]
        scale = 1.0 / np.maximum(np.concatenate(norms), 1e-12)
        # the price of spray time: d(sum of dwells)/dx is each column's sum
        area = 1.0 / (ppm * ppm)
        lam = settings.loop_time_weight
        price = lam * np.concatenate([np.asarray(m.sum(axis=0)).ravel() for d, b, _, _ in mats for m in (d, b)])
        for it in range(settings.loop_iterations):
            if progress:
                progress(f"closing the loop, iteration {it + 1}", it / settings.loop_iterations)

            def objective(z: np.ndarray, excess=excess) -> tuple[float, np.ndarray]:
                parts = _split(z * scale, cuts)
                canvas = np.zeros(plan.shape, dtype=np.float64)
                spray = 0.0
                for op, (d, b, _, _), q, bb, e in zip(ops, mats, parts[0], parts[1], excess):
                    t = d @ q + b @ bb + e
                    spray += float(np.sum(t))
                    canvas += op.apply(t)
                res = canvas - target
                grads = []
                for op, (d, b, _, _) in zip(ops, mats):
                    g = op.adjoint(res) * area
                    grads += [d.T @ g, b.T @ g]
                grad = (np.concatenate(_interleave(grads)) + price) * scale
                return 0.5 * area * float(np.sum(res * res)) + lam * spray, grad

            z0 = x / scale
            sol = minimize(objective, z0, jac=True, method="L-BFGS-B",
                           bounds=list(zip(bounds_lo / scale, np.full(len(x), np.inf))),
                           options={"maxiter": settings.loop_maxiter})
            x = sol.x * scale
            q_parts, b_parts = _split(x, cuts)
            motions = []
            for r, (d, b, win, bv), q, bb in zip(routes, mats, q_parts, b_parts):
                speed = np.full(len(r.knots) - 1, np.inf)
                speed[win] = 1.0 / q
                bursts = np.zeros(len(r.verts))
                bursts[bv] = bb
                motions.append(time_route(r, window_speed=speed, bursts=bursts))
            excess = [executed_dwell(lm, r) - (d @ q + b @ bb)
                      for lm, r, (d, b, _, _), q, bb in zip(motions, routes, mats, q_parts, b_parts)]
            err = rmse_of(motions)
            history.append(err)
            if err < best[0]:
                best = (err, motions)
    motion = Motion(tuple(best[1]), settings, tuple(routes))
    canvas = executed_canvas(plan, motion) if layers else np.zeros(plan.shape, np.float32)
    figures = _figures(plan, motion, settings.sample_dt_s)
    travel_mm = sum(la.paths.travel_length() for la in layers)
    figures.update({
        "rmse_vs_plan": float(np.sqrt(np.mean((canvas - planned) ** 2))),
        "rmse_vs_plan_open_loop": open_rmse,
        "modulate": "flow" if flowing else "speed",
        "loop_rmse": history,
        "loop_time_weight": settings.loop_time_weight,
        "instant_time_s": sum(la.pass_time_s for la in layers) + travel_mm / plan.settings.vmax_mm_s,
        "sample_dt_s": settings.sample_dt_s,
        "moves": {name: int(sum(int(np.sum(lm.kind == k)) for lm in motion.layers)) for k, name in enumerate(KIND_NAMES)},
        "compute_s": time.perf_counter() - started,
        "breakdown": _breakdown(layers, motion, plan.settings.vmax_mm_s),
    })
    return Execution(motion, canvas, figures)


def _breakdown(layers: list, motion: Motion, vmax_mm_s: float) -> dict[str, Any]:
    """Where the executed time goes, per layer and in total (s): ``spray_on`` (the valve open),
    ``lines_spray_off`` (along the painting lines with it closed: gaps, valve delays), ``link``, ``approach``,
    ``retract``, ``travel``; ``plan_lines`` is the plan's own time along its lines (its dwells, and the
    points it switches off crossed at the plan's speed limit in speed mode) and ``dynamics`` what the
    machine takes along them beyond that (speed changes it cannot follow as fast, corners)."""
    from .trajectory import _time_at

    rows = []
    for la, lm in zip(layers, motion.layers):
        arrive = _time_at(lm, lm.s_mm)
        seg = np.maximum(np.diff(arrive) - lm.burst_s[:-1], 0.0)
        kind = lm.kind[1:]
        by = {name: float(seg[kind == k].sum()) for k, name in enumerate(KIND_NAMES)}
        along = by["paint"] + float(lm.burst_s.sum())
        on = float(np.sum(lm.spray_on_s[:, 1] - lm.spray_on_s[:, 0])) if len(lm.spray_on_s) else 0.0
        ds = la.paths.step_lengths()
        plan_lines = la.pass_time_s + (float(ds[la.dwell_s <= 0].sum()) / vmax_mm_s if la.flow is None else 0.0)
        rows.append({"spray_on_s": on, "lines_spray_off_s": max(along - on, 0.0), "link_s": by["link"],
                     "approach_s": by["approach"], "retract_s": by["retract"], "travel_s": by["travel"],
                     "plan_lines_s": plan_lines, "dynamics_s": along - plan_lines, "total_s": lm.time_s})
    total = {k: float(sum(r[k] for r in rows)) for k in rows[0]} if rows else {}
    return {"layers": rows, "total": total}


def _split(x: np.ndarray, cuts: np.ndarray) -> tuple[list[np.ndarray], list[np.ndarray]]:
    parts = np.split(x, cuts)
    return parts[0::2], parts[1::2]


def _interleave(grads: list[np.ndarray]) -> list[np.ndarray]:
    return [np.asarray(g).ravel() for g in grads]

