"""The post-processor framework on the G-code target: golden files, read back, splitting, identifiers,
pre-flight refusals, profile and template errors, atomic writes."""

from __future__ import annotations

import dataclasses
import os
import re
import threading
from pathlib import Path

import numpy as np
import pytest
from programs import check_golden, gantry_cell, long_program, small_program

from paintcam.base.errors import InputError
from paintcam.post import postprocessor as post
from paintcam.post.program import build_program
from paintcam.verify.readers import read_program

GOLDEN = Path(__file__).parent / "golden" / "gcode"


def _golden(name: str, text: str) -> None:
    check_golden(GOLDEN / name, text)


def _write(tmp: Path, emitted) -> Path:
    return post.write_programs(tmp / "programs", emitted)[0]


def test_golden_gcode(tmp_path):
    e = post.emit(small_program("demo job"), "gcode", gantry_cell())
    assert list(e.files) == ["demo_job.ngc"]
    _golden("demo_job.ngc", e.files["demo_job.ngc"])
    text = e.files["demo_job.ngc"]
    # the dialect of DESIGN.md section 4
    assert text.splitlines()[3].startswith("G21 G90")
    assert "M62 P0" in text and "M63 P0" in text and "G4 P0.25" in text and text.rstrip().endswith("M2\n%")
    assert "M3" not in text.split() and "M5" not in text.split()
    # F in mm/min: the first ring side is 100 mm/s
    assert "G1 X110 Y200 Z65 F6000" in text


def test_read_back_matches_the_program(tmp_path):
    prog = small_program("demo job")
    main = _write(tmp_path, post.emit(prog, "gcode", gantry_cell()))
    rb = read_program([main])
    moves = prog.moves
    assert rb.n_moves == len(moves) - 1
    xyz = rb.xyz_mm[~rb.is_dwell]
    assert np.abs(xyz - np.array([m.xyz_mm for m in moves])).max() <= 5e-4
    speeds = rb.speed_mm_s[~rb.is_dwell][1:]
    for m, v in zip(moves[1:], speeds):
        if m.op == "MoveL":
            assert abs(v - m.speed_mm_s) <= 1e-3 * m.speed_mm_s
        else:
            assert np.isnan(v)  # G0: at the machine's speed
    assert rb.dwell_s[rb.is_dwell].tolist() == [0.25]
    # sprayed: the ring's 4 sides, the burst and the 3 strokes of layer 2
    assert int(rb.spray[~rb.is_dwell].sum()) == 7 and bool(rb.spray[rb.is_dwell][0])


def test_split_into_subroutine_files(tmp_path):
    prog = long_program()
    (tmp_path / "user" / "gcode").mkdir(parents=True)
    (tmp_path / "user" / "gcode" / "profile.toml").write_text('extends = "gcode"\n[limits]\nmax_lines = 60\n')
    profile = post.load_profile("gcode", tmp_path / "user")
    assert profile["limits.max_lines"] == 60 and profile["units.speed"] == "mm/min"
    split = post.render(prog, profile, gantry_cell())
    names = list(split.files)
    assert split.parts >= 6 and names[0] == "long_job.ngc" and names == sorted(names)
    for name, text in split.files.items():
        assert text.count("\n") <= 60, name
    main = split.files["long_job.ngc"]
    assert [f"o<{n[:-4]}> call" in main for n in names[1:]] == [True] * (len(names) - 1)
    folder = post.write_programs(tmp_path / "split", split)
    whole = post.write_programs(tmp_path / "whole", post.render(prog, post.load_profile("gcode"), gantry_cell()))
    a, b = read_program([folder[0]]), read_program([whole[0]])
    assert len(a.files) == split.parts + 1
    for f in ("xyz_mm", "speed_mm_s", "dwell_s", "spray", "is_dwell"):
        np.testing.assert_array_equal(getattr(a, f), getattr(b, f))


