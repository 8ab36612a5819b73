"""Every TOML reader on a broken key: one line naming the file and the key, exit 2, nothing written (issue 17).

Each case starts from a shipped file (a spray profile, a cell, a calibration manifest, a post profile),
breaks one key (nan, inf, a string or a bool for a number, a list of the wrong length, a negative, a
missing required key, an unknown key) and runs the command that reads it. And case 5: a gantry that reaches
a third of the canvas plans with a warning naming the reachable fraction.
"""

from __future__ import annotations

import json
import re
import shutil
from collections.abc import Callable
from pathlib import Path

import cv2
import numpy as np
import pytest

from paintcam.cli import main

ROOT = Path(__file__).resolve().parents[1]
SPRAY = ROOT / "calibration" / "paper-2015.toml"
GANTRY = ROOT / "samples" / "cells" / "gantry.toml"
UR10 = ROOT / "samples" / "cells" / "ur10.toml"
DEMO = ROOT / "calibration" / "demo"
GCODE = ROOT / "postprocessors" / "gcode"


def _picture(folder: Path) -> Path:
    g = np.full((60, 80), 230, np.uint8)
    cv2.circle(g, (30, 30), 18, 60, -1)
    cv2.rectangle(g, (55, 10), (72, 50), 140, -1)
    f = folder / "pic.png"
    cv2.imwrite(str(f), g)
    return f


@pytest.fixture
def picture(tmp_path: Path) -> Path:
    return _picture(tmp_path)


def run(capsys, *args) -> tuple[int, str, str]:
    code = main([str(a) for a in args])
    out, err = capsys.readouterr()
    return code, out, err


# -- editing a TOML file one key at a time ------------------------------------------------------------------

def set_key(table: str | None, key: str, value: str | None) -> Callable[[str], str]:
    """Set ``key`` of ``[table]`` (None: the top level; "scan": the first [[scan]]) to the TOML text
    ``value`` (None: remove the key); a key the file lacks is added at the table's start."""
    def edit(text: str) -> str:
        lines = text.splitlines()
        section, header = None, -1
        for i, line in enumerate(lines):
            s = line.split("#")[0].strip()
            if s.startswith("["):
                if section == table:
                    break
                section = s.strip("[]").strip()
                if section == table:
                    header = i
                continue
            if section == table and re.match(rf"{re.escape(key)}\s*=", s):
                lines[i] = "" if value is None else f"{key} = {value}"
                return "\n".join(lines) + "\n"
        assert value is not None, f"no key {key} in [{table}] to remove"
        lines.insert(header + 1, f"{key} = {value}")
        return "\n".join(lines) + "\n"
    return edit


def replace(old: str, new: str) -> Callable[[str], str]:
    def edit(text: str) -> str:
        assert old in text
        return text.replace(old, new, 1)
    return edit


def check_one_line(code: int, err: str, file: Path, words: str) -> None:
    assert code == 2, err
    assert "Traceback" not in err
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("paintcam: error: "), err
    assert str(file) in lines[0], err
    assert words in lines[0], err


# -- spray profiles (paintcam plan --spray FILE) --------------------------------------------------------------

