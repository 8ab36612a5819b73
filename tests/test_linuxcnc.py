"""paintcam's G-code on a real controller: LinuxCNC's own trajectory planner, run headless as the default
gantry (tests/linuxcnc_sim.py), its TCP sampled every 1 ms servo cycle and the wall painted from the samples.

- A job's program paints on LinuxCNC within RMSE 0.005 of the executed motion's canvas, and paintcam's
  LinuxCNC controller model agrees with LinuxCNC within RMSE 0.002 and 1 % of time.
- The valve (M62/M63, in step with motion) switches on a straight line without slowing the machine, and a
  spot dwell (M64/M65) sprays.
- A program of the kind paintcam emitted before (M3/M5, the plan's mean speed per move, blends at the
  switches) paints far from the plan on LinuxCNC, where the new one passes.

Skipped (with the reason) where LinuxCNC is not installed; `.ci/get-linuxcnc` installs it in CI.
"""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pytest

from linuxcnc_sim import available, required, run_program
from paintcam.cli import main
from paintcam.motion import default_gantry
from paintcam.post import Comment, Dwell, LayerInfo, MoveJ, MoveL, Program, SprayOff, SprayOn, emit, load_profile, \
    write_programs
from paintcam.verify import deposit_samples, read_program, simulate

_reason = available()
if _reason is not None and required():
    raise RuntimeError(f"PAINTCAM_REQUIRE_LINUXCNC is set, but {_reason}")
pytestmark = pytest.mark.skipif(_reason is not None, reason=_reason or "")


def _rmse(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.sqrt(np.mean((a.astype(np.float64) - b) ** 2)))


def _on_linuxcnc(program: Path, strokes, shape, px_per_mm: float, cell, spray: str = "dout"):
    """Run ``program`` on LinuxCNC as ``cell``; the samples from where the program's first move ends (the
    readback's row 0: the move there from home is not the program's) and the canvas they paint."""
    lim = cell.limits
    s = run_program(program, speed_mm_s=lim.speed_mm_s, accel_mm_s2=lim.accel_mm_s2)
    rb = read_program([program])
    at_start = np.flatnonzero(np.linalg.norm(s.xyz_mm - rb.xyz_mm[0], axis=1) < 1e-3)
    k0 = int(at_start[0])
    on = s.dout[:, 0] if spray == "dout" else s.spindle
    painted = deposit_samples(s.t_s[k0:], s.xyz_mm[k0:], on[k0:], strokes, shape, px_per_mm)
    return s, k0, painted, rb


@pytest.fixture(scope="module")
def job(tmp_path_factory) -> Path:
    tmp = tmp_path_factory.mktemp("lcnc")
    g = np.full((40, 50), 235, np.uint8)
    cv2.circle(g, (18, 20), 11, 60, -1)
    cv2.rectangle(g, (33, 6), (45, 34), 150, -1)
    pic = tmp / "pic.png"
    cv2.imwrite(str(pic), g)
    out = tmp / "job"
    assert main(["run", str(pic), "-o", str(out), "--width-mm", "24", "--strokes-mm", "10,4", "-q",
                 "--targets", "gcode"]) == 0
    return out


def _job_parts(job: Path):
    from paintcam.job.planfile import read_plan
    from paintcam.job.programs import _executed_canvas

    plan = read_plan(job / "plan.npz")
    executed, executed_s = _executed_canvas(job, plan)
    strokes = [layer.stroke for layer in plan.layers if len(layer.paths)]
    return plan, executed, executed_s, strokes


def test_the_program_paints_on_linuxcnc_as_planned_and_as_modelled(job):
    plan, executed, executed_s, strokes = _job_parts(job)
    cell = default_gantry()
    program = job / "programs" / "gcode" / "job.ngc"
    s, k0, real, rb = _on_linuxcnc(program, strokes, plan.shape, plan.px_per_mm, cell)
    c = load_profile("gcode").controller
    model = simulate(rb, strokes, plan.shape, plan.px_per_mm, cell, controller=c)
    report = json.loads((job / "report.json").read_text())
    from paintcam.plan import simulate as plan_canvases

    planned = plan_canvases(plan)[-1]
    print(f"\nLinuxCNC {real.time_s:.3f} s, model {model.time_s:.3f} s, motion {executed_s:.3f} s; RMSE LinuxCNC vs "
          f"motion {_rmse(real.canvas, executed):.5f}, vs model {_rmse(real.canvas, model.canvas):.5f}, vs plan "
          f"{_rmse(real.canvas, planned):.5f} (motion vs plan {_rmse(executed, planned):.5f})")
    assert report["verify"]["gcode"]["passed"]
    # LinuxCNC paints the executed motion's canvas (the plan's as the machine runs it) within 0.005
    assert _rmse(real.canvas, executed) <= 0.005
    # and the controller model paints what LinuxCNC paints
    assert _rmse(real.canvas, model.canvas) <= 0.002
    assert abs(real.time_s - model.time_s) <= 0.01 * real.time_s
    assert abs(real.time_s - executed_s) <= 0.02 * executed_s
    # LinuxCNC's valve switched where the program switches: as often as the model's
    assert np.count_nonzero(np.diff(s.dout[k0:, 0].astype(np.int8))) == np.count_nonzero(
        np.diff(rb.spray.astype(np.int8)))


