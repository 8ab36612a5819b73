"""The full-pixel optimiser: exact operator, adjoint, bounds, switching off, multi-resolution."""

from __future__ import annotations

import numpy as np
import pytest

from paintcam.lsq import LsqSettings, solve_lsq
from paintcam.paths import pocket_paths, region_mask
from paintcam.spray import Stroke, stroke_kernel
from paintcam.timing import DepositOperator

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


def case():
    yy, xx = np.mgrid[0:90, 0:120]
    iti = (0.05 + 0.4 * (xx / 120.0) * (yy / 90.0)).astype(np.float32)
    iti[40:50, 30:60] = 0.0  # a white bar the strokes must avoid
    tp = pocket_paths(region_mask(iti, 1 / 255, None), 4.5, 1.0)
    return iti, tp


@pytest.mark.parametrize("vmax", [30.0, 1000.0])
def test_solver_never_breaks_its_bounds(vmax):
    iti, tp = case()
    ds = tp.step_lengths()
    dwell, on, rec = solve_lsq(iti, tp.xy, ds, STROKE, 1.0, vmax)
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
    dwell, _on, _ = solve_lsq(iti, tp.xy, ds, STROKE, 1.0, 1000.0)
    op = DepositOperator(tp.xy, stroke_kernel(STROKE, 1.0), iti.shape)
    r = op.apply(dwell) - iti
    inner = np.s_[10:-10, 10:-10]
    assert np.sqrt(np.mean(r[inner] ** 2)) < 0.03
    assert np.mean(r[inner] > 1 / 255) < 0.1
    # a safety margin trades a little under-paint for less over-paint
    dwell_m, _, _ = solve_lsq(iti, tp.xy, ds, STROKE, 1.0, 1000.0, LsqSettings(margin=2 / 255))
    r_m = op.apply(dwell_m) - iti
    assert np.mean(r_m[inner] > 1 / 255) < 0.5 * np.mean(r[inner] > 1 / 255)


def test_multi_resolution_matches_the_full_grid():
    big = Stroke(sigma_mm=9.0, peak_rate_per_s=0.3, truncation_sigma=2.0, standoff_mm=90.0)
    yy, xx = np.mgrid[0:160, 0:160]
    iti = (0.2 + 0.2 * np.sin(xx / 25.0) * np.cos(yy / 30.0)).astype(np.float32)
    tp = pocket_paths(region_mask(iti, 1 / 255, 36.0), 13.5, 1.0)
    ds = tp.step_lengths()
    fast, _, rec = solve_lsq(iti, tp.xy, ds, big, 1.0, 1000.0)
    full, _, rec_full = solve_lsq(iti, tp.xy, ds, big, 1.0, 1000.0,
                                  LsqSettings(coarse_sigma_px=1e9, max_iterations=400))
    assert rec.coarse_factor == 3 and rec_full.coarse_factor == 1
    op = DepositOperator(tp.xy, stroke_kernel(big, 1.0), iti.shape)
    a, b = op.apply(fast), op.apply(full)
    # the two canvases agree within 0.005 RMS (intensity), and within 2 % of the ink laid
    assert np.sqrt(np.mean((a - b) ** 2)) < 0.005
    assert abs(a.sum() / b.sum() - 1) < 0.02