@pytest.mark.parametrize("name", ["1 drop; DROP TABLE\n!PROC (x)", "while", "M2", "x" * 100, "", "É~©"])
def test_identifiers_from_hostile_job_names(name):
    e = post.emit(small_program(name), "gcode", gantry_cell(), job_name=name)
    (fname,) = e.files
    ident = fname[:-4]
    assert re.fullmatch(r"[a-z][a-z0-9_]{0,39}", ident), ident
    assert ident not in {"while", "call", "sub"}
    text = e.files[fname]
    # every line is G-code or a comment without nested parentheses
    for line in text.splitlines():
        assert re.fullmatch(r"%|\([^()]*\)|[A-Z0-9 .\-<>a-z_]+", line), line
    read_program_lines = [ln for ln in text.splitlines() if ln.startswith("(")]
    assert all("\n" not in ln for ln in read_program_lines)


def _faster(prog, factor: float):
    ins = [dataclasses.replace(i, speed_mm_s=i.speed_mm_s * factor) if i.op == "MoveL" and i.kind == "link" else i
           for i in prog.instructions]
    return dataclasses.replace(prog, instructions=tuple(ins))


def test_preflight_refuses_speed_position_and_standoff(tmp_path):
    cell = gantry_cell()   # 1000 mm/s per axis, travel 0..2000 mm, minimum standoff 5 mm
    prog = small_program()
    assert post.preflight(prog, cell) == []
    fast = _faster(prog, 1000.0 / 240.0 * 1.01)   # the 240 mm/s link at 1010 mm/s along x
    findings = post.preflight(fast, cell)
    assert [f.kind for f in findings] == ["speed"]
    assert findings[0].xyz_mm == (130.0, 200.0, 65.0)
    assert post.preflight(_faster(prog, 1000.0 / 240.0 * 0.999), cell) == []
    moved = dataclasses.replace(prog, instructions=tuple(
        dataclasses.replace(i, xyz_mm=(i.xyz_mm[0] + 1900.0, i.xyz_mm[1], i.xyz_mm[2])) if i.op == "MoveL" else i
        for i in prog.instructions))
    assert {f.kind for f in post.preflight(moved, cell)} == {"position"}
    low = dataclasses.replace(prog, instructions=tuple(
        dataclasses.replace(i, xyz_mm=(i.xyz_mm[0], i.xyz_mm[1], 4.0)) if i.op == "MoveL" and i.kind == "paint" else i
        for i in prog.instructions))
    assert {f.kind for f in post.preflight(low, cell)} == {"standoff"}
    with pytest.raises(InputError, match=r"pre-flight check failed: speed at move \d+ \(130.0, 200.0, 65.0\)"):
        post.emit(fast, "gcode", cell)


def _user_target(tmp: Path, profile: str, template: str | None = None, name: str = "mine") -> Path:
    d = tmp / "user" / name
    d.mkdir(parents=True, exist_ok=True)
    (d / "profile.toml").write_text(profile)
    if template is not None:
        (d / "program.j2").write_text(template)
    return tmp / "user"


BASE = '[target]\nlanguage = "gcode"\n[files]\nmain = [[".ngc", "program.j2"]]\n'


def test_a_user_target_without_python(tmp_path):
    user = _user_target(tmp_path, BASE + '[options]\nword = "PAINT"\n',
                        "{% for m in body %}{% if m.op == 'MoveL' %}{{ opt.word }} {{ m.x }} {{ m.y }}\n{% endif %}"
                        "{% endfor %}")
    assert "mine" in post.known_targets(user)
    e = post.render(small_program(), post.load_profile("mine", user), gantry_cell())
    assert e.files["demo_job.ngc"].splitlines()[:2] == ["PAINT 100.000 200.000", "PAINT 110.000 200.000"]


@pytest.mark.parametrize("profile, template, message", [
    (BASE + "[limits]\nmax_line = 10\n", None, r"unknown key 'limits.max_line'; valid keys of \[limits\]: blend_fraction"),
    (BASE + "[limit]\n", None, r"unknown section \[limit\]"),
    (BASE + '[limits]\nmax_lines = "many"\n', None, r"'limits.max_lines' must be int, not str 'many'"),
    (BASE + '[units]\nspeed = "in/min"\n', None, r"'units.speed' must be mm/s, mm/min or m/s"),
    (BASE + "[limits\n", None, r"not valid TOML"),
    (BASE, "{{ m.speed }}", r"program.j2: 'm' is undefined \(the template uses a variable that is not defined\)"),
    (BASE, "{% for m in body %}{{ m.x }\n", r"program.j2: line 1: unexpected '}'"),
    (BASE, "{{ opt.nozzle }}", r"program.j2: 'dict object' has no attribute 'nozzle'"),
    ('[target]\nlanguage = "gcode"\n[files]\nmain = [[".ngc", "nothere.j2"]]\n', None, r"template 'nothere.j2'"),
])
def test_profile_and_template_errors_name_themselves(tmp_path, profile, template, message):
    user = _user_target(tmp_path, profile, template if template is not None else "x\n")
    with pytest.raises(InputError, match=message):
        post.render(small_program(), post.load_profile("mine", user), gantry_cell())


