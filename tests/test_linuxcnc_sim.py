"""The LinuxCNC harness (tests/linuxcnc_sim.py) itself: hand-written programs of about a second of machine time
each, run through LinuxCNC's real trajectory planner on the simulated gantry (1000 mm/s, 5000 mm/s^2 per axis).
What they pin down about LinuxCNC 2.9 (Debian's linuxcnc-uspace) is what paintcam's G-code post relies on:

  - under G64 the planner gives a blendable segment half the acceleration (a trapezoid at a/2); under G61 the full a;
  - M62/M63 (digital out, synchronised with motion) switch where the next motion segment starts, without a stop;
    M3/M5 stop the machine at the switch;
  - a queued M62/M63 does not act during a G4 dwell (only when the next motion starts); M64/M65 act at once;
  - M67 (analog out, synchronised) takes its value at the start of the next move;
  - o<name> call finds subroutine files beside the main program; a G-code error raises RuntimeError.

Each run costs ~3 s of wall time (LinuxCNC's start-up and shut-down).
"""

from __future__ import annotations

from pathlib import Path

import linuxcnc_sim
import numpy as np
import pytest

_reason = linuxcnc_sim.available()
if _reason is not None and linuxcnc_sim.required():
    raise RuntimeError(f"PAINTCAM_REQUIRE_LINUXCNC is set, but {_reason}")
pytestmark = pytest.mark.skipif(_reason is not None, reason=_reason or "")

A = 5000.0  # mm/s^2, the harness's default per-axis acceleration
V = 100.0  # mm/s: F6000
HEAD = "G21 G90 G64 P0.1\n"


def run(tmp_path: Path, text: str, name: str = "prog.ngc", **kw) -> linuxcnc_sim.Samples:
    p = tmp_path / name
    p.write_text(text)
    return linuxcnc_sim.run_program(p, **kw)


def edges(x: np.ndarray) -> np.ndarray:
    """Rows whose value differs from the previous row's."""
    return np.flatnonzero(x[1:] != x[:-1]) + 1


def first_row_of_line(s: linuxcnc_sim.Samples, line: int) -> int:
    rows = np.flatnonzero(s.line == line)
    assert len(rows), f"line {line} never executed; lines seen {np.unique(s.line)}"
    return int(rows[0])


@pytest.mark.parametrize("mode, accel", [("G64 P0.1", A / 2), ("G61", A)], ids=["G64-half-accel", "G61-full-accel"])
def test_single_move_time_is_a_trapezoid(tmp_path, mode, accel):
    # 100 mm at 100 mm/s: L/v + v/a. Under G64 LinuxCNC's planner keeps half of the acceleration for a parabolic
    # blend with the next segment (even when there is none): 1.04 s; under G61 (exact stop) the full one: 1.02 s.
    s = run(tmp_path, f"G21 G90 {mode}\nG1 X100 F6000\nM2\n")
    expected = 100.0 / V + V / accel
    assert s.duration_s == pytest.approx(expected, rel=0.01)
    assert np.abs(s.xyz_mm[-1] - [100.0, 0.0, 0.0]).max() < 1e-3
    acc = np.diff(s.speed_mm_s()) / s.servo_period_s
    assert acc.max() == pytest.approx(accel, rel=0.01)
    assert s.speed_mm_s().max() == pytest.approx(V, rel=1e-3)


PROGRAM_SWITCH = HEAD + "G1 X50 F6000\n{on}\nG1 X100\n{off}\nG1 X150\nM2\n"
#                 line 1  line 2          3     4          5     6


def test_m62_switches_where_the_next_segment_starts_without_stopping(tmp_path):
    s = run(tmp_path, PROGRAM_SWITCH.format(on="M62 P0", off="M63 P0"))
    v = s.speed_mm_s()
    e = edges(s.dout[:, 0])
    assert len(e) == 2 and s.dout[e[0], 0] and not s.dout[e[1], 0]
    for row, line, x in zip(e, (4, 6), (50.0, 100.0)):
        # The output switches within a cycle or two of the segment's start (when the planner's blend into it
        # begins, one cycle before motion.program-line shows it), 0.1 mm per cycle at 100 mm/s.
        assert abs(row - first_row_of_line(s, line)) <= 2
        assert abs(s.xyz_mm[row, 0] - x) < 0.5
        assert s.line[row - 1] == line - 2 and s.line[min(row + 2, len(s) - 1)] == line
        # No stop: the speed across the switch (+-50 ms) stays at the programmed one.
        assert v[row - 50:row + 50].min() > 0.5 * V
    assert np.abs(s.xyz_mm[-1] - [150.0, 0.0, 0.0]).max() < 1e-3
    assert not s.dout[-1, 0]


