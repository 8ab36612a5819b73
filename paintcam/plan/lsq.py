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

__all__ = ["LayerOperator", "LsqRecord", "LsqSettings", "solve_lsq", "valve_floor", "valve_rule"]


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


@dataclass
class LsqRecord:
    """What the optimiser did: objective after each solve, iterations, points switched off, coarse factors."""

    objective: list[float] = field(default_factory=list)
    iterations: list[int] = field(default_factory=list)
    switched_off: int = 0
    coarse_factors: tuple[int, ...] = ()
    valve_bridged: int = 0     # gaps the valve could not close in time, sprayed through (points)
    valve_removed: int = 0     # spray-on pieces shorter than the valve opens for, switched off (points)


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

    def __init__(self, uv: np.ndarray, stroke: Stroke, px_per_mm: float, shape: tuple[int, int], coarse: int = 1):
        self.shape, self.coarse, self.n_points = shape, coarse, len(uv)
        h, w = shape
        if coarse == 1:
            self._op = DepositOperator(uv, stroke_kernel(stroke, px_per_mm), shape)
            return
        small = (math.ceil(h / coarse), math.ceil(w / coarse))
        self._op = DepositOperator((uv + 0.5) / coarse - 0.5, stroke_kernel(stroke, px_per_mm / coarse), small)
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
               min_on_s: float, min_off_s: float, gap_speed_px_s: float) -> tuple[np.ndarray, int, int]:
    """The on/off mask of one layer made something the valve can do: along every path, a gap whose
    crossing at ``gap_speed_px_s`` takes less than ``min_off_s`` is sprayed through, then a spray-on piece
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
                if ds[e:s0].sum() / gap_speed_px_s < min_off_s:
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


def solve_lsq(target: np.ndarray, uvs: Sequence[np.ndarray], ds: Sequence[np.ndarray], strokes: Sequence[Stroke],
              px_per_mm: float, vmax_px_s: float, settings: LsqSettings = LsqSettings(),
              progress: Callable[[float], None] | None = None,
              path_offsets: Sequence[np.ndarray] | None = None, valve_s: tuple[float, float] = (0.0, 0.0),
              ) -> tuple[list[np.ndarray], list[np.ndarray], LsqRecord]:
    """Dwell (s) per point of every layer (0 where switched off), the on/off masks, and the record.

    ``target``: (h, w) intensity still to lay, canvas frame; per layer ``uvs[k]``: (n, 2) points in pixels,
    ``ds[k]``: arc length (px) per point, ``strokes[k]``: its stroke; ``vmax_px_s``: speed limit in px/s.
    Every point that is on has ``t >= ds / vmax``. With ``path_offsets`` (per layer, where each path
    starts) and ``valve_s`` = (min_on_s, min_off_s), the switched mask follows :func:`valve_rule` (gaps
    crossed at ``vmax``) before the floored solve, whose floor :func:`valve_floor` raises so that every
    piece lasts ``min_on_s``.
    """
    s = settings
    record = LsqRecord()
    floor = np.concatenate([np.asarray(d, dtype=np.float64) for d in ds]) / vmax_px_s if ds else np.zeros(0)
    if len(floor) == 0:
        return [np.zeros(0) for _ in uvs], [np.zeros(0, bool) for _ in uvs], record
    factors = tuple(coarse_factor(st, px_per_mm, s) for st in strokes)
    record.coarse_factors = factors
    free_iterations = max(s.max_iterations, s.iterations_per_layer * len(strokes))
    total = free_iterations + max(1, free_iterations // 2)
    done = [0]

    def tick() -> None:
        done[0] += 1
        if progress:
            progress(min(done[0] / total, 1.0))

    # free solve, wide strokes on their coarse grids
    problem = _Joint(target, [LayerOperator(uv, st, px_per_mm, target.shape, m)
                              for uv, st, m in zip(uvs, strokes, factors)], px_per_mm, s)
    x = _minimise(problem, floor / problem.scale, np.zeros_like(floor), np.full_like(floor, np.inf),
                  free_iterations, s, record, tick)
    t = x * problem.scale
    on = (t >= s.switch_off * floor) & (t > 0.0)  # a point with no length and no dwell is off too
    if path_offsets is not None and (valve_s[0] > 0 or valve_s[1] > 0):
        sizes = [len(uv) for uv in uvs]
        cuts = np.concatenate([[0], np.cumsum(sizes)])
        ds_all = np.concatenate([np.asarray(d, dtype=np.float64) for d in ds])
        for k, offsets in enumerate(path_offsets):
            a, b = cuts[k], cuts[k + 1]
            on[a:b], nb, nr = valve_rule(on[a:b], t[a:b], floor[a:b], ds_all[a:b], np.asarray(offsets),
                                         valve_s[0], valve_s[1], vmax_px_s)
            record.valve_bridged += nb
            record.valve_removed += nr
            floor[a:b] = valve_floor(on[a:b], floor[a:b], ds_all[a:b], np.asarray(offsets), valve_s[0])
    # floored solve on the canvas grid itself: over-paint is decided within a gray level, closer than the
    # coarse grids' interpolation (about 0.5 % of the deposit) can tell
    if any(m > 1 for m in factors):
        problem = _Joint(target, [LayerOperator(uv, st, px_per_mm, target.shape) for uv, st in zip(uvs, strokes)],
                         px_per_mm, s)
    scale = problem.scale
    lower = np.where(on, floor / scale, 0.0)
    upper = np.where(on, np.inf, 0.0)
    done[0] = free_iterations
    x = _minimise(problem, np.maximum(t / scale, lower), lower, upper, max(1, free_iterations // 2), s, record,
                  tick)
    dwell = np.where(on, np.maximum(x * scale, floor), 0.0)  # exact floor despite rounding
    record.switched_off = int((~on).sum())
    return problem.parts(dwell), problem.parts(on), record