def test_an_override_keeps_the_option_types(tmp_path):
    user = _user_target(tmp_path, 'extends = "gcode"\n[options]\nspray_on = 3\n', name="gcode")
    with pytest.raises(InputError, match=r"'options.spray_on' must be str"):
        post.load_profile("gcode", user)


def test_unknown_target_lists_the_known_ones():
    with pytest.raises(InputError, match=r"unknown target 'fanuc'; known: .*gcode"):
        post.load_profile("fanuc")
    with pytest.raises(InputError, match=r"a target is a folder name"):
        post.load_profile("../etc")


def test_no_program_file_is_ever_half_written(tmp_path, monkeypatch):
    folder = tmp_path / "programs" / "gcode"
    old = post.render(long_program(name="old"), post.load_profile("gcode"), gantry_cell())
    post.write_programs(folder, old)
    before = {p.name: p.read_text() for p in folder.iterdir()}
    new = post.render(long_program(600, name="old"), post.load_profile("gcode"), gantry_cell())
    # a failure after the first file's first bytes (a full disk, a kill): the old programs stay whole
    real_fsync = os.fsync
    calls = []

    def failing_fsync(fd):
        calls.append(fd)
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(os, "fsync", failing_fsync)
    with pytest.raises(OSError):
        post.write_programs(folder, new)
    monkeypatch.setattr(os, "fsync", real_fsync)
    assert calls and {p.name: p.read_text() for p in folder.iterdir()} == before
    assert sorted(p.name for p in folder.parent.iterdir()) == ["gcode"]   # no temporary left behind
    # a reader polling while programs are rewritten sees only complete files
    seen, stop = [], threading.Event()

    def poll():
        while not stop.is_set():
            for p in list(folder.glob("*.ngc")) if folder.exists() else []:
                try:
                    seen.append(p.read_text())
                except FileNotFoundError:
                    pass

    reader = threading.Thread(target=poll)
    reader.start()
    try:
        for k in range(6):
            post.write_programs(folder, new if k % 2 == 0 else old)
    finally:
        stop.set()
        reader.join()
    assert seen and all(t.rstrip().endswith("M2\n%") for t in seen)


def _canon_rows(text: str) -> list[tuple]:
    """rs274's canonical calls as rows; the spray is output 0: a motion-synchronised one (M62/M63) takes
    effect when the next move starts, an immediate one (M64/M65) at once, as LinuxCNC runs them."""
    from checkers import canon_moves

    rows, on, pending = [], False, None
    for m in canon_moves(text):
        if m["kind"] == "output":
            assert m["index"] == 0, m
            if m["sync"]:
                pending = m["on"]
                continue
            pending = None
            if m["on"] != on:
                on = m["on"]
                rows.append(("spray_on",) if on else ("spray_off",))
        if m["kind"] in ("feed", "traverse"):
            if pending is not None and pending != on:
                on = pending
                rows.append(("spray_on",) if on else ("spray_off",))
            pending = None
            rows.append((m["kind"], *np.round(m["xyz"], 3), round(m.get("feed", 0.0), 1)))
        elif m["kind"] == "dwell":
            rows.append(("dwell", m["seconds"]))
    return rows


def _our_rows(rb) -> list[tuple]:
    rows, on = [], False
    for i in range(len(rb.xyz_mm)):
        if bool(rb.spray[i]) != on:
            on = bool(rb.spray[i])
            rows.append(("spray_on",) if on else ("spray_off",))
        if rb.is_dwell[i]:
            rows.append(("dwell", float(rb.dwell_s[i])))
        else:
            kind = "traverse" if np.isnan(rb.speed_mm_s[i]) else "feed"
            rows.append((kind, *np.round(rb.xyz_mm[i], 3), 0.0 if kind == "traverse" else round(rb.speed_mm_s[i] * 60, 1)))
    return rows


