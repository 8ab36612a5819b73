"""The ABB RAPID target (postprocessors/abb_rapid) and its reader (paintcam/verify/readers/rapid.py).

Golden files: ``PAINTCAM_UPDATE_GOLDEN=1 python -m pytest tests/test_post_abb_rapid.py`` rewrites them.
Every emitted module must pass rapidchecker (tests/checkers.py).
"""

from __future__ import annotations

import dataclasses
import math
import os
import re
from pathlib import Path

import numpy as np
import pytest
from checkers import run_rapidchecker
from programs import APPROACH, LINK, PAINT, RETRACT, TRAVEL, small_program, ur10_cell

from paintcam.post import orient
from paintcam.post import postprocessor as post
from paintcam.post.program import Program, build_program
from paintcam.verify.readers import ReadError, read_program
from paintcam.verify.readers.rapid import read_rapid

GOLDEN = Path(__file__).resolve().parent / "golden" / "abb_rapid"
UPDATE = os.environ.get("PAINTCAM_UPDATE_GOLDEN", "") not in ("", "0")
RAPID_ID = re.compile(r"[A-Za-z][A-Za-z0-9_]{0,31}")
PROFILE = post.load_profile("abb_rapid")
HALF_UNIT = 0.5 * 10.0 ** -PROFILE["precision.length"] + 1e-9


def _override(tmp: Path, max_lines: int, max_moves: int = 0, name: str = "abb_rapid") -> post.Profile:
    d = tmp / "posts" / name
    d.mkdir(parents=True, exist_ok=True)
    (d / "profile.toml").write_text(f'extends = "abb_rapid"\n\n[limits]\nmax_lines = {max_lines}\n'
                                    f'max_moves = {max_moves}\n')
    return post.load_profile(name, tmp / "posts")


def _write(tmp: Path, emitted: post.Emitted, sub: str = "out") -> list[Path]:
    return post.write_programs(tmp / sub, emitted)


def _layer(rows: list[tuple[tuple[float, float, float], float, int, bool]]) -> dict[str, np.ndarray]:
    xyz = np.array([r[0] for r in rows], float)
    t = np.cumsum([r[1] for r in rows])
    return {"xyz_mm": xyz, "speed_mm_s": np.zeros(len(rows)), "kind": np.array([r[2] for r in rows], np.int8),
            "spray": np.array([r[3] for r in rows], bool), "t_s": t - t[0]}


def long_program(name: str = "long job", strokes: int = 14, segments: int = 8) -> Program:
    """A raster of ``strokes`` strokes of ``segments`` 5 mm segments at changing speeds, spray-off links
    between them, a stationary burst after stroke 5, travel to a second layer of two strokes."""
    z = 40.0
    rows = [((200.0, 300.0, z + 50), 0.0, APPROACH, False), ((200.0, 300.0, z), 0.25, APPROACH, False)]
    for s in range(strokes):
        y = 300.0 + 4.0 * s
        x0, step = (200.0, 5.0) if s % 2 == 0 else (200.0 + 5.0 * segments, -5.0)
        if s:
            rows.append(((x0, y, z), 0.08, LINK, False))
        rows.append(((x0, y, z), 0.0, PAINT, True))
        for j in range(1, segments + 1):
            rows.append(((x0 + step * j, y, z), 0.05 + 0.0125 * ((s + j) % 7), PAINT, True))
        rows.append((rows[-1][0], 0.0, PAINT, False))
        if s == 5:
            rows += [(rows[-1][0], 0.0, PAINT, True), (rows[-1][0], 0.375, PAINT, True), (rows[-1][0], 0.0, PAINT, False)]
    last = rows[-1][0]
    rows.append(((last[0], last[1], z + 50), 0.25, RETRACT, False))
    l2 = [(rows[-1][0], 0.0, TRAVEL, False), ((300.0, 500.0, 80.0), 0.5, TRAVEL, False),
          ((300.0, 500.0, 30.0), 0.25, APPROACH, False), ((300.0, 500.0, 30.0), 0.0, PAINT, True)]
    for j in range(1, 13):
        l2.append(((300.0 + 2.5 * j, 500.0 + (j % 2) * 1.5, 30.0), 0.03 + 0.005 * j, PAINT, True))
    l2 += [(l2[-1][0], 0.0, PAINT, False), ((l2[-1][0][0], 500.0, 80.0), 0.25, RETRACT, False)]
    meta = {"cell": "test-cell", "valve_on_delay_s": 0.0, "valve_off_delay_s": 0.0}
    table = [{"diameter_mm": 20.0, "standoff_mm": z}, {"diameter_mm": 8.0, "standoff_mm": 30.0}]
    return build_program(name, meta, {1: _layer(rows), 2: _layer(l2)}, table)


