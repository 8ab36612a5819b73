"""The controller model (paintcam.motion.controller) against hand-computed cases, and the dry run on it."""

from __future__ import annotations

import math

import numpy as np
import pytest

from paintcam.motion import Controller, controller_from_table, time_moves
from paintcam.motion.controller import position_at
from paintcam.post import load_profile

A = 5000.0   # mm/s^2


def _rows(points, speeds, blends=None, dwell=None):
    xyz = np.asarray(points, float)
    n = len(xyz)
    speed = np.asarray([0.0, *speeds], float)
    blend = np.full(n, np.nan) if blends is None else np.asarray([0.0, *blends], float)
    dw = np.zeros(n) if dwell is None else np.asarray(dwell, float)
    is_dwell = dw > 0
    return xyz, speed, blend, dw, is_dwell, np.full(n, A)


def _model(**kw) -> Controller:
    return controller_from_table(kw, "test")


def test_one_move_is_a_trapezoid():
    # 100 mm at 100 mm/s from rest to rest: L / v + v / a
    tm = time_moves(_model(), *_rows([(0, 0, 0), (100, 0, 0)], [100.0]))
    assert tm.total_s == pytest.approx(100 / 100 + 100 / A, rel=1e-9)
    # too short to reach its speed: a triangle, 2 sqrt(L / a)
    tm = time_moves(_model(), *_rows([(0, 0, 0), (1, 0, 0)], [1000.0]))
    assert tm.total_s == pytest.approx(2 * math.sqrt(1 / A), rel=1e-9)
    assert tm.v_peak[1] == pytest.approx(math.sqrt(A * 1), rel=1e-9)


def test_a_move_shorter_than_a_cycle_takes_a_cycle():
    # 0.5 mm at 400 mm/s is 1.25 ms; on a 12 ms controller it takes one cycle, its speed capped at L / T
    c = _model(cycle_s=0.012, min_move_cycles=1.0)
    pts = [(0, 0, 0), (100, 0, 0), (100.5, 0, 0), (200, 0, 0)]
    tm = time_moves(c, *_rows(pts, [400.0, 400.0, 400.0]))
    assert tm.time_s[2] == pytest.approx(0.012, rel=1e-6)
    assert tm.v_peak[2] == pytest.approx(0.5 / 0.012, rel=1e-6)
    # the joins around it are at most that speed: the moves beside it slow down to 41.7 mm/s
    assert tm.v_end[1] <= 0.5 / 0.012 + 1e-9 and tm.v_start[3] <= 0.5 / 0.012 + 1e-9
    # LinuxCNC's rule: L / (1.02 T)
    lcnc = _model(cycle_s=0.001, min_move_cycles=1.02)
    tm = time_moves(lcnc, *_rows([(0, 0, 0), (0.2, 0, 0), (0.4, 0, 0)], [400.0, 400.0]))
    assert tm.v_peak[1] <= 0.2 / 0.00102 + 1e-9
    # and a controller that cannot blend it stops before it (KUKA's 1123)
    kuka = _model(cycle_s=0.012, min_move_cycles=1.0, stop_below_cycles=1.0)
    tm = time_moves(kuka, *_rows(pts, [400.0, 400.0, 400.0]))
    assert tm.stops()["short_move"] == 1 and tm.v_end[1] == 0.0 and tm.v_start[2] == 0.0


def test_a_look_ahead_too_short_to_stop_in():
    # 20 moves of 2 mm at 1000 mm/s; a 3-move window (6 mm) caps the speed at sqrt(2 a 6 mm) = 245 mm/s
    pts = [(2.0 * k, 0, 0) for k in range(21)]
    c = _model(lookahead_moves=3)
    tm = time_moves(c, *_rows(pts, [1000.0] * 20))
    cap = math.sqrt(2 * A * 6.0)
    assert tm.v_start[10] == pytest.approx(cap, rel=1e-9)
    assert tm.v_start.max() <= cap * (1 + 1e-12)
    assert tm.total_s > 40 / cap   # slower than the cap's cruise over the whole 40 mm
    # unlimited look-ahead: 40 mm from rest to rest, a triangle peaking at sqrt(a L) = 447 mm/s
    tm = time_moves(_model(), *_rows(pts, [1000.0] * 20))
    assert tm.total_s == pytest.approx(2 * math.sqrt(40 / A), rel=1e-9)
    # in mm: a 6 mm window is the same cap
    tm = time_moves(_model(lookahead_mm=6.0), *_rows(pts, [1000.0] * 20))
    assert tm.v_start[10] == pytest.approx(cap, rel=1e-9)