def test_rs274_accepts_the_program_and_reads_it_as_we_do(tmp_path):
    from checkers import run_rs274

    main = _write(tmp_path, post.emit(small_program("demo job"), "gcode", gantry_cell()))
    out = run_rs274(main)
    ours, theirs = _our_rows(read_program([main])), _canon_rows(out.stdout)
    assert theirs == ours
    assert theirs.count(("spray_on",)) == 3 and ("dwell", 0.25) in theirs
    # the spot burst is sprayed by immediate outputs (a queued one would only switch after the dwell)
    text = main.read_text()
    assert "M64 P0\nG4 P0.25\nM65 P0" in text


def test_rs274_runs_the_split_program_with_its_subroutine_files(tmp_path):
    from checkers import run_rs274

    prog = long_program()
    (tmp_path / "user" / "gcode").mkdir(parents=True)
    (tmp_path / "user" / "gcode" / "profile.toml").write_text('extends = "gcode"\n[limits]\nmax_lines = 60\n')
    files = post.write_programs(tmp_path / "split", post.render(prog, post.load_profile("gcode", tmp_path / "user"),
                                                                gantry_cell()))
    whole = post.write_programs(tmp_path / "whole", post.render(prog, post.load_profile("gcode"), gantry_cell()))
    split_rows = _canon_rows(run_rs274(files[0], subroutine_dir=files[0].parent).stdout)
    assert split_rows == _canon_rows(run_rs274(whole[0]).stdout)
    assert len(split_rows) > 300


@pytest.mark.parametrize("target, comment", [("gcode", "("), ("abb_rapid", "!"), ("kuka_krl", ";"), ("ur_script", "#")])
def test_a_hostile_cell_name_stays_a_comment(target, comment):
    from programs import ur10_cell

    plain = post.emit(small_program(), target, dataclasses.replace(ur10_cell(), name="cell"))
    cell = dataclasses.replace(ur10_cell(), name="evil)\nM30\n\"; MoveL; ENDPROC\r$OUT[1]=TRUE")
    e = post.emit(small_program(), target, cell)
    assert list(e.files) == list(plain.files)
    for name, text in e.files.items():
        # the same lines as with a plain name: the hostile one added none ...
        assert text.count("\n") == plain.files[name].count("\n") and "\r" not in text
        # ... and it sits inside comments only
        for line in text.splitlines():
            if "evil" in line:
                assert line.strip().startswith(comment), line
                assert ")" not in line.strip()[1:-1] if comment == "(" else True


def test_every_blend_is_at_most_40_percent_of_its_segments():
    prog = long_program()
    moves = prog.moves
    xyz = np.array([m.xyz_mm for m in moves])
    seg = np.linalg.norm(np.diff(xyz, axis=0), axis=1)
    blends = np.array([m.blend_mm for m in moves])
    inner = blends[1:-1]
    assert (inner <= 0.4 * np.minimum(seg[:-1], seg[1:]) + 1e-12).all()
    assert inner.max() <= 1.0                  # the profile's blend_mm
    assert np.isclose(inner, 0.8).sum() > 200  # 2 mm segments: 40 % is 0.8 mm, under the profile's 1 mm
    assert blends[-1] == 0.0
    # an exact stop before the burst
    ops = [i.op for i in prog.instructions]
    k = ops.index("Dwell")
    before = [i for i in prog.instructions[:k] if i.op in ("MoveL", "MoveJ")][-1]
    assert before.blend_mm == 0.0


