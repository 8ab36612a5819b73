"""The paper's timing algorithm: speed-limit floor, critical points, refinement, the bounded solver."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.optimize import lsq_linear

from paintcam.plan.paths import pocket_paths, region_mask
from paintcam.plan.spray import Stroke, stroke_kernel
from paintcam.plan.timing import DepositOperator, PaperSolverSettings, bounded_lsq, critical_points, solve_paper

STROKE = Stroke(sigma_mm=4.0, peak_rate_per_s=0.3, truncation_sigma=2.0, standoff_mm=40.0)


def ramp_case():
    """A gray ramp with a light patch: plain least squares over-paints the patch and the ramp's light end."""
    _yy, xx = np.mgrid[0:80, 0:80]
    target = (0.15 + 0.35 * xx / 80.0).astype(np.float32)
    target[35:45, 20:30] = 0.05
    tp = pocket_paths(region_mask(target, 0.01, 16.0), 6.0, 1.0)
    op = DepositOperator(tp.xy, stroke_kernel(STROKE, 1.0), target.shape)
    return target, tp, op


@pytest.mark.parametrize("vmax", [50.0, 1000.0])
def test_no_dwell_below_the_speed_limit_floor(vmax):
    target, tp, op = ramp_case()
    ds = tp.step_lengths()
    dwell, _ = solve_paper(target, op, ds, vmax)
    assert np.all(dwell >= ds / vmax)
    # at 50 px/s the floor binds somewhere: some points run exactly at the speed limit
    if vmax == 50.0:
        assert np.any(np.isclose(dwell, ds / vmax))


def test_refinement_lowers_gop_where_plain_least_squares_overpaints():
    target, tp, op = ramp_case()
    ds = tp.step_lengths()
    _, plain = solve_paper(target, op, ds, 1000.0, PaperSolverSettings(max_refinements=0))
    dwell, refined = solve_paper(target, op, ds, 1000.0, PaperSolverSettings(max_refinements=10))
    assert plain.gop[0] > 20.0  # plain OLS over-paints
    assert refined.gop[-1] < 0.3 * plain.gop[0]
    assert all(b < a for a, b in zip(refined.gop, refined.gop[1:]))  # GOP falls at every kept step
    assert refined.rows[-1] > refined.rows[0]  # one new row per over-paint area
    laid = op.apply(dwell)
    assert float(np.maximum(laid - target, 0).sum()) == pytest.approx(refined.gop[-1], rel=1e-4)


def test_critical_points_pick_the_pixel_that_fills_first():
    target = np.full((40, 40), 0.5, np.float32)
    target[20, 26] = 0.0  # one white pixel within the stroke disk of a point at (20, 20)
    uv = np.array([[20.0, 20.0], [5.0, 5.0]])
    op = DepositOperator(uv, stroke_kernel(STROKE, 1.0), target.shape)
    k_global, k_local = critical_points(target, op, np.ones(2), 1000.0)
    assert k_global[0] == 20 * 40 + 26 and k_local[0] == 20 * 40 + 26
    # with uniform need, tau = ITI / S is smallest where the stroke is strongest: under the nozzle
    assert k_local[1] == 5 * 40 + 5


def test_bounded_lsq_matches_scipy_on_a_dense_problem(rng):
    a = rng.uniform(0, 1, (60, 40))
    b = rng.uniform(0, 1, 60)
    lower = np.full(40, 0.01)
    ours = bounded_lsq(lambda x: a @ x, lambda r: a.T @ r, b, lower, lower, max_iterations=5000, rtol=1e-12)
    ref = lsq_linear(a, b, bounds=(lower, np.inf)).x
    f = lambda x: float(np.sum((a @ x - b) ** 2))
    assert np.all(ours >= lower)
    assert f(ours) <= f(ref) * (1 + 1e-3) + 1e-9