SPRAY_CASES = [
    ("nan", set_key(None, "truncation_sigma", "nan"), "'truncation_sigma' must be finite"),
    ("inf", set_key(None, "standoff_max_mm", "inf"), "'standoff_max_mm' must be finite"),
    ("string-for-number", set_key("cone", "slope", '"0.1"'), "'cone.slope' must be a float"),
    ("bool-for-number", set_key("rate", "peak_rate_per_s", "true"), "'rate.peak_rate_per_s' must be a float"),
    ("list-for-number", set_key("flow", "min_command", "[0.2, 0.3]"), "'flow.min_command' must be a finite number"),
    ("negative-standoff", set_key(None, "standoff_min_mm", "-5.0"), "standoff_min_mm must be >= 0"),
    ("negative-rate", set_key("rate", "peak_rate_per_s", "-0.3"), "rate.peak_rate_per_s must be positive"),
    ("negative-valve", set_key("valve", "min_on_s", "-0.03"), "'valve.min_on_s' must be a finite number of seconds"),
    ("nan-flow-lag", set_key("flow", "lag_s", "nan"), "'flow.lag_s' must be a finite number"),
    ("table-lengths", lambda t: set_key("flow", "rates", "[0.5]")(set_key("flow", "commands", "[0.2, 1.0]")(
        set_key("flow", "law", '"table"')(t))), "flow.commands and flow.rates must be lists of the same length"),
    ("missing-key", set_key("rate", "reference_standoff_mm", None), "missing key 'rate.reference_standoff_mm'"),
    ("unknown-key", set_key("cone", "sigma", "1.0"), "unknown key(s) cone.sigma"),
    ("number-for-name", set_key(None, "name", "5"), "'name' must be a str"),
    ("number-for-description", set_key(None, "description", "5"), "'description' must be a string"),
    ("number-for-flow-source", set_key("flow", "source", "5"), "'flow.source' must be a string"),
]


@pytest.mark.parametrize("edit, words", [c[1:] for c in SPRAY_CASES], ids=[c[0] for c in SPRAY_CASES])
def test_broken_spray_profile(tmp_path, picture, capsys, edit, words):
    f = tmp_path / "gun.toml"
    f.write_text(edit(SPRAY.read_text()))
    out = tmp_path / "job"
    code, _, err = run(capsys, "plan", picture, "-o", out, "--spray", f, "--strokes-mm", "16,9", "--no-motion", "-q")
    check_one_line(code, err, f, words)
    assert not out.exists()


# -- cells (paintcam plan --cell FILE) ----------------------------------------------------------------------

CELL_CASES = [
    ("gantry-nan-speed", GANTRY, set_key("axes", "speed_mm_s", "[1000, nan, 500]"),
     "'axes.speed_mm_s' must be a list of 3 finite numbers"),
    ("gantry-inf-travel", GANTRY, set_key("axes", "travel_mm", "[[0, inf], [0, 2000], [0, 400]]"),
     "'axes.travel_mm' must be a list of 2 finite numbers"),
    ("gantry-two-jerks", GANTRY, set_key("axes", "jerk_mm_s3", "[250000, 250000]"),
     "'axes.jerk_mm_s3' must be a list of 3 numbers"),
    ("gantry-number-for-list", GANTRY, set_key("axes", "accel_mm_s2", "5000"),
     "'axes.accel_mm_s2' must be a list of 3 numbers"),
    ("gantry-string-speed", GANTRY, set_key("axes", "speed_mm_s", '[1000, "fast", 500]'),
     "'axes.speed_mm_s' must be a list of 3 finite numbers"),
    ("gantry-negative-accel", GANTRY, set_key("axes", "accel_mm_s2", "[5000, -5000, 3000]"),
     "'axes.accel_mm_s2' must be positive"),
    ("gantry-missing-jerk", GANTRY, set_key("axes", "jerk_mm_s3", None), "missing key 'axes.jerk_mm_s3'"),
    ("nan-standoff", GANTRY, set_key("safety", "min_standoff_mm", "nan"),
     "'safety.min_standoff_mm' must be a finite number"),
    ("bool-standoff", GANTRY, set_key("safety", "min_standoff_mm", "true"),
     "'safety.min_standoff_mm' must be a finite number"),
    ("list-standoff", GANTRY, set_key("safety", "min_standoff_mm", "[5]"),
     "'safety.min_standoff_mm' must be a finite number"),
    ("negative-standoff", GANTRY, set_key("safety", "min_standoff_mm", "-5"), "'safety.min_standoff_mm' must be >= 0"),
    ("number-for-name", GANTRY, set_key(None, "name", "5"), "'name' must be a non-empty string"),
    ("number-for-kind", GANTRY, set_key(None, "kind", "3"), "'kind' must be a string"),
    ("unknown-kind", GANTRY, set_key(None, "kind", '"delta"'), "'kind' must be one of robot, gantry"),
    ("gantry-with-limits", GANTRY, lambda t: t + "\n[limits]\nspeed_mm_s = 100\n", "[limits] is not read"),
    ("unknown-key", GANTRY, set_key("axes", "speed", "1"), "unknown key(s) axes.speed"),
    ("robot-two-base", UR10, set_key("base", "xyz_mm", "[800, 500]"), "'base.xyz_mm' must be a list of 3 numbers"),
    ("robot-string-speed", UR10, set_key("limits", "speed_mm_s", '"1 m/s"'),
     "'limits.speed_mm_s' must be a finite number"),
    ("robot-inf-accel", UR10, set_key("limits", "accel_mm_s2", "inf"), "'limits.accel_mm_s2' must be a finite number"),
    ("robot-nan-centripetal", UR10, set_key("limits", "centripetal_mm_s2", "nan"),
     "'limits.centripetal_mm_s2' must be a finite number"),
    ("robot-missing-jerk", UR10, set_key("limits", "jerk_mm_s3", None), "missing key 'limits.jerk_mm_s3'"),
    ("robot-scalar-joint-speed", UR10, set_key("robot", "joint_speed_deg_s", "120"),
     "'robot.joint_speed_deg_s' must be a list of 1 or more numbers"),
    ("robot-negative-joint-speed", UR10, set_key("robot", "joint_speed_deg_s", "[120, 120, -180, 180, 180, 180]"),
     "'robot.joint_speed_deg_s' must be positive"),
    ("robot-negative-manipulability", UR10, set_key("safety", "manipulability_min", "-0.1"),
     "'safety.manipulability_min' must be >= 0"),
    ("robot-bool-loop", UR10, set_key("painting", "loop_iterations", "true"),
     "'painting.loop_iterations' must be a whole number >= 0"),
    ("robot-number-urdf", UR10, set_key("robot", "urdf", "5"), "'robot.urdf' must be a non-empty string"),
    ("robot-tool-not-table", UR10, lambda t: "tool = 5\n" + t.replace("[tool]\n", "[tool-gone]\n").replace(
        "tcp_mm = [0, 0, 150]", ""), "'tool' must be a table"),
]


