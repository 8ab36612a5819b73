"""Full-pixel dwell optimiser (``--solver lsq``): every layer's dwells in one least-squares problem.

Given the target ``T`` and, for every layer ``k``, its path points ``P_ki`` and its stroke ``S_k``, find the
dwells ``t`` minimising

    f(t) = 1/2 * sum_Q w(r_Q) * r_Q^2 * a  +  time_weight * sum_ki t_ki,    r = sum_k A_k t_k - T,

over every pixel ``Q`` of the canvas (``a``: the pixel's area in mm^2), with ``w(r) = 1`` where
``r < 0`` (under-paint) and ``over_weight`` where ``r > 0`` (over-paint, which cannot be undone). The
second term is the paint time: ``time_weight`` (mm^2 of squared intensity error per second) is the price of
a second, so the optimiser lays ink with the large strokes, which are fast, wherever that does not cost
image quality, and keeps the small ones for the detail. All layers are solved together, so a large stroke
leaves room where a small one must paint, rather than a later layer having to live with what an earlier
one did.

Bounds and the switching rule: while spraying, ``t_ki >= ds_ki / vmax`` (the speed limit). First the
problem is solved with ``t >= 0``; every point whose best dwell is below ``switch_off`` times its floor is
switched off (``t = 0``: the gun passes it with the spray off), and the rest is solved again with the
floor, warm-started.

Solver: projected L-BFGS on Jacobi-scaled variables, with an exact line search (``f`` is convex, a
piecewise quadratic plus a linear term, along any line; a few safeguarded Newton steps find its minimum).
Stopping rule: ``max(max_iterations, iterations_per_layer * layers)`` for the free solve and half as many
for the floored one (each layer adds a block of variables coupled to every other layer's, and a schedule
of seven layers converges to a plan 5 % faster and 3 % closer to the target with 300 free iterations than
with 150: docs/benchmarks.md), or an iteration
that lowers ``f`` by less than ``ftol`` of itself. ``--lsq-iterations N`` (``PlanSettings.lsq_iterations``)
sets ``iterations_per_layer = N`` and ``max_iterations = 3 N``.

Matrix-free: ``A_k t`` splats the dwells and convolves them with the stroke
(:class:`paintcam.plan.timing.DepositOperator`); ``A_k^T`` is the adjoint. Multi-resolution: a stroke wider than
``2 * coarse_sigma_px`` pixels per sigma is splatted and convolved on a grid ``m`` times coarser (about
``coarse_sigma_px`` pixels per sigma) and interpolated bilinearly to the canvas; its adjoint is exact too.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np
from scipy.sparse import csr_matrix

from .spray import Stroke, stroke_kernel
from .timing import DepositOperator

__all__ = ["LayerOperator", "LsqRecord", "LsqSettings", "Segments", "adjust_levels", "gap_speeds", "inner_gaps", "solve_flow", "solve_lsq", "segment_variables", "speed_levels", "valve_floor",
           "valve_rule"]


@dataclass(frozen=True)
class LsqSettings:
    over_weight: float = 80.0        # weight of over-paint relative to under-paint
    time_weight: float = 0.1         # price of a second of paint time (mm^2 of squared intensity error)
    switch_off: float = 0.5          # a point whose best dwell is below this fraction of its floor goes off
    max_iterations: int = 150        # free solve, at least (the floored re-solve gets half)
    iterations_per_layer: int = 50   # free solve, per layer, when that is more
    ftol: float = 1e-9               # stop when an iteration lowers f by less than this fraction
    memory: int = 6                  # L-BFGS correction pairs
    coarse_sigma_px: float = 3.0     # strokes wider than 2x this (in px per sigma) use a coarser grid
    warm_fraction: float = 1.0       # free solve from a warm start (a neighbouring plan's): this fraction of
                                     # its iterations
    ramp_rounds: int = 2             # with an acceleration: floored re-solves at the speeds it lets the
                                     # machine reach (solve_lsq)
    ramp_free_factor: float = 2.0    # with an acceleration: the free solve's iterations times this (the ramp
                                     # rounds switch points off by its dwells; solve_lsq)


@dataclass
class LsqRecord:
    """What the optimiser did: objective after each solve, iterations, points switched off, coarse factors."""

    objective: list[float] = field(default_factory=list)
    iterations: list[int] = field(default_factory=list)
    switched_off: int = 0
    coarse_factors: tuple[int, ...] = ()
    valve_bridged: int = 0     # gaps the valve could not close in time, sprayed through (points)
    valve_removed: int = 0     # spray-on pieces shorter than the valve opens for, switched off (points)
    speed_levels: tuple[tuple[float, ...], ...] = ()   # flow mode: each layer's path speeds (px/s)
    ramp_rounds: int = 0       # floored re-solves at the speeds the acceleration lets the machine reach
    free_dwell: np.ndarray | None = None   # the free solve's dwell at every point of every layer (s, float32):
                                           # the warm start of a plan on the same paths (solve_lsq's ``warm``)


def _interpolation(n_fine: int, n_coarse: int, m: int) -> csr_matrix:
    """(n_fine x n_coarse) linear interpolation: fine pixel centre ``i`` sits at coarse ``(i + 0.5)/m - 0.5``."""
    c = np.clip((np.arange(n_fine) + 0.5) / m - 0.5, 0.0, n_coarse - 1.0)
    lo = np.minimum(np.floor(c).astype(np.int64), max(n_coarse - 2, 0))
    frac = c - lo
    hi = np.minimum(lo + 1, n_coarse - 1)
    rows = np.repeat(np.arange(n_fine), 2)
    cols = np.stack([lo, hi], axis=1).ravel()
    vals = np.stack([1.0 - frac, frac], axis=1).ravel()
    return csr_matrix((vals.astype(np.float32), (rows, cols)), shape=(n_fine, n_coarse))


class LayerOperator:
    """``A``: dwells of one layer's points -> deposit on the canvas grid ``shape``; ``adjoint`` is ``A^T``.

    With ``coarse > 1`` the splat and the convolution run on a grid that many times coarser, and the
    deposit is interpolated bilinearly onto the canvas.
    """

    def __init__(self, uv: np.ndarray, stroke: Stroke, px_per_mm: float, shape: tuple[int, int], coarse: int = 1,
                 columns: csr_matrix | None = None):
        self.shape, self.coarse = shape, coarse
        self.n_points = len(uv) if columns is None else columns.shape[1]   # the variables
        h, w = shape
        if coarse == 1:
            self._op = DepositOperator(uv, stroke_kernel(stroke, px_per_mm), shape, columns)
            return
        small = (math.ceil(h / coarse), math.ceil(w / coarse))
        self._op = DepositOperator((uv + 0.5) / coarse - 0.5, stroke_kernel(stroke, px_per_mm / coarse), small,
                                   columns)
        self._uy = _interpolation(h, small[0], coarse)
        self._uy_t = self._uy.T.tocsr()
        self._ux = _interpolation(w, small[1], coarse)
        self._ux_t = self._ux.T.tocsr()

    def apply(self, dwell: np.ndarray) -> np.ndarray:
        grid = self._op.apply(dwell)
        if self.coarse == 1:
            return grid
        return np.asarray((self._ux @ (self._uy @ grid).T).T, dtype=np.float32)

    def adjoint(self, grid: np.ndarray) -> np.ndarray:
        if self.coarse > 1:
            grid = np.asarray((self._ux_t @ (self._uy_t @ grid).T).T, dtype=np.float32)
        return self._op.adjoint(grid)

    def column_scale(self) -> np.ndarray:
        """Jacobi scaling ``1 / sqrt(diag(A^T A))`` (approximate: see ``DepositOperator.column_scale``)."""
        shape = self._op.shape
        return self._op.column_scale(np.full(shape, float(self.coarse) ** 2, dtype=np.float32))


def coarse_factor(stroke: Stroke, px_per_mm: float, s: LsqSettings) -> int:
    sigma_px = stroke.sigma_mm * px_per_mm
    return max(1, math.floor(sigma_px / s.coarse_sigma_px)) if sigma_px >= 2 * s.coarse_sigma_px else 1


class _Joint:
    """The objective over all layers' scaled dwells ``x = t / scale``, concatenated, on the canvas grid."""

    def __init__(self, target: np.ndarray, ops: Sequence[LayerOperator], px_per_mm: float, s: LsqSettings):
        self.target = target.astype(np.float32)
        self.ops = ops
        self.area = np.float32(1.0 / (px_per_mm * px_per_mm))
        self.over = np.float32(s.over_weight)
        self.scale = np.concatenate([op.column_scale() for op in ops]) if ops else np.zeros(0)
        self.cuts = np.cumsum([0] + [op.n_points for op in ops])
        self.linear = s.time_weight * self.scale
        self._cached: tuple[np.ndarray, np.ndarray] | None = None

    def parts(self, v: np.ndarray) -> list[np.ndarray]:
        return [v[a:b] for a, b in zip(self.cuts[:-1], self.cuts[1:])]

    def forward(self, x: np.ndarray) -> np.ndarray:
        """Deposit of scaled dwells ``x`` (a grid)."""
        grid = np.zeros(self.target.shape, dtype=np.float32)
        for op, xk, sk in zip(self.ops, self.parts(x), self.parts(self.scale)):
            grid += op.apply(xk * sk)
        return grid

    def slope(self, r: np.ndarray) -> np.ndarray:
        """d(misfit)/d(residual) per pixel."""
        return r * np.where(r > 0, self.over, np.float32(1.0)) * self.area

    def gradient(self, r: np.ndarray) -> np.ndarray:
        slope = self.slope(r)
        self._cached = (r, slope)  # value(r) right after gradient(r) reuses the slope
        return np.concatenate([op.adjoint(slope) for op in self.ops]) * self.scale + self.linear

    def value(self, r: np.ndarray, x: np.ndarray) -> float:
        slope = self._cached[1] if self._cached is not None and self._cached[0] is r else self.slope(r)
        return 0.5 * float(np.add.reduce((slope * r).ravel(), dtype=np.float64)) + float(self.linear @ x)

    def line_minimum(self, r: np.ndarray, q: np.ndarray, d: np.ndarray) -> float:
        """argmin over [0, 1] of f(x + lam d), where ``q = A d``: safeguarded Newton on the piecewise quadratic.

        Along the segment the residual ``z = r + lam q`` is linear in ``lam``, so only the pixels with
        ``r > 0`` or ``r + q > 0`` can be over-painted somewhere on it; the weight-1 part of the sums is
        taken once over the whole grid and the over-paint part over those pixels alone.
        """
        def total(v: np.ndarray) -> float:
            return float(np.add.reduce(v.ravel(), dtype=np.float64))

        area = float(self.area)
        extra = float(self.over) - 1.0
        rq, qq = total(r * q), total(q * q)
        maybe = np.flatnonzero(np.maximum(r, r + q).ravel() > 0)
        rm = r.ravel()[maybe].astype(np.float64)
        qm = q.ravel()[maybe].astype(np.float64)
        slope_lin = float(self.linear @ d)
        lam = 0.0
        for _ in range(6):
            pos = rm + lam * qm > 0
            qp = qm[pos]
            d1 = area * (rq + lam * qq + extra * float((rm[pos] + lam * qp) @ qp)) + slope_lin
            d2 = area * (qq + extra * float(qp @ qp))
            if d2 <= 0:
                break
            new = min(1.0, max(0.0, lam - d1 / d2))
            if abs(new - lam) < 1e-7:
                lam = new
                break
            lam = new
        return lam


