"""Flow mode (--modulate flow): the regulator's law, the speed levels and their limits, the solve in the
regulator's box, the post's commands (made for the controller and sent the lag early) and the dry run's
model of the regulator, each against hand-computed or brute-force numbers; and a small job end to end."""

from __future__ import annotations

import json
import math

import cv2
import numpy as np
import pytest

from paintcam.cli import main
from paintcam.motion import Controller, default_gantry
from paintcam.plan import FlowLaw, PlanSettings, load_profile, make_target, plan, simulate
from paintcam.plan.lsq import level_slope, ramped, segment_times, speed_levels
from paintcam.post import (
    Comment,
    LayerInfo,
    MoveJ,
    MoveL,
    Program,
    SprayOff,
    SprayOn,
    fit_flow,
    fit_settings,
    render,
    write_programs,
)
from paintcam.post import load_profile as load_post
from paintcam.post.postprocessor import flow_value
from paintcam.verify import FlowModel, read_program
from paintcam.verify import simulate as dry_run

LAW = FlowLaw("linear", zero_command=0.05, min_command=0.2, lag_s=0.05)


def test_the_flow_law_and_its_inverse():
    c = np.linspace(0.2, 1.0, 81)
    q = LAW.rate(c)
    assert np.allclose(q, (c - 0.05) / 0.95, atol=1e-12)
    assert np.allclose(LAW.command(q), c, atol=1e-12)
    assert LAW.rate(0.19) == 0.0                       # below the least command the regulator is shut
    assert LAW.min_rate == pytest.approx(0.15 / 0.95)
    table = FlowLaw("table", min_command=0.2, commands=(0.1, 0.5, 1.0), rates=(0.0, 0.4, 1.0))
    assert table.rate(0.75) == pytest.approx(0.7)
    assert table.command(0.7) == pytest.approx(0.75)
    assert FlowLaw("linear", zero_command=0.3, min_command=0.2).problems()   # zero above the least command


def _brute_ramp(v, ds, offsets, a):
    out = v.copy()
    for p0, p1 in zip(offsets[:-1], offsets[1:]):
        s = np.cumsum(ds[p0:p1]) - ds[p0:p1]
        u = v[p0:p1] ** 2
        out[p0:p1] = [math.sqrt(min(u[i] + 2 * a * abs(s[j] - s[i]) for i in range(p1 - p0))) for j in range(p1 - p0)]
    return out


def _brute_slope(k, offsets, x):
    out = k.copy()
    for p0, p1 in zip(offsets[:-1], offsets[1:]):
        for j in range(p0, p1):
            out[j] = math.ceil(max(k[i] - abs(x[j] - x[i]) for i in range(p0, p1)) - 1e-9)
    return out


def test_the_speed_ramp_and_the_level_slope_equal_their_loops():
    rng = np.random.default_rng(3)
    for _ in range(20):
        n = int(rng.integers(5, 40))
        cut = np.sort(rng.choice(np.arange(1, n), size=int(rng.integers(0, 4)), replace=False))
        offsets = np.concatenate([[0], cut, [n]])
        v = rng.uniform(1.0, 300.0, n)
        ds = rng.uniform(0.5, 2.0, n)
        assert np.allclose(ramped(v, ds, offsets, 2000.0), _brute_ramp(v, ds, offsets, 2000.0), rtol=1e-9)
        k = rng.integers(0, 12, n)
        x = np.cumsum(rng.uniform(0.1, 3.0, n))
        assert np.array_equal(level_slope(k, offsets, x), _brute_slope(k, offsets, x))


def test_segment_times_by_hand():
    # points 1 px apart at 10, 1 and 10 px/s: each segment at its slower end, half of it to each point
    t = segment_times(np.array([10.0, 1.0, 10.0, 5.0]), np.array([1.0, 1.0, 1.0]), np.array([0, 3, 4]))
    assert np.allclose(t, [0.5, 1.0, 0.5, 0.0])