@pytest.mark.parametrize("base, edit, words", [c[1:] for c in CELL_CASES], ids=[c[0] for c in CELL_CASES])
def test_broken_cell(tmp_path, picture, capsys, base, edit, words):
    f = tmp_path / "cell.toml"
    f.write_text(edit(base.read_text()))
    out = tmp_path / "job"
    code, _, err = run(capsys, "plan", picture, "-o", out, "--strokes-mm", "16,9", "--cell", f, "-q")
    check_one_line(code, err, f, words)
    assert not out.exists()


# -- calibration manifests (paintcam calibrate MANIFEST) ----------------------------------------------------

MANIFEST_CASES = [
    ("nan-distance", set_key("scan", "distance_mm", "nan"), "[[scan]] 1 'distance_mm' must be a finite number"),
    ("inf-duration", set_key("scan", "duration_s", "inf"), "[[scan]] 1 'duration_s' must be a finite number"),
    ("string-for-number", set_key("scan", "px_per_mm", '"2"'), "[[scan]] 1 'px_per_mm' must be a finite number"),
    ("bool-for-number", set_key("scan", "gamma", "true"), "[[scan]] 1 'gamma' must be a finite number"),
    ("negative-distance", set_key("scan", "distance_mm", "-40"), "[[scan]] 1 'distance_mm' must be positive"),
    ("missing-duration", set_key("scan", "duration_s", None), "[[scan]] 1 missing key 'duration_s'"),
    ("unknown-key", set_key("scan", "distance", "40"), "[[scan]] 1 unknown key(s) distance"),
    ("list-for-number", set_key("video", "fps", "[8]"), "[[video]] 1 'fps' must be a finite number"),
    ("short-roi", set_key("video", "roi", "[0, 0, 128]"), "[[video]] 1 'roi' must be [x, y, width, height]"),
    ("negative-radius", set_key("video", "radii_mm", "[5, -10]"), "[[video]] 1 'radii_mm' must be a list of radii"),
    ("nan-tone-curve", lambda t: set_key("scan", "tone_curve", "[[0, 0], [nan, 0.5], [1, 1]]")(
        set_key("scan", "gamma", None)(t)), "[[scan]] 1 'tone_curve' must be two or more"),
    ("number-for-name", set_key(None, "name", "5"), "'name' must be a non-empty string"),
]


