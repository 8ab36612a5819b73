"""Fuzzing (issue 17): random and corrupted pictures, TOML files built from the shipped ones by deleting,
retyping and perturbing keys, hostile names for every target's identifier and comment rules, and random
option values. Every case ends in exit 0 with a valid job, or in exactly one line on stderr (after any
warnings) with a non-zero exit and nothing written.

The examples per test are fixed (``PAINTCAM_FUZZ_EXAMPLES``, default 25; a longer local run:
``PAINTCAM_FUZZ_EXAMPLES=200 python -m pytest tests/test_fuzz.py``), derandomized in CI so that a run is
reproducible (``PAINTCAM_FUZZ_RANDOM=1`` draws new ones)."""

from __future__ import annotations

import contextlib
import copy
import io
import json
import math
import os
import re
import shutil
import struct
import tempfile
import tomllib
import zlib
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import pytest
from hypothesis import HealthCheck, event, given, settings
from hypothesis import strategies as st

from paintcam.cli import main
from paintcam.verify import read_program

ROOT = Path(__file__).resolve().parents[1]
EXAMPLES = int(os.environ.get("PAINTCAM_FUZZ_EXAMPLES", "25"))
FUZZ = settings(max_examples=EXAMPLES, deadline=None, derandomize=not os.environ.get("PAINTCAM_FUZZ_RANDOM"),
                suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large], database=None,
                report_multiple_bugs=False)
TARGETS = ("gcode", "abb_rapid", "kuka_krl", "ur_script")
EXT = {"gcode": ".ngc", "abb_rapid": ".mod", "kuka_krl": ".src", "ur_script": ".script"}


# ----------------------------------------------------------------------------------------------------------
# running the CLI and judging the outcome

def run(*args: Any) -> tuple[int, str]:
    """``paintcam ARGS`` in this process: (exit code, stderr). An exception that escapes is a failure."""
    err, out = io.StringIO(), io.StringIO()
    with contextlib.redirect_stderr(err), contextlib.redirect_stdout(out):
        code = main([str(a) for a in args])
    return code, err.getvalue()


def snapshot(folder: Path) -> dict[str, bytes]:
    if not folder.exists():
        return {}
    return {str(p.relative_to(folder)): p.read_bytes() for p in sorted(folder.rglob("*")) if p.is_file()}


def judge(code: int, err: str, out: Path, before: dict[str, bytes], what: str) -> bool:
    """Exit 0: ``True`` (the caller checks the output). Else: one error line after any warnings, no
    traceback, and ``out`` as it was."""
    assert "Traceback" not in err, f"{what}: traceback\n{err}"
    event("exit 0" if code == 0 else f"refused (exit {code})")   # --hypothesis-show-statistics counts them
    if code == 0:
        return True
    lines = [ln for ln in err.splitlines() if ln.strip()]
    errors = [ln for ln in lines if not ln.startswith("paintcam: warning:")]
    assert len(errors) == 1 and errors[0] == lines[-1], f"{what}: exit {code}, stderr not one line:\n{err}"
    assert errors[0].startswith("paintcam: error:"), f"{what}: {errors[0]!r}"
    after = snapshot(out)
    assert after == before, f"{what}: exit {code} ({errors[0]}) but {out} changed: " \
                            f"{sorted(set(after) ^ set(before)) or 'contents'}"
    return False


def no_temporaries(folder: Path) -> None:
    left = [p for p in folder.rglob("*") if p.name.endswith(".tmp") or p.name.startswith(".tmp")]
    assert not left, f"temporaries left: {left}"


def valid_plan_job(out: Path) -> dict:
    """A job folder's report, checked; a wall in stations: every station's folder too."""
    report = json.loads((out / "report.json").read_text())
    for st_ in report.get("stations", []):
        valid_plan_job(out / st_["folder"])
    if "stations" not in report:
        assert (out / "plan.npz").is_file() and (out / "target.png").is_file()
    assert math.isfinite(report["paint_time_s"]) and report["paint_time_s"] >= 0
    assert 0.0 <= report["quality"]["rmse"] <= 1.0
    no_temporaries(out)
    return report


# ----------------------------------------------------------------------------------------------------------
# a TOML writer (the test suite's own: tomllib only reads) and mutations

