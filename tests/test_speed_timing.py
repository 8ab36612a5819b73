"""Speed mode timed by segments, and planned speeds that change within the machine's acceleration."""

from __future__ import annotations

import numpy as np
import pytest

from paintcam.base import InputError
from paintcam.motion import MotionSettings, plan_motion
from paintcam.plan import Layer, Plan, PlanSettings, Toolpath, validate_settings
from paintcam.plan.lsq import ramped, segment_variables, valve_rule
from paintcam.plan.planner import segment_layers
from paintcam.plan.spray import Stroke

STROKE = Stroke(sigma_mm=3.0, peak_rate_per_s=0.3, truncation_sigma=2.0, standoff_mm=30.0)


def test_segment_variables_lay_half_of_each_segment_at_each_end():
    xy = np.array([[0, 0], [1, 0], [3, 0], [5, 5], [6, 5], [7, 5.0]])
    sg = segment_variables(xy, np.array([0, 3, 4, 6]))
    np.testing.assert_array_equal(sg.columns.toarray(), [[0.5, 0, 0, 0], [0.5, 0.5, 0, 0], [0, 0.5, 0, 0],
                                                         [0, 0, 1, 0], [0, 0, 0, 0.5], [0, 0, 0, 0.5]])
    np.testing.assert_allclose(sg.length, [1, 2, 0, 1])
    np.testing.assert_array_equal(sg.start, [0, 1, 3, 4])
    np.testing.assert_array_equal(sg.burst, [False, False, True, False])
    np.testing.assert_array_equal(sg.offsets, [0, 2, 3, 4])
    # the paint time is the same counted by segments or by the points' dwells
    tau = np.array([0.2, 0.5, 1.5, 0.1])
    assert float((sg.columns @ tau).sum()) == pytest.approx(float(tau.sum()), abs=1e-12)


def test_a_layer_timed_by_segments_splits_where_a_segment_is_off_and_the_motion_runs_each_at_its_pace():
    # one line of 5 points 10 px apart (10 mm at 1 px/mm); segment 2 is off: two paths of 3 and 2 points
    xy = np.column_stack([np.arange(5) * 10.0 + 20.0, np.full(5, 20.0)])
    tp = Toolpath(xy, np.array([0, 5]), np.array([False]))
    sg = segment_variables(tp.xy, tp.offsets)
    tau = np.array([0.1, 0.4, 0.05, 0.2])           # 100, 25, (off), 50 mm/s
    on = np.array([True, True, False, True])
    (layer,) = segment_layers([STROKE], [tp], [1.5], [sg], [tau], [on], (), PlanSettings(), 1.0)
    np.testing.assert_array_equal(layer.paths.offsets, [0, 3, 5])
    np.testing.assert_allclose(layer.dwell_s, [0.05, 0.25, 0.2, 0.1, 0.1])
    np.testing.assert_allclose(layer.segment_s, [0.1, 0.4, 0.0, 0.2, 0.0])
    assert layer.paint_time_s == pytest.approx(0.7)
    # instant speed changes: the route's painting segments are limited to exactly the planned paces
    from paintcam.motion.trajectory import PAINT, layer_route, time_route

    route = layer_route(layer, MotionSettings())
    lm = time_route(route)
    paint = route.kinds == PAINT
    np.testing.assert_allclose(lm.speed_limit_mm_s[paint], [100.0, 25.0, 50.0])
    # the same layer timed by its points runs every segment at the slower end's speed: 25 mm/s where the
    # plan asks for 100 mm/s next to a 25 mm/s segment
    points = Layer(layer.stroke, layer.paths, layer.dwell_s, 1, 1.5, 0.0)
    old = time_route(layer_route(points, MotionSettings())).speed_limit_mm_s[paint]
    assert old[0] == pytest.approx(10.0 / 0.25 * 1.0, rel=1e-9) and old[0] < 100.0 / 2


def test_ramped_speeds_never_change_faster_than_the_acceleration(rng):
    ds = rng.uniform(0.5, 2.0, 400)
    v = np.where(rng.uniform(size=400) < 0.5, 1000.0, rng.uniform(5.0, 50.0, 400))
    offsets = np.array([0, 150, 400])
    r = ramped(v, ds, offsets, 5000.0)
    assert np.all(r <= v + 1e-9)
    s = np.cumsum(ds) - ds
    for a, b in zip(offsets[:-1], offsets[1:]):
        u, x = r[a:b] ** 2, s[a:b]
        # v_j^2 <= v_i^2 + 2 a |s_j - s_i| for every pair on a path
        assert np.all(u[None, :] <= u[:, None] + 2 * 5000.0 * np.abs(x[None, :] - x[:, None]) + 1e-6)