@pytest.mark.parametrize("edit, words", [c[1:] for c in MANIFEST_CASES], ids=[c[0] for c in MANIFEST_CASES])
def test_broken_manifest(tmp_path, capsys, edit, words):
    folder = tmp_path / "campaign"
    shutil.copytree(DEMO, folder)
    f = folder / "manifest.toml"
    f.write_text(edit(f.read_text()))
    out = tmp_path / "fit"
    code, _, err = run(capsys, "calibrate", f, "-o", out, "-q")
    check_one_line(code, err, f, words)
    assert not out.exists()


# -- post profiles (paintcam post --post-dir DIR), with [flow] and [controller] -----------------------------

@pytest.fixture(scope="module")
def job(tmp_path_factory) -> Path:
    folder = tmp_path_factory.mktemp("post-job")
    out = folder / "job"
    assert main(["plan", str(_picture(folder)), "-o", str(out), "--strokes-mm", "16,9", "-q"]) == 0
    return out


POST_CASES = [
    ("nan-blend", set_key("limits", "blend_mm", "nan"), "'limits.blend_mm' must be finite"),
    ("inf-speed", set_key("limits", "max_speed_mm_s", "inf"), "'limits.max_speed_mm_s' must be finite"),
    ("string-for-number", set_key("limits", "min_speed_mm_s", '"0.01"'), "'limits.min_speed_mm_s' must be float"),
    ("bool-for-number", set_key("precision", "speed", "true"), "'precision.speed' must be int"),
    ("float-for-int", set_key("precision", "time", "3.5"), "'precision.time' must be int"),
    ("negative-speed", set_key("limits", "min_speed_mm_s", "-1"), "'limits.min_speed_mm_s' must be positive"),
    ("negative-chord", set_key("limits", "chord_mm", "-0.1"), "'limits.chord_mm' must be >= 0"),
    ("negative-move-time", set_key("limits", "min_move_time_s", "-0.001"), "'limits.min_move_time_s' must be >= 0"),
    ("bad-switch-blend", set_key("limits", "switch_blend_mm", "-0.5"), "'limits.switch_blend_mm' must be >= 0"),
    ("min-above-max-speed", set_key("limits", "min_speed_mm_s", "30000"),
     "'limits.min_speed_mm_s' must not exceed limits.max_speed_mm_s"),
    ("short-files-main", set_key("files", "main", '[[".ngc"]]'), "'files.main' must list [extension, template]"),
    ("missing-files-main", set_key("files", "main", None), "'files.main' must list [extension, template]"),
    ("number-for-units", set_key("units", "length", "5"), "'units.length' must be str"),
    ("unknown-key", set_key("limits", "blend", "1"), "unknown key 'limits.blend'"),
    ("reserved-numbers", replace('reserved = ["call"', 'reserved = [1, "call"'), "'names.reserved' must be a list of strings"),
    ("bad-part-suffix", set_key("names", "part_suffix", '"_{:03x}{}"'), "'names.part_suffix' must be a Python format"),
    ("flow-zero-scale", set_key("flow", "scale", "0"), "'flow.scale' must be positive"),
    ("flow-nan-scale", set_key("flow", "scale", "nan"), "'flow.scale' must be finite"),
    ("flow-negative-resolution", set_key("flow", "resolution", "-0.002"), "'flow.resolution' must be >= 0"),
    ("flow-precision", set_key("flow", "precision", "12"), "'flow.precision' must be 0 to 9 decimals"),
    ("flow-negative-per-move", set_key("flow", "max_per_move", "-1"), "'flow.max_per_move' must be >= 0"),
    ("flow-number-output", set_key("flow", "output", "0"), "'flow.output' must be str"),
    ("option-nan", set_key("options", "feed", "nan"), "'options.feed' must be finite"),
    ("controller-nan", set_key("controller", "cycle_s", "nan"), "[controller] cycle_s must be a finite number"),
    ("controller-inf", set_key("controller", "path_accel_fraction", "inf"),
     "[controller] path_accel_fraction must be a finite number"),
    ("controller-string", set_key("controller", "zone_fraction", '"0.5"'),
     "[controller] zone_fraction must be a finite number"),
    ("controller-float-for-int", set_key("controller", "lookahead_moves", "2.5"),
     "[controller] lookahead_moves must be a whole number"),
    ("controller-bool-for-number", set_key("controller", "cycle_s", "true"),
     "[controller] cycle_s must be a finite number"),
    ("controller-number-for-bool", set_key("controller", "blend_arcs", "1"), "[controller] blend_arcs must be true or false"),
    ("controller-negative", set_key("controller", "lookahead_moves", "-5"),
     "[controller] lookahead_moves must be a whole number >= 0"),
    ("controller-range", set_key("controller", "zone_fraction", "0.9"), "[controller] zone_fraction = 0.9"),
    ("controller-choice", set_key("controller", "join", '"avg"'), "[controller] join = 'avg'"),
    ("controller-unknown", set_key("controller", "cycle", "0.001"), "[controller] has no key 'cycle'"),
]