def _key(k: str) -> str:
    return k if re.fullmatch(r"[A-Za-z0-9_-]+", k) else json.dumps(k)


def _value(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        if math.isnan(v):
            return "nan"
        if math.isinf(v):
            return "inf" if v > 0 else "-inf"
        return repr(v)
    if isinstance(v, str):
        return json.dumps(v)
    if isinstance(v, list):
        return "[" + ", ".join(_value(x) for x in v) + "]"
    if isinstance(v, dict):
        return "{" + ", ".join(f"{_key(k)} = {_value(x)}" for k, x in v.items()) + "}"
    raise TypeError(type(v))


def dump_toml(doc: dict, prefix: str = "") -> str:
    scalars = {k: v for k, v in doc.items()
               if not isinstance(v, dict) and not (isinstance(v, list) and v and all(isinstance(x, dict) for x in v))}
    lines = [f"{_key(k)} = {_value(v)}" for k, v in scalars.items()]
    for k, v in doc.items():
        if k in scalars:
            continue
        name = f"{prefix}{_key(k)}"
        if isinstance(v, dict):
            lines += ["", f"[{name}]", dump_toml(v, name + ".")]
        else:
            for item in v:
                lines += ["", f"[[{name}]]", dump_toml(item, name + ".")]
    return "\n".join(lines)


def _paths(doc: Any, at: tuple = ()) -> list[tuple]:
    out = [at] if at else []
    if isinstance(doc, dict):
        for k, v in doc.items():
            out += _paths(v, (*at, k))
    elif isinstance(doc, list):
        for i, v in enumerate(doc):
            out += _paths(v, (*at, i))
    return out


ODD_VALUES = [math.nan, math.inf, -math.inf, "x", "", True, False, [], {}, 0, -1, 0.0, -0.5, 1e12, 1e-12,
              [1.0], [math.nan, 1.0], {"a": 1}, "../../etc/passwd", "a\nb", 2 ** 63 - 1]


@st.composite
def mutated(draw, doc: dict, protect: tuple[str, ...] = ()) -> tuple[dict, str]:
    """``doc`` with one to three keys deleted, retyped or perturbed; and a description."""
    doc = json.loads(json.dumps(doc))   # a deep copy (TOML holds no NaN in the shipped files)
    said = []
    for _ in range(draw(st.integers(1, 3))):
        paths = [p for p in _paths(doc) if not (p and p[-1] in protect)]
        if not paths:
            break
        path = draw(st.sampled_from(paths))
        parent = doc
        for k in path[:-1]:
            parent = parent[k]
        last = path[-1]
        old = parent[last]
        op = draw(st.sampled_from(["delete", "retype", "perturb"]))
        if op == "delete":
            del parent[last]
        elif op == "retype" or not isinstance(old, (int, float)) or isinstance(old, bool):
            parent[last] = copy.deepcopy(draw(st.sampled_from(ODD_VALUES)))   # never the shared one
        else:
            f = draw(st.sampled_from([-1.0, 0.0, 1e-6, 0.5, 2.0, 1e6]))
            parent[last] = type(old)(old * f) if isinstance(old, int) and abs(old * f) < 2 ** 62 else old * f
        said.append(f"{op} {'.'.join(map(str, path))}: {old!r} -> {parent[last] if op != 'delete' else '-'!r}")
    return doc, "; ".join(said)


# ----------------------------------------------------------------------------------------------------------
# fixtures: a small picture and a small planned job (made once)

def _picture(path: Path, w: int = 40, h: int = 30) -> Path:
    g = np.full((h, w), 220, np.uint8)
    cv2.circle(g, (w // 3, h // 2), max(2, h // 4), 40, -1)
    cv2.rectangle(g, (w // 2, 3), (w - 4, h - 4), 140, -1)
    cv2.imwrite(str(path), g)
    return path


@pytest.fixture(scope="module")
def work() -> Path:
    with tempfile.TemporaryDirectory(prefix="paintcam-fuzz-") as d:
        root = Path(d)
        _picture(root / "pic.png")
        code, err = run("plan", root / "pic.png", "-o", root / "job", "--width-mm", 40, "--strokes-mm", "12,4", "-q")
        assert code == 0, err
        yield root


def _fresh_job(work: Path, tmp: Path) -> Path:
    job = tmp / "job"
    shutil.copytree(work / "job", job)
    return job


# ----------------------------------------------------------------------------------------------------------
# pictures

def _encode(fmt: str, img: np.ndarray) -> bytes:
    if fmt == "gif":
        from PIL import Image

        buf = io.BytesIO()
        Image.fromarray(img if img.dtype == np.uint8 else (img // 257).astype(np.uint8)).save(buf, format="GIF")
        return buf.getvalue()
    ok, buf = cv2.imencode("." + fmt, img)
    assert ok
    return buf.tobytes()


def _png_header(w: int, h: int) -> bytes:
    def chunk(t: bytes, d: bytes) -> bytes:
        return struct.pack(">I", len(d)) + t + d + struct.pack(">I", zlib.crc32(t + d) & 0xFFFFFFFF)
    return (b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", struct.pack(">IIBBBBB", w, h, 8, 0, 0, 0, 0))
            + chunk(b"IDAT", zlib.compress(b"\x00" * 64)) + chunk(b"IEND", b""))


@st.composite
def pictures(draw) -> tuple[str, bytes, str]:
    fmt = draw(st.sampled_from(["png", "jpg", "tiff", "bmp", "webp", "gif"]))
    if draw(st.integers(0, 9)) == 0:   # a pixel bomb: a header claiming a huge picture
        w, h = draw(st.sampled_from([(200_000, 200_000), (70_000, 1), (1, 2 ** 31 - 1), (0, 10)]))
        return "png", _png_header(w, h), f"png header {w} x {h}"
    h, w = draw(st.integers(1, 48)), draw(st.integers(1, 48))
    kind = draw(st.sampled_from(["gray8", "gray16", "rgb8", "rgba8", "float"] if fmt == "tiff" else
                                ["gray8", "gray16", "rgb8", "rgba8"] if fmt == "png" else ["gray8", "rgb8"]))
    rng = np.random.default_rng(draw(st.integers(0, 2 ** 32 - 1)))
    pattern = draw(st.sampled_from(["noise", "flat", "black", "white", "edge"]))
    base = {"noise": rng.random((h, w)), "flat": np.full((h, w), 0.5), "black": np.zeros((h, w)),
            "white": np.ones((h, w)), "edge": (np.arange(w)[None, :] > w / 2) * np.ones((h, 1))}[pattern]
    if kind == "float":
        img = base.astype(np.float32)
        special = draw(st.sampled_from([None, math.nan, math.inf, -math.inf, 2.0, -1.0]))
        if special is not None:
            img.flat[rng.integers(0, img.size, size=max(1, img.size // draw(st.sampled_from([1, 7, 1000]))))] = special
    elif kind == "gray16":
        img = (base * 65535).astype(np.uint16)
    else:
        img = (base * 255).astype(np.uint8)
        if kind == "rgb8":
            img = np.dstack([img, 255 - img, img // 2])
        elif kind == "rgba8":
            img = np.dstack([img, img, img, (rng.random((h, w)) * 255).astype(np.uint8)])
    data = _encode(fmt, img)
    damage = draw(st.sampled_from(["none", "none", "truncate", "flip", "junk", "zero-tail"]))
    if damage == "truncate":
        data = data[:draw(st.integers(0, max(0, len(data) - 1)))]
    elif damage == "flip":
        b = bytearray(data)
        for _ in range(draw(st.integers(1, 8))):
            i = draw(st.integers(0, len(b) - 1))
            b[i] ^= draw(st.integers(1, 255))
        data = bytes(b)
    elif damage == "junk":
        data = data + bytes(draw(st.binary(min_size=1, max_size=64)))
    elif damage == "zero-tail":
        cut = draw(st.integers(0, len(data)))
        data = data[:cut] + b"\x00" * (len(data) - cut)
    return fmt, data, f"{fmt} {kind} {h}x{w} {pattern} {damage}"


@FUZZ
@given(pic=pictures())
def test_any_picture_is_planned_or_refused_in_one_line(pic):
    fmt, data, what = pic
    with tempfile.TemporaryDirectory() as d:
        f = Path(d) / f"in.{fmt}"
        f.write_bytes(data)
        out = Path(d) / "job"
        code, err = run("plan", f, "-o", out, "--width-mm", 40, "--strokes-mm", "12,4", "--no-motion", "-q")
        if judge(code, err, out, {}, what):
            valid_plan_job(out)


@FUZZ
@given(data=st.binary(max_size=2048), ext=st.sampled_from(["png", "jpg", "tif", "bmp", "webp", "gif", "txt"]))
def test_random_bytes_as_a_picture(data, ext):
    with tempfile.TemporaryDirectory() as d:
        f = Path(d) / f"in.{ext}"
        f.write_bytes(data)
        out = Path(d) / "job"
        code, err = run("plan", f, "-o", out, "--width-mm", 40, "--no-motion", "-q")
        if judge(code, err, out, {}, f"{len(data)} random bytes as .{ext}"):
            valid_plan_job(out)


# ----------------------------------------------------------------------------------------------------------
# TOML: spray profiles, cells, manifests, post profiles

SPRAY = tomllib.loads((ROOT / "calibration" / "paper-2015.toml").read_text())
GANTRY = tomllib.loads((ROOT / "samples" / "cells" / "gantry.toml").read_text())
MANIFEST = tomllib.loads((ROOT / "calibration" / "demo" / "manifest.toml").read_text())


def _plan_with(work: Path, folder: str, option: str, doc: dict, *more: str) -> tuple[int, str, Path]:
    """``paintcam plan`` of the small picture with ``doc`` written as the TOML file of ``option``."""
    f = Path(folder) / "given.toml"
    f.write_text(dump_toml(doc))
    out = Path(folder) / "job"
    code, err = run("plan", work / "pic.png", "-o", out, "--width-mm", 40, "--strokes-mm", "12,4", option, f, *more,
                    "-q")
    return code, err, out


@FUZZ
@given(case=mutated(SPRAY))
def test_mutated_spray_profiles(work, case):
    doc, what = case
    with tempfile.TemporaryDirectory() as d:
        code, err, out = _plan_with(work, d, "--spray", doc, "--no-motion")
        if judge(code, err, out, {}, f"spray profile: {what}"):
            valid_plan_job(out)


@FUZZ
@given(case=mutated(GANTRY))
def test_mutated_cells(work, case):
    doc, what = case
    with tempfile.TemporaryDirectory() as d:
        code, err, out = _plan_with(work, d, "--cell", doc)
        if judge(code, err, out, {}, f"cell: {what}"):
            report = valid_plan_job(out)
            assert (out / "motion.npz").is_file()
            ex = report["execution"]
            assert math.isfinite(ex["time_s"]) and ex["time_s"] > 0


@pytest.fixture(scope="module")
def scans() -> Path:
    with tempfile.TemporaryDirectory(prefix="paintcam-fuzz-cal-") as d:
        for f in (ROOT / "calibration" / "demo").iterdir():
            if f.suffix in (".png", ".avi"):
                shutil.copy(f, Path(d) / f.name)
        yield Path(d)


@settings(FUZZ, max_examples=max(3, EXAMPLES // 2))
@given(case=mutated(MANIFEST))
def test_mutated_manifests(scans, case):
    doc, what = case
    with tempfile.TemporaryDirectory() as d:
        for f in scans.iterdir():
            os.symlink(f, Path(d) / f.name)
        man = Path(d) / "manifest.toml"
        man.write_text(dump_toml(doc))
        out = Path(d) / "out"
        code, err = run("calibrate", man, "-o", out, "-q")
        if judge(code, err, out, {}, f"manifest: {what}"):
            assert (out / "profile.toml").is_file()
            prof = tomllib.loads((out / "profile.toml").read_text())
            assert prof, "an empty profile"
            no_temporaries(out)


@FUZZ
@given(target=st.sampled_from(TARGETS), data=st.data())
def test_mutated_post_profiles(work, target, data):
    shipped = tomllib.loads((ROOT / "postprocessors" / target / "profile.toml").read_text())
    doc, what = data.draw(mutated(shipped))
    with tempfile.TemporaryDirectory() as d:
        job = _fresh_job(work, Path(d))
        mine = Path(d) / "posts" / target
        shutil.copytree(ROOT / "postprocessors" / target, mine)
        (mine / "profile.toml").write_text(dump_toml(doc))
        out = job / "programs"
        before = snapshot(out)
        code, err = run("post", job, "--target", target, "--post-dir", mine.parent, "-q")
        if judge(code, err, out, before, f"{target} profile: {what}"):
            main_file = next((job / "programs" / target).glob("*" + EXT[target]))
            read_program([main_file])   # what was written reads back
            no_temporaries(job)


# ----------------------------------------------------------------------------------------------------------
# hostile names: the program's name and the cell's name, every target

HOSTILE = st.one_of(
    st.text(max_size=80),
    st.sampled_from(["", " ", "a)b(c", "x\nM2", "x\rG0 X1e9", "; DEF evil()", "! comment", "# ", "\"quoted\"",
                     "'", "\\", "{% raw %}", "{{ 7 * 7 }}", "PROC main()", "$OUT[1]=TRUE", "µ-ß-名前", "a" * 500,
                     "\x00", "\u2028line", "../../x", "-name", "%", "}\n{"]),
)


def _program_text(folder: Path) -> str:
    return "\n".join(p.read_text(errors="replace") for p in sorted(folder.rglob("*")) if p.is_file())


@pytest.fixture(scope="module")
def plain_programs(work) -> dict[str, tuple[int, int]]:
    """Per target: (lines, moves) of the job's programs under a plain name."""
    with tempfile.TemporaryDirectory() as d:
        job = _fresh_job(work, Path(d))
        code, err = run("post", job, "--name", "plain", "-q")
        assert code == 0, err
        out = {}
        for t in TARGETS:
            folder = job / "programs" / t
            rb = read_program([next(folder.glob("*" + EXT[t]))])
            out[t] = (len(_program_text(folder).splitlines()), rb.n_moves)
        return out


@FUZZ
@given(name=HOSTILE, target=st.sampled_from(TARGETS))
def test_hostile_program_names(work, plain_programs, name, target):
    with tempfile.TemporaryDirectory() as d:
        job = _fresh_job(work, Path(d))
        out = job / "programs"
        before = snapshot(out)
        code, err = run("post", job, "--target", target, "--name", name, "-q")
        if judge(code, err, out, before, f"{target} --name {name!r}"):
            folder = out / target
            rb = read_program([next(folder.glob("*" + EXT[target]))])
            lines, moves = plain_programs[target]
            # the name changes no line count and no motion: it never reaches the code unchecked
            assert len(_program_text(folder).splitlines()) == lines, f"{target} --name {name!r}: lines changed"
            assert rb.n_moves == moves
            for bad in ("\n", "\r", "\x00", "\u2028"):
                if bad in name:
                    assert name not in _program_text(folder)


@FUZZ
@given(name=HOSTILE, target=st.sampled_from(TARGETS))
def test_hostile_cell_names(work, plain_programs, name, target):
    doc = json.loads(json.dumps(GANTRY))
    doc["name"] = name
    with tempfile.TemporaryDirectory() as d:
        code, err, job = _plan_with(work, d, "--cell", doc)
        if not judge(code, err, job, {}, f"cell name {name!r}"):
            return
        out = job / "programs"
        code, err = run("post", job, "--target", target, "--name", "plain", "-q")
        if judge(code, err, out, {}, f"{target}, cell name {name!r}"):
            folder = out / target
            read_program([next(folder.glob("*" + EXT[target]))])
            assert len(_program_text(folder).splitlines()) == plain_programs[target][0], \
                f"{target}, cell name {name!r}: lines changed"


# ----------------------------------------------------------------------------------------------------------
# option values

NUMBERS = st.one_of(st.sampled_from(["0", "-1", "nan", "inf", "-inf", "1e308", "1e-308", "", "x", "1,2", " 5",
                                     "0x10", "1_000", "٣"]),
                    st.floats(allow_nan=True, allow_infinity=True).map(repr),
                    st.integers(-10 ** 6, 10 ** 6).map(str))
OPTIONS = {
    "--width-mm": NUMBERS, "--px-per-mm": NUMBERS, "--vmax-mm-s": NUMBERS, "--quality": NUMBERS,
    "--time-weight": NUMBERS, "--over-weight": NUMBERS, "--lsq-iterations": NUMBERS, "--max-passes": NUMBERS,
    "--valve-delay-s": NUMBERS, "--loop-iterations": NUMBERS, "--loop-time-weight": NUMBERS, "--station-width-mm": NUMBERS,
    "--strokes-mm": st.one_of(NUMBERS, st.sampled_from(["12,4", "4,12", "12,,4", "auto", "12;4", "0,4", "1e9,4",
                                                        "nan,4", "12,4,2,1,0.5", "-12,4"])),
    "--solver": st.sampled_from(["lsq", "paper", "LSQ", ""]),
    "--modulate": st.sampled_from(["speed", "flow", "x"]),
    "--strategy": st.sampled_from(["layered", "raster", "x"]),
}


def _sane(opt: str, value: str) -> bool:
    """Values that would make a legitimately long job (a huge canvas, millions of iterations): skipped."""
    try:
        x = float(value.replace("_", ""))
    except ValueError:
        return True
    if not math.isfinite(x) or x <= 0:
        return True
    limits = {"--width-mm": 400, "--px-per-mm": 4, "--lsq-iterations": 300, "--max-passes": 50,
              "--loop-iterations": 8, "--station-width-mm": 1e9}
    return x <= limits.get(opt, 1e300) and not (opt == "--width-mm" and x < 1) \
        and not (opt == "--station-width-mm" and x < 20)


@FUZZ
@given(picks=st.dictionaries(st.sampled_from(sorted(OPTIONS)), st.just(None), min_size=1, max_size=3),
       data=st.data())
def test_random_option_values(work, picks, data):
    args = []
    for opt in picks:
        value = data.draw(OPTIONS[opt], label=opt)
        if not _sane(opt, value):
            value = "0"
        args += [opt, value]
    if "--width-mm" not in picks:
        args += ["--width-mm", "40"]
    if "--strokes-mm" not in picks:
        args += ["--strokes-mm", "12,4"]
    with tempfile.TemporaryDirectory() as d:
        out = Path(d) / "job"
        code, err = run("plan", work / "pic.png", "-o", out, *args, "--no-motion", "-q")
        if judge(code, err, out, {}, f"plan {' '.join(args)}"):
            valid_plan_job(out)


def _damaged(fmt: str, how: str, seed: int) -> bytes:
    rng = np.random.default_rng(seed)
    g = (rng.random((40, 48)) * 255).astype(np.uint8)
    data = bytearray(_encode(fmt, np.dstack([g, g, 255 - g]) if fmt in ("jpg", "webp") else g))
    if how == "cut":
        return bytes(data[:int(len(data) * 0.6)])
    for i in rng.integers(8, len(data), size=12):
        data[i] ^= int(rng.integers(1, 256))
    return bytes(data)


@pytest.mark.parametrize("fmt", ["png", "jpg", "tiff", "webp", "bmp", "gif"])
def test_damaged_pictures_give_one_line_on_the_terminal(tmp_path, fmt):
    """In a process of its own: the C libraries' complaints (libjpeg, libtiff, libpng) go to file
    descriptor 2 and would make the one line several."""
    import subprocess
    import sys

    for how, seed in (("cut", 1), ("flip", 2), ("flip", 3)):
        f = tmp_path / f"{how}{seed}.{fmt}"
        f.write_bytes(_damaged(fmt, how, seed))
        out = tmp_path / f"job_{how}{seed}_{fmt}"
        res = subprocess.run([sys.executable, "-m", "paintcam", "plan", str(f), "-o", str(out), "--width-mm", "40",
                              "--strokes-mm", "12,4", "--no-motion", "-q"], check=False, capture_output=True,
                             text=True, timeout=300)
        lines = [ln for ln in res.stderr.splitlines() if ln.strip()]
        if res.returncode == 0:
            assert not [ln for ln in lines if not ln.startswith("paintcam: warning:")], res.stderr
            valid_plan_job(out)
        else:
            assert len(lines) == 1 and lines[0].startswith("paintcam: error:"), f"{f.name}: {res.stderr}"
            assert not out.exists()
