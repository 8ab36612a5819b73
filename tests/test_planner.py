"""The planner end to end on small canvases: limits, quality, the plan file, empty and black pictures."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from paintcam.job.planfile import read_plan, write_plan
from paintcam.plan.canvas import quality
from paintcam.plan.planner import PlanSettings, plan, simulate
from paintcam.plan.spray import load_profile
from paintcam.plan.target import make_target

PROFILE = load_profile("paper-2015")


def blob_picture(h=120, w=160):
    """Gray picture (row 0 = top): a dark disk, a mid-gray bar and a light background."""
    g = np.full((h, w), 0.9, np.float32)
    cv2.circle(g, (55, 60), 35, 0.25, -1)
    cv2.rectangle(g, (110, 15), (145, 105), 0.55, -1)
    return cv2.GaussianBlur(g, (0, 0), 1.5)


@pytest.fixture(scope="module")
def blob_plan():
    target = make_target(blob_picture(), 160.0, 1.0)
    settings = PlanSettings(strokes_mm=(24.0, 8.0), vmax_mm_s=500.0, solver="paper")
    return target, plan(target, PROFILE, settings)


def test_layered_plan_respects_the_limits_and_reproduces_the_picture(blob_plan):
    target, p = blob_plan
    assert [round(layer.stroke.diameter_mm, 6) for layer in p.layers] == [24.0, 8.0]
    for layer in p.layers:
        assert np.all(layer.speed_mm_s() <= 500.0 * (1 + 1e-9))
        xy = layer.paths.xy
        assert xy[:, 0].min() >= 0 and xy[:, 0].max() <= 160 and xy[:, 1].min() >= 0 and xy[:, 1].max() <= 120
    q = quality(simulate(p)[-1], target.intensity)
    assert q.rmse < 0.04 and q.ssim > 0.85 and q.overpaint_fraction < 0.1 and q.mean_positive_excess < 0.002
    # the large stroke lays most of the ink
    ink = [float((c1 - c0).sum()) for c0, c1 in zip([np.zeros_like(target.intensity)] + simulate(p)[:-1],
                                                      simulate(p))]
    assert ink[0] > ink[1]
    # no plan beats the hard floor: all the ink laid at the largest stroke's ink rate
    laid = float(simulate(p)[-1].sum())
    assert p.paint_time_s >= laid / p.layers[0].stroke.ink_rate


def test_layered_is_faster_than_raster_at_similar_quality(blob_plan):
    target, p = blob_plan
    r = plan(target, PROFILE, PlanSettings(strokes_mm=(24.0, 8.0), vmax_mm_s=500.0, strategy="raster"))
    assert len(r.layers) == 1 and r.layers[0].stroke.diameter_mm == pytest.approx(8.0)
    assert p.paint_time_s < 0.6 * r.paint_time_s
    assert quality(simulate(r)[-1], target.intensity).rmse < 0.06


def test_plan_file_round_trip(blob_plan, tmp_path):
    _, p = blob_plan
    write_plan(tmp_path / "plan.npz", p)
    back = read_plan(tmp_path / "plan.npz")
    assert back.settings == p.settings and back.shape == p.shape and back.spray_name == p.spray_name
    for a, b in zip(p.layers, back.layers):
        assert a.stroke == b.stroke
        np.testing.assert_array_equal(a.paths.xy, b.paths.xy)
        np.testing.assert_array_equal(a.dwell_s, b.dwell_s)
        np.testing.assert_array_equal(a.paths.closed, b.paths.closed)
    np.testing.assert_array_equal(simulate(p)[-1], simulate(back)[-1])


def test_white_picture_gives_an_empty_plan():
    target = make_target(np.ones((50, 50), np.float32), 50.0, 1.0)
    p = plan(target, PROFILE, PlanSettings(strokes_mm=(20.0, 8.0)))
    assert p.is_empty and p.paint_time_s == 0.0
    assert simulate(p)[-1].max() == 0.0


def test_black_picture_is_painted_to_saturation():
    target = make_target(np.zeros((60, 60), np.float32), 60.0, 1.0)
    p = plan(target, PROFILE, PlanSettings(strokes_mm=(20.0, 8.0)))
    canvas = simulate(p)[-1]
    assert canvas.max() <= 1.0
    assert float(canvas[10:-10, 10:-10].mean()) > 0.9


def test_lsq_solver_plans_within_limits_and_beats_the_paper_solver_on_rmse(blob_plan, tmp_path):
    target, paper = blob_plan
    settings = PlanSettings(strokes_mm=(24.0, 8.0), vmax_mm_s=500.0, solver="lsq")
    p = plan(target, PROFILE, settings)
    for layer in p.layers:
        assert len(layer.paths) > 0
        assert np.all(layer.speed_mm_s() <= 500.0 * (1 + 1e-9))
        assert np.all(layer.dwell_s > 0)  # switched-off points are dropped, not kept at zero
    q_lsq = quality(simulate(p)[-1], target.intensity)
    q_paper = quality(simulate(paper)[-1], target.intensity)
    assert q_lsq.rmse < q_paper.rmse
    assert q_lsq.overpaint_fraction < 0.15
    write_plan(tmp_path / "plan.npz", p)
    np.testing.assert_array_equal(simulate(read_plan(tmp_path / "plan.npz"))[-1], simulate(p)[-1])


def test_reading_something_that_is_no_plan(tmp_path):
    from paintcam.base.errors import InputError

    f = tmp_path / "x.npz"
    np.savez(f, format=np.array("other/1"))
    with pytest.raises(InputError, match="not a paintcam-plan/1 file"):
        read_plan(f)
    f.write_bytes(b"garbage")
    with pytest.raises(InputError, match="cannot be read"):
        read_plan(f)
