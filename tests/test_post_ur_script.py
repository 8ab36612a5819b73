"""The ur_script target (URScript, postprocessors/ur_script) and its reader (paintcam/verify/readers/urscript.py):
golden files, read back, splitting into def-parts, identifiers, orientation and frames, reader errors.

Regenerate the golden files with ``PAINTCAM_UPDATE_GOLDEN=1 python -m pytest tests/test_post_ur_script.py``.
"""

from __future__ import annotations

import math
import os
import re
from itertools import pairwise
from pathlib import Path

import numpy as np
import pytest
from programs import _layer, long_program, small_program, ur10_cell

from paintcam.post import orient
from paintcam.post import postprocessor as post
from paintcam.post.program import build_program
from paintcam.verify.readers import ReadError, read_program
from paintcam.verify.readers.urscript import read_urscript

GOLDEN = Path(__file__).parent / "golden" / "ur_script"
UPDATE = os.environ.get("PAINTCAM_UPDATE_GOLDEN") == "1"
IDENT = re.compile(r"[a-z][a-z0-9_]{0,31}")
NUM = r"[-+]?(?:\d+\.?\d*|\.\d+)"
POSE = re.compile(rf"p\[({NUM}), ({NUM}), ({NUM}), ({NUM}), ({NUM}), ({NUM})\]")
MOVE = re.compile(r"^\s*(movep|movel|movej)\(pose_trans\((\w+), (p\[[^\]]*\])\), a=([^,]+), v=([^,]+), r=([^)]+)\)$", re.MULTILINE)


def _golden(folder: str, files: dict[str, str]) -> None:
    where = GOLDEN / folder
    if UPDATE:
        where.mkdir(parents=True, exist_ok=True)
        for old in where.glob("*.script"):
            old.unlink()
        for name, text in files.items():
            (where / name).write_text(text, encoding="ascii")
    stored = sorted(p.name for p in where.glob("*.script"))
    assert stored == sorted(files), f"golden files in {where}: {stored}; run with PAINTCAM_UPDATE_GOLDEN=1"
    for name, text in files.items():
        assert text == (where / name).read_text(encoding="ascii"), f"{folder}/{name} differs from its golden file"


def _profile(tmp: Path, body: str) -> post.Profile:
    (tmp / "ur_script").mkdir(parents=True, exist_ok=True)
    (tmp / "ur_script" / "profile.toml").write_text(f'extends = "ur_script"\n{body}', encoding="ascii")
    return post.load_profile("ur_script", tmp)


def _write(tmp: Path, emitted) -> list[Path]:
    return post.write_programs(tmp / "programs", emitted)


def _expected_rows(prog) -> tuple[list[bool], list[float]]:
    """Per row of the read-back (moves and dwells in order): the spray command in force, the dwell time."""
    spray, dwell, on = [], [], False
    for ins in prog.instructions:
        if ins.op in ("MoveL", "MoveJ"):
            spray.append(on)
            dwell.append(0.0)
        elif ins.op == "Dwell":
            spray.append(on)
            dwell.append(ins.time_s)
        elif ins.op in ("SprayOn", "SprayOff"):
            on = ins.op == "SprayOn"
    return spray, dwell


def _assert_reads_back(rb, prog) -> None:
    """Every move's position within half a micrometre (6 decimals in m), its time within 0.5 % or 1e-4 s,
    joint moves at NaN speed, the dwells, the spray state per row, the number of moves."""
    moves = prog.moves
    assert rb.n_moves == len(moves) - 1
    xyz = rb.xyz_mm[~rb.is_dwell]
    assert len(xyz) == len(moves)
    assert np.abs(xyz - np.array([m.xyz_mm for m in moves])).max() <= 5e-4 + 1e-9
    speed = rb.speed_mm_s[~rb.is_dwell]
    for k in range(1, len(moves)):
        m = moves[k]
        if m.op == "MoveJ":
            assert math.isnan(speed[k]), f"move {k}: a movej has no tool speed"
            continue
        t = float(np.linalg.norm(xyz[k] - xyz[k - 1])) / speed[k]
        assert abs(t - m.time_s) <= max(5e-3 * m.time_s, 1e-4), f"move {k}: {t} s, the program's {m.time_s} s"
    spray, dwell = _expected_rows(prog)
    assert rb.spray.tolist() == spray
    assert np.allclose(rb.dwell_s, dwell, atol=5e-4)
    assert rb.is_dwell.tolist() == [d > 0 for d in dwell]


