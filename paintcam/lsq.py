"""Full-pixel dwell optimiser (``--solver lsq``): asymmetric least squares over every pixel a layer reaches.

For one pass with path points ``P_i`` and the iteration target ``ITI``, find dwells ``t`` minimising

    f(t) = 1/2 * sum_Q w(r_Q) * r_Q^2,    r = A t - ITI,    w(r) = 1 (r < 0, under-paint), over_weight (r > 0)

over every pixel ``Q`` the stroke reaches from the path (the region dilated by the stroke). Over-paint is
permanent, so it weighs ``over_weight`` times more than under-paint, which later, finer layers can fill.

Bounds and the switching rule: while spraying, ``t_i >= ds_i / vmax`` (the speed limit). First the problem
is solved with ``t >= 0``; every point whose best dwell is below ``switch_off`` times its floor is switched
off (``t = 0``: the gun passes it with the spray off), and the rest is solved again with the floor.

Solver: projected gradient on Jacobi-scaled variables with Barzilai-Borwein steps and an exact line search
(``f`` is a convex piecewise quadratic along any line; a few safeguarded Newton steps find its minimum).
``A t`` splats the dwells and convolves them with the stroke (:class:`paintcam.timing.DepositOperator`);
``A^T`` is the adjoint. Stopping rule: ``max_iterations``, or five iterations in a row that lower ``f`` by
less than ``rtol`` of itself.

Multi-resolution: for a stroke wider than ``coarse_sigma_px`` pixels per sigma, the problem is first solved
on a grid ``k`` times coarser (about ``coarse_sigma_px`` pixels per sigma), then refined on the full grid
for ``refine_iterations``, warm-started.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import cv2
import numpy as np

from .spray import Stroke, stroke_kernel
from .timing import DepositOperator, projected_bb

__all__ = ["LsqRecord", "LsqSettings", "solve_lsq"]


@dataclass(frozen=True)
class LsqSettings:
    over_weight: float = 30.0        # weight of over-paint relative to under-paint
    switch_off: float = 0.5          # a point whose best dwell is below this fraction of its floor goes off
    max_iterations: int = 120        # free solve (the floored re-solve gets half)
    refine_iterations: int = 40      # on the full grid after a coarse solve
    rtol: float = 1e-4
    margin: float = 0.0              # over-paint is penalised from ITI - margin up (a safety band)
    coarse_sigma_px: float = 3.0     # strokes wider than 2x this (in px per sigma) start on a coarser grid


@dataclass
class LsqRecord:
    """What the optimiser did: misfit after each solve, iterations, points switched off, coarse factor."""

    misfit: list[float] = field(default_factory=list)
    iterations: list[int] = field(default_factory=list)
    switched_off: int = 0
    coarse_factor: int = 1


class _Problem:
    """The layer's least-squares problem on one grid, on the pixels the path reaches (vectors of them)."""

    def __init__(self, iti: np.ndarray, uv: np.ndarray, kernel: np.ndarray, over_weight: float,
                 margin: float = 0.0):
        self.op = DepositOperator(uv, kernel, iti.shape)
        self.over_weight = float(over_weight)
        self.margin = float(margin)
        inside = self.op.reach()
        self.idx = np.flatnonzero(inside)
        self.iti = iti.ravel()[self.idx].astype(np.float32)
        self._grid = np.zeros(iti.size, dtype=np.float32)
        self.scale = self.op.column_scale(inside)
        self._one, self._ow = np.float32(1.0), np.float32(self.over_weight)
        self._cached: tuple[np.ndarray, np.ndarray] | None = None

    def _weight(self, r: np.ndarray) -> np.ndarray:
        return np.where(r < 0, self._one, self._ow)

    def _slope(self, r: np.ndarray) -> np.ndarray:
        """d(misfit)/d(residual) per pixel: under-paint r < 0, over-paint beyond -margin weighted."""
        if self.margin == 0.0:
            return r * self._weight(r)
        return np.minimum(r, 0.0) + self.over_weight * np.maximum(r + self.margin, 0.0)

    def _curvature(self, r: np.ndarray) -> np.ndarray:
        if self.margin == 0.0:
            return self._weight(r)
        return (r < 0) + self.over_weight * (r > -self.margin)

    def forward(self, x: np.ndarray) -> np.ndarray:
        """The deposit of scaled dwells ``x`` on the objective's pixels."""
        return self.op.apply(x * self.scale).ravel()[self.idx]

    def gradient(self, r: np.ndarray) -> np.ndarray:
        slope = self._slope(r)
        self._cached = (r, slope)  # misfit(r) right after gradient(r) reuses the slope
        self._grid[self.idx] = slope
        return self.op.adjoint(self._grid.reshape(self.op.shape)) * self.scale

    def misfit(self, r: np.ndarray) -> float:
        if self.margin == 0.0:
            cached_r, slope = self._cached if self._cached is not None else (None, None)
            if cached_r is not r:
                slope = self._slope(r)
            return 0.5 * float(np.add.reduce(slope * r, dtype=np.float64))
        under = np.minimum(r, 0.0)
        over = np.maximum(r + self.margin, 0.0)
        return 0.5 * (float(under @ under) + self.over_weight * float(over @ over))

    def line_minimum(self, r: np.ndarray, q: np.ndarray) -> float:
        """argmin over [0, 1] of f(r + lam q), f convex piecewise quadratic: safeguarded Newton."""
        lam = 0.0
        qq = q * q
        z = r
        for _ in range(6):
            if self.margin == 0.0:
                w = self._weight(z)
                d1 = float((z * w) @ q)
                d2 = float(w @ qq)
            else:
                d1 = float(self._slope(z) @ q)
                d2 = float(self._curvature(z) @ qq)
            if d2 <= 0:
                break
            new = min(1.0, max(0.0, lam - d1 / d2))
            if abs(new - lam) < 1e-6:
                lam = new
                break
            lam = new
            z = r + np.float32(lam) * q
        return lam

    def solve(self, x: np.ndarray, lower: np.ndarray, upper: np.ndarray, iterations: int, rtol: float
              ) -> tuple[np.ndarray, float, int]:
        return projected_bb(x, lower, upper, self.forward, self.gradient, self.misfit, self.line_minimum,
                            self.iti, iterations, rtol)