def expected_rows(program: Program) -> list[tuple]:
    """(kind, op or dwell, position or time, time, spray in force) per row, as a controller runs it."""
    rows, on = [], False
    pt = PROFILE["precision.time"]
    for ins in program.instructions:
        if ins.op in ("MoveL", "MoveJ"):
            rows.append(("move", ins.op, ins.xyz_mm, ins.time_s, on))
        elif ins.op == "Dwell" and round(ins.time_s, pt) > 0:
            rows.append(("dwell", "Dwell", None, ins.time_s, on))
        elif ins.op in ("SprayOn", "SprayOff"):
            on = ins.op == "SprayOn"
    return rows


def assert_round_trip(program: Program, rb) -> None:
    rows = expected_rows(program)
    assert len(rb.xyz_mm) == len(rows)
    assert int(np.count_nonzero(~rb.is_dwell)) == len(program.moves)
    prev = None
    for i, (kind, op, xyz, t, on) in enumerate(rows):
        assert bool(rb.spray[i]) == on, f"row {i}: spray {rb.spray[i]} != {on}"
        if kind == "dwell":
            assert rb.is_dwell[i]
            assert abs(rb.dwell_s[i] - t) <= 0.5 * 10.0 ** -PROFILE["precision.time"] + 1e-12
            continue
        assert not rb.is_dwell[i]
        err = np.abs(rb.xyz_mm[i] - np.array(xyz)).max()
        assert err <= HALF_UNIT, f"row {i}: position off by {err} mm"
        if op == "MoveJ":
            assert math.isnan(rb.speed_mm_s[i])
        elif t > 0:
            rb_t = float(np.linalg.norm(rb.xyz_mm[i] - prev)) / rb.speed_mm_s[i]
            assert abs(rb_t - t) <= max(0.005 * t, 1e-4), f"row {i}: time {rb_t} s != {t} s"
        prev = rb.xyz_mm[i]


def statements(text: str) -> list[str]:
    return [ln.strip() for ln in text.splitlines() if ln.strip() and not ln.strip().startswith("!")]


# -- golden files ---------------------------------------------------------------------------------------------

def _golden(folder: Path, emitted: post.Emitted) -> None:
    if UPDATE:
        folder.mkdir(parents=True, exist_ok=True)
        for old in folder.glob("*.mod"):
            old.unlink()
        for name, text in emitted.files.items():
            (folder / name).write_text(text, encoding="ascii", newline="\n")
    stored = sorted(p.name for p in folder.glob("*.mod"))
    assert stored == sorted(emitted.files), f"golden files {stored} != emitted {sorted(emitted.files)}"
    for name, text in emitted.files.items():
        assert (folder / name).read_text(encoding="ascii") == text, f"{name} differs from {folder / name}"
    run_rapidchecker(folder)


def test_golden_single():
    emitted = post.emit(small_program("demo job"), "abb_rapid", ur10_cell())
    assert list(emitted.files) == ["demo_job.mod"]
    _golden(GOLDEN / "single", emitted)


def test_golden_split(tmp_path):
    emitted = post.render(small_program("demo job"), _override(tmp_path, 50, max_moves=6), ur10_cell())
    assert emitted.parts == 3
    assert all(t.count("\n") <= 50 for t in emitted.files.values())
    _golden(GOLDEN / "split", emitted)


# -- round trip -------------------------------------------------------------------------------------------------

def test_round_trip_small(tmp_path):
    prog = small_program("demo job")
    files = _write(tmp_path, post.emit(prog, "abb_rapid", ur10_cell()))
    rb = read_program([files[0]])           # by the extension, through paintcam.verify.readers
    assert rb.files == (str(files[0]),)
    assert_round_trip(prog, rb)
    assert rb.n_moves == len(prog.moves) - 1
    assert np.count_nonzero(rb.is_dwell) == 1 and rb.dwell_s[rb.is_dwell][0] == 0.25


def test_round_trip_long_single(tmp_path):
    prog = long_program(strokes=30, segments=10)   # rapidchecker takes 50 ms a move: the split test runs it
    assert len(prog.moves) > 300
    emitted = post.emit(prog, "abb_rapid", ur10_cell())
    assert emitted.parts == 1
    assert_round_trip(prog, read_rapid(_write(tmp_path, emitted)))


# -- splitting --------------------------------------------------------------------------------------------------