@pytest.mark.parametrize("edit, words", [c[1:] for c in POST_CASES], ids=[c[0] for c in POST_CASES])
def test_broken_post_profile(tmp_path, job, capsys, edit, words):
    user = tmp_path / "post"
    shutil.copytree(GCODE, user / "gcode")
    f = user / "gcode" / "profile.toml"
    f.write_text(edit(f.read_text()))
    code, _, err = run(capsys, "post", job, "--post-dir", user, "-t", "gcode", "-q")
    check_one_line(code, err, f, words)
    assert not (job / "programs").exists()


def test_the_shipped_files_pass_the_checks(tmp_path, job, capsys):
    """The editing above starts from files that load: a copy of the gcode target posts the job."""
    user = tmp_path / "post"
    shutil.copytree(GCODE, user / "gcode")
    code, _, err = run(capsys, "post", job, "--post-dir", user, "-t", "gcode", "-q")
    assert code == 0, err
    shutil.rmtree(job / "programs")


# -- case 5: a gantry that reaches a third of the canvas ------------------------------------------------------

def test_plan_warns_at_once_when_the_cell_reaches_a_third_of_the_canvas(tmp_path, picture, capsys):
    cell = tmp_path / "third.toml"
    cell.write_text(set_key("axes", "travel_mm", "[[0, 27], [0, 2000], [0, 400]]")(GANTRY.read_text()))
    out = tmp_path / "job"
    code, _, err = run(capsys, "plan", picture, "-o", out, "--strokes-mm", "16,9", "--cell", cell, "-q")
    assert code == 0, err   # post refuses later (--accept-findings writes anyway); the plan warns
    report = json.loads((out / "report.json").read_text())
    fraction = report["cell"]["reachable_fraction"]
    assert 0.2 < fraction < 0.45
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("paintcam: warning: cell 'gantry-2m': only "), err
    assert f"{100 * fraction:.1f} % of the" in lines[0] and "reachable" in lines[0]
    assert "axes.travel_mm" in lines[0] and "--width-mm" in lines[0] and "post will refuse" in lines[0]
    assert lines[0].removeprefix("paintcam: warning: ") in report["messages"]
    code, _, err = run(capsys, "post", out, "-t", "gcode", "-q")
    assert code == 2 and "travel" in err and not (out / "programs").exists()


def test_a_cell_that_reaches_everything_says_nothing(tmp_path, picture, capsys):
    out = tmp_path / "job"
    code, _, err = run(capsys, "plan", picture, "-o", out, "--strokes-mm", "16,9", "--cell", GANTRY, "-q")
    assert code == 0 and err == ""
    report = json.loads((out / "report.json").read_text())
    assert report["cell"]["reachable_fraction"] == 1.0 and report["cell"]["warning"] is None
    assert not any("reachable" in m for m in report["messages"])
