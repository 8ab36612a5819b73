"""Motion stage, loop and robot cells: continuity at joins, limits on the samples, IK, bad cells."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from paintcam.cli import main
from paintcam.motion import trajectory as M
from paintcam.motion.execution import execute
from paintcam.plan.paths import Toolpath
from paintcam.plan.planner import Layer, Plan, PlanSettings
from paintcam.plan.spray import Stroke

ROOT = Path(__file__).resolve().parent.parent
UR10 = ROOT / "samples" / "cells" / "ur10.toml"


def _plan(rng: np.random.Generator, n_lines: int = 3, length: int = 60) -> Plan:
    """Serpentine lines 4 mm apart, points 1 mm apart, speeds 20-600 mm/s at random, one single-point burst."""
    paths = []
    for k in range(n_lines):
        x = np.arange(5.0, 5.0 + length)
        paths.append(np.column_stack([x if k % 2 == 0 else x[::-1], np.full(length, 10.0 + 4 * k)]))
    paths.append(np.array([[40.0, 30.0]]))
    ring = np.column_stack([50 + 6 * np.cos(np.linspace(0, 2 * np.pi, 40, endpoint=False)),
                            20 + 6 * np.sin(np.linspace(0, 2 * np.pi, 40, endpoint=False))])
    paths.append(ring)
    tp = Toolpath.from_paths(paths, [False] * (n_lines + 1) + [True])
    ds = tp.step_lengths()
    speed = rng.uniform(20.0, 600.0, len(tp))
    dwell = np.where(ds > 0, ds / speed, 0.05)
    stroke = Stroke(sigma_mm=2.0, peak_rate_per_s=0.3, truncation_sigma=2.0, standoff_mm=20.0)
    layer = Layer(stroke, tp, dwell, 1, 3.0, 0.01)
    return Plan(80, 50, 1.0, (layer,), PlanSettings(strokes_mm=(8.0,)), "test")


LIMITS = [
    M.Limits(),  # the default gantry, per-axis
    M.Limits((800.0,) * 3, (2000.0,) * 3, (20000.0,) * 3, isotropic=True),  # a robot's TCP
]


@pytest.mark.parametrize("limits", LIMITS, ids=["gantry", "robot"])
def test_trajectory_is_continuous_and_within_limits(rng, limits):
    plan = _plan(rng)
    mo = M.plan_motion(plan, M.MotionSettings(limits=limits))
    (lm,), (route,) = mo.layers, mo.routes
    # continuity at every join between phases: position, speed and acceleration
    end_t = lm.dur_s
    s1 = lm.s0_mm + end_t * (lm.v0_mm_s + end_t * (lm.a0_mm_s2 / 2 + end_t * lm.j_mm_s3 / 6))
    v1 = lm.v0_mm_s + end_t * (lm.a0_mm_s2 + end_t * lm.j_mm_s3 / 2)
    a1 = lm.a0_mm_s2 + end_t * lm.j_mm_s3
    assert np.max(np.abs(s1[:-1] - lm.s0_mm[1:])) < 1e-6
    assert np.max(np.abs(v1[:-1] - lm.v0_mm_s[1:])) < 1e-6
    assert np.max(np.abs(a1[:-1] - lm.a0_mm_s2[1:])) < 1e-3
    assert abs(s1[-1] - lm.s_mm[-1]) < 1e-6 and abs(v1[-1]) < 1e-6 and lm.v0_mm_s[0] == 0
    # the samples never exceed the segment's limit (the plan's speed on painting segments) nor a and j
    smp = M.sample(lm, 0.001)
    seg = np.clip(np.searchsorted(lm.s_mm, smp.s_mm, side="right") - 1, 0, len(lm.s_mm) - 2)
    at_vertex = np.isclose(smp.s_mm, lm.s_mm[seg])  # a vertex belongs to both of its segments
    allowed = np.where(at_vertex, np.maximum(lm.speed_limit_mm_s[seg], lm.speed_limit_mm_s[seg - 1]),
                       lm.speed_limit_mm_s[seg])
    assert np.all(smp.speed_mm_s <= allowed * (1 + 1e-6) + 1e-6)
    assert np.all(smp.speed_mm_s >= -1e-9)
    d = np.diff(lm.xyz_mm, axis=0)
    _, a_dir, j_dir = limits.along(d / np.linalg.norm(d, axis=1)[:, None])
    assert np.all(np.abs(smp.accel_mm_s2) <= a_dir.max() * (1 + 1e-9))
    assert np.all(np.abs(smp.jerk_mm_s3) <= j_dir.max() * (1 + 1e-9))
    # never faster than the plan: every point gets at least its planned dwell
    got = M.executed_dwell(lm, route)
    want = plan.layers[0].dwell_s
    assert np.all(got >= want * (1 - 1e-7))
    assert got.sum() > want.sum()  # and the limits cost some: accounted, not hidden
    # the burst is a stop: the speed there is 0 for its whole dwell
    kb = np.flatnonzero(lm.burst_s > 0)
    assert len(kb) == 1 and lm.burst_s[kb[0]] == pytest.approx(0.05)


def test_valve_delay_is_compensated(rng):
    from paintcam.motion import moves

    plan = _plan(rng)
    delay = 0.04
    mo = M.plan_motion(plan, M.MotionSettings(valve_on_delay_s=delay, valve_off_delay_s=delay))
    lm = mo.layers[0]
    mv = moves(lm, delay, delay)
    switch_on = np.flatnonzero(np.diff(mv["spray"].astype(int)) == 1) + 1
    # each spray-on command is sent exactly `delay` before the paint starts
    assert len(switch_on) == len(lm.spray_on_s)
    assert np.allclose(lm.spray_on_s[:, 0] - mv["t_s"][switch_on], delay, atol=1e-9)
    assert np.all(mv["speed_mm_s"] <= 1000 * np.sqrt(2) + 1e-6)


def test_closing_the_loop_matches_the_planned_canvas(rng):
    plan = _plan(rng)
    ex = execute(plan, M.MotionSettings(loop_iterations=3))
    f = ex.figures
    peak = float(np.max(ex.canvas))
    assert f["rmse_vs_plan_open_loop"] > 0.05 * peak  # the limits slow the gun down: over-paint
    assert f["rmse_vs_plan"] < f["rmse_vs_plan_open_loop"] / 2.5  # measured: 2.8 x
    assert f["time_s"] > f["instant_time_s"]


def test_the_loops_price_of_time_runs_faster_at_the_same_quality():
    """Speed mode on a real picture (cameraman 200 mm wide, 27/9 mm): without a price of time the loop moves
    paint into the slow 9 mm layer. Measured: spray 897 -> 757 s, RMSE against the target 0.0893 -> 0.0890,
    against the plan 0.0083 -> 0.0095."""
    import cv2

    from paintcam.plan import load_profile, make_target, plan, simulate
    from paintcam.plan.canvas import quality

    gray = cv2.imread(str(ROOT / "samples" / "cameraman.png"), cv2.IMREAD_GRAYSCALE) / 255.0
    target = make_target(gray, 200.0, 1.0)
    p = plan(target, load_profile("paper-2015"), PlanSettings(strokes_mm=(27.0, 9.0)))
    runs = {lt: execute(p, M.MotionSettings(loop_iterations=4, loop_time_weight=lt)) for lt in (0.0, 0.01)}
    free, priced = runs[0.0], runs[0.01]
    assert priced.figures["loop_time_weight"] == 0.01
    assert priced.figures["spray_time_s"] < 0.92 * free.figures["spray_time_s"]
    assert quality(priced.canvas, target.intensity).rmse <= 1.005 * quality(free.canvas, target.intensity).rmse
    assert priced.figures["rmse_vs_plan"] < 1.3 * free.figures["rmse_vs_plan"]
    # neither strays from the plan by more than a fifth of the plan's own error against the target
    plan_rmse = quality(simulate(p)[-1], target.intensity).rmse
    assert max(r.figures["rmse_vs_plan"] for r in runs.values()) < 0.2 * plan_rmse


def test_ik_is_exact_on_reachable_points_and_reports_unreachable_ones(rng):
    from dataclasses import replace

    from paintcam.motion.cell import _ik, _Kinematics, check_motion, load_cell

    cell = load_cell(UR10)
    kin = _Kinematics.of(cell)
    for xyz in ([800.0, 600.0, 20.0], [200.0, 300.0, 65.0], [1500.0, 1100.0, 20.0]):
        q, pos, ax, _ = _ik(kin, np.array(xyz), None)
        m = kin.fk(q)
        got = np.asarray(kin.base.act(m).translation) * 1000.0
        assert np.linalg.norm(got - xyz) < 0.1 and pos < 0.1 and ax < 0.1
        assert np.dot(kin.base.rotation @ m.rotation[:, 2], [0, 0, -1]) > np.cos(np.radians(0.1))
    # a path that runs 3 m away from the base: every checked point there is reported, with its coordinates
    plan = _plan(rng)
    far = replace(plan.layers[0], paths=plan.layers[0].paths.scaled(1.0, 0.0))
    tp = far.paths
    shifted = Toolpath(tp.xy + np.where(np.arange(len(tp))[:, None] < 60, [3000.0, 0.0], [0.0, 0.0]), tp.offsets,
                       tp.closed)
    plan2 = replace(plan, layers=(replace(far, paths=shifted),))
    mo = M.plan_motion(plan2, M.MotionSettings(limits=cell.limits))
    rep = check_motion(cell, mo)
    bad = [f for f in rep["findings"] if f["kind"] == "unreachable"]
    on_path = [f for f in bad if f["point"] >= 0]
    assert on_path and all(f["layer"] == 1 and f["path"] == 1 and 0 <= f["point"] < 60 for f in on_path)
    # the approach above the first point and the travel are checked too (no path, no point)
    assert all(f["path"] == 0 and f["point"] == -1 for f in bad if f["point"] < 0)
    assert all(f["xyz_mm"][0] >= 3000.0 for f in bad)
    # exactly: every reported point is where the plan has it, and no point near the base is reported
    for f in on_path:
        assert np.allclose(f["xyz_mm"][:2], shifted.xy[f["point"]]) and f["xyz_mm"][2] == 20.0
    assert rep["counts"]["unreachable"] == len(bad)
    assert 0.0 < rep["reachable_fraction"] < 1.0


@pytest.fixture
def picture(tmp_path: Path) -> Path:
    import cv2

    g = np.full((40, 50), 230, np.uint8)
    cv2.circle(g, (25, 20), 12, 60, -1)
    f = tmp_path / "pic.png"
    cv2.imwrite(str(f), g)
    return f


def _cell(tmp_path: Path, text: str) -> Path:
    f = tmp_path / "cell.toml"
    f.write_text(text)
    return f


GOOD_ROBOT = UR10.read_text()
GANTRY = (ROOT / "samples" / "cells" / "gantry.toml").read_text()
BAD_CELLS = [
    ("missing-robot", GOOD_ROBOT.replace('urdf = "example-robot-data:ur10"', '# no urdf'), "no robot"),
    ("missing-urdf-file", GOOD_ROBOT.replace('"example-robot-data:ur10"', '"nowhere/ur.urdf"'), "no such file"),
    ("unknown-robot", GOOD_ROBOT.replace("ur10\"", "abb9000\""), "unknown robot"),
    ("wall-behind", GOOD_ROBOT.replace("xyz_mm = [800, 500, 600]", "xyz_mm = [800, 500, -300]"),
     "the wall is behind the robot"),
    ("zero-speed", GOOD_ROBOT.replace("speed_mm_s = 1000", "speed_mm_s = 0"), "'limits.speed_mm_s' must be positive"),
    ("negative-jerk", GOOD_ROBOT.replace("jerk_mm_s3 = 25000", "jerk_mm_s3 = -1"), "'limits.jerk_mm_s3' must be positive"),
    ("standoff-below-minimum", GOOD_ROBOT.replace("min_standoff_mm = 15", "min_standoff_mm = 50"),
     "below the safety minimum standoff 50 mm"),
    ("unknown-key", GOOD_ROBOT + "\n[extra]\nfoo = 1\n", "unknown key(s) extra"),
    ("zero-painting-speed", GOOD_ROBOT.replace("speed_mm_s = 400", "speed_mm_s = 0"),
     "'painting.speed_mm_s' must be positive"),
    ("fractional-loop", GOOD_ROBOT.replace("loop_iterations = 12", "loop_iterations = 2.5"),
     "'painting.loop_iterations' must be a whole number >= 0"),
    ("gantry-zero-accel", (ROOT / "samples" / "cells" / "gantry.toml").read_text().replace("[5000, 5000, 3000]",
                                                                                          "[5000, 0, 3000]"),
     "'axes.accel_mm_s2' must be positive"),
    ("gantry-travel-two-axes", GANTRY.replace("travel_mm = [[0, 2000], [0, 2000], [0, 400]]",
                                              "travel_mm = [[0, 2000], [0, 2000]]"),
     "'axes.travel_mm' must be [[xmin, xmax], [ymin, ymax], [zmin, zmax]]"),
    ("gantry-travel-reversed", GANTRY.replace("[[0, 2000], [0, 2000], [0, 400]]", "[[0, 2000], [2000, 0], [0, 400]]"),
     "'axes.travel_mm': every range must be (min, max) with min < max"),
    ("envelope-not-three", GOOD_ROBOT.replace("[[-200, 1800], [-200, 1400], [0, 600]]", "[[-200, 1800], [0, 600]]"),
     "'safety.envelope_mm' must be [[xmin, xmax], [ymin, ymax], [zmin, zmax]]"),
    ("envelope-reversed", GOOD_ROBOT.replace("[[-200, 1800], [-200, 1400], [0, 600]]",
                                             "[[-200, 1800], [1400, -200], [0, 600]]"),
     "'safety.envelope_mm': every range must be (min, max) with min < max"),
]


@pytest.mark.parametrize("text, words", [b[1:] for b in BAD_CELLS], ids=[b[0] for b in BAD_CELLS])
def test_bad_cells_give_one_line_and_no_output(tmp_path, picture, capsys, text, words):
    out = tmp_path / "job"
    code = main(["plan", str(picture), "-o", str(out), "--strokes-mm", "16,9", "--cell", str(_cell(tmp_path, text)),
                 "-q"])
    err = capsys.readouterr().err
    assert code == 2
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("paintcam: error: cell ") and words in lines[0], err
    assert not out.exists()


def test_plan_with_a_cell_writes_motion_and_reports_execution(tmp_path, picture, capsys):
    out = tmp_path / "job"
    code = main(["plan", str(picture), "-o", str(out), "--strokes-mm", "16,9", "--cell", str(UR10),
                 "--valve-delay-s", "0.02", "--loop-iterations", "2", "-q"])
    assert code == 0
    report = json.loads((out / "report.json").read_text())
    ex, cell = report["execution"], report["cell"]
    assert {"time_s", "rmse_vs_plan", "max_speed_mm_s", "max_accel_mm_s2", "max_jerk_mm_s3", "compute_s"} <= set(ex)
    assert ex["max_speed_mm_s"] <= 1000 + 1e-6 and ex["max_accel_mm_s2"] <= 2500 + 1e-6
    assert ex["max_jerk_mm_s3"] <= 25000 + 1e-6 and ex["time_s"] > report["paint_time_s"]
    assert cell["name"] == "ur10-wall" and cell["reachable_fraction"] == 1.0 and cell["findings"] == []
    assert 0 < report["plan_compute_s"] < report["compute_s"]
    assert report["plan_compute_s"] + ex["compute_s"] == pytest.approx(report["compute_s"])
    z = np.load(out / "motion.npz")
    assert str(z["format"]) == "paintcam-motion/1"
    for k in (1, 2):
        xyz, spray, kind = z[f"layer{k}_move_xyz_mm"], z[f"layer{k}_move_spray"], z[f"layer{k}_move_kind"]
        assert xyz.shape[1] == 3 and len(spray) == len(kind) == len(xyz)
        assert not spray[-1] and set(np.unique(kind)) <= {0, 1, 2, 3, 4}
    assert {"reach.png", "executed.png", "motion.npz"} <= set(report["files"])


def test_stations_cover_the_wall_and_their_seams_do_not_show():
    from paintcam.plan.planner import plan, simulate
    from paintcam.plan.spray import load_profile
    from paintcam.plan.stations import blend_weights, plan_stations, split_stations, stitch
    from paintcam.plan.target import Target

    strips = split_stations(4000.0, 1600.0, 400.0)
    assert len(strips) == 3 and strips[0][0] == 0.0 and strips[-1][1] == pytest.approx(4000.0)
    assert all(b - a <= 1600.0 + 1e-9 for a, b in strips)
    assert all(strips[k][1] - strips[k + 1][0] == pytest.approx(400.0) for k in range(2))
    x = np.linspace(0, 4000, 4001)[:-1]
    w = blend_weights(x, strips)
    assert np.allclose(w.sum(axis=0), 1.0) and w.min() >= 0
    # a soft picture 240 mm wide in two 150 mm stations overlapping by 60 mm, against one piece
    yy, xx = np.mgrid[0:60, 0:240]
    intensity = (0.35 + 0.25 * np.sin(xx / 23.0) * np.cos(yy / 17.0)).astype(np.float32)
    target = Target(intensity, 1.0)
    profile = load_profile("paper-2015")
    settings = PlanSettings(strokes_mm=(16.0, 8.0))
    stations = plan_stations(target, profile, settings, reach_mm=150.0, overlap_mm=60.0)
    assert len(stations) == 2
    wall = stitch(stations, intensity.shape, 1.0)
    whole = simulate(plan(target, profile, settings))[-1]
    seam = (xx[0] >= stations[1].x0_mm) & (xx[0] < stations[0].x1_mm)
    inner = (xx[0] >= 20) & (xx[0] < 220)
    err_seam = np.sqrt(np.mean((wall[:, seam & inner] - intensity[:, seam & inner]) ** 2))
    err_rest = np.sqrt(np.mean((wall[:, ~seam & inner] - intensity[:, ~seam & inner]) ** 2))
    err_whole = np.sqrt(np.mean((whole[:, seam & inner] - intensity[:, seam & inner]) ** 2))
    assert err_seam < 1.05 * err_rest and err_seam < 1.05 * err_whole  # measured: 1.002 and 1.001


def test_default_gantry_keeps_every_axis_within_its_limits(rng):
    from paintcam.motion.cell import check_motion, default_gantry

    cell = default_gantry()
    ex = execute(_plan(rng), M.MotionSettings(limits=cell.limits, loop_iterations=1))
    f = ex.figures
    for key, lim in (("max_axis_speed_mm_s", cell.limits.speed_mm_s), ("max_axis_accel_mm_s2", cell.limits.accel_mm_s2),
                     ("max_axis_jerk_mm_s3", cell.limits.jerk_mm_s3)):
        assert all(got <= want * (1 + 1e-9) for got, want in zip(f[key], lim)), key
    assert f["max_axis_speed_mm_s"][2] > 0  # the approach and retract move z
    rep = check_motion(cell, ex.motion)
    assert rep["reachable_fraction"] == 1.0 and rep["checked_points"] > len(_plan(rng).layers[0].paths)


def test_a_cell_painting_speed_caps_the_plan_and_sets_the_loop(tmp_path, picture, capsys):
    """The UR10's [painting]: plan at most 400 mm/s, 12 loop iterations; --loop-iterations still wins."""
    out = tmp_path / "job"
    assert main(["plan", str(picture), "-o", str(out), "--strokes-mm", "16,9", "--cell", str(UR10), "-q"]) == 0
    report = json.loads((out / "report.json").read_text())
    assert report["vmax_mm_s"] == 400.0
    assert max(layer["speed_mm_s"]["max"] for layer in report["layers"]) <= 400.0 + 1e-9
    assert len(report["execution"]["loop_rmse"]) == 12 + 1
    assert any("planned at most 400 mm/s, cell 'ur10-wall''s painting speed" in m for m in report["messages"])
    out2 = tmp_path / "job2"
    assert main(["plan", str(picture), "-o", str(out2), "--strokes-mm", "16,9", "--cell", str(UR10),
                 "--vmax-mm-s", "300", "--loop-iterations", "1", "-q"]) == 0
    report = json.loads((out2 / "report.json").read_text())
    assert report["vmax_mm_s"] == 300.0 and len(report["execution"]["loop_rmse"]) == 2
    assert not any("painting speed" in m for m in report["messages"])


