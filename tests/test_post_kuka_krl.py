"""The KUKA KRL target: golden files, read back with paintcam.verify.readers.krl (inline poses and poses in the .dat,
LIN or PTP travel, C_DIS or C_VEL), splitting into DEF/DEFDAT parts, identifiers, orientations and frames,
where the spray switches, and the reader's refusals."""

from __future__ import annotations

import itertools
import math
import re
from pathlib import Path

import numpy as np
import pytest
from programs import check_golden, long_program, small_program, ur10_cell

from paintcam.post import orient
from paintcam.post import postprocessor as post
from paintcam.verify.readers import ReadError, read_program
from paintcam.verify.readers.krl import read_krl

GOLDEN = Path(__file__).parent / "golden" / "kuka_krl"
KRL_NAME = re.compile(r"[a-z][a-z0-9_]{0,23}")   # KRL: 24 characters, a letter first; ours lower case
POSE = re.compile(r"\{X (\S+), Y (\S+), Z (\S+), A (\S+), B (\S+), C (\S+)\}")
LENGTH_TOL = 0.5e-3   # half a unit of the last decimal (precision.length = 3, mm)


def _golden(name: str, text: str) -> None:
    check_golden(GOLDEN / name, text)


def _variant(tmp: Path, body: str) -> post.Profile:
    """The shipped profile with a user's override (``extends``)."""
    folder = tmp / "user" / "kuka_krl"
    folder.mkdir(parents=True, exist_ok=True)
    (folder / "profile.toml").write_text('extends = "kuka_krl"\n' + body, encoding="utf-8")
    return post.load_profile("kuka_krl", tmp / "user")


def _expected(program, time_decimals: int = 3):
    """The rows a reader must give for ``program``: (xyz, move time or None for a dwell, dwell time, spray in
    force during the row); a switch after move k is in force from row k + 1 on."""
    rows, on = [], False
    for ins in program.instructions:
        if ins.op in ("MoveL", "MoveJ"):
            rows.append((ins.xyz_mm, ins.time_s, 0.0, on, ins.op, ins.speed_mm_s))
        elif ins.op == "Dwell" and round(ins.time_s, time_decimals) > 0:
            rows.append((rows[-1][0], None, ins.time_s, on, "Dwell", 0.0))
        elif ins.op in ("SprayOn", "SprayOff"):
            on = ins.op == "SprayOn"
    return rows


def _assert_reads_back(rb, program, ptp_travel: bool = False) -> None:
    rows = _expected(program)
    assert len(rb.xyz_mm) == len(rows)
    assert rb.n_moves + 1 == len(program.moves)
    assert np.count_nonzero(rb.is_dwell) == sum(r[1] is None for r in rows)
    for i, (xyz, t, dwell, on, op, v) in enumerate(rows):
        assert np.abs(rb.xyz_mm[i] - xyz).max() <= LENGTH_TOL + 1e-9, f"row {i}: {rb.xyz_mm[i]} != {xyz}"
        assert bool(rb.spray[i]) == on, f"row {i}: spray {rb.spray[i]} != {on}"
        if t is None:
            assert rb.is_dwell[i] and rb.dwell_s[i] == pytest.approx(dwell, abs=1e-4)
            continue
        assert not rb.is_dwell[i]
        if op == "MoveJ" and ptp_travel:
            assert math.isnan(rb.speed_mm_s[i]), f"row {i}: a PTP has the axes' speed"
        elif i == 0 or t == 0:
            assert rb.speed_mm_s[i] == pytest.approx(v, rel=1e-6)
        else:
            length = float(np.linalg.norm(rb.xyz_mm[i] - rb.xyz_mm[i - 1]))
            read_t = length / rb.speed_mm_s[i]
            assert abs(read_t - t) <= max(5e-3 * t, 1e-4), f"row {i}: {read_t} s != {t} s"


def _statements(text: str) -> list[str]:
    return [ln.split(";", 1)[0].strip() for ln in text.splitlines() if ln.split(";", 1)[0].strip()]


# -- golden files -------------------------------------------------------------------------------------------

def test_golden_kuka_krl():
    e = post.emit(small_program("demo job"), "kuka_krl", ur10_cell())
    assert list(e.files) == ["demo_job.dat", "demo_job.src"] and e.main == "demo_job.src"
    for name, text in e.files.items():
        _golden(name, text)
    src = e.files["demo_job.src"]
    assert src.startswith("DEF demo_job( )\n") and src.endswith("END\n")
    assert "BAS (#INITMOV,0 )" in src and "$ACC.CP = 2.5\n" in src      # 2500 mm/s^2 of the UR10 cell
    assert "$VEL.CP = 0.0125\n" in src                                   # 12.5 mm/s in m/s
    assert e.files["demo_job.dat"] == "DEFDAT demo_job\nENDDAT\n"