# -- 1. golden files -------------------------------------------------------------------------------------------

def test_golden_single_file():
    e = post.emit(small_program("demo job"), "ur_script", ur10_cell())
    assert list(e.files) == ["demo_job.script"]
    _golden("single", e.files)
    text = e.files["demo_job.script"]
    lines = [ln.strip() for ln in text.splitlines() if ln.strip() and not ln.startswith("#")]
    assert lines[0] == "def demo_job():" and lines[-1] == "end"
    # m and m/s: the first ring side is 10 mm at 100 mm/s; a = the UR10 cell's 2500 mm/s^2; r = 1 mm
    assert "movep(pose_trans(canvas, p[0.11, 0.2, 0.065, 3.141593, 0, 0]), a=2.5, v=0.1, r=0.001)" in text
    assert "set_tcp(p[0, 0, 0.15, 0, 0, 0])" in text
    assert "sleep(0.25)" in text and "set_standard_digital_out(0, True)" in text


def test_golden_split(tmp_path):
    """The small program (46 lines in one file) in parts of at most 6 moves."""
    prof = _profile(tmp_path, "[limits]\nmax_moves = 6\n")
    e = post.render(small_program("demo job"), prof, ur10_cell())
    assert list(e.files) == ["demo_job.script", "demo_job_001.script", "demo_job_002.script", "demo_job_003.script"]
    _golden("split", e.files)
    assert all(len(MOVE.findall(t)) <= 6 for t in e.files.values())


# -- 2. read back --------------------------------------------------------------------------------------------

def test_read_back_matches_the_program(tmp_path):
    prog = small_program("demo job")
    files = _write(tmp_path, post.emit(prog, "ur_script", ur10_cell()))
    rb = read_program([files[0]])          # the language from the .script extension
    _assert_reads_back(rb, prog)
    assert rb.files == (str(files[0]),)


def test_read_back_with_movel(tmp_path):
    prof = _profile(tmp_path / "post", '[options]\nlinear_move = "movel"\n')
    prog = small_program("demo job")
    e = post.render(prog, prof, ur10_cell())
    text = e.files["demo_job.script"]
    assert "movel(" in text and "movep(" not in text
    _assert_reads_back(read_urscript(_write(tmp_path, e)), prog)


def test_slow_moves_keep_their_time(tmp_path):
    """A 1 mm move at 0.5 mm/s and a 2 mm move at the profile's slowest 0.1 mm/s: m/s with 7 decimals."""
    rows = [((10.0, 10.0, 70.0), 0.0, 2, False), ((10.0, 10.0, 20.0), 0.25, 2, False),
            ((10.0, 10.0, 20.0), 0.0, 0, True), ((11.0, 10.0, 20.0), 2.0, 0, True),
            ((11.0, 12.0, 20.0), 20.0, 0, True), ((11.0, 12.0, 20.0), 0.0, 0, False), ((11.0, 12.0, 70.0), 0.25, 3, False)]
    meta = {"cell": "test", "valve_on_delay_s": 0.0, "valve_off_delay_s": 0.0}
    prog = build_program("slow", meta, {1: _layer(rows)}, [{"diameter_mm": 9.0, "standoff_mm": 20.0}])
    e = post.emit(prog, "ur_script", ur10_cell())
    assert "v=0.0005," in e.files["slow.script"] and "v=0.0001," in e.files["slow.script"]
    _assert_reads_back(read_urscript(_write(tmp_path, e)), prog)


def test_travel_never_blends_with_a_process_move():
    """The manual documents blends between movej and movel only: movej ends in an exact stop, and so does
    the move before it."""
    text = post.emit(long_program(60), "ur_script", ur10_cell()).files["long_job.script"]
    text += post.emit(small_program("demo job"), "ur_script", ur10_cell()).files["demo_job.script"]
    moves = MOVE.findall(text)
    assert any(m[0] == "movej" for m in moves[1:])
    for prev, m in pairwise(moves):
        if m[0] == "movej":
            assert m[5] == "0" and (prev[5] == "0" or prev[0] == "movej")