def _coarse_factor(stroke: Stroke, px_per_mm: float, s: LsqSettings) -> int:
    sigma_px = stroke.sigma_mm * px_per_mm
    return max(1, math.floor(sigma_px / s.coarse_sigma_px)) if sigma_px >= 2 * s.coarse_sigma_px else 1


def _two_stage(problem: _Problem, t0: np.ndarray, floor: np.ndarray, s: LsqSettings, record: LsqRecord,
               iterations: int) -> tuple[np.ndarray, np.ndarray]:
    """Solve free (t >= 0), switch off the points far below their floor, solve again with the floor."""
    scale = problem.scale
    zero = np.zeros_like(floor)
    inf = np.full_like(floor, np.inf)
    x, f, it = problem.solve(t0 / scale, zero, inf, iterations, s.rtol)
    record.misfit.append(f)
    record.iterations.append(it)
    t = x * scale
    on = (t >= s.switch_off * floor) & (t > 0.0)  # a point with no length and no dwell is off too
    lower = np.where(on, floor, 0.0) / scale
    upper = np.where(on, np.inf, 0.0)
    # warm-started from the free solution: it only has to settle the points pinned to their floor
    x, f, it = problem.solve(np.maximum(x, lower), lower, upper, max(1, iterations // 2), s.rtol)
    record.misfit.append(f)
    record.iterations.append(it)
    return np.where(on, np.maximum(x * scale, floor), 0.0), on  # exact floor despite rounding


def solve_lsq(iti: np.ndarray, uv: np.ndarray, ds: np.ndarray, stroke: Stroke, px_per_mm: float,
              vmax_px_s: float, settings: LsqSettings = LsqSettings()
              ) -> tuple[np.ndarray, np.ndarray, LsqRecord]:
    """Dwell (s) per point (0 where switched off), the on/off mask, and the record.

    ``iti``: (h, w) target of this pass, canvas frame; ``uv``: (n, 2) points in pixels; ``ds``: arc length
    (px) per point; ``vmax_px_s``: speed limit in px/s. Every point that is on has ``t >= ds / vmax``.
    """
    record = LsqRecord()
    floor = ds / vmax_px_s
    if len(uv) == 0:
        return np.zeros(0), np.zeros(0, bool), record
    k = _coarse_factor(stroke, px_per_mm, settings)
    record.coarse_factor = k
    t0 = floor.copy()
    if k > 1:
        h, w = iti.shape
        small = cv2.resize(iti.astype(np.float32), (max(1, w // k), max(1, h // k)), interpolation=cv2.INTER_AREA)
        coarse = _Problem(small, (uv + 0.5) / k - 0.5, stroke_kernel(stroke, px_per_mm / k), settings.over_weight,
                          settings.margin)
        t0, _ = _two_stage(coarse, t0, floor, settings, record, settings.max_iterations)
        iterations = settings.refine_iterations
    else:
        iterations = settings.max_iterations
    fine = _Problem(iti, uv, stroke_kernel(stroke, px_per_mm), settings.over_weight, settings.margin)
    dwell, on = _two_stage(fine, np.maximum(t0, 0.0), floor, settings, record, iterations)
    record.switched_off = int((~on).sum())
    return dwell, on, record