def test_straight_moves_at_nearly_one_speed_merge_into_one():
    from programs import synthetic_motion

    from paintcam.post.program import ProgramSettings

    meta, layers, table = synthetic_motion()
    whole = build_program("m", meta, layers, table, ProgramSettings(merge_speed_tolerance=0.0))
    merged = build_program("m", meta, layers, table, ProgramSettings(merge_speed_tolerance=0.01))
    # layer 2's three collinear 2 mm strokes at 40 mm/s become one 6 mm move; the ring's sides (other
    # speeds, corners) and the spray switches stay as they are
    assert len(merged.moves) == len(whole.moves) - 2
    assert [i.op for i in merged.instructions].count("SprayOn") == [i.op for i in whole.instructions].count("SprayOn")
    stroke = [m for m in merged.moves if m.kind == "paint" and m.xyz_mm[2] == 20.0]
    assert len(stroke) == 1 and stroke[0].xyz_mm == (146.0, 220.0, 20.0)
    assert stroke[0].speed_mm_s == pytest.approx(40.0) and stroke[0].time_s == pytest.approx(0.15)
    assert merged.time_s == pytest.approx(whole.time_s, abs=1e-12)
    # along a line: speeds 0.5 % apart merge (at the mean speed over the length), 20 % apart never
    from programs import _layer

    def line(speeds):
        rows = [((0.0, 0.0, 20.0), 0.0, 0, True)] + [((2.0 * (k + 1), 0.0, 20.0), 2.0 / v, 0, True)
                                                      for k, v in enumerate(speeds)]
        return build_program("m", meta, {1: _layer(rows)}, table[1:], ProgramSettings(merge_speed_tolerance=0.01))

    near = line([100.0, 100.5, 100.2, 100.4])
    assert len(near.moves) == 2   # the start and one move
    assert near.moves[1].speed_mm_s == pytest.approx(8.0 / sum(2.0 / v for v in (100.0, 100.5, 100.2, 100.4)))
    assert len(line([100.0, 120.0, 100.0, 120.0]).moves) == 5


def test_moves_too_short_for_the_controller_are_reported(tmp_path):
    prog = small_program()
    assert post.emit(prog, "gcode", gantry_cell()).meta["warnings"] == []
    user = _user_target(tmp_path, 'extends = "gcode"\n[limits]\nmin_move_time_s = 0.09\n', name="gcode")
    (warning,) = post.emit(prog, "gcode", gantry_cell(), post_dir=user).meta["warnings"]
    # the painting moves under 0.09 s: layer 2's three 0.05 s strokes (the start has no time)
    assert warning.startswith("gcode: 3 of 13 moves (23.1 %) paint in less than the controller's 90 ms")


def test_an_option_outside_its_choices_names_itself(tmp_path):
    user = _user_target(tmp_path, 'extends = "kuka_krl"\n[options]\ntravel = "PTPP"\n', name="kuka_krl")
    with pytest.raises(InputError, match=r"'options.travel' is 'PTPP'; it must be one of 'LIN', 'PTP'"):
        post.load_profile("kuka_krl", user)
    user = _user_target(tmp_path, 'extends = "ur_script"\n[options]\nlinear_move = "movec"\n', name="ur_script")
    with pytest.raises(InputError, match=r"'options.linear_move' is 'movec'; it must be one of 'movep', 'movel'"):
        post.load_profile("ur_script", user)
    assert post.load_profile("kuka_krl").options["travel"] == "LIN"


def test_a_straight_line_stays_straight_whatever_the_float_noise():
    """241.31249999999997, 241.3125 and 241.31250000000003 are one y of one line: rounded apart to 3 decimals
    they would put 1 um kinks into it, which LinuxCNC blends as corners at the faster move's speed."""
    from paintcam.post import Comment, LayerInfo, MoveJ, MoveL, Program, SprayOff, SprayOn

    ys = [241.31249999999997, 241.3125, 241.31250000000003] * 4
    moves = [MoveJ((0.0, ys[0], 20.0), 250.0, 0.0, 0.0, "travel"), SprayOn()]
    moves += [MoveL((float(k + 1), y, 20.0), 10.0 + k, 0.1, 0.2, "paint") for k, y in enumerate(ys)]
    prog = Program("line", (Comment("x"), *moves, SprayOff()), (LayerInfo(1, 9.0, 20.0, len(ys), 1.2),), "c")
    text = post.emit(prog, "gcode", gantry_cell()).files["line.ngc"]
    assert {w for w in text.split() if re.fullmatch(r"Y[-0-9.]+", w)} == {"Y241.312"}
