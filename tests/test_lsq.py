"""The full-pixel optimiser: exact operator, adjoint, bounds, switching off, multi-resolution, joint layers."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from paintcam.plan.lsq import LayerOperator, LsqRecord, LsqSettings, _Joint, _minimise, solve_lsq
from paintcam.plan.paths import raster_paths, region_mask
from paintcam.plan.spray import Stroke, stroke_kernel
from paintcam.plan.timing import DepositOperator

STROKE = Stroke(sigma_mm=3.0, peak_rate_per_s=0.3, truncation_sigma=2.0, standoff_mm=30.0)


def explicit_matrix(uv: np.ndarray, stroke: Stroke, shape: tuple[int, int]) -> np.ndarray:
    """A[q, i]: bilinear weights of point i on its four pixels, each spreading the analytic stroke."""
    h, w = shape
    yy, xx = np.mgrid[0:h, 0:w]
    a = np.zeros((h * w, len(uv)))
    s, r = stroke.sigma_mm, stroke.radius_mm
    for i, (u, v) in enumerate(uv):
        i0, j0 = int(np.floor(u)), int(np.floor(v))
        for di, dj in ((0, 0), (1, 0), (0, 1), (1, 1)):
            wt = (1 - abs(u - (i0 + di))) * (1 - abs(v - (j0 + dj)))
            d2 = (xx - (i0 + di)) ** 2 + (yy - (j0 + dj)) ** 2
            a[:, i] += (wt * stroke.peak_rate_per_s * np.exp(-d2 / (2 * s * s)) * (d2 <= r * r + 1e-9)).ravel()
    return a


def test_matrix_free_operator_matches_the_explicit_matrix(rng):
    shape = (24, 30)
    uv = rng.uniform(2, 22, (15, 2))
    op = DepositOperator(uv, stroke_kernel(STROKE, 1.0, np.float64), shape)
    a = explicit_matrix(uv, STROKE, shape)
    t = rng.uniform(0, 1, 15)
    np.testing.assert_allclose(op.apply(t).ravel(), a @ t, rtol=0, atol=1e-9)
    y = rng.normal(size=shape)
    np.testing.assert_allclose(op.adjoint(y), a.T @ y.ravel(), rtol=0, atol=1e-9)


def test_adjoint_identity_in_double_precision(rng):
    op = DepositOperator(rng.uniform(0, 50, (300, 2)), stroke_kernel(STROKE, 1.0, np.float64), (50, 50))
    x, y = rng.normal(size=300), rng.normal(size=(50, 50))
    lhs = float(np.sum(op.apply(x) * y))
    assert abs(lhs - float(x @ op.adjoint(y))) <= 1e-9 * max(1.0, abs(lhs))


def test_coarse_operator_has_an_exact_adjoint_and_follows_the_fine_one(rng):
    big = Stroke(sigma_mm=9.0, peak_rate_per_s=0.3, truncation_sigma=2.0, standoff_mm=90.0)
    uv = rng.uniform(0, 120, (400, 2))
    coarse = LayerOperator(uv, big, 1.0, (120, 130), coarse=3)
    x, y = rng.normal(size=400), rng.normal(size=(120, 130)).astype(np.float32)
    lhs = float(np.sum(coarse.apply(x).astype(np.float64) * y))
    assert abs(lhs - float(x @ coarse.adjoint(y))) <= 1e-4 * max(1.0, abs(lhs))  # float32 grids
    t = rng.uniform(0, 0.01, 400)
    fine = LayerOperator(uv, big, 1.0, (120, 130)).apply(t)
    inner = np.s_[30:-30, 30:-30]
    err = coarse.apply(t)[inner] - fine[inner]
    # the deposit through the coarse grid is within 1.5 % RMS of the exact one, 0.5 % on average
    assert np.sqrt(np.mean(err**2)) < 0.015 * fine[inner].mean()
    assert abs(err.mean()) < 0.005 * fine[inner].mean()


def case():
    yy, xx = np.mgrid[0:90, 0:120]
    iti = (0.05 + 0.4 * (xx / 120.0) * (yy / 90.0)).astype(np.float32)
    iti[40:50, 30:60] = 0.0  # a white bar the strokes must avoid
    tp = raster_paths(region_mask(iti, 1 / 255, None), 4.5, 1.0)
    return iti, tp


@pytest.mark.parametrize("vmax", [30.0, 1000.0])
def test_solver_never_breaks_its_bounds(vmax):
    iti, tp = case()
    ds = tp.step_lengths()
    (dwell,), (on,), rec = solve_lsq(iti, [tp.xy], [ds], [STROKE], 1.0, vmax)
    assert np.all(dwell[on] >= ds[on] / vmax) and np.all(dwell[~on] == 0)
    assert rec.switched_off == int((~on).sum())
    if vmax == 30.0:  # at a low speed limit the floor binds: points are switched off where little is needed
        assert rec.switched_off > 0
        ij = np.round(tp.xy).astype(int)
        need = iti[ij[:, 1], ij[:, 0]]
        assert need[~on].mean() < 0.7 * need[on].mean()


def test_lsq_paints_closer_than_the_floor_alone():
    iti, tp = case()
    ds = tp.step_lengths()
    (dwell,), _, _ = solve_lsq(iti, [tp.xy], [ds], [STROKE], 1.0, 1000.0, LsqSettings(time_weight=0.0))
    op = DepositOperator(tp.xy, stroke_kernel(STROKE, 1.0), iti.shape)
    r = op.apply(dwell) - iti
    inner = np.s_[10:-10, 10:-10]
    assert np.sqrt(np.mean(r[inner] ** 2)) < 0.03
    assert np.mean(r[inner] > 1 / 255) < 0.1
    floor_only = op.apply(ds / 1000.0) - iti
    assert np.sqrt(np.mean(r[inner] ** 2)) < 0.2 * np.sqrt(np.mean(floor_only[inner] ** 2))


def test_projected_lbfgs_reaches_the_scipy_optimum(rng):
    from scipy.optimize import Bounds, minimize

    iti, tp = case()
    ds = tp.step_lengths()
    s = LsqSettings(time_weight=0.05, ftol=0.0)
    problem = _Joint(iti, [LayerOperator(tp.xy, STROKE, 1.0, iti.shape)], 1.0, s)
    lower = ds / 100.0 / problem.scale  # a binding floor: vmax 100 px/s
    upper = np.full_like(lower, np.inf)
    ours = _minimise(problem, lower, lower, upper, 400, s, LsqRecord(), lambda: None)

    def fg(x):
        r = problem.forward(x) - problem.target
        return problem.value(r, x), problem.gradient(r)

    ref = minimize(fg, lower, jac=True, method="L-BFGS-B", bounds=Bounds(lower, upper),
                   options={"maxiter": 2000, "ftol": 1e-14, "gtol": 1e-12})
    f_ours = problem.value(problem.forward(ours) - problem.target, ours)
    assert np.all(ours >= lower)
    assert f_ours <= ref.fun * (1 + 1e-4)


def test_multi_resolution_matches_the_full_grid():
    big = Stroke(sigma_mm=9.0, peak_rate_per_s=0.3, truncation_sigma=2.0, standoff_mm=90.0)
    yy, xx = np.mgrid[0:160, 0:160]
    iti = (0.2 + 0.2 * np.sin(xx / 25.0) * np.cos(yy / 30.0)).astype(np.float32)
    tp = raster_paths(region_mask(iti, 1 / 255, None), 13.5, 1.0)
    ds = tp.step_lengths()
    (fast,), _, rec = solve_lsq(iti, [tp.xy], [ds], [big], 1.0, 1000.0)
    (full,), _, rec_full = solve_lsq(iti, [tp.xy], [ds], [big], 1.0, 1000.0, LsqSettings(coarse_sigma_px=1e9))
    assert rec.coarse_factors == (3,) and rec_full.coarse_factors == (1,)
    op = DepositOperator(tp.xy, stroke_kernel(big, 1.0), iti.shape)
    a, b = op.apply(fast), op.apply(full)
    # the two canvases agree within 0.005 RMS (intensity), and within 2 % of the ink laid
    assert np.sqrt(np.mean((a - b) ** 2)) < 0.005
    assert abs(a.sum() / b.sum() - 1) < 0.02


def test_joint_layers_put_the_smooth_part_into_the_big_stroke():
    """A smooth ramp with a fine dark bar: together, the big stroke lays the ramp and the small one the bar."""
    big = Stroke(sigma_mm=9.0, peak_rate_per_s=0.3, truncation_sigma=2.0, standoff_mm=90.0)
    small = Stroke(sigma_mm=1.5, peak_rate_per_s=0.3, truncation_sigma=2.0, standoff_mm=15.0)
    yy, xx = np.mgrid[0:120, 0:160]
    target = (0.15 + 0.15 * xx / 160.0).astype(np.float32)
    target[55:62, 20:140] += 0.3
    mask = region_mask(target, 1 / 255, None)
    tps = [raster_paths(mask, 1.5 * st.sigma_mm, 1.0) for st in (big, small)]
    args = ([tp.xy for tp in tps], [tp.step_lengths() for tp in tps], [big, small], 1.0, 1000.0)
    dwells, _, _ = solve_lsq(target, *args)
    (alone,), _, _ = solve_lsq(target, [tps[1].xy], [tps[1].step_lengths()], [small], 1.0, 1000.0)

    def canvas(pairs):
        return sum(DepositOperator(tp.xy, stroke_kernel(st, 1.0), target.shape).apply(d) for tp, st, d in pairs)

    inner = np.s_[20:-20, 20:-20]
    joint = canvas(zip(tps, (big, small), dwells))
    fine = canvas([(tps[1], small, alone)])
    rmse = lambda c: float(np.sqrt(np.mean((c[inner] - target[inner]) ** 2)))  # noqa: E731
    # a quarter of the small stroke's time, at an RMSE within 1.5x of it (both under 1/255 * 3)
    assert sum(d.sum() for d in dwells) < 0.25 * alone.sum()
    assert rmse(joint) < max(1.5 * rmse(fine), 3 / 255)
    # the big stroke lays most of the ink
    assert dwells[0].sum() * big.ink_rate > 3 * dwells[1].sum() * small.ink_rate


def test_more_layers_get_more_iterations():
    """The free solve runs iterations_per_layer per layer (at least max_iterations); the floored one half."""
    iti, tp = case()
    ds = tp.step_lengths()
    s = LsqSettings(max_iterations=4, iterations_per_layer=3, ftol=0.0)
    _, _, one = solve_lsq(iti, [tp.xy], [ds], [STROKE], 1.0, 1000.0, s)
    _, _, three = solve_lsq(iti, [tp.xy] * 3, [ds] * 3, [STROKE] * 3, 1.0, 1000.0, s)
    assert one.iterations == [4, 2]
    assert three.iterations == [9, 4]


def test_a_warm_start_from_a_neighbouring_weight_reaches_its_optimum_in_a_third_of_the_iterations():
    """The weight search's warm start: the free solve of time weight 0.12 started from the one at 0.1 (the
    same points) with a third of the iterations ends within 0.5 % of the objective of a cold solve with all
    of them, and far below a cold solve with that third."""
    iti, tp = case()
    ds = tp.step_lengths()
    full = LsqSettings(time_weight=0.12, max_iterations=90, iterations_per_layer=90)
    _, _, neighbour = solve_lsq(iti, [tp.xy], [ds], [STROKE], 1.0, 1000.0, replace(full, time_weight=0.1))
    _, _, cold = solve_lsq(iti, [tp.xy], [ds], [STROKE], 1.0, 1000.0, full)
    _, _, short = solve_lsq(iti, [tp.xy], [ds], [STROKE], 1.0, 1000.0, replace(full, max_iterations=30,
                                                                                   iterations_per_layer=30))
    _, _, warm = solve_lsq(iti, [tp.xy], [ds], [STROKE], 1.0, 1000.0, replace(full, warm_fraction=1 / 3),
                           warm=neighbour.free_dwell)
    assert warm.iterations[0] <= 30 and cold.iterations[0] > 30
    print(f"\nfree objective: cold {cold.objective[0]:.4f} ({cold.iterations[0]} its), warm "
          f"{warm.objective[0]:.4f} ({warm.iterations[0]}), cold short {short.objective[0]:.4f}")
    assert warm.objective[0] <= cold.objective[0] * 1.005
    assert warm.objective[0] < short.objective[0]
    # a warm start of another length (other paths) is ignored
    _, _, other = solve_lsq(iti, [tp.xy], [ds], [STROKE], 1.0, 1000.0, replace(full, warm_fraction=1 / 3),
                            warm=neighbour.free_dwell[:-1])
    assert other.iterations[0] == cold.iterations[0]