# -- 3. splitting --------------------------------------------------------------------------------------------

def test_split_files_within_the_limit_read_back_the_same(tmp_path):
    prog = long_program(300)
    cell = ur10_cell()
    prof = _profile(tmp_path / "post", "[limits]\nmax_lines = 60\n")
    e = post.render(prog, prof, cell)
    names = list(e.files)
    assert e.parts >= 5 and len(names) == e.parts + 1
    assert names == sorted(names) and names[0] == "long_job.script"
    assert all(re.fullmatch(r"long_job_\d{3}\.script", n) for n in names[1:])
    for name, text in e.files.items():
        assert text.count("\n") <= 60, f"{name}: {text.count(chr(10))} lines"
    main = e.files["long_job.script"]
    calls = re.findall(r"^  (\w+)\(\)$", main, re.MULTILINE)
    assert calls == [n[: -len(".script")] for n in names[1:]]
    for n in names[1:]:
        part = e.files[n]
        body = [ln for ln in part.splitlines() if ln.strip() and not ln.startswith("#")]
        assert body[0] == f"def {n[: -len('.script')]}():" and body[-1] == "end"
        assert "global" not in part and "set_tcp" not in part
    split = read_urscript(_write(tmp_path / "split", e))
    whole = read_urscript(_write(tmp_path / "whole", post.emit(prog, "ur_script", cell)))
    assert len(split.files) == len(names)
    for a, b in ((split.xyz_mm, whole.xyz_mm), (split.speed_mm_s, whole.speed_mm_s), (split.dwell_s, whole.dwell_s)):
        assert np.array_equal(a, b, equal_nan=True)
    assert np.array_equal(split.spray, whole.spray) and np.array_equal(split.is_dwell, whole.is_dwell)
    _assert_reads_back(split, prog)


def test_default_limit_keeps_a_long_program_in_one_file():
    e = post.emit(long_program(300), "ur_script", ur10_cell())
    assert list(e.files) == ["long_job.script"]
    assert post.load_profile("ur_script")["limits.max_lines"] == 10000


# -- 4. identifiers ------------------------------------------------------------------------------------------

@pytest.mark.parametrize("job, expect", [
    ("1 drop; DROP TABLE\n!PROC", None),
    ("end", "end_job"),
    ("movel", "movel_job"),
    ("canvas", "canvas_job"),
    ("True", "true_job"),
    ("x" * 100, None),
])
def test_hostile_job_names_give_valid_identifiers(tmp_path, job, expect):
    e = post.emit(small_program(job), "ur_script", ur10_cell())
    (name,) = e.files
    ident = name[: -len(".script")]
    assert IDENT.fullmatch(ident), ident
    assert len(ident) <= 32 - len("_001")          # room for a part's suffix
    if expect is not None:
        assert ident == expect
    text = e.files[name]
    assert f"def {ident}():" in text
    code = [ln.strip() for ln in text.splitlines() if ln.strip() and not ln.lstrip().startswith("#")]
    assert not any(ln.startswith("!PROC") or "DROP" in ln or ";" in ln for ln in code)
    assert set(re.findall(r'textmsg\("paintcam (\w+):', text)) == {ident}
    # the job's own text only in comments, sanitised: no quote, no line break
    (said,) = [ln for ln in text.splitlines() if ln.startswith("  # paintcam job ")]
    assert re.fullmatch(r"  # [A-Za-z0-9 _.,:;/+=#%@()-]*", said), said
    rb = read_urscript(_write(tmp_path, e))       # every statement is one the reader knows
    assert rb.n_moves == len(small_program(job).moves) - 1


def test_hostile_name_split_parts_are_valid(tmp_path):
    prof = _profile(tmp_path / "post", "[limits]\nmax_moves = 6\n")
    e = post.render(small_program("x" * 100), prof, ur10_cell())
    assert e.parts == 3
    for name in e.files:
        assert IDENT.fullmatch(name[: -len(".script")]), name
    read_urscript(_write(tmp_path, e))


# -- 5. orientation and frames -----------------------------------------------------------------------------

