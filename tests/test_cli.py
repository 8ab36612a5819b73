"""The command line: a small job end to end, and one clear line plus an exit code for each bad input."""

from __future__ import annotations

import json
import os
from pathlib import Path

import cv2
import numpy as np
import pytest

from paintcam.cli import main


@pytest.fixture
def picture(tmp_path: Path) -> Path:
    g = np.full((60, 80), 230, np.uint8)
    cv2.circle(g, (30, 30), 18, 60, -1)
    cv2.rectangle(g, (55, 10), (72, 50), 140, -1)
    f = tmp_path / "pic.png"
    cv2.imwrite(str(f), g)
    return f


def run(capsys, *args: str) -> tuple[int, str, str]:
    code = main([str(a) for a in args])
    out, err = capsys.readouterr()
    return code, out, err


def test_plan_writes_the_job_folder(tmp_path, picture, capsys):
    out = tmp_path / "job"
    code, stdout, _ = run(capsys, "plan", picture, "-o", out, "--strokes-mm", "16,6", "--compare-raster")
    assert code == 0
    names = set(os.listdir(out))
    assert {"report.json", "target.png", "preview.png", "plan.npz", "layers.png", "speed_profile.png",
            "canvas_layer1.png", "canvas_layer2.png", "paths_layer1.png", "paths_layer2.png"} <= names
    assert not [n for n in names if n.endswith(".tmp")]
    report = json.loads((out / "report.json").read_text())
    assert report["canvas"] == {"width_mm": 80.0, "height_mm": 60.0, "px_per_mm": 1.0, "width_px": 80,
                                "height_px": 60, "pictures_scale": 1.0}
    for layer in report["layers"]:
        assert {"diameter_mm", "sigma_mm", "standoff_mm", "peak_rate_per_s", "truncation_sigma",
                "path_length_mm", "paint_time_s"} <= set(layer)
    assert report["paint_time_s"] == pytest.approx(sum(la["paint_time_s"] for la in report["layers"]))
    assert {"rmse", "ssim", "overpaint_fraction"} <= set(report["quality"])
    assert report["quality"]["rmse"] < 0.15 and report["quality"]["ssim"] > 0.55  # hard edges, 6 mm stroke
    assert report["compute_s"] > 0
    base = report["raster_baseline"]
    assert 0 < base["paint_time_ratio"] < 1
    target = cv2.imread(str(out / "target.png"), cv2.IMREAD_UNCHANGED)
    assert target.dtype == np.uint16 and target.shape == (60, 80)
    assert abs(int(target[30, 30]) / 65535 - (1 - 60 / 255)) < 1e-3  # value / 65535 = intensity, row 0 top
    preview = cv2.imread(str(out / "preview.png"), cv2.IMREAD_UNCHANGED)
    assert preview.shape == (60, 80) and preview[30, 30] < 120 < preview[2, 40]
    assert "paint time" in stdout


def test_white_picture_is_an_empty_plan_not_an_error(tmp_path, capsys):
    f = tmp_path / "white.png"
    cv2.imwrite(str(f), np.full((40, 40), 255, np.uint8))
    code, stdout, _ = run(capsys, "plan", f, "-o", tmp_path / "job", "--strokes-mm", "16,6")
    assert code == 0
    report = json.loads((tmp_path / "job" / "report.json").read_text())
    assert report["paint_time_s"] == 0 and "nothing to paint" in report["messages"][0]
    assert "nothing to paint" in stdout


def test_black_picture_works(tmp_path, capsys):
    f = tmp_path / "black.png"
    cv2.imwrite(str(f), np.zeros((40, 40), np.uint8))
    code, _, _ = run(capsys, "plan", f, "-o", tmp_path / "job", "--strokes-mm", "16,6", "-q")
    assert code == 0
    assert json.loads((tmp_path / "job" / "report.json").read_text())["paint_time_s"] > 0


def _write(tmp_path: Path, name: str, data: bytes) -> Path:
    f = tmp_path / name
    f.write_bytes(data)
    return f