def _two_loop(g: np.ndarray, pairs: list[tuple[np.ndarray, np.ndarray, float]], free: np.ndarray) -> np.ndarray:
    """L-BFGS direction ``-H g`` from the gradient on the free variables; fixed ones get 0.

    The pairs are kept in float32 (half the memory traffic; the direction needs no more precision).
    """
    q = np.where(free, g, 0.0).astype(np.float32)
    alphas = []
    for s_vec, y_vec, rho in reversed(pairs):
        a = rho * float(s_vec @ q)
        alphas.append(a)
        q -= a * y_vec
    s_vec, y_vec, _ = pairs[-1]
    q *= float(s_vec @ y_vec) / max(float(y_vec @ y_vec), 1e-300)
    for (s_vec, y_vec, rho), a in zip(pairs, reversed(alphas)):
        q += (a - rho * float(y_vec @ q)) * s_vec
    q[~free] = 0.0
    return -q.astype(np.float64)


def _minimise(problem: _Joint, x: np.ndarray, lower: np.ndarray, upper: np.ndarray, iterations: int,
              s: LsqSettings, record: LsqRecord, tick: Callable[[], None]) -> np.ndarray:
    """Projected L-BFGS with an exact line search: min f(x) subject to lower <= x <= upper.

    Each iteration takes the L-BFGS direction over the variables not held at a bound by the gradient,
    projects the full step onto the box, and moves along that segment to the exact minimum of ``f`` (which
    never lets ``f`` grow). Stops after ``iterations``, or when an iteration lowers ``f`` by less than
    ``ftol`` of it.
    """
    x = np.clip(x, lower, upper)
    r = problem.forward(x) - problem.target
    g = problem.gradient(r)
    f = problem.value(r, x)
    pairs: list[tuple[np.ndarray, np.ndarray, float]] = []
    it = 0
    for it in range(1, iterations + 1):
        free = ~(((x <= lower) & (g > 0)) | ((x >= upper) & (g < 0)))
        if pairs:
            d = _two_loop(g, pairs, free)
        else:
            d = -g / max(float(np.abs(g).max(initial=0.0)), 1e-30)
        d = np.clip(x + d, lower, upper) - x
        if float(g @ d) >= 0.0:  # not a descent direction: restart from the scaled gradient
            pairs.clear()
            d = np.clip(x - g / max(float(np.abs(g).max(initial=0.0)), 1e-30), lower, upper) - x
            if float(g @ d) >= 0.0:
                break
        q = problem.forward(d)
        lam = problem.line_minimum(r, q, d)
        tick()
        if lam <= 0.0:
            if not pairs:
                break
            pairs.clear()
            continue
        x_new = np.clip(x + lam * d, lower, upper)
        r = r + np.float32(lam) * q
        g_new = problem.gradient(r)
        f_new = problem.value(r, x_new)
        s_vec, y_vec = x_new - x, g_new - g
        sy = float(s_vec @ y_vec)
        if sy > 1e-12 * float(np.sqrt((s_vec @ s_vec) * (y_vec @ y_vec))):
            pairs.append((s_vec.astype(np.float32), y_vec.astype(np.float32), 1.0 / sy))
            if len(pairs) > s.memory:
                pairs.pop(0)
        x, g = x_new, g_new
        small = f - f_new <= s.ftol * abs(f)
        f = f_new
        if small:
            break
    record.objective.append(f)
    record.iterations.append(it)
    return x