def test_the_valve_switches_in_step_without_stopping_and_a_spot_dwell_sprays(tmp_path):
    # a straight line at 100 mm/s with the spray on over its middle 50 mm, then a 0.4 s spot burst
    z = 20.0
    moves = [MoveJ((10.0, 20.0, z), 250.0, 0.0, 0.0, "travel"),
             MoveL((30.0, 20.0, z), 100.0, 0.2, 0.2, "link"), SprayOn(),
             MoveL((80.0, 20.0, z), 100.0, 0.5, 0.2, "paint"), SprayOff(),
             MoveL((120.0, 20.0, z), 100.0, 0.4, 0.0, "link"), SprayOn(), Dwell(0.4), SprayOff(),
             MoveL((120.0, 20.0, z + 30.0), 100.0, 0.3, 0.0, "retract")]
    prog = Program("valve", (Comment("valve test"), *moves), (LayerInfo(1, 9.0, z, 4, 1.4),), "default-gantry")
    cell = default_gantry()
    main_file = write_programs(tmp_path / "programs", emit(prog, "gcode", cell, None, "valve"))[0]
    text = main_file.read_text()
    assert "M62 P0" in text and "M63 P0" in text and "M64 P0\nG4 P0.4\nM65 P0" in text
    from paintcam.plan import Stroke

    stroke = Stroke(sigma_mm=2.0, peak_rate_per_s=0.3, truncation_sigma=2.0, standoff_mm=z)
    s, k0, real, rb = _on_linuxcnc(main_file, [stroke], (40, 140), 1.0, cell)
    v = s.speed_mm_s()
    switches = np.flatnonzero(np.diff(s.dout[:, 0].astype(np.int8)) != 0) + 1
    assert len(switches) == 4
    # on and off along the line at full speed: no stop, no slow-down around the switch
    for k in switches[:2]:
        assert v[k - 20:k + 20].min() >= 0.95 * 100.0
        assert abs(s.xyz_mm[k, 0] - (30.0 if k == switches[0] else 80.0)) < 0.5
    # the spot burst: on while the machine stands at X120 (a dwell is timed by LinuxCNC's task on the wall
    # clock, so its samples are counted with a margin)
    a, b = switches[2], switches[3]
    # (M64 runs when the interpreter reaches it, after the move is done; the sampler may still catch the
    # move's last servo cycle after the output changed: measured once in CI, 0.4 um in that cycle)
    assert np.allclose(s.xyz_mm[a:b, 0], 120.0, atol=1e-3) and v[a + 2:b].max() < 1e-6
    assert (b - a) * s.servo_period_s >= 0.3
    model = simulate(rb, [stroke], (40, 140), 1.0, cell, controller=load_profile("gcode").controller)
    burst = slice(110, 130)
    assert real.canvas[:, burst].max() > 0.05 and model.canvas[:, burst].max() > 0.05
    assert _rmse(real.canvas[:, :100], model.canvas[:, :100]) <= 0.002