def test_golden_kuka_krl_split_with_points_in_the_dat(tmp_path):
    profile = _variant(tmp_path, "[limits]\nmax_moves = 6\n[options]\npoints_in_dat = true\n")
    e = post.render(small_program("demo job"), profile, ur10_cell())
    assert e.parts == 3 and e.main == "demo_job.src"
    assert list(e.files) == ["demo_job.dat", "demo_job.src", "demo_job_001.dat", "demo_job_001.src",
                             "demo_job_002.dat", "demo_job_002.src", "demo_job_003.dat", "demo_job_003.src"]
    for name, text in e.files.items():
        _golden("split/" + name, text)
    assert "LIN XP1\n" in e.files["demo_job_001.src"]
    assert e.files["demo_job_001.dat"].count("DECL E6POS XP") == 6


# -- read back ------------------------------------------------------------------------------------------------

@pytest.mark.parametrize("options", ["", "points_in_dat = true\n", 'travel = "PTP"\n',
                                     'approximation = "C_VEL"\npoints_in_dat = true\n'])
def test_read_back_matches_the_program(tmp_path, options):
    prog = small_program("demo job")
    profile = _variant(tmp_path, "[options]\n" + options) if options else post.load_profile("kuka_krl")
    e = post.render(prog, profile, ur10_cell())
    post.write_programs(tmp_path / "programs", e)
    main = tmp_path / "programs" / e.main
    rb = read_program([main])
    assert rb.files == (str(main),)
    _assert_reads_back(rb, prog, ptp_travel="PTP" in options)
    assert len(rb.xyz_mm) == 15 and np.count_nonzero(rb.is_dwell) == 1


def test_read_back_of_a_long_program(tmp_path):
    prog = long_program()
    files = post.write_programs(tmp_path / "p", post.emit(prog, "kuka_krl", ur10_cell()))
    assert [f.name for f in files] == ["long_job.dat", "long_job.src"]
    _assert_reads_back(read_krl(files), prog)   # given the .dat first, it reads its .src


def test_options_change_the_moves(tmp_path):
    ptp = post.render(small_program(), _variant(tmp_path, '[options]\ntravel = "PTP"\nptp_vel_pct = 20\n'),
                      ur10_cell()).files["demo_job.src"]
    assert ptp.count("BAS(#VEL_PTP, 20)") == 1 and ptp.count("\nPTP {") == 2   # the first move and the travel
    assert not re.search(r"PTP .*C_", ptp)
    cvel = post.render(small_program(), _variant(tmp_path, '[options]\napproximation = "C_VEL"\n'),
                       ur10_cell()).files["demo_job.src"]
    assert "$APO.CVEL = 50\n" in cvel and "C_DIS" not in cvel and cvel.count(" C_VEL\n") == 9
    out = post.render(small_program(), _variant(tmp_path, '[options]\nspray_output = 17\n'),
                      ur10_cell()).files["demo_job.src"]
    assert "$OUT[1]" not in out and out.count("$OUT[17]") == 7


# -- the spray: where it switches ----------------------------------------------------------------------------

@pytest.mark.parametrize("options", ["", 'travel = "PTP"\npoints_in_dat = true\n'])
def test_spray_switches_are_position_synchronised(tmp_path, options):
    """A switch at the end of a move is a TRIGGER right before that move's LIN/PTP; a plain $OUT only where
    the robot stands still: before the first move, or after a WAIT SEC."""
    profile = _variant(tmp_path, "[options]\n" + options) if options else post.load_profile("kuka_krl")
    for prog in (small_program(), long_program()):
        e = post.render(prog, profile, ur10_cell())
        for name, text in e.files.items():
            if not name.endswith(".src"):
                continue
            st = _statements(text)
            moved = False
            for i, s in enumerate(st):
                if s.startswith("TRIGGER"):
                    assert s.startswith("TRIGGER WHEN DISTANCE=1 DELAY=0 DO $OUT[1]=")
                    nxt = next(x for x in st[i + 1:] if not x.startswith("TRIGGER"))
                    assert re.match(r"(LIN|PTP) ", nxt), f"{name}: {s} is followed by {nxt}"
                elif s.startswith("$OUT["):
                    assert not moved or st[i - 1].startswith("WAIT SEC"), f"{name}: plain {s} after {st[i - 1]}"
                moved |= bool(re.match(r"(LIN|PTP) ", s))
    # the ring's first point is blended: its switch happens in the approximation, not before it
    src = post.render(small_program(), post.load_profile("kuka_krl"), ur10_cell()).files["demo_job.src"]
    assert "TRIGGER WHEN DISTANCE=1 DELAY=0 DO $OUT[1]=TRUE\nLIN {X 100, Y 200, Z 65, A 0, B 0, C 180} C_DIS\n" in src