def test_join_speed_is_the_slower_moves():
    pts = [(0, 0, 0), (100, 0, 0), (200, 0, 0)]
    tm = time_moves(_model(), *_rows(pts, [400.0, 100.0]))
    assert tm.v_end[1] == pytest.approx(100.0)
    # the fast move decelerates to 100 mm/s by its end: (400^2 - 100^2) / (2 a) = 15 mm before it
    t1 = (400 / A) + (400 - 100) / A + (100 - 400 ** 2 / (2 * A) - (400 ** 2 - 100 ** 2) / (2 * A)) / 400
    assert tm.time_s[1] == pytest.approx(t1, rel=1e-9)


def test_corner_blends_by_arc_and_stops_past_the_angle():
    # a 90 degree corner with a 1 mm zone (radius type): the arc starts 1 mm before the corner, R = 1 mm
    pts = [(0, 0, 0), (50, 0, 0), (50, 50, 0)]
    tm = time_moves(_model(blend="radius"), *_rows(pts, [500.0, 500.0], blends=[1.0, 0.0]))
    assert tm.v_end[1] == pytest.approx(math.sqrt(A * 1.0), rel=1e-9)
    # deviation type (G64 P0.2): R = P sin(45) / (1 - sin(45)) = 0.483 mm
    tm = time_moves(_model(blend="deviation"), *_rows(pts, [500.0, 500.0], blends=[0.2, 0.0]))
    r = 0.2 * math.sin(math.pi / 4) / (1 - math.sin(math.pi / 4))
    assert tm.v_end[1] == pytest.approx(math.sqrt(A * r), rel=1e-9)
    # a reversal past corner_stop_deg stops, and counts as a stop the program did not ask for
    back = [(0, 0, 0), (50, 0, 0), (0, 0.1, 0)]
    tm = time_moves(_model(corner_stop_deg=60.0), *_rows(back, [500.0, 500.0], blends=[1.0, 0.0]))
    assert tm.v_end[1] == 0.0 and tm.stops()["corner"] == 1
    # an exact stop the program asks for is no "predicted stop"
    tm = time_moves(_model(), *_rows(pts, [500.0, 500.0], blends=[0.0, 0.0]))
    assert tm.v_end[1] == 0.0 and sum(tm.stops().values()) == 0


def test_overlapping_blends():
    # UR: zones of 1 mm at both ends of a 1.5 mm move overlap: the controller skips the move's point
    pts = [(0, 0, 0), (20, 0, 0), (21.5, 0.5, 0), (40, 0.5, 0)]
    rows = _rows(pts, [200.0, 200.0, 200.0], blends=[1.0, 1.0, 0.0])
    skip = time_moves(_model(blend="radius", overlap="skip"), *rows)
    assert skip.skipped.tolist() == [False, False, True, False]
    assert list(skip.rows) == [0, 1, 3]
    # the path cuts from (20, 0) to (40, 0.5)
    assert skip.length_mm[2] == pytest.approx(math.hypot(20, 0.5))
    # ABB: the zones shrink to half the neighbouring move, nothing is skipped
    shrink = time_moves(_model(blend="radius", overlap="shrink", zone_fraction=0.5), *rows)
    assert not shrink.skipped.any() and len(shrink.rows) == 4
    turn = math.atan2(0.5, 1.5)
    r = 0.5 * math.hypot(1.5, 0.5) * math.tan((math.pi - turn) / 2)
    assert shrink.v_end[1] == pytest.approx(min(200.0, math.sqrt(A * r)), rel=1e-9)


def test_dwells_and_holds_stand_still():
    pts = [(0, 0, 0), (50, 0, 0), (50, 0, 0), (100, 0, 0)]
    xyz, speed, blend, dw, is_dwell, acc = _rows(pts, [500.0, 0.0, 500.0], dwell=[0, 0, 0.5, 0])
    tm = time_moves(_model(), xyz, speed, blend, dw, is_dwell, acc)
    assert tm.v_end[1] == 0.0 and tm.time_s[2] == 0.5
    # a hold (an output not in step with motion) after a blended move stops it
    pts = [(0, 0, 0), (50, 0, 0), (100, 0, 0)]
    xyz, speed, blend, dw, is_dwell, acc = _rows(pts, [500.0, 500.0])
    hold = np.array([False, True, False])
    tm = time_moves(_model(), xyz, speed, blend, dw, is_dwell, acc, hold)
    assert tm.v_end[1] == 0.0 and tm.stops()["io"] == 1
    assert time_moves(_model(), xyz, speed, blend, dw, is_dwell, acc).v_end[1] == pytest.approx(500.0)