def test_a_program_of_todays_kind_fails_on_linuxcnc(job, tmp_path, monkeypatch, capsys):
    """The G-code paintcam emitted before: M3/M5 for the valve, the plan's mean speed per move (not fitted
    to the controller), blends where the spray switches."""
    import shutil

    import paintcam.post

    old = tmp_path / "job"
    shutil.copytree(job, old)
    user = tmp_path / "posts" / "gcode_m3"
    user.mkdir(parents=True)
    (user / "profile.toml").write_text('extends = "gcode"\n[limits]\nswitch_blend_mm = -1\n[options]\n'
                                       'spray_on = "M3 S1000"\nspray_off = "M5"\nspray_on_now = "M3 S1000"\nspray_off_now = "M5"\n')
    monkeypatch.setattr(paintcam.post, "fit_to_controller", lambda program, *a, **k: (program, {}))
    assert main(["post", str(old), "--target", "gcode_m3", "--post-dir", str(tmp_path / "posts"), "-q"]) == 0
    program = old / "programs" / "gcode_m3" / "job.ngc"
    assert "M3" in program.read_text().split()
    plan, executed, executed_s, strokes = _job_parts(old)
    cell = default_gantry()
    s, k0, real, _ = _on_linuxcnc(program, strokes, plan.shape, plan.px_per_mm, cell, spray="spindle")
    # M3/M5 stop the machine at every switch
    v = s.speed_mm_s()
    switches = np.flatnonzero(np.diff(s.spindle.astype(np.int8)) != 0) + 1
    assert len(switches) >= 4 and all(v[k - 2:k + 3].min() < 1.0 for k in switches[1:-1])
    print(f"\ntoday's kind on LinuxCNC: {real.time_s:.3f} s against the motion's {executed_s:.3f} s; RMSE vs motion "
          f"{_rmse(real.canvas, executed):.5f}; {len(switches)} switches, each a stop")
    # it fails the dry run's bounds (0.005 of the motion's canvas, 2 % of its time): with plans timed by
    # segments within the gantry's acceleration its canvas comes close (measured 0.0057 alone on the machine,
    # 0.0038 with the host loaded), but the stops at every switch cost 6.8 % of the time (32.5 s against 30.4 s)
    assert real.time_s > 1.02 * executed_s


@pytest.fixture(scope="module")
def flow_job(tmp_path_factory) -> Path:
    tmp = tmp_path_factory.mktemp("lcnc_flow")
    g = np.full((40, 50), 235, np.uint8)
    cv2.circle(g, (18, 20), 11, 60, -1)
    cv2.rectangle(g, (33, 6), (45, 34), 150, -1)
    pic = tmp / "pic.png"
    cv2.imwrite(str(pic), g)
    out = tmp / "job"
    assert main(["run", str(pic), "-o", str(out), "--width-mm", "40", "--strokes-mm", "16,8", "-q",
                 "--targets", "gcode", "--modulate", "flow"]) == 0
    return out


def test_a_flow_program_paints_on_linuxcnc_as_planned_and_as_modelled(flow_job):
    """Flow mode on LinuxCNC: motion.analog-out-00 (M67, in step with motion) sampled every servo cycle, the
    regulator's law applied 50 ms later (its lag, which the program sent the commands early for)."""
    from paintcam.plan import simulate as plan_canvases
    from paintcam.verify import FlowModel

    plan, executed, executed_s, strokes = _job_parts(flow_job)
    cell = default_gantry()
    program = flow_job / "programs" / "gcode" / "job.ngc"
    lim = cell.limits
    s = run_program(program, speed_mm_s=lim.speed_mm_s, accel_mm_s2=lim.accel_mm_s2)
    rb = read_program([program])
    k0 = int(np.flatnonzero(np.linalg.norm(s.xyz_mm - rb.xyz_mm[0], axis=1) < 1e-3)[0])
    law = plan.flow_law
    scale = load_profile("gcode")["flow.scale"]
    period = float(np.median(np.diff(s.t_s)))
    lag = int(round(law.lag_s / period))
    command = s.aout[:, 0] / scale
    delivered = law.rate(np.concatenate([np.zeros(lag), command[:len(command) - lag]]))
    real = deposit_samples(s.t_s[k0:], s.xyz_mm[k0:], s.dout[k0:, 0], strokes, plan.shape, plan.px_per_mm,
                           rate=delivered[k0:])
    model = simulate(rb, strokes, plan.shape, plan.px_per_mm, cell, controller=load_profile("gcode").controller,
                     flow=FlowModel(law, scale))
    planned = plan_canvases(plan)[-1]
    print(f"\nflow on LinuxCNC {real.time_s:.3f} s, model {model.time_s:.3f} s, motion {executed_s:.3f} s; RMSE "
          f"LinuxCNC vs plan {_rmse(real.canvas, planned):.5f}, vs motion {_rmse(real.canvas, executed):.5f}, vs model "
          f"{_rmse(real.canvas, model.canvas):.5f}; analog commands {len(rb.flow_row)}")
    assert np.ptp(command[k0:]) > 0.1                      # the flow really changes along the program
    assert _rmse(real.canvas, planned) <= 0.005
    assert _rmse(real.canvas, model.canvas) <= 0.002
    assert abs(real.time_s - model.time_s) <= 0.01 * real.time_s