def valve_rule(on: np.ndarray, t: np.ndarray, floor: np.ndarray, ds: np.ndarray, offsets: np.ndarray,
               min_on_s: float, min_off_s: float, gap_speed_px_s: float | np.ndarray) -> tuple[np.ndarray, int, int]:
    """The on/off mask of one layer made something the valve can do: along every path, a gap whose
    crossing at ``gap_speed_px_s`` (one speed, or each point's) takes less than ``min_off_s`` is sprayed
    through, then a spray-on piece
    whose dwell (at least its floor) adds up to less than ``min_on_s`` is switched off. ``offsets``: where
    each path starts (and the end). Returns the new mask and the points bridged and removed."""
    on = on.copy()
    bridged = removed = 0
    dwell = np.maximum(t, floor)
    for a, b in zip(offsets[:-1], offsets[1:]):
        seg = on[a:b]
        if seg.all() or not seg.any():
            if seg.any() and min_on_s > 0 and dwell[a:b].sum() < min_on_s:
                removed += int(seg.sum())
                on[a:b] = False
            elif not seg.any():
                continue
            continue
        edges = np.flatnonzero(np.diff(np.concatenate([[0], seg.astype(np.int8), [0]])))
        starts, ends = edges[::2] + a, edges[1::2] + a     # on runs [start, end)
        if min_off_s > 0:
            for e, s0 in zip(ends[:-1], starts[1:]):        # the gap [e, s0) between two runs
                if (ds[e:s0] / (gap_speed_px_s if np.ndim(gap_speed_px_s) == 0 else gap_speed_px_s[e:s0])).sum() < min_off_s:
                    on[e:s0] = True
                    bridged += int(s0 - e)
        if min_on_s > 0:
            seg = on[a:b]
            edges = np.flatnonzero(np.diff(np.concatenate([[0], seg.astype(np.int8), [0]])))
            for s0, e in zip(edges[::2] + a, edges[1::2] + a):
                if dwell[s0:e].sum() < min_on_s:
                    on[s0:e] = False
                    removed += int(e - s0)
    return on, bridged, removed


def valve_floor(on: np.ndarray, floor: np.ndarray, ds: np.ndarray, offsets: np.ndarray, min_on_s: float) -> np.ndarray:
    """The least dwell (s) per point so that every spray-on piece of ``on`` lasts ``min_on_s``: the speed
    limit's ``floor``, raised along a piece by its share (by arc length) of what the piece lacks."""
    low = floor.copy()
    if min_on_s <= 0:
        return low
    for a, b in zip(offsets[:-1], offsets[1:]):
        edges = np.flatnonzero(np.diff(np.concatenate([[0], on[a:b].astype(np.int8), [0]])))
        for s0, e in zip(edges[::2] + a, edges[1::2] + a):
            have = floor[s0:e].sum()
            if have < min_on_s:
                w = ds[s0:e] / ds[s0:e].sum() if ds[s0:e].sum() > 0 else np.full(e - s0, 1.0 / (e - s0))
                low[s0:e] = np.maximum(floor[s0:e], min_on_s * w)
    return low


@dataclass(frozen=True)
class Segments:
    """Speed mode's variables over open lines (:func:`segment_variables`): one per segment between
    consecutive points of a line, one per line of a single point (a stationary burst).

    ``columns`` (n points x m variables) lays half of a segment's time at each of its ends (a burst's all at
    its point); ``length`` (m,) is each variable's length (px; 0 for a burst); ``start`` (m,) the point a
    variable starts at; ``burst`` (m,) marks bursts; ``offsets`` where each line's variables start (and the
    end), as ``path_offsets`` of :func:`solve_lsq`."""

    columns: csr_matrix
    length: np.ndarray
    start: np.ndarray
    burst: np.ndarray
    offsets: np.ndarray


def segment_variables(xy: np.ndarray, offsets: np.ndarray) -> Segments:
    """The segment variables of open lines ``xy`` (n, 2; px) split at ``offsets``."""
    n = len(xy)
    counts = np.diff(offsets)
    per = np.maximum(counts - 1, np.minimum(counts, 1))        # segments, or 1 for a one-point line
    voff = np.concatenate([[0], np.cumsum(per)]).astype(np.int64)
    m = int(voff[-1])
    line = np.repeat(np.arange(len(counts)), per)
    start = (offsets[:-1][line] + np.arange(m) - voff[:-1][line]).astype(np.int64)
    burst = counts[line] == 1
    end = np.where(burst, start, start + 1)
    length = np.where(burst, 0.0, np.hypot(*(xy[np.minimum(end, n - 1)] - xy[start]).T)) if m else np.zeros(0)
    w = np.where(burst, 1.0, 0.5)
    rows = np.concatenate([start, end[~burst]])
    cols = np.concatenate([np.arange(m), np.flatnonzero(~burst)])
    vals = np.concatenate([w, w[~burst]])
    columns = csr_matrix((vals, (rows, cols)), shape=(n, m))
    return Segments(columns, length, start, burst, voff)