def test_speed_levels_never_faster_than_full_flow_allows():
    rng = np.random.default_rng(1)
    n = 400
    ds = np.ones(n)
    want = np.abs(np.sin(np.arange(n) / 20.0)) * 0.05 + rng.uniform(0, 0.01, n)   # s per px at full flow
    k, speeds = speed_levels(want, ds, np.array([0, n]), 1000.0, 32, 1.2, 9.0)
    v = speeds[k]
    slowest = k == len(speeds) - 1
    # at full flow a point may go at most ds / want: every point not at the slowest level keeps to that
    assert np.all((v <= ds / want * (1 + 1e-9)) | slowest)
    assert speeds[0] <= 1000.0 and np.all(np.diff(speeds) < 0)
    assert np.all(speeds[:-1] / speeds[1:] >= 1.2 - 1e-9)
    # stretches between level changes: a closing over 9 points leaves none shorter inside the path
    runs = np.diff(np.flatnonzero(np.diff(np.concatenate([[-1], k, [-1]])) != 0))
    assert runs[1:-1].min(initial=9) >= 1


@pytest.fixture(scope="module")
def small_target():
    g = np.full((60, 80), 230, np.uint8)
    cv2.circle(g, (28, 30), 16, 50, -1)
    cv2.rectangle(g, (52, 8), (72, 50), 140, -1)
    cv2.GaussianBlur(g, (0, 0), 2.0, dst=g)
    return make_target(g.astype(np.float64) / 255.0, 80.0, 1.0)


def test_flow_plan_keeps_the_regulator_range_and_paints_as_speed_mode(small_target):
    profile = load_profile("paper-2015")
    speed = plan(small_target, profile, PlanSettings(strokes_mm=(27.0, 9.0)))
    flow = plan(small_target, profile, PlanSettings(strokes_mm=(27.0, 9.0), modulate="flow"))
    lo = profile.flow.min_rate
    for layer in flow.layers:
        q = layer.flow
        assert np.all((q == 0) | ((q >= lo - 1e-9) & (q <= 1 + 1e-9)))
        assert layer.speed is not None and np.all(layer.speed <= 1000.0 + 1e-6)
        # the time at every point is its half-segments at the slower end's speed
        assert np.all(layer.dwell_s > 0)
    from paintcam.plan import quality

    qs = quality(simulate(speed)[-1], small_target.intensity).rmse
    qf = quality(simulate(flow)[-1], small_target.intensity).rmse
    print(f"\nRMSE vs target: speed {qs:.4f} ({speed.paint_time_s:.1f} s), flow {qf:.4f} ({flow.paint_time_s:.1f} s)")
    assert qf <= 1.1 * qs
    assert flow.flow_law == profile.flow


def test_flow_mode_needs_a_regulator(tmp_path):
    from paintcam.base import data_dir

    prof = tmp_path / "noflow.toml"
    text = load_profile("paper-2015")
    src = (data_dir("calibration") / "paper-2015.toml").read_text()
    prof.write_text(src.split("\n[flow]")[0].replace('name = "paper-2015"', 'name = "noflow"'))
    g = np.full((20, 20), 100, np.uint8)
    pic = tmp_path / "p.png"
    cv2.imwrite(str(pic), g)
    assert main(["plan", str(pic), "-o", str(tmp_path / "j"), "--width-mm", "20", "--spray", str(prof),
                 "--modulate", "flow", "-q", "--no-motion"]) != 0
    assert text.flow is not None


def _line_program(flows, meta_flow):
    z = 30.0
    moves = (MoveJ((10.0, 20.0, z), 250.0, 0.0, 0.0, "travel"),
             MoveL((20.0, 20.0, z), 100.0, 0.1, 0.2, "link", ((0.0, 0.5),)), SprayOn(),
             MoveL((120.0, 20.0, z), 100.0, 1.0, 0.2, "paint", tuple(flows)), SprayOff(),
             MoveL((130.0, 20.0, z), 100.0, 0.1, 0.0, "link"))
    return Program("line", (Comment("flow line"), *moves), (LayerInfo(1, 9.0, z, 3, 1.2),), "default-gantry",
                   meta={"flow": meta_flow})