def test_a_gap_crossed_slowly_is_long_enough_for_the_valve():
    on = np.array([True, True, False, False, True, True])
    ds = np.ones(6)
    t = np.full(6, 0.1)
    # two points of gap at 1000 px/s take 2 ms (< 30 ms: sprayed through); at 50 px/s, 40 ms (kept)
    fast, nb, _ = valve_rule(on, t, t, ds, np.array([0, 6]), 0.0, 0.03, 1000.0)
    assert fast.all() and nb == 2
    slow, nb, _ = valve_rule(on, t, t, ds, np.array([0, 6]), 0.0, 0.03, np.full(6, 50.0))
    np.testing.assert_array_equal(slow, on)
    assert nb == 0


def _too_fast(layer: Layer, accel: float, jerk: float = float("inf")) -> float:
    """The fraction of a layer's sprayed segments faster than 1.5 x what its path's other sprayed segments let
    the machine reach within ``accel`` (mm/s^2) and ``jerk`` (mm/s^3, the motion's windows of half a sigma)."""
    tp = layer.paths
    seg = np.r_[np.hypot(*np.diff(tp.xy, axis=0).T), 0.0]
    st = np.asarray(layer.segment_s)
    on = st > 0
    v = np.where(on, seg / np.where(on, st, 1.0), 1000.0)
    return float(np.mean(v[on] > 1.5 * ramped(v, seg, tp.offsets, accel, jerk, 0.5 * layer.stroke.sigma_mm)[on]))


def test_a_plan_within_the_acceleration_is_feasible_and_run_as_planned():
    """The sample photograph 150 mm wide, 27/9 mm: without ramps most sprayed segments are planned far faster
    than the machine can reach between their slower neighbours; with them almost none, and the default
    gantry runs the plan closer to it, in less machine time over its paint time."""
    from paintcam.motion import execute
    from paintcam.plan import load_gray, make_target, plan
    from paintcam.plan.spray import load_profile

    target = make_target(load_gray("samples/cameraman.png"), 150.0, 1.0)
    figures = {}
    for name, accel in (("free", None), ("ramps", 5000.0)):
        p = plan(target, load_profile("paper-2015"), PlanSettings(strokes_mm=(27.0, 9.0), speed_accel_mm_s2=accel))
        ex = execute(p, MotionSettings(loop_iterations=2))
        figures[name] = ([_too_fast(la, 5000.0) for la in p.layers], ex.figures["rmse_vs_plan"],
                         ex.figures["time_s"] / p.paint_time_s, p.layers[-1].solver_records[0].ramp_rounds)
    # measured: 51 % and 69 % of the segments too fast without ramps, 0.1 % with; 0.0089 -> 0.0044 from the plan;
    # 1.17 -> 1.12 x the paint time
    assert min(figures["free"][0]) > 0.3 and max(figures["ramps"][0]) < 0.01
    assert figures["ramps"][1] < 0.7 * figures["free"][1]
    assert figures["ramps"][2] < figures["free"][2]
    assert figures["free"][3] == 0 and figures["ramps"][3] == 2


@pytest.mark.parametrize("bad", [0.0, -5.0, float("nan")])
def test_a_bad_ramp_acceleration_is_refused_in_one_line(bad):
    with pytest.raises(InputError, match="ramp-accel-mm-s2"):
        validate_settings(PlanSettings(speed_accel_mm_s2=bad))


def test_a_plan_timed_by_segments_reads_back_with_its_segment_times(tmp_path):
    from paintcam.job.planfile import read_plan, write_plan

    xy = np.column_stack([np.arange(4) * 5.0, np.zeros(4)])
    layer = Layer(STROKE, Toolpath(xy, np.array([0, 4]), np.array([False])), np.array([0.1, 0.2, 0.2, 0.1]), 1,
                  1.0, 0.0, segment_s=np.array([0.2, 0.2, 0.2, 0.0]))
    p = Plan(40, 10, 1.0, (layer,), PlanSettings(), "x")
    write_plan(tmp_path / "plan.npz", p)
    back = read_plan(tmp_path / "plan.npz")
    np.testing.assert_array_equal(back.layers[0].segment_s, layer.segment_s)
    from paintcam.motion.trajectory import PAINT, layer_route

    lm = plan_motion(back).layers[0]
    paint = layer_route(back.layers[0], MotionSettings()).kinds == PAINT
    np.testing.assert_allclose(lm.speed_limit_mm_s[paint], 25.0)   # 5 mm in 0.2 s
    # cut between points 1 and 2 (x = 7.5 mm): the segment across the cut starts nowhere in either piece
    from paintcam.plan.stations import split_plan

    left, right = split_plan(p, [(0.0, 7.5, 0.0, 10.0), (7.5, 40.0, 0.0, 10.0)])
    np.testing.assert_array_equal(left.layers[0].segment_s, [0.2, 0.0])
    np.testing.assert_array_equal(right.layers[0].segment_s, [0.2, 0.0])