def test_split_within_limit_reads_back_the_same(tmp_path):
    prog = long_program()
    assert len(prog.moves) > 140
    cell = ur10_cell()
    whole = read_rapid(_write(tmp_path, post.render(prog, PROFILE, cell), "whole"))
    emitted = post.render(prog, _override(tmp_path, 60), cell)
    assert emitted.parts >= 5
    names = list(emitted.files)
    assert names == sorted(names) and names[0] == "long_job.mod"
    for name, text in emitted.files.items():
        assert text.count("\n") <= 60, f"{name}: {text.count(chr(10))} lines"
    # the main module calls every part, in order
    main = statements(emitted.files[names[0]])
    calls = [s[:-1] for s in main if re.fullmatch(r"[A-Za-z]\w*;", s)]
    assert calls == [Path(n).stem + "_run" for n in names[1:]]
    files = _write(tmp_path, emitted, "split")
    run_rapidchecker(tmp_path / "split")
    rb = read_rapid([files[0]])              # the parts are found beside the main module
    assert len(rb.files) == len(names)
    for a, b in ((whole.xyz_mm, rb.xyz_mm), (whole.dwell_s, rb.dwell_s), (whole.spray, rb.spray),
                 (whole.is_dwell, rb.is_dwell)):
        assert np.array_equal(a, b)
    assert np.array_equal(np.isnan(whole.speed_mm_s), np.isnan(rb.speed_mm_s))
    assert np.allclose(whole.speed_mm_s, rb.speed_mm_s, equal_nan=True)
    assert_round_trip(prog, rb)


def test_default_limit_is_5000_lines():
    assert PROFILE["limits.max_lines"] == 5000


# -- the spray's synchronisation -------------------------------------------------------------------------------

def _check_sync(files: dict[str, str]) -> int:
    """No SetDO runs ahead of the robot: each follows a fine point, a WaitTime \\InPos or another SetDO, or
    opens PROC main (the robot stands at the start). Returns the number of MoveLDO / MoveJDO."""
    synced = 0
    for name, text in files.items():
        prev = ""
        for s in statements(text):
            if s.startswith("SetDO"):
                # after a call: the end of PROC main, after the program's last move, which is a fine point
                ok = (prev.startswith(("MoveL ", "MoveJ ")) and ", fine," in prev) or prev.startswith(
                    ("WaitTime", "SetDO", "ConfJ")) or re.fullmatch(r"\w+;", prev)
                assert ok, f"{name}: SetDO after {prev!r}: the controller would switch ahead of the robot"
            if s.startswith(("MoveLDO", "MoveJDO")):
                assert ", fine," not in s
                synced += 1
            if s.startswith("PROC") and not s.startswith("PROC main"):
                prev = "PROC"          # a part's routine continues the path of the part before it
            else:
                prev = s
        assert "\n  ENDPROC" in text
    return synced


def test_spray_switches_synchronised(tmp_path):
    emitted = post.emit(small_program(), "abb_rapid", ur10_cell())
    text = emitted.files["demo_job.mod"]
    assert _check_sync(emitted.files) == 4     # on and off at the ring and at the stroke
    # the burst: an exact stop, then on, dwell, off where the robot stands
    assert re.search(r"fine, toolGun \\WObj:=wobjCanvas;\n +SetDO doSpray, 1;\n +WaitTime \\InPos, 0.25;\n"
                     r" +SetDO doSpray, 0;\n", text)
    split = post.render(long_program(), _override(tmp_path, 60), ur10_cell())
    # layer 1: on at every stroke's start, off at every end but the one before the burst (an exact stop, so
    # the burst's switches are SetDO); layer 2: one stroke
    assert _check_sync(split.files) == 14 + 13 + 2


def test_signal_and_tool_from_options(tmp_path):
    d = tmp_path / "posts" / "abb_rapid"
    d.mkdir(parents=True)
    (d / "profile.toml").write_text('extends = "abb_rapid"\n\n[options]\nsignal = "doGun2"\ntool_mass_kg = 2.25\n'
                                    'tool_cog_mm = [0, 10, 90]\n')
    text = post.render(small_program(), post.load_profile("abb_rapid", tmp_path / "posts"), ur10_cell()).files["demo_job.mod"]
    assert "doSpray" not in text and "SetDO doGun2, 1;" in text and ", doGun2, 0;" in text
    assert "PERS tooldata toolGun := [TRUE,[[0,0,150],[1,0,0,0]],[2.25,[0,10,90],[1,0,0,0],0,0,0]];" in text


# -- identifiers ------------------------------------------------------------------------------------------------

HOSTILE = "1 drop; DROP TABLE\n!PROC"


@pytest.mark.parametrize("job", [HOSTILE, "MoveL", "main", "ENDPROC", "x" * 100,
                                 "Ünïcode — job", "  ", "doSpray"])