def test_reach_takes_the_best_configuration_not_the_first():
    """At the 81 mm stroke's 200 mm standoff the UR10's first converged seed is often near a wrist
    singularity while another configuration is not: the reach map must report what the robot can do.
    Only the band in front of the base (its shoulder singularity, x = 800 mm) stays out of reach."""
    from paintcam.motion.cell import load_cell, reach_map

    ur10 = load_cell(UR10)
    xs, ys, grid = reach_map(ur10, 1600.0, 1200.0, 200.0, step_mm=100.0)
    assert (grid == 0).mean() > 0.8
    away = np.abs(xs - 800.0) > 150.0
    assert (grid[:, away] == 0).all()


def test_the_time_breakdown_adds_up_and_names_the_machines_share(rng):
    # random speeds 20-600 mm/s from point to point: the plan's own time along the lines is its dwells; the
    # gantry cannot change speed that fast, so the lines take longer, and the split says by how much
    plan = _plan(rng)
    ex = execute(plan, M.MotionSettings(loop_iterations=0))
    b = ex.figures["breakdown"]
    t = b["total"]
    parts = t["spray_on_s"] + t["lines_spray_off_s"] + t["link_s"] + t["approach_s"] + t["retract_s"] + t["travel_s"]
    assert parts == pytest.approx(ex.figures["time_s"], rel=1e-6)
    assert len(b["layers"]) == 1 and b["layers"][0]["total_s"] == pytest.approx(ex.figures["time_s"])
    layer = plan.layers[0]
    assert t["plan_lines_s"] == pytest.approx(float(layer.dwell_s.sum()))
    along = t["spray_on_s"] + t["lines_spray_off_s"]
    assert t["dynamics_s"] == pytest.approx(along - t["plan_lines_s"])
    print(f"\nbreakdown: plan {t['plan_lines_s']:.2f} s along the lines, executed {along:.2f} s "
          f"(+{t['dynamics_s']:.2f} s), links {t['link_s']:.2f} s")
    assert t["dynamics_s"] > 0.05 * t["plan_lines_s"]
