"""Stage 2b: tool-path + ITI -> dwell time at every path point (the paper's timing algorithm).

Seriani et al. (2015), §4: solve ``A t ~ B`` by least squares, where each row is a *critical point* ``K``
(a pixel) with ``A[k, i] = S(K_k - P_i)`` and ``B[k] = ITI(K_k)``, and every dwell is at least the
speed-limit floor ``t_i >= ds_i / vmax``. The matrix is never formed: ``A t`` splats the dwells and
convolves them with the stroke (:mod:`paintcam.plan.canvas`), ``A^T`` is the same in reverse. The bounded least
squares problem is solved by projected gradient (:func:`bounded_lsq`), warm-started across the
refinement.

Critical points of path point ``P_i``: over the pixels ``Q`` of its stroke disk, ``tau(Q) = ITI(Q) / C(Q)``
is the time left before ``Q`` reaches its target, with ``C`` the rate map of the whole path at constant
speed (*global*) or of the single stroke at ``P_i`` (*local*); the critical point minimises ``tau``.
Selection: solve once with both, simulate, keep per point the one that deviates more from the target.
Refinement, until no over-paint area (OPA) is left, ``max_refinements`` is reached, or the global over-paint
(GOP) grows: lower ``B`` by 5 % on rows whose critical point is in an OPA, add one row at the most
over-painted pixel of each OPA, solve again.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import cv2
import numpy as np

from .canvas import TOLERANCE, convolve, splat_matrix

__all__ = ["DepositOperator", "PaperSolverSettings", "SolveRecord", "bounded_lsq", "critical_points", "projected_bb", "solve_paper"]

_EPS = 1e-6  # tie-break: among pixels with equal ITI / C, prefer the one the stroke reaches most


@dataclass(frozen=True)
class PaperSolverSettings:
    max_refinements: int = 10
    reduction: float = 0.05         # B is lowered by this fraction on rows inside an OPA
    tolerance: float = TOLERANCE    # over-paint counts above this excess (intensity)
    max_iterations: int = 40       # projected-gradient iterations per solve


@dataclass
class SolveRecord:
    """What the solver did: GOP after each solve (the first is the selection solve), rows used."""

    gop: list[float] = field(default_factory=list)
    rows: list[int] = field(default_factory=list)
    stop: str = ""


class DepositOperator:
    """``t -> conv(splat(t at uv), kernel)`` on a grid of ``shape``, and its adjoint.

    ``uv``: (n, 2) continuous pixel coordinates; ``kernel``: the stroke's rate on the grid (intensity/s).
    ``columns``: a sparse (n x m) map from m variables to the points' dwells (the lsq solver's segment
    times: half of each segment's time to each of its ends); without it the variables are the dwells.
    """

    def __init__(self, uv: np.ndarray, kernel: np.ndarray, shape: tuple[int, int], columns=None):
        self.uv, self.kernel, self.shape = uv, kernel, shape
        # the splat in the kernel's precision: float32 halves the memory traffic of the solvers' inner loop
        m = splat_matrix(uv, shape)
        self._m = (m if columns is None else (m @ columns).tocsr()).astype(kernel.dtype)
        self._mt = self._m.T.tocsr()

    def apply(self, dwell: np.ndarray) -> np.ndarray:
        """Deposit (grid of ``shape``, in the kernel's precision) of ``dwell`` (s) at every point."""
        grid = (self._m @ np.asarray(dwell, dtype=self.kernel.dtype)).reshape(self.shape)
        return convolve(grid, self.kernel)

    def adjoint(self, grid: np.ndarray) -> np.ndarray:
        """``A^T``: sensitivity of ``sum(grid * apply(t))`` to every dwell (float64)."""
        return (self._mt @ convolve(grid, self.kernel).ravel()).astype(np.float64)

    def reach(self) -> np.ndarray:
        """Bool grid of every pixel some point's stroke reaches (the path dilated by the stroke)."""
        touched = (self._m @ np.ones(self._m.shape[1]) > 0).reshape(self.shape).astype(np.float32)
        return convolve(touched, (self.kernel > 0).astype(self.kernel.dtype)) > 0.5

    def column_scale(self, weights: np.ndarray) -> np.ndarray:
        """Jacobi scaling ``1 / sqrt(diag(A^T W A))`` for pixel weights ``W`` (a grid).

        The diagonal is taken with the squared kernel spread by the bilinear weights (a close upper bound
        of the exact one), which is all a preconditioner needs.
        """
        diag = self._mt @ convolve(weights.astype(np.float32), self.kernel * self.kernel).ravel().astype(np.float64)
        return 1.0 / np.sqrt(np.maximum(diag, 1e-12 * max(float(diag.max(initial=0.0)), 1e-30)))


def _disk_offsets(kernel: np.ndarray):
    h = kernel.shape[0] // 2
    dy, dx = np.nonzero(kernel > 0)
    return dy - h, dx - h, kernel[dy, dx].astype(np.float64)


def critical_points(iti: np.ndarray, op: DepositOperator, ds: np.ndarray, vmax: float
                    ) -> tuple[np.ndarray, np.ndarray]:
    """Flat pixel indices of the global and the local critical point of every path point."""
    h, w = iti.shape
    rate = op.apply(ds / vmax).astype(np.float64)
    need = iti.astype(np.float64) + _EPS
    tau = np.where(rate > 1e-12, need / np.maximum(rate, 1e-12), np.inf).ravel()
    need = need.ravel()
    dy, dx, kv = _disk_offsets(op.kernel)
    centre = np.round(op.uv).astype(np.int64)
    n = len(centre)
    k_global = np.empty(n, dtype=np.int64)
    k_local = np.empty(n, dtype=np.int64)
    chunk = max(1, 4_000_000 // len(dy))
    for a in range(0, n, chunk):
        cx = centre[a:a + chunk, 0, None] + dx[None, :]
        cy = centre[a:a + chunk, 1, None] + dy[None, :]
        inside = (cx >= 0) & (cx < w) & (cy >= 0) & (cy < h)
        flat = np.where(inside, cy * w + cx, 0)
        g = np.where(inside, tau[flat], np.inf)
        loc = np.where(inside, need[flat] / kv[None, :], np.inf)
        rows = np.arange(len(flat))
        k_global[a:a + chunk] = flat[rows, np.argmin(g, axis=1)]
        k_local[a:a + chunk] = flat[rows, np.argmin(loc, axis=1)]
    return k_global, k_local


def projected_bb(x: np.ndarray, lower: np.ndarray, upper: np.ndarray, forward: Callable[[np.ndarray], np.ndarray],
                 gradient: Callable[[np.ndarray], np.ndarray], misfit: Callable[[np.ndarray], float],
                 line_minimum: Callable[[np.ndarray, np.ndarray], float], b: np.ndarray, max_iterations: int,
                 rtol: float) -> tuple[np.ndarray, float, int]:
    """min misfit(F x - b) subject to lower <= x <= upper, for a convex misfit of the residual.

    Projected gradient with Barzilai-Borwein steps: each iteration moves along ``P(x - a g) - x`` by the
    step ``line_minimum(r, F d)`` in [0, 1] (x stays feasible on that segment), so the misfit never grows.
    ``forward`` is ``F`` (linear), ``gradient(r)`` the misfit's gradient in x at residual ``r``. Stops after
    ``max_iterations``, or when five iterations in a row lower the misfit by less than ``rtol`` of itself.
    Returns x, the misfit and the iterations done.
    """
    x = np.clip(x, lower, upper)
    r = forward(x) - b
    g = gradient(r)
    f = misfit(r)
    step = 1.0 / max(float(np.abs(g).max(initial=0.0)), 1e-30)
    quiet = 0
    it = 0
    for it in range(1, max_iterations + 1):
        d = np.clip(x - step * g, lower, upper) - x
        if float(g @ d) >= 0.0:
            break
        q = forward(d)
        lam = line_minimum(r, q)
        if lam <= 0.0:
            break
        x = np.clip(x + lam * d, lower, upper)
        r = r + lam * q
        g_new = gradient(r)
        f_new = misfit(r)
        s_vec = lam * d
        sy = float(s_vec @ (g_new - g))
        step = float(s_vec @ s_vec) / sy if sy > 0 else 10.0 * step
        g = g_new
        quiet = quiet + 1 if f - f_new <= rtol * f else 0
        f = f_new
        if quiet >= 5 or f == 0.0:
            break
    return x, f, it


def bounded_lsq(forward: Callable[[np.ndarray], np.ndarray], backward: Callable[[np.ndarray], np.ndarray],
                b: np.ndarray, lower: np.ndarray, x0: np.ndarray, max_iterations: int,
                rtol: float = 1e-5) -> np.ndarray:
    """min 0.5 * ||F x - b||^2 subject to x >= lower (:func:`projected_bb` with the exact quadratic step).

    ``forward`` is ``F``, ``backward`` its adjoint.
    """
    def line_minimum(r: np.ndarray, q: np.ndarray) -> float:
        qq = float(q @ q)
        return 1.0 if qq <= 0.0 else min(1.0, max(0.0, -float(r @ q) / qq))

    x, _, _ = projected_bb(x0, lower, np.full_like(lower, np.inf), forward, backward,
                           lambda r: 0.5 * float(r @ r), line_minimum, b, max_iterations, rtol)
    return x


def _solve_rows(op: DepositOperator, rows: np.ndarray, b: np.ndarray, floor: np.ndarray, t0: np.ndarray,
                max_iterations: int) -> np.ndarray:
    """min 0.5 * ||(A t)[rows] - b||^2 subject to t >= floor, from ``t0``.

    Columns are scaled to unit norm (Jacobi preconditioning): ``diag(A^T A)`` is the row-count grid
    convolved with the squared kernel, sampled at the points.
    """
    size = op.shape[0] * op.shape[1]
    scale = op.column_scale(np.bincount(rows, minlength=size).reshape(op.shape))

    def forward(x: np.ndarray) -> np.ndarray:
        return op.apply(x * scale).ravel()[rows].astype(np.float64)

    def backward(r: np.ndarray) -> np.ndarray:
        grid = np.bincount(rows, weights=r, minlength=size).reshape(op.shape).astype(np.float32)
        return op.adjoint(grid) * scale

    x = bounded_lsq(forward, backward, b, floor / scale, t0 / scale, max_iterations)
    return np.maximum(x * scale, floor)


def _excess(op: DepositOperator, dwell: np.ndarray, iti: np.ndarray) -> np.ndarray:
    return op.apply(dwell) - iti


def solve_paper(iti: np.ndarray, op: DepositOperator, ds: np.ndarray, vmax: float,
                settings: PaperSolverSettings = PaperSolverSettings(),
                progress: Callable[[float], None] | None = None) -> tuple[np.ndarray, SolveRecord]:
    """Dwell times (s) for the path points of ``op`` that paint ``iti``, by the paper's method.

    ``ds``: arc length (px) each point stands for; ``vmax`` in px/s. Every dwell is >= ``ds / vmax``.
    """
    record = SolveRecord()
    floor = ds / vmax
    if len(floor) == 0:
        record.stop = "no path"
        return floor, record
    itif = iti.ravel().astype(np.float64)
    k_global, k_local = critical_points(iti, op, ds, vmax)
    both = np.concatenate([k_global, k_local])
    dwell = _solve_rows(op, both, itif[both], floor, floor, settings.max_iterations)
    dev = np.abs(_excess(op, dwell, iti)).ravel()
    rows = np.where(dev[k_global] >= dev[k_local], k_global, k_local)
    b = itif[rows]
    dwell = _solve_rows(op, rows, b, floor, dwell, settings.max_iterations)
    excess = _excess(op, dwell, iti)
    gop = float(np.maximum(excess, 0).sum())
    record.gop.append(gop)
    record.rows.append(len(rows))
    record.stop = "max refinements"
    for it in range(settings.max_refinements):
        if progress:
            progress((it + 1) / (settings.max_refinements + 1))
        opa = (excess > settings.tolerance).astype(np.uint8)
        if not opa.any():
            record.stop = "no over-paint area"
            break
        _, labels = cv2.connectedComponents(opa, connectivity=8)
        flat_labels = labels.ravel()
        where = np.flatnonzero(flat_labels)
        order = np.lexsort((excess.ravel()[where], flat_labels[where]))
        sorted_labels = flat_labels[where][order]
        last = np.flatnonzero(np.diff(np.append(sorted_labels, -1)))
        worst = where[order][last]  # the most over-painted pixel of each OPA
        new_b = b.copy()
        new_b[opa.ravel()[rows] > 0] *= 1.0 - settings.reduction
        new_rows = np.concatenate([rows, worst])
        new_b = np.concatenate([new_b, itif[worst]])
        new_dwell = _solve_rows(op, new_rows, new_b, floor, dwell, settings.max_iterations)
        new_excess = _excess(op, new_dwell, iti)
        new_gop = float(np.maximum(new_excess, 0).sum())
        record.gop.append(new_gop)
        record.rows.append(len(new_rows))
        if new_gop >= gop:
            record.stop = "GOP grew"
            break
        rows, b, dwell, excess, gop = new_rows, new_b, new_dwell, new_excess, new_gop
    return dwell, record