def test_blends_and_speeds_are_set_where_they_change():
    src = post.render(long_program(), post.load_profile("kuka_krl"), ur10_cell()).files["long_job.src"]
    st = _statements(src)
    vel = [s for s in st if s.startswith("$VEL.CP")]
    assert all(a != b for a, b in itertools.pairwise(vel))
    cdis = [s for s in st if s.startswith("$APO.CDIS")]
    assert all(a != b for a, b in itertools.pairwise(cdis))
    lins = [s for s in st if s.startswith("LIN")]
    assert lins[0].endswith("}") and lins[-1].endswith("}")   # from wherever it stands; the end: exact stops
    assert sum(s.endswith("C_DIS") for s in lins) > 250


# -- splitting ------------------------------------------------------------------------------------------------

@pytest.mark.parametrize("options", ["", "[options]\npoints_in_dat = true\n"])
def test_split_into_parts(tmp_path, options):
    prog = long_program()
    profile = _variant(tmp_path, "[limits]\nmax_lines = 60\n" + options)
    e = post.render(prog, profile, ur10_cell())
    assert e.parts > 5
    for name, text in e.files.items():
        assert text.count("\n") <= 60, f"{name}: {text.count(chr(10))} lines"
    srcs = [n for n in e.files if n.endswith(".src")]
    assert srcs == sorted(srcs) and srcs[0] == "long_job.src"
    assert sorted(e.files) == sorted(s[:-4] + ext for s in srcs for ext in (".src", ".dat"))
    main = _statements(e.files["long_job.src"])
    calls = [m.group(1) for s in main if (m := re.fullmatch(r"([a-z0-9_]+)\( \)", s))]
    assert calls == [s[:-4] for s in srcs[1:]] == [f"long_job_{k:03d}" for k in range(1, e.parts + 1)]
    for k, s in enumerate(srcs[1:], start=1):
        assert e.files[s].startswith(f"DEF long_job_{k:03d}( )\n")
        assert e.files[s[:-4] + ".dat"].startswith(f"DEFDAT long_job_{k:03d}\n")
    split = post.write_programs(tmp_path / "split", e)
    whole = post.write_programs(tmp_path / "whole", post.render(prog, post.load_profile("kuka_krl"), ur10_cell()))
    a, b = read_krl(split), read_krl(whole)
    assert len(a.files) == e.parts + 1 and len(b.files) == 1
    for field in ("xyz_mm", "dwell_s", "spray", "is_dwell"):
        assert np.array_equal(getattr(a, field), getattr(b, field)), field
    assert np.allclose(a.speed_mm_s, b.speed_mm_s, rtol=0, atol=0, equal_nan=True)
    _assert_reads_back(a, prog)


def test_default_limits_split_at_2000_points():
    e = post.render(long_program(4500), post.load_profile("kuka_krl"), ur10_cell())
    assert e.parts == 3
    assert [sum(ln.startswith("LIN") for ln in t.splitlines()) for n, t in e.files.items()
            if n.endswith(".src")] == [0, 2000, 2000, len(long_program(4500).moves) - 4000]


# -- identifiers ----------------------------------------------------------------------------------------------

@pytest.mark.parametrize("name", ["1 drop; DROP TABLE\n!PROC", "LIN", "end", "DefDat", "bas", "x" * 100, "", "$OUT[1]"])
def test_identifiers_from_hostile_job_names(tmp_path, name):
    profile = _variant(tmp_path, "[limits]\nmax_lines = 60\n")
    e = post.render(long_program(120, name=name), profile, ur10_cell())
    reserved = {w.lower() for w in profile["names.reserved"]}
    stems = sorted({n.rsplit(".", 1)[0] for n in e.files})
    assert len(stems) == e.parts + 1 > 2
    for stem in stems:
        assert KRL_NAME.fullmatch(stem), stem
        assert stem not in reserved
        assert f"DEF {stem}( )\n" in e.files[stem + ".src"] and e.files[stem + ".dat"].startswith(f"DEFDAT {stem}\n")
    for text in e.files.values():
        for line in text.splitlines():
            assert not line.startswith("!")
            if "DROP TABLE" in line or "paintcam job" in line:
                assert line.startswith(";"), f"the job name reached the code: {line!r}"
    read_krl(post.write_programs(tmp_path / "p", e))


# -- orientation and frames -----------------------------------------------------------------------------------

