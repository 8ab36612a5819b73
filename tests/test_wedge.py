"""The step wedge's programs (paintcam.job.write_wedge_programs): eight spot bursts of the job's finest stroke
at the layout's points, in every shipped language, read back with paintcam's own readers.

One small job (cameraman, 120 mm wide, strokes 27 and 9 mm) planned on a gantry whose travel reaches 200 mm
past the canvas origin (the default gantry's travel starts at the picture's corner (0, 0): it reaches the
wedge, which sits above the picture, but no step below it, which is a failing case below). With rs274 (LinuxCNC's
interpreter, tests/checkers.py) the G-code is interpreted as LinuxCNC does; with LinuxCNC itself
(tests/linuxcnc_sim.py) a short-dwell wedge is run and its valve output sampled.
"""

from __future__ import annotations

import dataclasses
import json
import shutil
from pathlib import Path

import numpy as np
import pytest

from paintcam.base import InputError, data_dir
from paintcam.cli import main
from paintcam.job import SHIPPED_TARGETS, job_layout
from paintcam.job.wedge import write_wedge_programs
from paintcam.post import load_profile
from paintcam.verify import read_program

TRAVEL_CELL = """\
name = "gantry-margin"
kind = "gantry"
description = "a gantry whose travel reaches 200 mm past the canvas origin (the wedge and markers' margin)"

[axes]
travel_mm = [[-200, 2000], [-200, 2000], [0, 400]]
speed_mm_s = [1000, 1000, 500]
accel_mm_s2 = [5000, 5000, 3000]
jerk_mm_s3 = [250000, 250000, 100000]

[safety]
min_standoff_mm = 5
"""
STANDOFF_MM = 20.0   # the 9 mm stroke's (paper-2015)
CLEARANCE_MM = 50.0  # the motion stage's approach and retract