def test_commands_are_sent_the_lag_early_and_the_dry_run_puts_them_back():
    meta = {"law": "linear", "zero_command": 0.05, "min_command": 0.2, "lag_s": 0.05}
    prog = _line_program([(0.0, 0.6), (50.0, 1.0)], meta)
    fitted, _ = fit_flow(prog, Controller(), default_gantry(), fit_settings(load_post("gcode")))
    # 0.05 s at 100 mm/s: 5 mm early; the command at the paint's start moves 5 mm back into the link. G-code
    # cuts a move at each command (M67 before each G1 piece), and the fit cuts it as the template would
    d = np.diff(np.array([m.xyz_mm for m in fitted.moves]), axis=0)
    assert np.allclose(np.linalg.norm(d, axis=1), [5.0, 5.0, 45.0, 55.0, 10.0])
    at = np.concatenate([[0.0], np.cumsum(np.linalg.norm(d, axis=1))])
    commands = [(round(float(at[k]), 6), m.flow[0][1]) for k, m in enumerate(fitted.moves[1:]) if m.flow]
    assert all(len(m.flow) <= 1 and (not m.flow or m.flow[0][0] == 0.0) for m in fitted.moves)
    # the link's own 0.5 is left out: the valve is closed there, and nothing acts before 0.6
    assert commands == [(5.0, 0.6), (55.0, 1.0)]
    # the dry run: the regulator follows 0.05 s late, so the rate steps at 50 mm of the paint move
    cell = default_gantry()
    from paintcam.plan import Stroke

    stroke = Stroke(1.0, 0.3, 2.0, 30.0)
    em = render(fitted, load_post("gcode"), cell, "line")
    import tempfile
    from pathlib import Path

    with tempfile.TemporaryDirectory() as tmp:
        write_programs(Path(tmp), em)
        rb = read_program([Path(tmp) / em.main])
    sim = dry_run(rb, [stroke], (40, 140), 1.0, cell, flow=FlowModel(LAW, 10.0))
    # paint: 0.5 s at the rate of command 0.6, then 0.5 s at full (the sum of the weights, in s at full flow)
    assert sim.per_layer_s[0] == pytest.approx(0.5 * LAW.rate(0.6) + 0.5 * 1.0, rel=2e-3)


def test_the_flow_follows_the_controller_where_it_is_slower():
    # a paint move from rest: LinuxCNC's model accelerates at the full 5000 mm/s^2 out of an exact stop and
    # reaches 100 mm/s after 1 mm, so the first 5 mm stretch averages 5 / (0.02 + 0.04) = 83.3 mm/s and its
    # command is scaled to that; the next runs at speed and keeps 0.8 (sent half a 1 ms output cycle early)
    z = 30.0
    flows = tuple((float(d), 0.8) for d in np.arange(0.0, 100.0, 5.0))
    prog = Program("line", (Comment("x"), MoveJ((20.0, 20.0, z), 250.0, 0.0, 0.0, "travel"), SprayOn(),
                            MoveL((120.0, 20.0, z), 100.0, 1.0, 0.2, "paint", flows), SprayOff(),
                            MoveL((130.0, 20.0, z), 100.0, 0.1, 0.0, "link")),
                   (LayerInfo(1, 9.0, z, 3, 1.1),), "default-gantry",
                   meta={"flow": {"law": "linear", "zero_command": 0.05, "min_command": 0.2, "lag_s": 0.0}})
    profile = load_post("gcode")
    fitted, _ = fit_flow(prog, profile.controller, default_gantry(), fit_settings(profile))
    paint = [i for i in fitted.instructions if i.op == "MoveL" and i.kind == "paint"]
    # cut at the commands (G-code): the first piece ends where the second command is sent, half a cycle early
    assert len(paint[0].flow) == 1 and paint[0].flow[0][0] == 0.0
    d1 = math.dist(paint[0].xyz_mm, (20.0, 20.0, z))
    assert d1 == pytest.approx(5.0 - 100.0 * 0.0005, abs=1e-6)
    # the first command acts from t = 0 until the second fires on the 1 ms grid: over that time the TCP,
    # accelerating, lays 4.95 mm and a bit of the move's paint (rate(0.8) / 100 mm/s per mm): the command is
    # that paint over that time, the mean speed's share of 0.8's rate
    t1 = math.ceil((0.02 + (d1 - 1.0) / 100.0) / 0.001 - 1e-9) * 0.001   # 1 mm to reach 100 mm/s in 0.02 s
    swept = 1.0 + 100.0 * (t1 - 0.02)
    expect = float(LAW.command(LAW.rate(0.8) * swept / 100.0 / t1))
    assert paint[0].flow[0][1] == pytest.approx(expect, abs=2e-3)
    assert paint[1].flow[0][1] == pytest.approx(0.8, abs=2e-3)