def test_reachable_is_the_motions_reachable_speed_elementwise(rng):
    from paintcam.motion.trajectory import reachable_speed
    from paintcam.plan.lsq import reachable

    v, length = rng.uniform(0.0, 600.0, 500), rng.uniform(0.0, 60.0, 500)
    for a, j in ((2500.0, 25_000.0), (5000.0, 250_000.0)):   # the UR10, the default gantry
        mine = reachable(v, length, a, j)
        theirs = np.array([reachable_speed(x, ell, a, j) for x, ell in zip(v, length)])
        np.testing.assert_allclose(mine, theirs, rtol=1e-12, atol=1e-9)


def test_jerk_limited_ramps_are_the_motions_windows(rng):
    """With the jerk, a line's speeds change window by window, as the motion's knot passes do: on windows of
    one segment each the forward pass is exactly theirs (zero acceleration at every knot), and the ramps are
    never above the acceleration-only ones."""
    from paintcam.motion.trajectory import reachable_speed

    a, j, w = 2500.0, 25_000.0, 1.5
    n = 200
    v = np.where(np.arange(n) < 20, 30.0, 400.0)       # slow, then as fast as the painting cap
    ds = np.full(n, w)
    r = ramped(v, ds, np.array([0, n]), a, j, w)
    expect = [30.0]
    for i in range(1, n):
        expect.append(min(v[i], reachable_speed(expect[-1], w, a, j)))
    np.testing.assert_allclose(r, np.array(expect), rtol=1e-9)
    # 40 windows (60 mm) after the slow stretch the motion has gained only 91 mm/s; acceleration alone
    # would allow sqrt(30^2 + 2 a 60) = 549 (all of it)
    assert 90.0 < r[60] < 130.0 and ramped(v, ds, np.array([0, n]), a)[60] == 400.0
    # random speeds on paths of half-window segments: below the acceleration-only ramps, and every step
    # within the gain a window allows, shared by its segments
    ds = rng.uniform(0.3, 0.9, 600)
    v = rng.uniform(10.0, 400.0, 600)
    offsets = np.array([0, 250, 600])
    r = ramped(v, ds, offsets, a, j, w)
    assert np.all(r <= ramped(v, ds, offsets, a) + 1e-9) and np.all(r <= v + 1e-9)
    for i in range(600 - 1):
        if i + 1 in offsets:
            continue
        for lo, hi in ((r[i], r[i + 1]), (r[i + 1], r[i])):
            assert hi <= lo + (reachable_speed(lo, w, a, j) - lo) * ds[i] / w + 1e-9


@pytest.mark.parametrize("bad", [0.0, -5.0, float("nan")])
def test_a_bad_ramp_jerk_is_refused_in_one_line(bad):
    with pytest.raises(InputError, match="ramp-jerk-mm-s3"):
        validate_settings(PlanSettings(speed_jerk_mm_s3=bad))


def test_the_ur10_runs_a_plan_ramped_with_its_jerk_closer_to_it():
    """The sample 150 mm wide, 27/9 mm, on the UR10 (a / j = 0.1 s): ramped by the acceleration alone, many
    sprayed segments are faster than the motion's windows can reach; ramped with the jerk too, almost none,
    and the arm runs the plan closer to it."""
    from paintcam.motion import execute, load_cell
    from paintcam.plan import load_gray, make_target, plan
    from paintcam.plan.spray import load_profile

    cell = load_cell("samples/cells/ur10.toml")
    target = make_target(load_gray("samples/cameraman.png"), 150.0, 1.0)
    figures = {}
    for name, jerk in (("accel", None), ("jerk", 25_000.0)):
        p = plan(target, load_profile("paper-2015"), PlanSettings(strokes_mm=(27.0, 9.0), vmax_mm_s=400.0,
                                                                   speed_accel_mm_s2=2500.0, speed_jerk_mm_s3=jerk))
        ex = execute(p, MotionSettings(limits=cell.limits, loop_iterations=4))
        figures[name] = ([_too_fast(la, 2500.0, 25_000.0) for la in p.layers], ex.figures["rmse_vs_plan"])
    # measured: 32 % and 35 % of the segments too fast -> none; 0.0042 -> 0.0027 from the plan (at 600 mm:
    # 0.0111 -> 0.0028)
    assert min(figures["accel"][0]) > 0.1 and max(figures["jerk"][0]) < 0.01
    assert figures["jerk"][1] < 0.75 * figures["accel"][1]