@pytest.fixture(scope="module")
def job(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("wedge")
    cell = root / "gantry-margin.toml"
    cell.write_text(TRAVEL_CELL)
    out = root / "job"
    assert main(["plan", str(data_dir("samples") / "cameraman.png"), "-o", str(out), "--width-mm", "120",
                 "--strokes-mm", "27,9", "--cell", str(cell), "--loop-iterations", "0", "-q"]) == 0
    return out


@pytest.fixture(scope="module")
def wedged(job) -> tuple[dict, bytes]:
    before = (job / "report.json").read_bytes()
    result = write_wedge_programs(job)
    return result, before


def _copy(job: Path, dst: Path, **report_changes) -> Path:
    """The files the wedge reads (report.json, plan.npz, motion.npz) in a job folder of their own."""
    dst.mkdir(parents=True)
    for name in ("plan.npz", "motion.npz"):
        shutil.copy(job / name, dst / name)
    report = json.loads((job / "report.json").read_text())
    for key, value in report_changes.items():
        report[key] = value
    (dst / "report.json").write_text(json.dumps(report))
    return dst


def _main(job: Path, target: str) -> Path:
    folder = job / "wedge" / "programs" / target
    files = sorted(folder.iterdir())
    ext = load_profile(target)["files.main"][0][0]
    return next(f for f in files if f.suffix == ext)


def _tolerances(target: str) -> tuple[float, float]:
    """The output precision of ``target``: (length in mm, time in s), half a unit of the last decimal, and never
    looser than 0.01 mm and 1 ms."""
    p = load_profile(target)
    unit = {"mm": 1.0, "m": 1e3}[p["units.length"]]
    return (min(0.01, 0.5 * 10.0 ** -p["precision.length"] * unit) + 1e-9,
            min(0.001, 0.5 * 10.0 ** -p["precision.time"]) + 1e-9)


@pytest.mark.parametrize("target", SHIPPED_TARGETS)
def test_every_target_sprays_eight_spot_bursts_as_laid_out(job, wedged, target):
    result, _ = wedged
    steps = job_layout(job).wedge
    assert len(steps) == 8
    rb = read_program([_main(job, target)])
    tol_mm, tol_s = _tolerances(target)
    on = np.flatnonzero(rb.is_dwell & rb.spray)
    # eight dwells, each with the spray on, in the layout's order, at its point, for its time
    assert len(on) == 8 and np.count_nonzero(rb.is_dwell) == 8
    for r, s in zip(on, steps):
        assert np.abs(rb.xyz_mm[r] - (s.x_mm, s.y_mm, STANDOFF_MM)).max() <= tol_mm
        assert abs(rb.dwell_s[r] - s.dwell_s) <= tol_s
    # the spray is off during every move, and on nowhere else
    assert not rb.spray[~rb.is_dwell].any()
    assert np.count_nonzero(rb.spray) == 8
    # from and back to the clearance above the first and last step (row 0: where the first move goes), as the
    # job's layers do
    first, last = steps[0], steps[-1]
    assert np.abs(rb.xyz_mm[0] - (first.x_mm, first.y_mm, STANDOFF_MM + CLEARANCE_MM)).max() <= tol_mm
    assert np.abs(rb.xyz_mm[-1] - (last.x_mm, last.y_mm, STANDOFF_MM + CLEARANCE_MM)).max() <= tol_mm
    # every burst stands: the move before it ends in an exact stop
    assert (rb.blend_mm[on - 1] == 0.0).all()
    # and the function's own read-back says the same
    checks = result["targets"][target]["checks"]
    assert checks["passed"] and checks["problems"] == []
    assert checks["spray_dwells"] == 8 and checks["spray_on_moves"] == 0
    assert checks["max_time_error_s"] <= tol_s and checks["max_position_error_mm"] <= tol_mm
    assert [b["expected_dwell_s"] for b in checks["bursts"]] == [s.dwell_s for s in steps]


def test_the_result_lists_the_files_written_atomically_and_report_json_is_left_alone(job, wedged):
    result, before = wedged
    assert result["passed"] and result["folder"] == "wedge/programs" and result["program"] == "job_wedge"
    assert result["stroke"]["diameter_mm"] == pytest.approx(9.0) and result["stroke"]["standoff_mm"] == STANDOFF_MM
    assert [s["dwell_s"] for s in result["steps"]] == [s.dwell_s for s in job_layout(job).wedge]
    assert result["spray_time_s"] == pytest.approx(sum(s.dwell_s for s in job_layout(job).wedge))
    assert result["cell"]["name"] == "gantry-margin" and not any(result["cell"]["counts"].values())
    # one folder per target, holding exactly the files listed: no temporary, no half-written file left
    root = job / "wedge"
    assert sorted(p.name for p in root.iterdir()) == ["programs"]
    assert sorted(p.name for p in (root / "programs").iterdir()) == sorted(SHIPPED_TARGETS)
    for target, entry in result["targets"].items():
        folder = job / entry["folder"]
        assert sorted(p.name for p in folder.iterdir()) == sorted(entry["files"])
        assert entry["main"] in entry["files"] and entry["parts"] == 1
        # the programmed time: the dwells and the moves between them
        assert entry["time_s"] >= result["spray_time_s"]
    assert not [p for p in job.rglob("*") if p.name.startswith(".")]
    # the job's report is the caller's to extend; the job's own programs are not touched
    assert (job / "report.json").read_bytes() == before
    assert not (job / "programs").exists()


def test_the_gcode_sprays_each_burst_with_immediate_outputs(job, wedged):
    """LinuxCNC's M62/M63 act when the next move starts, so a dwell after M62 would stand with the valve shut
    (DESIGN.md 4); each burst is M64 (at once, after the move has ended), G4, M65."""
    text = _main(job, "gcode").read_text()
    for s in job_layout(job).wedge:
        assert f"M64 P0\nG4 P{round(s.dwell_s, 3):g}\nM65 P0\n" in text
    assert "M62" not in text and "M63" not in text and text.rstrip().endswith("M2\n%")


def _canon_bursts(canon: str) -> list[tuple[tuple[float, float, float], float]]:
    """From rs274's canonical calls: for every dwell with output 0 on (set at once, M64, or by a synchronised
    M62 that a move has since started), the point the machine stands at and the dwell's seconds; asserts the
    output is off during every move."""
    from checkers import canon_moves

    out, on, pending, at = [], False, None, None
    for m in canon_moves(canon):
        if m["kind"] == "output":
            assert m["index"] == 0, m
            if m["sync"]:
                pending = m["on"]
            else:
                on, pending = m["on"], None
        elif m["kind"] in ("feed", "traverse"):
            if pending is not None:
                on, pending = pending, None
            assert not on, f"the spray is on during the move to {m['xyz']}"
            at = m["xyz"]
        elif m["kind"] == "dwell" and on:
            out.append((at, m["seconds"]))
    return out


def test_rs274_interprets_the_gcode_as_eight_bursts(job, wedged):
    from checkers import run_rs274

    bursts = _canon_bursts(run_rs274(_main(job, "gcode")).stdout)
    steps = job_layout(job).wedge
    assert len(bursts) == 8
    for (xyz, seconds), s in zip(bursts, steps):
        assert np.abs(np.array(xyz) - (s.x_mm, s.y_mm, STANDOFF_MM)).max() <= 1e-4   # rs274 prints 4 decimals
        assert abs(seconds - s.dwell_s) <= 0.0005 + 1e-9


def test_rapid_passes_rapidchecker(job, wedged):
    from checkers import run_rapidchecker

    run_rapidchecker(_main(job, "abb_rapid"))


def _with_delays(job: Path, dst: Path, on_s: float, off_s: float) -> Path:
    """A copy of the job whose motion.npz declares these valve delays (all the wedge reads of it is its meta)."""
    out = _copy(job, dst)
    with np.load(job / "motion.npz", allow_pickle=False) as z:
        arrays = {k: z[k] for k in z.files}
    meta = json.loads(str(arrays["meta"]))
    meta.update(valve_on_delay_s=on_s, valve_off_delay_s=off_s)
    arrays["meta"] = np.array(json.dumps(meta))
    np.savez(out / "motion.npz", **arrays)
    return out


def test_valve_delays_are_stood_out_at_each_step(job, tmp_path):
    """The valve opens on_s after its command and shuts off_s after it: the spray-on dwell is dwell + on_s -
    off_s, so that the paint lasts the step's dwell, and the gun stands off_s more before it moves on."""
    on_s, off_s = 0.03, 0.01
    copy = _with_delays(job, tmp_path / "job", on_s, off_s)
    result = write_wedge_programs(copy, ["gcode", "kuka_krl"], name="delays")
    steps = job_layout(copy).wedge
    for target in ("gcode", "kuka_krl"):
        rb = read_program([_main(copy, target)])
        on = np.flatnonzero(rb.is_dwell & rb.spray)
        assert len(on) == 8 and not rb.spray[~rb.is_dwell].any()
        for r, s in zip(on, steps):
            assert abs(rb.dwell_s[r] - (s.dwell_s + on_s - off_s)) <= 0.0005 + 1e-9
            # then a dwell with the spray off for the valve to shut, before the next move
            assert rb.is_dwell[r + 1] and not rb.spray[r + 1] and rb.dwell_s[r + 1] == pytest.approx(off_s)
            assert not rb.is_dwell[r + 2]
        checks = result["targets"][target]["checks"]
        assert checks["passed"] and checks["dwells"] == 16 and checks["max_time_error_s"] <= 0.0005 + 1e-9
        assert all(b["settle_s"] == pytest.approx(off_s) for b in checks["bursts"])


def test_a_step_outside_the_travel_is_one_line_and_nothing_is_written(job, tmp_path):
    # the default gantry's travel starts at the picture's corner: it reaches the wedge above the picture, not
    # a step moved below it
    default = _copy(job, tmp_path / "default", cell={"name": "default-gantry", "kind": "gantry", "source": "default"})
    layout = job_layout(default)
    assert min(st.y_mm for st in layout.wedge) > layout.height_mm
    assert write_wedge_programs(default, ["gcode"])["passed"]
    shutil.rmtree(default / "wedge")
    low = list(layout.wedge)
    low[0] = dataclasses.replace(low[0], y_mm=-20.0)
    with pytest.raises(InputError) as e:
        write_wedge_programs(default, layout=dataclasses.replace(layout, wedge=tuple(low)))
    msg = str(e.value)
    assert "\n" not in msg and "wedge step 1 of 8" in msg and "axis travel" in msg
    assert "y -20.0 < 0 mm" in msg and "nothing was written" in msg
    assert not (default / "wedge").exists()
    # a step beyond the travel's x end, after good programs were written: they stay as they were
    copy = _copy(job, tmp_path / "copy")
    write_wedge_programs(copy, ["gcode", "ur_script"])
    files = {p: p.read_bytes() for p in (copy / "wedge").rglob("*") if p.is_file()}
    layout = job_layout(copy)
    far = list(layout.wedge)
    far[4] = dataclasses.replace(far[4], x_mm=2500.0)
    with pytest.raises(InputError, match=r"^job '.*': wedge step 5 of 8 at \(2500\.0, .*x 2500\.0 > 2000 mm;"):
        write_wedge_programs(copy, ["gcode", "ur_script"], layout=dataclasses.replace(layout, wedge=tuple(far)))
    assert {p: p.read_bytes() for p in (copy / "wedge").rglob("*") if p.is_file()} == files


def test_on_a_robot_the_wedge_is_checked_on_its_kinematics_and_envelope(job, tmp_path):
    """The job's cell is whatever report.json names: here the sample UR10 in front of the wall, whose envelope
    reaches 200 mm below the picture. Its inverse kinematics reaches every step; a step below the envelope is
    one line."""
    ur10 = str(data_dir("samples") / "cells" / "ur10.toml")
    copy = _copy(job, tmp_path / "job", cell={"name": "ur10-wall", "kind": "robot", "source": ur10})
    result = write_wedge_programs(copy, ["abb_rapid", "ur_script"])
    assert result["cell"]["kind"] == "robot" and result["cell"]["checked_points"] == 10
    assert not any(result["cell"]["counts"].values()) and result["passed"]
    for target in ("abb_rapid", "ur_script"):
        rb = read_program([_main(copy, target)])
        on = np.flatnonzero(rb.is_dwell & rb.spray)
        assert len(on) == 8 and not rb.spray[~rb.is_dwell].any()
    layout = job_layout(copy)
    low = list(layout.wedge)
    low[2] = dataclasses.replace(low[2], y_mm=-300.0)
    with pytest.raises(InputError, match=r"wedge step 3 of 8 .* outside cell 'ur10-wall''s work envelope .*"
                                         r"y -300\.0 < -200 mm;"):
        write_wedge_programs(copy, ["abb_rapid"], layout=dataclasses.replace(layout, wedge=tuple(low)))


def test_a_target_that_fails_leaves_every_target_unwritten(job, tmp_path):
    posts = tmp_path / "posts" / "broken"
    posts.mkdir(parents=True)
    (posts / "profile.toml").write_text('extends = "gcode"\n[files]\nmain = [[".ngc", "missing.ngc.j2"]]\n')
    copy = _copy(job, tmp_path / "job")
    with pytest.raises(InputError, match="missing.ngc.j2"):
        write_wedge_programs(copy, ["abb_rapid", "broken"], post_dir=tmp_path / "posts")
    assert not (copy / "wedge").exists()
    with pytest.raises(InputError, match="--target 'nosuch': unknown"):
        write_wedge_programs(copy, ["nosuch"])


def test_linuxcnc_sprays_every_burst_standing_at_its_step(job, tmp_path):
    """LinuxCNC itself (its trajectory planner and task, tests/linuxcnc_sim.py) runs a wedge with short dwells
    (the job's are 0.3-13 s, 30 s in all): the valve output is on eight times, each while the machine stands at
    its step, for about its dwell (task times G4 on the wall clock, the samples count servo cycles)."""
    import linuxcnc_sim

    reason = linuxcnc_sim.available()
    if reason is not None:
        if linuxcnc_sim.required():
            pytest.fail(reason)
        pytest.skip(reason)
    copy = _copy(job, tmp_path / "job")
    layout = job_layout(copy)
    short = tuple(dataclasses.replace(s, dwell_s=0.1 + 0.05 * k) for k, s in enumerate(layout.wedge))
    write_wedge_programs(copy, ["gcode"], layout=dataclasses.replace(layout, wedge=short))
    s = linuxcnc_sim.run_program(_main(copy, "gcode"), speed_mm_s=(1000.0, 1000.0, 500.0),
                                 accel_mm_s2=(5000.0, 5000.0, 3000.0),
                                 travel_mm=((-200.0, 2000.0), (-200.0, 2000.0), (-10.0, 400.0)))
    valve = s.dout[:, 0].astype(np.int8)
    edges = np.flatnonzero(np.diff(np.concatenate([[0], valve, [0]])))
    starts, ends = edges[::2], edges[1::2]
    assert len(starts) == 8
    v = s.speed_mm_s()
    for a, b, step in zip(starts, ends, short):
        # (M64 runs when task reaches it, asynchronously to motion: the switch may fall in the move's last
        # servo cycle, as tests/test_linuxcnc.py's spot burst once showed in CI)
        assert np.abs(s.xyz_mm[a:b] - (step.x_mm, step.y_mm, STANDOFF_MM)).max() < 1e-3
        assert v[a + 2:b].max() < 1e-6
        assert 0.75 * step.dwell_s <= (b - a) * s.servo_period_s <= step.dwell_s + 0.02


def test_paintcam_markers_writes_the_wedge_programs_with_the_markers(job, tmp_path, capsys):
    copy = _copy(job, tmp_path / "job")
    assert main(["markers", str(copy), "-o", str(tmp_path / "sheet"), "-t", "gcode,abb_rapid"]) == 0
    out = capsys.readouterr().out
    assert "wedge: 8 bursts" in out
    report = json.loads((copy / "report.json").read_text())
    assert report["wedge"]["passed"] and sorted(report["wedge"]["targets"]) == ["abb_rapid", "gcode"]
    assert (copy / "wedge" / "programs" / "gcode").is_dir() and (tmp_path / "sheet" / "sheet.png").is_file()
    # a job without motion: the markers, and a warning instead of the wedge
    bare = tmp_path / "bare"
    assert main(["plan", str(data_dir("samples") / "cameraman.png"), "-o", str(bare), "--width-mm", "120",
                 "--strokes-mm", "27,9", "--no-motion", "-q"]) == 0
    capsys.readouterr()
    assert main(["markers", str(bare), "-o", str(tmp_path / "sheet2")]) == 0
    assert "warning: no wedge programs" in capsys.readouterr().err
    assert (tmp_path / "sheet2" / "marker-0.png").is_file() and not (bare / "wedge").exists()