def test_the_written_command_never_rounds_below_the_least():
    kuka = load_post("kuka_krl")
    v = flow_value(0.2, kuka, least=0.2)          # 0.2 on a 1/2047 grid rounds to 409/2047 = 0.1998
    assert v >= 0.2 and v - 0.2 < kuka["flow.resolution"]
    assert flow_value(0.5, kuka, least=0.2) == pytest.approx(round(0.5 * 2047) / 2047)


def test_a_small_flow_job_paints_its_plan_on_the_gantry_controller(tmp_path):
    g = np.full((60, 80), 230, np.uint8)
    cv2.circle(g, (28, 30), 16, 60, -1)
    cv2.rectangle(g, (52, 8), (72, 50), 150, -1)
    pic = tmp_path / "pic.png"
    cv2.imwrite(str(pic), g)
    out = tmp_path / "job"
    assert main(["run", str(pic), "-o", str(out), "--width-mm", "80", "--strokes-mm", "27,9", "--modulate", "flow",
                 "-q", "--targets", "gcode"]) == 0
    report = json.loads((out / "report.json").read_text())
    v = report["verify"]["gcode"]
    print(f"\nflow job: executed vs plan {report['execution']['rmse_vs_plan']:.4f}, program on LinuxCNC's model vs "
          f"motion {v['rmse_vs_executed']:.4f}, vs plan {v['rmse_vs_plan']:.4f}")
    assert report["execution"]["modulate"] == "flow"
    # the default gantry is stiff (a / j = 0.02 s): ramps alone, at half its 5000 mm/s^2
    assert report["flow_speeds"]["level_steps"] is False and report["flow_speeds"]["accel_mm_s2"] == 2500.0
    assert report["execution"]["rmse_vs_plan"] <= 0.005
    assert v["modulate"] == "flow" and v["passed"]
    assert v["rmse_vs_executed"] <= 0.003
    text = (out / "programs" / "gcode" / "job.ngc").read_text()
    assert "M67 E0 Q" in text


def _readback(fitted, target, cell):
    import tempfile
    from pathlib import Path

    em = render(fitted, load_post(target), cell, "line")
    with tempfile.TemporaryDirectory() as tmp:
        write_programs(Path(tmp), em)
        return read_program([Path(tmp) / em.main])