BAD = [
    # (id, files to make, arguments after IMAGE, exit code, words the message must hold)
    ("not-an-image", {"x.png": b"this is text"}, [], 2, "not a readable PNG, JPEG or TIFF"),
    ("empty-file", {"x.png": b""}, [], 2, "empty (0 bytes)"),
    ("missing-file", {}, [], 2, "no such file"),
    ("absurd-size", None, ["--width-mm", "2000000", "--px-per-mm", "10"], 3, "GiB"),
    ("negative-vmax", None, ["--vmax-mm-s", "-5"], 2, "--vmax-mm-s must be a positive finite number"),
    ("nan-vmax", None, ["--vmax-mm-s", "nan"], 2, "--vmax-mm-s must be a positive finite number"),
    ("zero-vmax", None, ["--vmax-mm-s", "0"], 2, "--vmax-mm-s must be a positive finite number"),
    ("zero-width", None, ["--width-mm", "0"], 2, "--width-mm must be a positive finite number"),
    ("nan-px-per-mm", None, ["--px-per-mm", "nan"], 2, "--px-per-mm must be a positive finite number"),
    ("negative-stroke", None, ["--strokes-mm", "16,-6"], 2, "--strokes-mm must be a positive"),
    ("increasing-strokes", None, ["--strokes-mm", "6,16"], 2, "must strictly decrease"),
    ("auto-one-diameter", None, ["--strokes-mm", "auto", "--stroke-range-mm", "9"], 2, "expected two diameters"),
    ("auto-reversed-range", None, ["--strokes-mm", "auto", "--stroke-range-mm", "81,9"], 2,
     "two increasing positive diameters"),
    ("auto-outside-profile", None, ["--strokes-mm", "auto", "--stroke-range-mm", "9,500"], 2,
     "outside spray profile"),
    ("auto-quality-below-1", None, ["--strokes-mm", "auto", "--quality", "0.5"], 2, "--quality must be at least 1"),
    ("negative-time-weight", None, ["--time-weight", "-1"], 2, "--time-weight must be a finite number >= 0"),
    ("nan-time-weight", None, ["--time-weight", "nan"], 2, "--time-weight must be a finite number >= 0"),
    ("auto-raster", None, ["--strokes-mm", "auto", "--strategy", "raster"], 2, "chooses layered schedules"),
    ("text-strokes", None, ["--strokes-mm", "big,small"], 2, "comma-separated diameters"),
    ("stroke-out-of-range", None, ["--strokes-mm", "500,9"], 2, "outside spray profile"),
    ("unknown-profile", None, ["--spray", "no-such-gun"], 2, "unknown spray profile 'no-such-gun'; known: "),
    ("unknown-strategy", None, ["--strategy", "zigzag"], 2, "'zigzag' is not one of"),
]


@pytest.mark.parametrize("files, extra, code, words", [b[1:] for b in BAD], ids=[b[0] for b in BAD])
def test_bad_input_gives_one_line_and_no_output(tmp_path, picture, capsys, files, extra, code, words):
    image = picture if files is None else tmp_path / "x.png"
    for name, data in (files or {}).items():
        _write(tmp_path, name, data)
    out = tmp_path / "job"
    got, _, err = run(capsys, "plan", image, "-o", out, *extra)
    assert got == code
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("paintcam: error: ")
    assert words in lines[0]
    assert "Traceback" not in err
    assert not out.exists()


def test_output_path_that_is_a_file(tmp_path, picture, capsys):
    f = _write(tmp_path, "file.txt", b"x")
    code, _, err = run(capsys, "plan", picture, "-o", f)
    assert code == 2 and "is not a folder" in err


def test_help_explains_units(capsys):
    code, out, _ = run(capsys, "plan", "--help")
    assert code == 0
    for words in ("mm/s", "Canvas width in mm", "pixels per mm", "dwell in s"):
        assert words in out


def test_the_plan_options_defaults_make_a_plan_of_one_piece():
    # paintcam demo plans with the declared defaults, as click gives them (a flag's may be None)
    from paintcam.cli import _defaults, _plan_arguments

    kwargs = _plan_arguments(**{name: p.default for name, p in _defaults().items()})
    assert kwargs["tiles"] is None and kwargs["stations"] is None and kwargs["auto"] is None
