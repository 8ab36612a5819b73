"""Physics of the simulated canvas: line profiles, superposition, saturation, adjointness."""

from __future__ import annotations

import math

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.special import erf

from paintcam.plan.canvas import deposit, gather, quality, splat
from paintcam.plan.spray import Stroke, stroke_kernel
from paintcam.plan.timing import DepositOperator


def analytic_line(y: np.ndarray, stroke: Stroke, speed: float) -> np.ndarray:
    """Intensity across an infinite straight stroke at constant speed (truncated Gaussian, 1 px/mm)."""
    s, r = stroke.sigma_mm, stroke.radius_mm
    half = np.sqrt(np.maximum(r * r - y * y, 0.0))
    return (stroke.peak_rate_per_s * np.exp(-y * y / (2 * s * s)) * math.sqrt(2 * math.pi) * s
            * erf(half / (math.sqrt(2) * s)) / speed)


def test_straight_stroke_matches_analytic_line_profile(stroke5):
    # a horizontal stroke at 200 mm/s, points every 0.25 mm, between pixel rows (y = 50.3 px)
    speed, step = 200.0, 0.25
    x = np.arange(-40.0, 240.0, step)
    uv = np.column_stack([x, np.full_like(x, 50.3)])
    dwell = np.full(len(x), step / speed)
    laid = deposit(uv, dwell, stroke_kernel(stroke5, 1.0), (101, 200))
    profile = laid[:, 100].astype(np.float64)
    expect = analytic_line(np.arange(101) - 50.3, stroke5, speed)
    assert np.max(np.abs(profile - expect)) <= 0.01 * expect.max()
    # the area under the profile is the ink rate over the speed, within 1 %
    assert abs(profile.sum() * speed / stroke5.ink_rate - 1.0) < 0.01


def test_superposition_is_linear(stroke5, rng):
    kernel = stroke_kernel(stroke5, 1.0)
    a = rng.uniform(0, 80, (50, 2))
    b = rng.uniform(0, 80, (70, 2))
    ta, tb = rng.uniform(0, 0.1, 50), rng.uniform(0, 0.1, 70)
    both = deposit(np.vstack([a, b]), np.concatenate([ta, tb]), kernel, (80, 80))
    apart = deposit(a, ta, kernel, (80, 80)) + deposit(b, tb, kernel, (80, 80))
    np.testing.assert_allclose(both, apart, atol=1e-6)
    twice = deposit(a, 2 * ta, kernel, (80, 80))
    np.testing.assert_allclose(twice, 2 * deposit(a, ta, kernel, (80, 80)), atol=1e-6)


def test_single_dwell_is_the_kernel(stroke5):
    kernel = stroke_kernel(stroke5, 1.0)
    laid = deposit(np.array([[30.0, 20.0]]), np.array([2.0]), kernel, (41, 61))
    h = kernel.shape[0] // 2
    np.testing.assert_allclose(laid[20 - h:20 + h + 1, 30 - h:30 + h + 1], 2.0 * kernel, rtol=1e-5, atol=1e-6)
    assert abs(laid.max() - 0.6) < 1e-6  # 2 s at the 0.3 /s peak
    # nothing beyond the truncation radius (15 px)
    yy, xx = np.mgrid[0:41, 0:61]
    assert laid[np.hypot(xx - 30, yy - 20) > 15.0 + 1e-9].max() < 1e-6


@settings(max_examples=30, deadline=None)
@given(st.lists(st.tuples(st.floats(-2, 41), st.floats(-2, 31), st.floats(0, 1)), min_size=1, max_size=40),
       st.integers(0, 2**31))
def test_splat_and_gather_are_adjoint(points, seed):
    uvw = np.array(points, dtype=np.float64)
    uv, v = uvw[:, :2], uvw[:, 2]
    g = np.random.default_rng(seed).normal(size=(30, 40)).astype(np.float32)
    lhs = float((splat(uv, v, (30, 40)).astype(np.float64) * g).sum())
    rhs = float(v @ gather(g, uv))
    assert abs(lhs - rhs) <= 1e-4 * (1 + abs(lhs))


def test_deposit_operator_adjoint(stroke5, rng):
    op = DepositOperator(rng.uniform(0, 60, (200, 2)), stroke_kernel(stroke5, 1.0), (60, 60))
    t = rng.uniform(0, 1, 200)
    g = rng.normal(size=(60, 60)).astype(np.float32)
    lhs = float((op.apply(t).astype(np.float64) * g).sum())
    assert abs(lhs - float(t @ op.adjoint(g))) < 1e-4 * abs(lhs)


def test_quality_metrics():
    target = np.full((32, 32), 0.5, dtype=np.float32)
    canvas = target.copy()
    canvas[:8] += 0.1  # a quarter over-painted by 0.1
    q = quality(canvas, target)
    assert abs(q.rmse - math.sqrt(0.25 * 0.01)) < 1e-6
    assert abs(q.overpaint_fraction - 0.25) < 1e-9
    assert abs(q.mean_positive_excess - 0.025) < 1e-6
    assert abs(q.gop - 0.1 * 8 * 32) < 1e-3
    assert abs(q.psnr_db - 10 * math.log10(1 / 0.0025)) < 1e-3
    assert quality(target, target).ssim == 1.0