def test_position_follows_the_time_law():
    tm = time_moves(_model(), *_rows([(0, 0, 0), (100, 0, 0)], [100.0]))
    t = np.array([0.0, 0.01, 0.02, 0.5, tm.total_s])
    pts, _ = position_at(tm, t)
    # accelerating at a: s = a t^2 / 2; at 0.02 s it reaches 100 mm/s after 1 mm; then cruise
    assert pts[:, 0] == pytest.approx([0.0, A * 0.01 ** 2 / 2, 1.0, 1.0 + 100 * 0.48, 100.0], abs=1e-9)


def test_ideal_model_runs_every_move_at_its_speed():
    tm = time_moves(Controller(), *_rows([(0, 0, 0), (100, 0, 0), (100.5, 0, 0)], [100.0, 400.0]))
    assert tm.time_s[1:].tolist() == pytest.approx([1.0, 0.5 / 400])


@pytest.mark.parametrize(("table", "message"), [
    ({"cycle_s": -1.0}, "cycle_s must be a finite number >= 0"),
    ({"lookahead_moves": 2.5}, "lookahead_moves must be a whole number"),
    ({"blend": "round"}, "blend = 'round': one of deviation, radius"),
    ({"speed": 1.0}, "has no key 'speed'"),
    ({"min_move_cycles": 1.0}, "cycle_s must be > 0"),
    ({"cycle_s": float("nan")}, "finite number"),
])
def test_bad_controller_tables_name_the_key(table, message):
    with pytest.raises((TypeError, ValueError), match=message):
        controller_from_table(table, "profile.toml")


def test_shipped_profiles_declare_a_cited_controller():
    for target in ("gcode", "abb_rapid", "kuka_krl", "ur_script"):
        c = load_profile(target).controller
        assert not c.ideal and c.cycle_s > 0 and c.source, target
    assert load_profile("kuka_krl").controller.cycle_s == 0.012
    assert load_profile("gcode").controller.min_move_cycles == 1.02


def test_join_max_and_kuka_advance_bounds(tmp_path):
    from paintcam.post import PostError

    pts = [(0, 0, 0), (100, 0, 0), (200, 0, 0)]
    tm = time_moves(_model(join="max"), *_rows(pts, [400.0, 100.0]))
    assert tm.v_end[1] == pytest.approx(400.0)
    # the KRL program sets $ADVANCE from the look-ahead: KRL takes 1 to 5
    user = tmp_path / "kuka_krl"
    user.mkdir()
    (user / "profile.toml").write_text('extends = "kuka_krl"\n[controller]\nlookahead_moves = 8\n')
    with pytest.raises(PostError, match=r"\$ADVANCE"):
        load_profile("kuka_krl", tmp_path)
    from pathlib import Path

    golden = Path(__file__).parent / "golden" / "kuka_krl" / "demo_job.src"
    assert load_profile("kuka_krl").controller.lookahead_moves == 5 and "$ADVANCE = 5" in golden.read_text()


def test_reachable_speeds_in_closed_form_match_the_two_passes():
    """The backward and forward passes over the joins, as loops, against motion.controller._reachable."""
    import math

    from paintcam.motion.controller import _reachable

    rng = np.random.default_rng(7)
    for _ in range(20):
        n = int(rng.integers(2, 300))
        moving = rng.random(n) > 0.1
        moving[0] = False
        cap = np.where(rng.random(n) < 0.2, 0.0, rng.uniform(0.0, 1000.0, n))
        cap[~moving] = 0.0
        cap[:-1][~moving[1:]] = 0.0    # a join before a row that does not move is a stop
        cap[-1] = 0.0
        b = np.where(moving, 2 * 5000.0 * rng.uniform(0.0, 5.0, n), 0.0)
        v = cap.copy()
        for k in range(n - 2, -1, -1):
            if moving[k + 1]:
                v[k] = min(v[k], math.sqrt(v[k + 1] ** 2 + b[k + 1]))
        v_in = 0.0
        for k in range(1, n):
            if not moving[k]:
                v_in = 0.0
                continue
            if not moving[k - 1]:
                v_in = 0.0
            v[k] = min(v[k], math.sqrt(v_in * v_in + b[k]))
            v_in = v[k]
        assert np.sqrt(_reachable(cap * cap, b)) == pytest.approx(v, rel=1e-9, abs=1e-6)