def _pose(text: str) -> tuple[np.ndarray, np.ndarray]:
    vals = [float(v) for v in POSE.search(text).groups()]
    return np.array(vals[:3]), orient.from_rotvec(vals[3:])


def test_tool_axis_into_the_wall():
    text = post.emit(small_program("demo job"), "ur_script", ur10_cell()).files["demo_job.script"]
    moves = MOVE.findall(text)
    assert len(moves) == len(small_program().moves)
    for m in moves:
        _, r = _pose(m[2])
        assert np.abs(r[:, 2] - [0.0, 0.0, -1.0]).max() <= 1e-6


def test_canvas_frame_is_the_inverse_of_the_base_pose():
    cell = ur10_cell()
    text = post.emit(small_program("demo job"), "ur_script", cell).files["demo_job.script"]
    (line,) = [ln for ln in text.splitlines() if ln.strip().startswith("global canvas")]
    t_bc, r_bc = _pose(line)
    r_cb = orient.from_rpy_deg(*cell.base_rpy_deg)
    t_cb = np.asarray(cell.base_xyz_mm) / 1000.0
    assert np.abs(r_bc - r_cb.T).max() <= 1e-6
    assert np.abs(t_bc - (-r_cb.T @ t_cb)).max() <= 5e-7
    # a target maps to the base as the robot would compute pose_trans(canvas, p[...])
    (tcp,) = [ln for ln in text.splitlines() if ln.strip().startswith("set_tcp")]
    t_tcp, r_tcp = _pose(tcp)
    assert np.allclose(t_tcp, np.asarray(cell.tcp_mm) / 1000.0) and np.allclose(r_tcp, np.eye(3))


# -- the reader's refusals ----------------------------------------------------------------------------------

GOOD = """def job():
  global canvas = p[0, 0, 0, 0, 0, 0]
  movej(pose_trans(canvas, p[0.1, 0.2, 0.1, 3.141593, 0, 0]), a=1.4, v=1.05, r=0)
  {line}
end
"""


@pytest.mark.parametrize("line, what", [
    ("movel(p[0.1, 0.2, 0.1, 0, 0, 0], a=1, v=0.1, r=0)", "not URScript paintcam emits"),
    ("movep(pose_trans(wall, p[0.1, 0.2, 0.1, 0, 0, 0]), a=1, v=0.1, r=0)", "which no 'global wall"),
    ("movep(pose_trans(canvas, p[0.1, 0.2, 0.1, 0, 0, 0]), a=1, v=0, r=0)", "at speed"),
    ("set_standard_digital_out(1, True)\n  set_standard_digital_out(2, False)", "a second output"),
    ("job_001()", "job_001.script is not beside it"),
    ("job()", "calls itself"),
    ("sleep(0)", "a sleep of no time"),
    ("while True:", "not URScript paintcam emits"),
])
def test_reader_refuses_what_it_does_not_know(tmp_path, line, what):
    f = tmp_path / "job.script"
    f.write_text(GOOD.format(line=line), encoding="ascii")
    with pytest.raises(ReadError, match=re.escape(what)) as exc:
        read_urscript([f])
    assert re.search(r"job\.script:\d+:", str(exc.value))


@pytest.mark.parametrize("text, what", [
    ("  movej(pose_trans(canvas, p[0, 0, 0, 0, 0, 0]), a=1, v=1, r=0)\n", "expected 'def NAME():'"),
    ("def job():\n  textmsg(\"x\")\n", "has no 'end'"),
    ("def job():\nend\nend\n", "after the program's end"),
    ("# only a comment\n", "holds no 'def NAME():'"),
])
def test_reader_refuses_broken_files(tmp_path, text, what):
    f = tmp_path / "job.script"
    f.write_text(text, encoding="ascii")
    with pytest.raises(ReadError, match=re.escape(what)):
        read_urscript([f])


def test_reader_refuses_a_part_that_defines_another_name(tmp_path):
    (tmp_path / "job.script").write_text(GOOD.format(line="job_001()"), encoding="ascii")
    (tmp_path / "job_001.script").write_text("def other():\nend\n", encoding="ascii")
    with pytest.raises(ReadError, match=r"job_001\.script:1: defines other\(\)"):
        read_urscript([tmp_path / "job.script"])