@pytest.mark.parametrize("options", ["", "[options]\npoints_in_dat = true\n"])
def test_tool_points_into_the_wall_and_the_base_is_the_canvas(tmp_path, options):
    cell = ur10_cell()
    profile = _variant(tmp_path, options) if options else post.load_profile("kuka_krl")
    e = post.render(small_program(), profile, cell)
    text = e.files["demo_job.src"] + e.files["demo_job.dat"]
    poses = [m for ln in text.splitlines() if ln.startswith(("LIN {", "DECL E6POS")) for m in POSE.findall(ln)]
    assert len(poses) == len(small_program().moves)
    tcp = POSE.search(next(ln for ln in text.splitlines() if ln.startswith("$TOOL")))
    r_tool = orient.from_abc_deg(*map(float, tcp.groups()[3:]))
    assert np.allclose([float(c) for c in tcp.groups()[:3]], cell.tcp_mm)
    for p in poses:
        r = orient.from_abc_deg(*map(float, p[3:]))
        assert np.allclose(r[:, 2], (0.0, 0.0, -1.0), atol=1e-6)                 # the spray: tool +Z
        assert np.allclose((r @ r_tool.T)[:, 2], (0.0, 0.0, -1.0), atol=1e-6)    # the flange's Z too
    base = POSE.search(next(ln for ln in text.splitlines() if ln.startswith("$BASE")))
    r_bc = orient.from_abc_deg(*map(float, base.groups()[3:]))
    t_bc = np.array([float(c) for c in base.groups()[:3]])
    r_cb = orient.from_rpy_deg(*cell.base_rpy_deg)
    t_cb = np.asarray(cell.base_xyz_mm, float)
    assert np.allclose(r_bc, r_cb.T, atol=1e-6)
    assert np.allclose(t_bc, -r_cb.T @ t_cb, atol=LENGTH_TOL)
    # a canvas point through $BASE lands where the cell puts it in the robot base
    p_canvas = np.array([100.0, 200.0, 65.0])
    assert np.allclose(r_bc @ p_canvas + t_bc, r_cb.T @ (p_canvas - t_cb), atol=1e-3)


# -- the reader refuses what paintcam does not write -----------------------------------------------------------

MAIN = "DEF m( )\n$VEL.CP = 0.1\n$OUT[1] = FALSE\nLIN {X 1, Y 2, Z 3, A 0, B 0, C 180}\n%s\nEND\n"


@pytest.mark.parametrize("body, message", [
    ("LIN {X 1, Y 2, Z 3}", "needs X, Y, Z, A, B and C"),
    ("TRIGGER WHEN DISTANCE=1 DELAY=0 DO $OUT[1]=TRUE", "TRIGGER with no motion after it"),
    ("TRIGGER WHEN DISTANCE=1 DELAY=0 DO $OUT[1]=TRUE\nWAIT SEC 1", "TRIGGER with no motion after it"),
    ("TRIGGER WHEN DISTANCE=0 DELAY=0 DO $OUT[1]=TRUE\nLIN {X 1, Y 2, Z 4, A 0, B 0, C 180}", "end point only"),
    ("$OUT[2] = TRUE", "already switches the gun on $OUT[1]"),
    ("LIN XP1", "not declared"),
    ("CIRC {X 1, Y 2, Z 3, A 0, B 0, C 180}, {X 1, Y 2, Z 3, A 0, B 0, C 180}", "not KRL paintcam emits"),
    ("other( )", "not beside it"),
    ("m( )", "calls itself"),
    ("END\nLIN {X 1, Y 2, Z 3, A 0, B 0, C 180}", "after END"),
])
def test_reader_errors_name_file_and_line(tmp_path, body, message):
    src = tmp_path / "m.src"
    src.write_text(MAIN % body, encoding="ascii")
    with pytest.raises(ReadError, match=re.escape(message)) as err:
        read_krl([src])
    assert str(err.value).startswith(f"{src}:") and re.match(rf"{re.escape(str(src))}:\d+: ", str(err.value))


def test_reader_refuses_bad_modules(tmp_path):
    src = tmp_path / "m.src"
    src.write_text("DEF other( )\nEND\n", encoding="ascii")
    with pytest.raises(ReadError, match=r"m.src:1: DEF other in file m.src"):
        read_krl([src])
    src.write_text("DEF m( )\nLIN {X 1, Y 2, Z 3, A 0, B 0, C 180}\nEND\n", encoding="ascii")
    with pytest.raises(ReadError, match=r"m.src:2: a LIN before any \$VEL.CP"):
        read_krl([src])
    src.write_text("DEF m( )\n$VEL.CP = 0.1\n", encoding="ascii")
    with pytest.raises(ReadError, match="ends without END"):
        read_krl([src])
    src.write_text("DEF m( )\nEND\n", encoding="ascii")
    (tmp_path / "m.dat").write_text("DEFDAT m\nDECL E6POS XP1={X 1, Y 2, Z 3, A 0, B 0, C 180}\n", encoding="ascii")
    with pytest.raises(ReadError, match="ends without ENDDAT"):
        read_krl([src])
    (tmp_path / "m.dat").write_text("DEFDAT m\nDECL INT N=3\nENDDAT\n", encoding="ascii")
    with pytest.raises(ReadError, match=r"m.dat:2: not KRL data paintcam emits"):
        read_krl([src])