def solve_lsq(target: np.ndarray, uvs: Sequence[np.ndarray], ds: Sequence[np.ndarray], strokes: Sequence[Stroke],
              px_per_mm: float, vmax_px_s: float, settings: LsqSettings = LsqSettings(),
              progress: Callable[[float], None] | None = None,
              path_offsets: Sequence[np.ndarray] | None = None, valve_s: tuple[float, float] = (0.0, 0.0),
              warm: np.ndarray | None = None, columns: Sequence[csr_matrix] | None = None,
              ramp_accel_px_s2: float = math.inf, ramp_jerk_px_s3: float = math.inf,
              ramp_window_px: Sequence[float] | None = None) -> tuple[list[np.ndarray], list[np.ndarray], LsqRecord]:
    """Dwell (s) per point of every layer (0 where switched off), the on/off masks, and the record.

    With ``columns`` (per layer, :func:`segment_variables`) the variables are not the points' dwells but
    the times of the lines' segments (each lays half its paint at each end), and ``ds``, the floors, the
    masks, ``path_offsets`` and the result are the segments'.

    ``target``: (h, w) intensity still to lay, canvas frame; per layer ``uvs[k]``: (n, 2) points in pixels,
    ``ds[k]``: arc length (px) per point, ``strokes[k]``: its stroke; ``vmax_px_s``: speed limit in px/s.
    Every point that is on has ``t >= ds / vmax``. With ``path_offsets`` (per layer, where each path
    starts) and ``valve_s`` = (min_on_s, min_off_s), the switched mask follows :func:`valve_rule` (gaps
    crossed at ``vmax``) before the floored solve, whose floor :func:`valve_floor` raises so that every
    piece lasts ``min_on_s``. ``warm``: the free solve's dwells of a plan on the same points with other
    weights (its record's ``free_dwell``), where this free solve starts, for ``settings.warm_fraction`` of
    its iterations; ignored if its length differs.

    ``ramp_accel_px_s2`` (finite, with ``path_offsets``): the solved speeds must change along every path
    within that acceleration (:func:`ramped`), which the floor alone does not make them do (on the paper
    case, 57 % of the finest layer's segments at the speed limit between segments at 5-50 mm/s). It is not
    convex in the dwells, so it is met by ``settings.ramp_rounds`` rounds: each floors every sprayed point
    at the speed its path's slower points let the machine reach (``ds / ramped(ds / t)``), switches off
    those whose free solve wanted less than ``switch_off`` of that floor (the machine passes them with the
    valve closed, at the same speed), applies the valve rule again (a gap crossed at those speeds) and
    re-solves, warm-started. (Switching off at 0.9 of the floor, where off beats the over-paint on its own,
    took the UR10's plan of the sample from RMSE 0.064 to 0.187: neighbours go off together.) Since the
    rounds switch points off by the free solve's dwells, the free solve then runs ``ramp_free_factor`` times
    its iterations. At 150 (the default 50 a layer) it was far from converged where it decides: on five
    photographs at 800 mm, 300 cut the final objective 22-54 %, the over-painted pixels from 13-21 % to
    6-11 % and the paint time 2-10 %, at RMSE -8 % to +3.5 %, for 15-60 % more compute (docs/benchmarks.md,
    "The free solve before the ramps"); more floored iterations did not help (150 instead of 75: objective
    +1 %).
    ``ramp_jerk_px_s3`` (finite): the ramps are the motion's, with that jerk and knots every
    ``ramp_window_px[k]`` along layer k's lines (:func:`ramped`).
    """
    s = settings
    record = LsqRecord()
    floor = np.concatenate([np.asarray(d, dtype=np.float64) for d in ds]) / vmax_px_s if ds else np.zeros(0)
    if len(floor) == 0:
        return [np.zeros(0) for _ in uvs], [np.zeros(0, bool) for _ in uvs], record
    factors = tuple(coarse_factor(st, px_per_mm, s) for st in strokes)
    record.coarse_factors = factors
    free_iterations = max(s.max_iterations, s.iterations_per_layer * len(strokes))
    floored_iterations = max(1, free_iterations // 2)
    rounds = s.ramp_rounds if math.isfinite(ramp_accel_px_s2) and path_offsets is not None else 0
    if rounds:
        free_iterations = max(1, round(free_iterations * s.ramp_free_factor))
    start = floor
    if warm is not None and len(warm) == len(floor):
        start = np.maximum(np.asarray(warm, dtype=np.float64), 0.0)
        free_iterations = max(1, round(free_iterations * s.warm_fraction))
    total = free_iterations + floored_iterations * (1 + rounds)
    done = [0]

    def tick() -> None:
        done[0] += 1
        if progress:
            progress(min(done[0] / total, 1.0))

    # free solve, wide strokes on their coarse grids
    cols = list(columns) if columns is not None else [None] * len(uvs)
    problem = _Joint(target, [LayerOperator(uv, st, px_per_mm, target.shape, m, c)
                              for uv, st, m, c in zip(uvs, strokes, factors, cols)], px_per_mm, s)
    x = _minimise(problem, start / problem.scale, np.zeros_like(floor), np.full_like(floor, np.inf),
                  free_iterations, s, record, tick)
    t = x * problem.scale
    record.free_dwell = t.astype(np.float32)
    on = (t >= s.switch_off * floor) & (t > 0.0)  # a point with no length and no dwell is off too
    ds_all = np.concatenate([np.asarray(d, dtype=np.float64) for d in ds])
    cuts = np.concatenate([[0], np.cumsum([len(d) for d in ds])])
    valved = path_offsets is not None and (valve_s[0] > 0 or valve_s[1] > 0)

    def valve(on: np.ndarray, floor: np.ndarray, speed: float | np.ndarray = vmax_px_s
              ) -> tuple[np.ndarray, np.ndarray]:
        """The mask made something the valve can do (gaps crossed at ``speed``), and the floor raised so
        every piece lasts."""
        if not valved:
            return on, floor
        on, floor = on.copy(), floor.copy()
        record.valve_bridged = record.valve_removed = 0   # the last mask's
        for k, offsets in enumerate(path_offsets):
            a, b = cuts[k], cuts[k + 1]
            on[a:b], nb, nr = valve_rule(on[a:b], t[a:b], floor[a:b], ds_all[a:b], np.asarray(offsets),
                                         valve_s[0], valve_s[1], speed if np.ndim(speed) == 0 else speed[a:b])
            record.valve_bridged += nb
            record.valve_removed += nr
            floor[a:b] = valve_floor(on[a:b], floor[a:b], ds_all[a:b], np.asarray(offsets), valve_s[0])
        return on, floor

    speed_floor = floor
    on, floor = valve(on, speed_floor)
    # floored solve on the canvas grid itself: over-paint is decided within a gray level, closer than the
    # coarse grids' interpolation (about 0.5 % of the deposit) can tell
    if any(m > 1 for m in factors):
        problem = _Joint(target, [LayerOperator(uv, st, px_per_mm, target.shape, 1, c)
                                  for uv, st, c in zip(uvs, strokes, cols)], px_per_mm, s)
    scale = problem.scale
    done[0] = free_iterations

    def floored(on: np.ndarray, floor: np.ndarray, start: np.ndarray) -> np.ndarray:
        lower = np.where(on, floor / scale, 0.0)
        upper = np.where(on, np.inf, 0.0)
        x = _minimise(problem, np.maximum(start / scale, lower), lower, upper, floored_iterations, s, record, tick)
        return np.where(on, np.maximum(x * scale, floor), 0.0)  # exact floor despite rounding

    dwell = floored(on, floor, t)
    if math.isfinite(ramp_accel_px_s2) and path_offsets is not None:
        offs = np.concatenate([np.asarray(o)[:-1] + cuts[k] for k, o in enumerate(path_offsets)] + [[len(ds_all)]])
        window = np.repeat(np.asarray(ramp_window_px if ramp_window_px is not None else [0.0] * len(ds), np.float64),
                           np.diff(cuts))
        for _ in range(s.ramp_rounds):
            v = np.where(on & (dwell > 0) & (ds_all > 0), ds_all / np.maximum(dwell, 1e-12), vmax_px_s)
            reach = ramped(np.minimum(v, vmax_px_s), ds_all, offs, ramp_accel_px_s2, ramp_jerk_px_s3, window)
            ramp_floor = np.maximum(speed_floor, np.where(ds_all > 0, ds_all / np.maximum(reach, 1e-9), 0.0))
            # a gap is crossed no faster than the ramps allow there (its ends are the sprayed points')
            on, floor = valve(on & (t >= s.switch_off * ramp_floor), ramp_floor, np.maximum(reach, 1e-9))
            dwell = floored(on, floor, dwell)
            record.ramp_rounds += 1
    record.switched_off = int((~on).sum())
    return problem.parts(dwell), problem.parts(on), record


def speed_levels(want: np.ndarray, ds: np.ndarray, offsets: np.ndarray, vmax: float, levels: int, ratio: float,
                 piece_px: float) -> tuple[np.ndarray, np.ndarray]:
    """Flow mode: the level of every point (0 fastest) and the levels' speeds (px/s), fastest first.

    ``want`` (s): the dwell each point would like at full flow (the free solve's); at full flow a point may
    go at most ``ds/want``. The speeds are levels a factor of at least ``ratio`` apart, at most ``levels``
    of them, from the fastest any point may go (at most ``vmax``) down to the slowest but the 2 % slowest;
    each point takes the fastest level it may, and a stretch between level changes is at least
    ``piece_px`` long (a closing of the level index along the path: a point keeps the slowest level of the
    stretch around it)."""
    from scipy.ndimage import maximum_filter1d, minimum_filter1d

    w_p = 2 * (max(1, round(piece_px)) // 2) + 1   # odd: a closing needs a symmetric window
    cap = np.where(want > 1e-12, ds / np.maximum(want, 1e-12), np.inf)
    painted = cap[np.isfinite(cap) & (cap > 0)]
    if len(painted) == 0:
        return np.zeros(len(want), np.int64), np.array([vmax])
    top = min(vmax, float(painted.max()))
    bottom = min(top, float(np.percentile(painted, 2.0)))
    # levels from top to bottom at least ``ratio`` apart (two, top and bottom, if they are closer than that)
    n = 1 if top <= bottom * 1.0001 else min(levels, 1 + max(1, math.floor(math.log(top / bottom) / math.log(ratio))))
    step = (top / bottom) ** (1.0 / (n - 1)) if n > 1 else ratio
    speeds = top / step ** np.arange(n)
    k = np.clip(np.ceil(np.log(np.maximum(top / np.minimum(cap, top), 1.0)) / math.log(step) - 1e-9), 0, n - 1)
    k = k.astype(np.int64)
    for a, b in zip(offsets[:-1], offsets[1:]):
        if b > a:
            k[a:b] = minimum_filter1d(maximum_filter1d(k[a:b], w_p, mode="nearest"), w_p, mode="nearest")
    return k, speeds


def adjust_levels(k: np.ndarray, q: np.ndarray, more: np.ndarray, offsets: np.ndarray, speeds: np.ndarray,
                  piece_px: float) -> np.ndarray:
    """The levels again from a solve: a point at full flow whose paint the picture wants more of (``more``)
    goes one level slower; any other point may go as many levels faster as its rate fraction ``q`` allows
    (the same deposit at a speed ``f`` times higher needs ``f q``, at most 1; off points: the fastest);
    then the closing of :func:`speed_levels` (stretches ``piece_px`` long at least: a point keeps the
    slowest level around it)."""
    from scipy.ndimage import maximum_filter1d, minimum_filter1d

    if len(speeds) < 2 or len(k) == 0:
        return k
    step = float(speeds[0] / speeds[1])
    room = np.where(q > 0, np.floor(np.log(1.0 / np.maximum(q, 1e-12)) / math.log(step) + 1e-9), len(speeds))
    want = np.where(more, np.minimum(k + 1, len(speeds) - 1), np.maximum(k - room.astype(np.int64), 0))
    w_p = 2 * (max(1, round(piece_px)) // 2) + 1   # odd: a closing needs a symmetric window
    for a, b in zip(offsets[:-1], offsets[1:]):
        if b > a:
            want[a:b] = minimum_filter1d(maximum_filter1d(want[a:b], w_p, mode="nearest"), w_p, mode="nearest")
    return want


def reachable(v: np.ndarray, length: np.ndarray, accel: float, jerk: float) -> np.ndarray:
    """The highest speeds reachable from ``v`` (or able to come down to it) within ``length``, starting and
    ending at zero acceleration, under ``accel`` and ``jerk`` (any consistent units): elementwise, the
    closed form of ``paintcam.motion``'s ``reachable_speed`` (a change ``dv`` below ``accel^2 / jerk`` takes
    ``2 sqrt(dv / jerk)`` and covers ``(2 v + dv) sqrt(dv / jerk)``; a larger one also cruises at ``accel``)."""
    v = np.asarray(v, dtype=np.float64)
    length = np.maximum(np.asarray(length, dtype=np.float64), 0.0)
    # small change: x = sqrt(dv), x^3 + 2 v x - L sqrt(j) = 0 (Cardano; one real root, the discriminant > 0)
    p, q = 2.0 * v, -length * math.sqrt(jerk)
    disc = np.sqrt(q * q / 4.0 + p ** 3 / 27.0)
    x = np.cbrt(-q / 2.0 + disc) + np.cbrt(-q / 2.0 - disc)
    dv = x * x
    big = dv >= accel * accel / jerk   # with a constant-acceleration phase: dv^2/(2a) + dv (a/(2j) + v/a) + v a/j - L = 0
    if big.any():
        qa, qb, qc = 1.0 / (2.0 * accel), accel / (2.0 * jerk) + v / accel, v * accel / jerk - length
        dv = np.where(big, (-qb + np.sqrt(np.maximum(qb * qb - 4.0 * qa * qc, 0.0))) / (2.0 * qa), dv)
    return v + np.maximum(dv, 0.0)


def ramped(v: np.ndarray, ds: np.ndarray, offsets: np.ndarray, accel: float, jerk: float = math.inf,
           window: float | np.ndarray = 0.0) -> np.ndarray:
    """The highest speeds (px/s) at or below ``v`` along every path (``offsets``) whose changes from point
    to point keep within ``accel`` (px/s^2): ``v_j^2 <= v_i^2 + 2 accel |s_j - s_i|`` both ways, the running
    minima of ``v^2 -/+ 2 accel s`` (closed form of the forward and backward passes). Each path starts and
    ends at its own speed (the motion's run-ins bring the gun there).

    With a finite ``jerk`` (px/s^3) the changes are the motion's: it changes speed window by window, at
    zero acceleration at every knot between windows (``window`` px long: the motion's ``window_sigma`` of
    the layer's stroke; one value, or one per point), so a window can add at most :func:`reachable` of its
    length, and a segment ``ds`` of it that share (at least one segment a window). A forward and a backward
    pass, all paths in step."""
    if not math.isfinite(accel) or len(v) == 0:
        return v
    if math.isfinite(jerk):
        return _ramped_jerk(np.asarray(v, dtype=np.float64), np.asarray(ds, dtype=np.float64),
                            np.asarray(offsets), accel, jerk, np.broadcast_to(np.asarray(window, np.float64), v.shape))
    s = np.cumsum(ds) - ds                     # arc length at every point, along the concatenated paths
    path = np.repeat(np.arange(len(offsets) - 1), np.diff(offsets))
    u = v * v
    big = 4.0 * (float(u.max()) + 2.0 * accel * float(s[-1]) + 1.0)
    fwd = np.minimum.accumulate(u - 2.0 * accel * s - big * path) + big * path + 2.0 * accel * s
    # the backward pass runs from each path's end: later paths must not reach back, so offset them up
    bwd = np.minimum.accumulate((u + 2.0 * accel * s - big * (path.max() - path))[::-1])[::-1] \
        + big * (path.max() - path) - 2.0 * accel * s
    return np.sqrt(np.maximum(np.minimum(np.minimum(fwd, bwd), u), 0.0))


def _ramped_jerk(v: np.ndarray, ds: np.ndarray, offsets: np.ndarray, accel: float, jerk: float,
                 window: np.ndarray) -> np.ndarray:
    """:func:`ramped` with the jerk: the k-th point of every path at once, forward then backward."""
    v = v.copy()
    starts, ends = np.asarray(offsets[:-1]), np.asarray(offsets[1:])
    longest = int((ends - starts).max()) if len(starts) else 0

    def gain(prev: np.ndarray, seg: np.ndarray, w: np.ndarray) -> np.ndarray:
        w = np.maximum(w, seg)
        return prev + (reachable(prev, w, accel, jerk) - prev) * np.where(w > 0, seg / np.where(w > 0, w, 1.0), 0.0)

    for k in range(1, longest):               # forward: point a + k from a + k - 1
        live = starts + k < ends
        i = starts[live] + k
        v[i] = np.minimum(v[i], gain(v[i - 1], ds[i - 1], window[i - 1]))
    for k in range(1, longest):               # backward: point b - 1 - k from b - k
        live = ends - 1 - k >= starts
        i = ends[live] - 1 - k
        v[i] = np.minimum(v[i], gain(v[i + 1], ds[i], window[i]))
    return v


def segment_times(v: np.ndarray, seg_len: np.ndarray, offsets: np.ndarray, ramp: np.ndarray | None = None
                  ) -> np.ndarray:
    """The time (s) at each point of paths at point speeds ``v`` (px/s): half of each segment beside it on
    its path (``seg_len``: between consecutive points, px; across a path boundary ignored), each segment
    at the slower of its two ends' speeds (the motion's limit of a segment). A point of ``ramp`` (a gap's,
    where the machine changes speed freely) takes its halves at the mean of the two ends' speeds instead."""
    n = len(v)
    if n == 0:
        return np.zeros(0)
    same = np.ones(max(n - 1, 0), bool)
    inner = np.asarray(offsets)[1:-1]
    same[inner[(inner > 0) & (inner < n)] - 1] = False
    slow = np.maximum(np.minimum(v[:-1], v[1:]), 1e-12)
    seg_t = np.where(same, 0.5 * seg_len / slow, 0.0)
    out = np.zeros(n)
    if ramp is None or not ramp.any():
        out[:-1] += seg_t
        out[1:] += seg_t
        return out
    mean_t = np.where(same, seg_len / np.maximum(v[:-1] + v[1:], 1e-12), 0.0)
    out[:-1] += np.where(ramp[:-1], mean_t, seg_t)
    out[1:] += np.where(ramp[1:], mean_t, seg_t)
    return out


def inner_gaps(on: np.ndarray, offsets: np.ndarray) -> np.ndarray:
    """The spray-off points of every path (``offsets``) that have a sprayed point before and after them on
    their path: the gaps a line crosses with the valve closed (not its ends, which the plan trims)."""
    out = np.zeros(len(on), bool)
    for a, b in zip(offsets[:-1], offsets[1:]):
        hit = np.flatnonzero(on[a:b])
        if len(hit) >= 2:
            out[a + hit[0]:a + hit[-1]] = ~on[a + hit[0]:a + hit[-1]]
    return out


def gap_speeds(v: np.ndarray, on: np.ndarray, ds: np.ndarray, offsets: np.ndarray, gap_speed: float,
               gap_accel: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The speeds (px/s) at which the plan times and programs every point of paths at speeds ``v`` with
    the spray ``on``, and the gaps' points: a point of a gap (:func:`inner_gaps`) is programmed at
    ``gap_speed`` and timed at the ramp from its sprayed neighbours' speeds up to it within ``gap_accel``
    (:func:`ramped`; never slower than ``v``; :func:`segment_times` with ``ramp``: the motion speeds up from
    half-way to the sprayed neighbour, :func:`paintcam.motion.trajectory._split_gap_ends`); any other point
    at ``v``, both. The ramp leaves out the jerk: on a jerk-limited arm a short gap takes longer than this
    (the motion's time is the executed one)."""
    gap = inner_gaps(on, offsets)
    if not gap.any() or not math.isfinite(gap_speed):
        return v, v, gap
    top = np.maximum(v, gap_speed)
    ramp = ramped(np.where(gap, top, v), ds, offsets, gap_accel)
    return np.where(gap, np.maximum(ramp, v), v), np.where(gap, top, v), gap


def level_slope(k: np.ndarray, offsets: np.ndarray, x: np.ndarray) -> np.ndarray:
    """``max_j (k_j - |x_i - x_j|)`` along every path: the slowest level each point must keep so that no
    point is faster than any other on its path by more levels than the coordinate ``x`` (increasing along
    each path) advances between them (the running maxima of ``k -/+ x``, forward and backward)."""
    if len(k) == 0:
        return k
    path = np.repeat(np.arange(len(offsets) - 1), np.diff(offsets)).astype(np.float64)
    big = 4.0 * (float(np.abs(k).max()) + float(np.abs(x).max()) + 1.0)
    fwd = np.maximum.accumulate(k + x + big * path) - big * path - x
    back = big * (path.max() - path)
    bwd = np.maximum.accumulate((k - x + back)[::-1])[::-1] - back + x
    return np.ceil(np.maximum(fwd, bwd) - 1e-9).astype(np.int64)


def step_length(v: np.ndarray, step: float, accel: float, jerk: float) -> np.ndarray:
    """How far (px) the machine goes while changing speed by one level down from ``v`` (px/s): from rest
    acceleration to rest acceleration, jerk- and acceleration-limited, at the mean speed."""
    dv = v * (1.0 - 1.0 / step)
    t = np.where(dv >= accel * accel / jerk, dv / accel + accel / jerk, 2.0 * np.sqrt(dv / jerk))
    return np.maximum(v - 0.5 * dv, 0.0) * t


def solve_flow(target: np.ndarray, uvs: Sequence[np.ndarray], ds: Sequence[np.ndarray],
               path_offsets: Sequence[np.ndarray], strokes: Sequence[Stroke], px_per_mm: float, vmax_px_s: float,
               min_rate: float, settings: LsqSettings = LsqSettings(), levels: int = 32, ratio: float = 1.2,
               progress: Callable[[float], None] | None = None, valve_s: tuple[float, float] = (0.0, 0.0),
               rounds: int = 4, piece: float = 0.25, accel_px_s2: float = math.inf,
               jerk_px_s3: float = math.inf, step_rule: bool = True, gap_accel_px_s2: float | None = None,
               gap_speed_px_s: float | None = None
               ) -> tuple[list[np.ndarray], list[np.ndarray], list[np.ndarray], LsqRecord]:
    """Flow mode: per layer the time at every point (s: the half-segments beside it, each at the slower of
    its ends' speeds), the rate fraction there (0: spray off; else within ``[min_rate, 1]``), the point's
    speed (px/s, its stretch's level), and the record.

    1. The free solve of :func:`solve_lsq` (dwells at full flow, ``t >= 0``) says what each point wants;
       within a finite ``accel_px_s2``, at ``ramp_free_factor`` times its iterations, as there (on a 200 mm
       crop of the sample at weight 20: paint time 2 % lower, the same RMSE and over-paint).
    2. :func:`speed_levels` gives every path stretches of constant speed (``piece`` of a stroke diameter
       long at least) at which full flow lays what the points want; a point's time is ``tau = ds / v``.
    3. The deposit dwell ``e = tau q`` is solved within ``0 <= e <= tau`` (full flow at that speed); a
       point whose ``e`` is below ``switch_off`` of the least flow's dose goes off (speed mode's switching
       rule, the least flow in place of the speed limit), and the valve's shortest on and off times are
       applied in time along the path.
    4. ``e`` is solved again with ``min_rate tau <= e <= tau`` where on, 0 where off, with speed mode's
       price of time on ``e`` (the paint goes to the large strokes wherever that costs no quality).
    5. ``rounds`` times: the levels follow the solve (:func:`adjust_levels`: slower where full flow is not
       enough, faster where the flow allows), and ``e`` is solved again.

    Every point's speed is its level slowed to the level at or below :func:`ramped` (speed changes within
    ``accel_px_s2``). With ``step_rule``, a sprayed point is also at most one level faster than its
    neighbour per :func:`step_length` (each level change from rest acceleration to rest, as the motion's
    windows ran it); without it a ramp may cross several levels at once, and the programs' flow follows the
    controller's own speed there (:func:`paintcam.post.fit_flow`). The job chooses by the cell
    (:data:`paintcam.plan.FLOW_PRESETS`).

    A gap inside a line (spray-off points with sprayed ones on both sides) is crossed as a spray-off move
    should be: its points' speed is ``gap_speed_px_s`` (the machine's; default ``vmax_px_s``), and their time
    the ramp up to it and back within ``gap_accel_px_s2`` (the machine's full acceleration; default
    ``accel_px_s2``) from the sprayed points' speeds (:func:`gap_speeds`).
    """
    s = settings
    record = LsqRecord()
    ds_all = np.concatenate([np.asarray(d, dtype=np.float64) for d in ds]) if ds else np.zeros(0)
    if len(ds_all) == 0:
        return [np.zeros(0) for _ in uvs], [np.zeros(0) for _ in uvs], [np.zeros(0) for _ in uvs], record
    factors = tuple(coarse_factor(st, px_per_mm, s) for st in strokes)
    record.coarse_factors = factors
    free_iterations = max(s.max_iterations, s.iterations_per_layer * len(strokes))
    half = max(1, free_iterations // 2)
    quarter = max(1, free_iterations // 4)
    if math.isfinite(accel_px_s2):
        free_iterations = max(1, round(free_iterations * s.ramp_free_factor))
    total = free_iterations + 2 * half + rounds * quarter
    done = [0]

    def tick() -> None:
        done[0] += 1
        if progress:
            progress(min(done[0] / total, 1.0))

    problem = _Joint(target, [LayerOperator(uv, st, px_per_mm, target.shape, m)
                              for uv, st, m in zip(uvs, strokes, factors)], px_per_mm, s)
    floor = ds_all / vmax_px_s
    x = _minimise(problem, floor / problem.scale, np.zeros_like(floor), np.full_like(floor, np.inf),
                  free_iterations, s, record, tick)
    want = x * problem.scale
    cuts = np.concatenate([[0], np.cumsum([len(uv) for uv in uvs])]).astype(np.int64)
    offs = [np.asarray(o) for o in path_offsets]
    ks, tables = [], []
    for k, (st, offsets) in enumerate(zip(strokes, offs)):
        a, b = cuts[k], cuts[k + 1]
        lv, speeds = speed_levels(want[a:b], ds_all[a:b], offsets, vmax_px_s, levels, ratio,
                                  piece * 2.0 * st.radius_mm * px_per_mm)
        ks.append(lv)
        tables.append(speeds)

    def times() -> np.ndarray:
        """The time at each point: its level, slowed to the level at or below the ramp that keeps every
        speed change within ``accel_px_s2`` (a staircase the motion can follow stretch by stretch), over
        the half-segments beside it, each at the slower of its two ends (as the motion runs a segment:
        :func:`segment_times`)."""
        out = []
        for k in range(len(ks)):
            d, speeds = ds_all[cuts[k]:cuts[k + 1]], tables[k]
            v = ramped(speeds[ks[k]], d, offs[k], accel_px_s2)
            step = speeds[0] / speeds[1] if len(speeds) > 1 else 2.0
            level = np.ceil(np.log(speeds[0] / np.minimum(v, speeds[0])) / math.log(step) - 1e-9)
            lv = np.clip(np.maximum(level.astype(np.int64), ks[k]), 0, len(speeds) - 1)
            if step_rule and math.isfinite(jerk_px_s3) and math.isfinite(accel_px_s2):
                # a sprayed point is at most one level faster than its neighbour per step length (the motion
                # changes speed inside the faster stretch: within a level, the flow follows it); the step
                # lengths at the current speeds, twice (the slower speeds shorten them)
                for _ in range(2):
                    # each segment counts in step lengths of its faster end (where the change happens)
                    v_pt = speeds[lv]
                    fast = np.maximum(v_pt[:-1], v_pt[1:])
                    dx = seg_lens[k] / np.maximum(step_length(fast, step, accel_px_s2, jerk_px_s3), 1e-9)
                    x = np.concatenate([[0.0], np.cumsum(dx)])
                    slowest = np.minimum(level_slope(lv, offs[k], x), len(speeds) - 1)
                    lv = np.where(on_now[cuts[k]:cuts[k + 1]], np.maximum(lv, slowest), lv)
            v_pt = speeds[lv]
            v_time, v_prog, gap = gap_speeds(v_pt, on_now[cuts[k]:cuts[k + 1]], d, offs[k], gap_v, gap_a)
            out.append(segment_times(v_time, seg_lens[k], offs[k], gap))
            point_speed[cuts[k]:cuts[k + 1]] = v_prog
        return np.concatenate(out)

    gap_v = vmax_px_s if gap_speed_px_s is None else gap_speed_px_s
    gap_a = accel_px_s2 if gap_accel_px_s2 is None else gap_accel_px_s2
    seg_lens = [np.linalg.norm(np.diff(np.asarray(uv, np.float64), axis=0), axis=1) for uv in uvs]
    point_speed = np.zeros(len(ds_all))
    on_now = np.ones(len(ds_all), bool)
    tau = times()
    if any(m > 1 for m in factors):
        problem = _Joint(target, [LayerOperator(uv, st, px_per_mm, target.shape) for uv, st in zip(uvs, strokes)],
                         px_per_mm, s)
    scale = problem.scale
    x1 = _minimise(problem, np.clip(want / scale, 0.0, tau / scale), np.zeros_like(tau), tau / scale, half, s,
                   record, tick)
    on = x1 * scale >= s.switch_off * min_rate * tau
    if valve_s[0] > 0 or valve_s[1] > 0:
        for k, offsets in enumerate(offs):
            a, b = cuts[k], cuts[k + 1]
            # time along the path is tau at every point, on or off: the valve rule in seconds
            on[a:b], nb, nr = valve_rule(on[a:b], tau[a:b], tau[a:b], tau[a:b], offsets, valve_s[0], valve_s[1], 1.0)
            record.valve_bridged += nb
            record.valve_removed += nr
    on_now = on
    tau = times()
    x = x1
    for r in range(rounds + 1):
        lower = np.where(on, min_rate * tau / scale, 0.0)
        upper = np.where(on, tau / scale, 0.0)
        x = _minimise(problem, np.clip(x, lower, upper), lower, upper, half if r == 0 else quarter, s, record, tick)
        if r == rounds:
            break
        q = np.where(on, x * scale / tau, 0.0)
        r_canvas = problem.forward(x) - problem.target
        g = problem.gradient(r_canvas)
        more = on & (x >= upper * (1.0 - 1e-6)) & (g < 0)
        for k, offsets in enumerate(offs):
            ks[k] = adjust_levels(ks[k], q[cuts[k]:cuts[k + 1]], more[cuts[k]:cuts[k + 1]], offsets, tables[k],
                                  piece * 2.0 * strokes[k].radius_mm * px_per_mm)
        tau = times()
    record.speed_levels = tuple(tuple(float(v) for v in t[np.unique(k)]) for t, k in zip(tables, ks))
    e = np.where(on, np.clip(x * scale, min_rate * tau, tau), 0.0)
    q = np.divide(e, tau, out=np.zeros_like(e), where=tau > 0)
    record.switched_off = int((~on).sum())
    return problem.parts(tau), problem.parts(q), problem.parts(point_speed), record