def test_identifiers(tmp_path, job):
    reserved = {w.lower() for w in PROFILE["names.reserved"]}
    for emitted in (post.emit(small_program(job), "abb_rapid", ur10_cell(), job_name=job),
                    post.render(small_program(job), _override(tmp_path, 50, max_moves=6), ur10_cell(), job_name=job)):
        folder = tmp_path / f"p{emitted.parts}"
        files = _write(tmp_path, emitted, folder.name)
        if job == HOSTILE and emitted.parts > 1:     # rapidchecker takes a second a module: once is enough
            run_rapidchecker(folder)
        for name, text in emitted.files.items():
            idents = re.findall(r"^(?:MODULE|  PROC) +(\w+)", text, flags=re.MULTILINE)
            assert idents and idents[0] == Path(name).stem
            for ident in idents:
                assert RAPID_ID.fullmatch(ident), ident
                assert ident == "main" or ident.lower() not in reserved, ident
            assert len(idents[0]) <= PROFILE["names.max_length"]
            for line in text.splitlines():       # the user's text only ever inside a comment
                s = line.strip()
                assert line.isascii() and "\r" not in line
                if not s.startswith("!"):
                    assert not any(w in s for w in ("drop;", "DROP TABLE", "!", "\u2014")), s
                    assert not s.startswith("PROC") or re.fullmatch(r"PROC \w+\(\)", s), s
        read_rapid([files[0]])


def test_cell_name_stays_in_its_comment(tmp_path):
    cell = dataclasses.replace(ur10_cell(), name="wall\nPROC evil()\r\nENDPROC")
    text = post.render(small_program(), PROFILE, cell).files["demo_job.mod"]
    assert all(ln.lstrip().startswith("!") for ln in text.splitlines() if "evil" in ln)
    read_rapid(_write(tmp_path, post.render(small_program(), PROFILE, cell)))


# -- orientation and frames -------------------------------------------------------------------------------------

NUM = r"[-+]?[\d.]+(?:[eE][-+]?\d+)?"


def test_tool_orientation_into_the_wall():
    text = post.emit(small_program(), "abb_rapid", ur10_cell()).files["demo_job.mod"]
    quats = re.findall(rf"Move[LJ](?:DO)? \[\[{NUM},{NUM},{NUM}\],\[({NUM}),({NUM}),({NUM}),({NUM})\]", text)
    assert len(quats) == len(small_program().moves)
    for q in quats:
        z_axis = orient.from_quaternion(tuple(float(c) for c in q))[:, 2]
        assert np.allclose(z_axis, (0.0, 0.0, -1.0), atol=1e-6)


def test_canvas_frame_is_the_inverse_of_the_base_pose():
    cell = ur10_cell()
    text = post.emit(small_program(), "abb_rapid", cell).files["demo_job.mod"]
    m = re.search(rf"PERS wobjdata wobjCanvas := \[FALSE,TRUE,\"\",\[\[({NUM}),({NUM}),({NUM})\],"
                  rf"\[({NUM}),({NUM}),({NUM}),({NUM})\]\],\[\[0,0,0\],\[1,0,0,0\]\]\];", text)
    assert m
    t_bc = np.array([float(c) for c in m.groups()[:3]])
    r_bc = orient.from_quaternion(tuple(float(c) for c in m.groups()[3:]))
    r_cb = orient.from_rpy_deg(*cell.base_rpy_deg)       # the base in the canvas frame
    t_cb = np.array(cell.base_xyz_mm, float)
    assert np.allclose(r_bc @ r_cb, np.eye(3), atol=1e-6)
    assert np.allclose(r_bc @ t_cb + t_bc, 0.0, atol=HALF_UNIT)
    tcp = re.search(rf"PERS tooldata toolGun := \[TRUE,\[\[({NUM}),({NUM}),({NUM})\],\[1,0,0,0\]\]", text)
    assert tcp and np.allclose([float(c) for c in tcp.groups()], cell.tcp_mm)


# -- the reader refuses what it does not know -------------------------------------------------------------------

@pytest.mark.parametrize("change, message", [
    (("    WaitTime \\InPos, 0.25;", "    WaitTime 0.25;"), "demo_job.mod:{n}: not RAPID that paintcam emits"),
    (("    SetDO doSpray, 1;", "    SetDO doOther, 1;"), "a second output doOther"),
    (("fine, toolGun \\WObj:=wobjCanvas;", "fine, toolX \\WObj:=wobjCanvas;"), "toolX is not declared"),
    (("  PROC main()", "  PROC start()"), "no PROC main"),
    (("ENDMODULE", "ENDMODULE\nMODULE again"), "text after ENDMODULE"),
    (("    ConfJ \\Off;", "    other_part_run;"), "calls other_part_run, which no module beside it declares"),
])
def test_reader_errors(tmp_path, change, message):
    text = post.emit(small_program(), "abb_rapid", ur10_cell()).files["demo_job.mod"]
    assert change[0] in text
    bad = text.replace(change[0], change[1], 1)
    f = tmp_path / "demo_job.mod"
    f.write_text(bad)
    n = next(i for i, ln in enumerate(bad.splitlines(), 1) if change[1].splitlines()[0] in ln)
    with pytest.raises(ReadError, match=re.escape(message.format(n=n))):
        read_rapid([f])