def test_m3_m5_stop_the_machine_at_the_switch(tmp_path):
    # The same path with the spindle for the valve: task waits for the motion queue to empty at each M3/M5.
    s = run(tmp_path, PROGRAM_SWITCH.format(on="M3 S1000", off="M5"))
    v = s.speed_mm_s()
    for x in (50.0, 100.0):
        near = np.abs(s.xyz_mm[:, 0] - x) < 1.0
        assert v[near].min() < 0.01 * V
    # It takes longer than the M62 program (two stops and starts at a/2).
    assert s.duration_s > 1.5 + 2 * V / (A / 2)


def test_queued_output_does_not_switch_during_a_dwell(tmp_path):
    # M62 ... G4 ... M63: both wait for the next motion, so the output never comes on (M63 overrides M62 before
    # the move starts). M62 ... G4 ... G1 ... M63 ... G4 ... G1: on from the start of the first move after the
    # dwell, and still on through the second dwell, off when the last move starts.
    s = run(tmp_path, HEAD + "G1 X10 F6000\nM62 P0\nG4 P0.5\nM63 P0\nG1 X20\nM2\n")
    assert not s.dout[:, 0].any()
    s = run(tmp_path, HEAD + "G1 X10 F6000\nM62 P0\nG4 P0.5\nG1 X20\nM63 P0\nG4 P0.5\nG1 X30\nM2\n",
            name="second.ngc")
    on, off = edges(s.dout[:, 0])
    assert abs(on - first_row_of_line(s, 5)) <= 2 and abs(s.xyz_mm[on, 0] - 10.0) < 1e-6
    assert abs(off - first_row_of_line(s, 8)) <= 2 and abs(s.xyz_mm[off, 0] - 20.0) < 1e-6
    # Through the second dwell (at rest at X20, program-line 0, up to the cycle it switches off) it stays on.
    at_rest = (np.abs(s.xyz_mm[:off, 0] - 20.0) < 1e-9) & (s.line[:off] == 0)
    assert at_rest.sum() > 400 and s.dout[:off][at_rest, 0].all()


def test_immediate_output_switches_during_a_dwell(tmp_path):
    s = run(tmp_path, HEAD + "G1 X10 F6000\nM64 P0\nG4 P0.5\nM65 P0\nG1 X20\nM2\n")
    on, off = edges(s.dout[:, 0])
    # On once the first move has ended, off before the second starts: during the dwell, at rest at X10. Task
    # issues M64 when motion reports the queue done, asynchronously to the servo thread: the switch can fall in
    # the last servo cycle of the deceleration (seen in CI: 0.21 um short of X10; at a/2 the last cycle covers
    # at most a/2 * T^2 = 2.5 um), so allow 5 um, at a speed that is already nearly zero.
    v = s.speed_mm_s()
    for row in (on, off):
        assert s.xyz_mm[row, 0] == pytest.approx(10.0, abs=5e-3)
        assert v[row] < 0.05 * V
    assert s.xyz_mm[off, 0] == pytest.approx(10.0, abs=1e-9)
    assert 0.45 < (off - on) * s.servo_period_s < 0.6  # the dwell (timed by task on the wall clock)
    assert off < first_row_of_line(s, 6)


def test_m67_analog_output_takes_its_value_at_the_start_of_the_move(tmp_path):
    s = run(tmp_path, HEAD + "G1 X10 F6000\nM67 E0 Q0.5\nG1 X20\nM2\n")
    start = first_row_of_line(s, 4)
    (row,) = edges(s.aout[:, 0])
    assert abs(row - start) <= 2 and abs(s.xyz_mm[row, 0] - 10.0) < 0.5
    assert s.aout[:row, 0] == pytest.approx(0.0) and s.aout[row:, 0] == pytest.approx(0.5)
    assert (s.aout[:, 1] == 0).all()


def test_subroutine_files_beside_the_main_program(tmp_path):
    # As paintcam's split programs: the main calls o<part> subroutines, one file per part, beside it.
    (tmp_path / "part_a.ngc").write_text("o<part_a> sub\nG1 X20 Y10 F6000\no<part_a> endsub\nM2\n")
    (tmp_path / "part_b.ngc").write_text("o<part_b> sub\nG1 X30 Y0 Z5\no<part_b> endsub\nM2\n")
    s = run(tmp_path, "%\nG21 G90 G64 P0.1\no<part_a> call\no<part_b> call\nM2\n%\n", name="main.ngc")
    assert np.abs(s.xyz_mm[-1] - [30.0, 0.0, 5.0]).max() < 1e-3
    assert s.xyz_mm[:, 1].max() == pytest.approx(10.0, abs=0.2)


def test_gcode_error_raises(tmp_path):
    with pytest.raises(RuntimeError, match="failed: .*real value"):
        run(tmp_path, HEAD + "G1 X10 F6000\nG1 Q\nM2\n")