def _stepped_line(speeds, piece_mm, flows_per_piece, lag_s=0.05):
    """A sprayed line along x made of collinear moves ``piece_mm`` long at ``speeds`` (cycled), each with
    ``flows_per_piece`` commands of changing value; between travel and a link."""
    z = 30.0
    # the run-in: 30 mm at the first speed before the valve opens (as the motion's run-ins do)
    moves, x = [MoveJ((10.0, 20.0, z), 250.0, 0.0, 0.0, "travel"),
                MoveL((40.0, 20.0, z), float(speeds[0]), 30.0 / speeds[0], 0.2, "link"), SprayOn()], 40.0
    rng = np.random.default_rng(3)
    for k, v in enumerate(speeds):
        fl = tuple((float(d), float(c)) for d, c in zip(np.linspace(0.0, piece_mm, flows_per_piece, endpoint=False),
                                                        rng.uniform(0.3, 0.9, flows_per_piece)))
        x += piece_mm
        moves.append(MoveL((x, 20.0, z), float(v), piece_mm / v, 0.2, "paint", fl))
    moves += [SprayOff(), MoveL((x + 30.0, 20.0, z), float(speeds[-1]), 30.0 / speeds[-1], 0.0, "link")]
    return Program("line", (Comment("line"), *moves), (LayerInfo(1, 9.0, z, len(moves), 1.0),), "default-gantry",
                   meta={"flow": {"law": "linear", "zero_command": 0.05, "min_command": 0.2, "lag_s": lag_s}})


@pytest.mark.parametrize("target", ["gcode", "abb_rapid", "kuka_krl", "ur_script"])
def test_every_target_lays_the_programs_paint_on_its_controller(target):
    # a line whose speed steps between 150 and 60 mm/s every 6 mm, three commands a piece, after a run-in:
    # each controller model slows into every 60 mm/s piece within the 150 mm/s one before it (the join at the
    # slower speed), so the flow it is sent must follow a speed the program does not state. The paint each
    # target lays on its model must equal, along the line, what the program lays at its programmed speeds
    # (the ideal run), within 1 % in total and 1.6 % of the peak in RMS along the line (a stroke of sigma 1.5
    # mm; what is left is the output cycle's, 4-12 ms at 150 mm/s = 0.6-1.8 mm). Before the fit cut G-code's
    # moves itself and laid each command's paint on the final time law: G-code +6.7 % in total, RMS 4.4 %;
    # KRL 2.2 %, URScript and RAPID 1.2 %
    from paintcam.plan import Stroke

    cell = default_gantry()
    prog = _stepped_line([150.0, 60.0] * 10, 6.0, 3)
    profile = load_post(target)
    stroke = Stroke(1.5, 0.3, 3.0, 30.0)
    flow = FlowModel(LAW, profile["flow.scale"])
    ideal_prog, _ = fit_flow(prog, Controller(), cell, fit_settings(profile))
    fitted, fig = fit_flow(prog, profile.controller, cell, fit_settings(profile))
    ideal = dry_run(_readback(ideal_prog, target, cell), [stroke], (40, 240), 1.0, cell, flow=flow)
    rb = _readback(fitted, target, cell)
    sim = dry_run(rb, [stroke], (40, 240), 1.0, cell, controller=profile.controller, flow=flow)
    assert fig["modelled_time_s"] == pytest.approx(sim.time_s, rel=5e-4)   # the fit timed what is emitted
    a, b = ideal.canvas[20].astype(float), sim.canvas[20].astype(float)
    rms = float(np.sqrt(np.mean((b - a) ** 2)) / a.max())
    print(f"\n{target}: {fig['predicted_stops']} stops, paint {b.sum() / a.sum() - 1:+.2%} of the ideal run's, "
          f"RMS {rms:.2%} of its peak")
    assert fig["predicted_stops"] == 0
    assert b.sum() == pytest.approx(a.sum(), rel=0.01)
    assert rms <= 0.016


