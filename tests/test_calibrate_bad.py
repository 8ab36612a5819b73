"""paintcam calibrate on spoilt measurements: a warning naming the file, or one clear line and exit 2."""

from __future__ import annotations

import json
import re
from dataclasses import replace
from pathlib import Path

import cv2
import numpy as np
import pytest

from paintcam.calibrate.synth import SETTINGS, Conditions, render_scan, render_video, write_video
from paintcam.cli import main

SMALL = replace(SETTINGS["demo"], distances_mm=(40.0, 70.0, 100.0), px_per_mm=(1.0, 1.0, 1.0),
                video_distances_mm=())
GUN = SMALL.gun
SIGMA_70 = GUN.sigma_mm(70.0)  # 7.5 mm: the sheet the cases below spoil is scan_070.png


@pytest.fixture
def campaign(tmp_path) -> Path:
    from paintcam.calibrate.synth import write_campaign

    return write_campaign(tmp_path / "c", SMALL, seed=7)


def _sheet(folder: Path, centres, shape=(70, 140), duration_s=1.4, cond: Conditions | None = None,
           name="scan_070.png") -> None:
    rng = np.random.default_rng(11)
    gray = render_scan(GUN, 70.0, duration_s, 1.0, shape, centres, cond or SMALL.cond, rng)
    cv2.imwrite(str(folder / name), gray)


def _add_video(manifest: Path, name: str) -> None:
    with open(manifest, "a", encoding="utf-8") as fh:
        fh.write(f'\n[[video]]\nfile = "{name}"\ndistance_mm = 70\nfps = 8\npx_per_mm = 1\n')


def run(capsys, manifest: Path, out: Path) -> tuple[int, str, str]:
    code = main(["calibrate", str(manifest), "-o", str(out), "-q"])
    stdout, err = capsys.readouterr()
    return code, stdout, err


def _spots(folder):
    _sheet(folder, [(35.3, 35.2), (105.6, 34.8)], cond=replace(SMALL.cond, spots=10))


def _lighting(folder):
    _sheet(folder, [(35.3, 35.2), (105.6, 34.8)], cond=replace(SMALL.cond, lighting=0.3))


def _texture(folder):
    _sheet(folder, [(35.3, 35.2), (105.6, 34.8)], cond=replace(SMALL.cond, texture=0.06, noise=0.01))


def _edge(folder):
    _sheet(folder, [(35.3, 35.2), (136.0, 34.8)])


WARN = [
    # (id, spoil scan_070.png, words of the warning, bursts fitted on it, sigma's tolerance)
    # ten spots per burst, 5 % of its area within 1.5 sigma: one of the two bursts comes out 3 % narrow
    ("outlier-spots", _spots, r"scan 'scan_070.png': masked \d+ outlier spot\(s\) \(non-adhesion", 2, 0.04),
    ("uneven-lighting", _lighting, "scan 'scan_070.png': uneven lighting: the paper's white varies", 2, 0.02),
    # 6 % texture on a 0.35 peak: a signal-to-noise ratio of 6 per pixel
    ("paper-texture", _texture, "scan 'scan_070.png': noisy paper (texture or scanner noise)", 2, 0.06),
    ("burst-at-edge", _edge, "scan 'scan_070.png': burst at (", 1, 0.02),
    ("touching-bursts", lambda f: _sheet(f, [(30.3, 35.2), (55.6, 34.8), (115.0, 35.0)]),
     "scan 'scan_070.png': burst at (", 1, 0.02),
]


@pytest.mark.parametrize("spoil, words, bursts, tol", [w[1:] for w in WARN], ids=[w[0] for w in WARN])
def test_spoilt_sheet_warns_and_still_fits(tmp_path, campaign, capsys, spoil, words, bursts, tol):
    spoil(campaign.parent)
    code, _, err = run(capsys, campaign, tmp_path / "fit")
    assert code == 0
    lines = [ln for ln in err.splitlines() if ln.startswith("paintcam: warning: ")]
    assert any(re.search(words, ln) if "\\" in words else words in ln for ln in lines), err
    report = json.loads((tmp_path / "fit" / "report.json").read_text())
    scan = next(s for s in report["scans"] if s["file"] == "scan_070.png")
    assert len(scan["bursts"]) == bursts
    assert scan["sigma_mm"] == pytest.approx(SIGMA_70, rel=tol)  # robust: still the right sigma
    assert "Traceback" not in err