def test_a_move_too_short_to_blend_is_slowed_not_merged_at_another_speed():
    # RAPID's model cannot blend a move shorter than one 4 ms cycle: a 0.3 mm move at 150 mm/s (2 ms)
    # between moves at 60 mm/s is slowed to 1.05 cycles rather than merged at one speed with them
    cell = default_gantry()
    prog = _stepped_line([60.0, 150.0, 60.0], 6.0, 1)
    moves = list(prog.instructions)
    k = next(i for i, m in enumerate(moves) if getattr(m, "speed_mm_s", 0) == 150.0)
    short = moves[k]
    moves[k] = MoveL((moves[k - 1].xyz_mm[0] + 0.3, 20.0, 30.0), 150.0, 0.3 / 150.0, 0.2, "paint", short.flow)
    moves[k + 1] = replace_xyz(moves[k + 1], moves[k + 1].xyz_mm[0] - 5.7)
    prog = Program(prog.name, tuple(moves), prog.layers, prog.cell, meta=prog.meta)
    profile = load_post("abb_rapid")
    fitted, fig = fit_flow(prog, profile.controller, cell, fit_settings(profile))
    paint = [m for m in fitted.instructions if m.op == "MoveL" and m.kind == "paint"]
    assert [round(m.speed_mm_s, 3) for m in paint] == [60.0, round(0.3 / (1.05 * 0.004), 3), 60.0]
    assert fig["slowed_moves"] == 1 and fig["predicted_stops"] == 0


def replace_xyz(move, x):
    from dataclasses import replace

    return replace(move, xyz_mm=(x, *move.xyz_mm[1:]))


def test_the_flow_preset_follows_the_cells_stiffness():
    from paintcam.plan import FLOW_PRESETS, flow_preset

    assert flow_preset(5000.0, 250_000.0) == "ramps"     # the default gantry: a / j = 0.02 s
    assert flow_preset(2500.0, 25_000.0) == "steps"      # the UR10: 0.1 s, its jerk governs every speed change
    assert FLOW_PRESETS["steps"]["level_steps"] and not FLOW_PRESETS["ramps"]["level_steps"]


def test_segment_times_ramp_a_gaps_halves_at_the_mean_speed():
    # the middle point is a gap's: its halves at the mean of their ends' speeds, its neighbours' own halves
    # at the slower end's
    t = segment_times(np.array([10.0, 30.0, 10.0]), np.array([2.0, 2.0]), np.array([0, 3]),
                      np.array([False, True, False]))
    assert np.allclose(t, [0.1, 2 * 2.0 / 40.0, 0.1])


def test_a_gap_inside_a_line_is_crossed_at_the_machines_speed(monkeypatch):
    """Two dark bars with white between them on every line: the gap's points go at the machine's speed
    from half-way along their first and last segment, the spray ends and starts there, and the executed
    wall is the one the whole segment at the sprayed point's speed paints."""
    from paintcam.motion import MotionSettings, plan_motion
    from paintcam.motion.trajectory import executed_canvas, layer_route
    from paintcam.plan import quality

    g = np.full((40, 160), 255, np.uint8)
    g[:, 10:50] = 60
    g[:, 110:150] = 60
    target = make_target(g.astype(np.float64) / 255.0, 160.0, 1.0)
    profile = load_profile("paper-2015")
    fl = plan(target, profile, PlanSettings(strokes_mm=(9.0,), modulate="flow"))
    layer = fl.layers[0]
    q, v = np.asarray(layer.flow), layer.speed_mm_s()
    x = layer.paths.xy[:, 0]
    gap = (q == 0) & (x > 65) & (x < 95)
    assert gap.any() and np.allclose(v[gap], 1000.0)
    sprayed = v[q > 0]
    assert sprayed.max() < 500.0            # the bars are painted well below the gap's speed
    ms = MotionSettings(flow=profile.flow)
    route = layer_route(layer, ms)
    ends = np.flatnonzero((route.point < 0) & (route.owner >= 0))
    assert len(ends) >= 2 * layer.paths.n_paths  # a gap's two ends on every line that crosses it
    motion = plan_motion(fl, ms)
    lm = motion.layers[0]
    # the spray closes at a gap's end vertex: every on stretch ends or starts on one (or at a line's end)
    s_on = lm.spray_on_s
    assert len(s_on)
    from paintcam.motion.trajectory import _time_at

    t_end = _time_at(lm, route.s_mm[ends])
    hit = np.min(np.abs(s_on.ravel()[:, None] - t_end[None, :]), axis=0)
    assert np.all(hit < 1e-6)
    # the off intervals between two stretches on one line (the same y): the gap, crossed in less than a
    # quarter of what it takes at the bars' speed
    from paintcam.motion.trajectory import _phase_state

    s0, _, _, _ = _phase_state(lm, s_on[:-1, 1])
    s1, _, _, _ = _phase_state(lm, s_on[1:, 0])
    y0 = np.interp(s0, lm.s_mm, lm.xyz_mm[:, 1])
    y1 = np.interp(s1, lm.s_mm, lm.xyz_mm[:, 1])
    x0 = np.interp(s0, lm.s_mm, lm.xyz_mm[:, 0])
    x1 = np.interp(s1, lm.s_mm, lm.xyz_mm[:, 0])
    across = (np.abs(y1 - y0) < 1e-6) & (np.abs(x1 - x0) > 40)
    assert across.sum() >= layer.paths.n_paths - 1
    crossing = (s_on[1:, 0] - s_on[:-1, 1])[across]
    slow = np.abs(x1 - x0)[across] / np.median(sprayed)
    assert np.all(crossing < 0.25 * slow)
    along_gaps = float(crossing.mean())
    wall = executed_canvas(fl, motion)
    # the same plan, every gap's first and last segment run whole at the sprayed point's speed (as before)
    import paintcam.motion.trajectory as trajectory

    monkeypatch.setattr(trajectory, "_split_gap_ends", lambda layer, *arrays: (*arrays, arrays[2].copy()))
    whole = plan_motion(fl, ms)
    same = quality(wall, executed_canvas(fl, whole)).rmse
    print(f"\ngap crossing {along_gaps:.3f} s (at the bars' speed {slow.mean():.2f} s); layer {lm.time_s:.1f} s "
          f"against {whole.time_s:.1f} s with whole segments; the walls differ by RMSE {same:.5f}")
    assert same <= 5e-4     # the 4 ms samples straddle the new vertex differently
    assert lm.time_s < 0.9 * whole.time_s