def test_edge_and_touching_warnings_say_why(tmp_path, campaign, capsys):
    _edge(campaign.parent)
    _, _, err = run(capsys, campaign, tmp_path / "a")
    assert "touches the sheet's edge; skipped" in err
    _sheet(campaign.parent, [(30.3, 35.2), (55.6, 34.8), (115.0, 35.0)])
    _, _, err = run(capsys, campaign, tmp_path / "b")
    assert "two bursts touch" in err and "skipped" in err


def _blank(folder):
    _sheet(folder, [])


def _saturated(folder):
    _sheet(folder, [(35.3, 35.2), (105.6, 34.8)], duration_s=6.0)


def _only_at_edge(folder):
    _sheet(folder, [(0.0, 35.0)])


def _one_distance(folder):
    text = (folder / "manifest.toml").read_text()
    (folder / "manifest.toml").write_text(re.sub(r"distance_mm = \d+", "distance_mm = 70", text))


def _unreadable_video(folder):
    (folder / "video.avi").write_bytes(b"this is not a video" * 50)
    _add_video(folder / "manifest.toml", "video.avi")


def _video_without_burst(folder):
    frames = render_video(GUN, 70.0, 8.0, 1.0, 64, 12, 100.0, SMALL.cond, np.random.default_rng(2))
    write_video(folder / "empty.avi", frames, 8.0)
    _add_video(folder / "manifest.toml", "empty.avi")


def _edit(pattern: str, repl: str):
    def spoil(folder):
        text = (folder / "manifest.toml").read_text()
        (folder / "manifest.toml").write_text(re.sub(pattern, repl, text, count=1))
    return spoil


BAD = [
    # (id, spoil the campaign, words of the error)
    ("blank-scan", _blank, "scan 'scan_070.png': no burst found"),
    ("saturated-scan", _saturated, "mm is saturated (the deposit is no longer linear"),
    ("only-burst-at-edge", _only_at_edge, "scan 'scan_070.png': no usable burst: burst at ("),
    ("too-few-distances", _one_distance, "too few distances for the cone fit: every scan is at 70 mm"),
    ("unreadable-video", _unreadable_video, "video 'video.avi': cannot be read as a video"),
    ("video-without-burst", _video_without_burst, "video 'empty.avi': no burst in it"),
    ("unreadable-scan", lambda f: (f / "scan_070.png").write_bytes(b"junk"), "not a readable PNG, JPEG or TIFF"),
    ("missing-file", _edit(r'file = "scan_070.png"', 'file = "nowhere.png"'),
     "[[scan]] 2 'nowhere.png': no such file"),
    ("missing-key", _edit(r"duration_s = [\d.]+\n", ""), "[[scan]] 1 missing key 'duration_s'"),
    ("unknown-key", _edit(r"gamma = ", "gama = "), "[[scan]] 1 unknown key(s) gama; valid: "),
    ("negative-distance", _edit(r"distance_mm = 40", "distance_mm = -40"), "'distance_mm' must be positive"),
    ("gamma-and-curve", _edit(r"gamma = 2.2", "gamma = 2.2\ntone_curve = [[0, 0], [1, 1]]"),
     "give either 'gamma' or 'tone_curve'"),
    ("paper-white-in-levels", _edit(r"gamma = 2.2", "paper_white = 235"), "'paper_white' is a fraction"),
    ("not-toml", _edit(r"\[\[scan\]\]", "[[scan"), "not valid TOML"),
]


@pytest.mark.parametrize("spoil, words", [b[1:] for b in BAD], ids=[b[0] for b in BAD])
def test_bad_campaign_gives_one_line_and_no_output(tmp_path, campaign, capsys, spoil, words):
    spoil(campaign.parent)
    out = tmp_path / "fit"
    code, _, err = run(capsys, campaign, out)
    assert code == 2
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("paintcam: error: "), err
    assert words in lines[0]
    assert "Traceback" not in err
    assert not out.exists()
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".fit")]


def test_two_distances_warn_that_nothing_checks_the_cone(tmp_path, capsys):
    from paintcam.calibrate.synth import write_campaign

    manifest = write_campaign(tmp_path / "c", replace(SMALL, distances_mm=(40.0, 100.0), px_per_mm=(1.0, 1.0)))
    code, _, err = run(capsys, manifest, tmp_path / "fit")
    assert code == 0
    assert "scans at only two distances (40, 100 mm)" in err
    assert json.loads((tmp_path / "fit" / "report.json").read_text())["cone"]["residual_mm"] is None


def test_output_folder_with_other_files_is_refused(tmp_path, campaign, capsys):
    out = tmp_path / "fit"
    out.mkdir()
    (out / "notes.txt").write_text("mine")
    code, _, err = run(capsys, campaign, out)
    assert code == 2 and "holds other files (notes.txt)" in err
    assert (out / "notes.txt").read_text() == "mine"