def test_flow_mode_at_its_default_weight_paints_a_better_wall_than_speed_mode_in_about_its_time(tmp_path):
    """Issue 16's bar, on a 200 mm crop of the sample at the paper's strokes: flow mode's default plan (over-paint
    weight 30, against speed mode's 80; docs/benchmarks.md, "The free solve before the ramps") is no worse than
    speed mode's default in RMSE, SSIM or over-painted pixels, in at most 1.15 x its paint time (measured: RMSE
    0.0757 against 0.0839, SSIM 0.741 against 0.728, over-paint 8.1 % against 9.0 %, paint time 1.133 x; at
    weight 20 it over-painted 10.2 %)."""
    assert PlanSettings(modulate="flow").over_weight == 30.0 and PlanSettings().over_weight == 80.0
    assert PlanSettings(modulate="flow", over_weight=80.0).over_weight == 80.0   # a given weight stays
    pic = tmp_path / "crop.png"
    cv2.imwrite(str(pic), cv2.imread("samples/cameraman.png", cv2.IMREAD_GRAYSCALE)[100:400, 250:550])
    reports = {}
    for mode in ("speed", "flow"):
        out = tmp_path / mode
        assert main(["plan", str(pic), "-o", str(out), "--width-mm", "200", "--modulate", mode, "-q",
                     "--no-motion"]) == 0
        reports[mode] = json.loads((out / "report.json").read_text())
    s, f = (reports[m]["quality"] for m in ("speed", "flow"))
    ratio = reports["flow"]["paint_time_s"] / reports["speed"]["paint_time_s"]
    print(f"\nflow / speed: paint time {ratio:.3f} x; RMSE {f['rmse']:.4f} / {s['rmse']:.4f}, SSIM {f['ssim']:.3f} / "
          f"{s['ssim']:.3f}, over-paint {f['overpaint_fraction']:.3f} / {s['overpaint_fraction']:.3f}")
    assert f["rmse"] <= s["rmse"] and f["ssim"] >= s["ssim"]
    assert f["overpaint_fraction"] <= s["overpaint_fraction"]
    assert ratio <= 1.15
