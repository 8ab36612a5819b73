"""report.html: one self-contained page per job folder (paintcam.job.html).

- Every section is there with its heading, on a full job and on one with nothing but an empty report.json;
  a section whose inputs the job lacks says "not in this job: ..." and which command makes them.
- Nothing is fetched: every <img> is a data: URI, every link a fragment, no http(s) address anywhere.
- A report string holding markup is shown as text, never run.
- missing_sections() notices a section that is not there (each builder removed in turn).
- In a real browser (headless Chromium): the script runs without a console message (and a planted script
  error is caught), every section is in the DOM, and the page is not blank. Skipped (with the reason) where `chromium` is not on PATH, unless
  PAINTCAM_REQUIRE_CHROMIUM=1, which makes that a failure (Debian's chromium package: apt-get install chromium).
"""

from __future__ import annotations

import base64
import html
import json
import os
import re
import shutil
import subprocess
from pathlib import Path

import cv2
import numpy as np
import pytest

from paintcam.base import InputError
from paintcam.job import html as report_html
from paintcam.job.html import MAX_WIDTH_PX, SECTION_IDS, missing_sections, render_report_html, write_report_html

EVIL = "<script>alert(1)</script>"


# ---------------------------------------------------------------------------------------------------------------------
# a tiny job folder


def _report() -> dict:
    """The report.json keys report.html reads, with small made-up figures of the real shapes."""
    breakdown = {"spray_on_s": 10.0, "lines_spray_off_s": 0.0, "link_s": 2.0, "approach_s": 0.3, "retract_s": 0.3,
                 "travel_s": 0.0, "plan_lines_s": 9.0, "dynamics_s": 1.0, "total_s": 12.6}
    layer = {"diameter_mm": 27.0, "sigma_mm": 6.75, "standoff_mm": 65.0, "peak_rate_per_s": 0.3,
             "truncation_sigma": 2.0, "path_length_mm": 1200.0, "paint_time_s": 9.0, "paths": 4, "spray_switches": 8,
             "points": 120, "passes": 1, "spacing_mm": 5.06, "threshold": 0.01,
             "speed_mm_s": {"min": 2.0, "median": 800.0, "max": 1000.0}}
    verify = {"time_s": 25.2, "executed_time_s": 25.2, "rmse_vs_target": 0.051, "rmse_vs_plan": 0.0065,
              "rmse_vs_executed": 0.0012, "time_vs_executed": 0.0009, "passed": True, "problems": [],
              "warnings": ["takes 25.2 s on its controller model"], "picture": "verify_gcode.png",
              "bounds": {"rmse_vs_executed": 0.005, "time_vs_executed": 0.02},
              "controller": {"name": "LinuxCNC 2.9 trajectory planner"}}
    return {
        "canvas": {"width_mm": 40.0, "height_mm": 30.0, "px_per_mm": 1.0, "width_px": 40, "height_px": 30},
        "strategy": "layered", "solver": "lsq", "spray": "paper-2015", "vmax_mm_s": 1000.0,
        "layers": [layer, dict(layer, diameter_mm=9.0, sigma_mm=2.25, standoff_mm=20.0)],
        "paint_time_s": 18.0, "travel_length_mm": 300.0, "travel_time_s_at_vmax": 0.3,
        "quality": {"rmse": 0.0507, "psnr_db": 25.9, "ssim": 0.84, "overpaint_fraction": 0.0297},
        "compute_s": 1.5, "plan_compute_s": 1.0, "peak_rss_mb": 200.0, "messages": ["a note"],
        "image": "samples/cameraman.png", "image_orientation": {"applied": "none"},
        "execution": {"time_s": 25.2, "rmse_vs_plan": 0.0062, "compute_s": 0.5, "modulate": "speed",
                      "breakdown": {"layers": [breakdown, breakdown], "total": dict(breakdown, total_s=25.2)}},
        "cell": {"name": "default-gantry", "kind": "gantry", "source": "default", "reachable_fraction": 1.0,
                 "checked_points": 240, "counts": {"unreachable": 0, "joint_limit": 0}, "findings": [],
                 "findings_listed": 0, "findings_total": 0, "warning": None},
        "programs": {"gcode": {"folder": "programs/gcode", "main": "job.ngc", "files": ["job.ngc"], "parts": 1,
                               "moves": 240, "time_s": 25.3, "programmed_time_s": 24.0, "lines": 260,
                               "bytes": 8000, "warnings": [],
                               "controller": {"name": "LinuxCNC 2.9 trajectory planner"}}},
        "verify": {"gcode": verify},
    }


def _gray(h: int, w: int, seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    return rng.integers(0, 256, (h, w), dtype=np.uint8)


def _write_pictures(folder: Path, wide_px: int = 1500) -> None:
    cv2.imwrite(str(folder / "target.png"), (np.linspace(0, 65535, 30 * 40).reshape(30, 40)).astype(np.uint16))
    for name, seed in (("preview.png", 1), ("canvas_layer1.png", 2), ("canvas_layer2.png", 1),
                       ("executed.png", 3)):
        cv2.imwrite(str(folder / name), _gray(30, 40, seed))
    for k in (1, 2):
        cv2.imwrite(str(folder / f"paths_layer{k}.png"), np.dstack([_gray(50, 60, k + 10)] * 3))
    rgba = np.dstack([_gray(40, 80, 20), _gray(40, 80, 21), _gray(40, 80, 22), np.full((40, 80), 255, np.uint8)])
    cv2.imwrite(str(folder / "layers.png"), rgba)
    cv2.imwrite(str(folder / "speed_profile.png"), rgba)
    cv2.imwrite(str(folder / "verify_gcode.png"), np.dstack([_gray(60, wide_px, 30)] * 3))


def _job(folder: Path, report: dict | None = None, pictures: bool = True) -> Path:
    folder.mkdir(parents=True, exist_ok=True)
    (folder / "report.json").write_text(json.dumps(_report() if report is None else report), encoding="utf-8")
    if pictures:
        _write_pictures(folder)
    return folder


@pytest.fixture
def job(tmp_path: Path) -> Path:
    return _job(tmp_path / "job")


def _section(text: str, key: str) -> str:
    m = re.search(rf'<section id="{key}">(.*?)</section>', text, flags=re.DOTALL)
    assert m is not None, f"no section {key}"
    return m.group(1)


def _text(markup: str) -> str:
    return html.unescape(re.sub(r"<[^>]+>", " ", markup))


def _images(text: str) -> list[np.ndarray]:
    out = []
    for b64 in re.findall(r'<img src="data:image/png;base64,([A-Za-z0-9+/=]+)"', text):
        out.append(cv2.imdecode(np.frombuffer(base64.b64decode(b64), np.uint8), cv2.IMREAD_UNCHANGED))
    return out


# ---------------------------------------------------------------------------------------------------------------------
# the page, without a browser


def test_every_section_and_heading_is_there(job):
    path = write_report_html(job)
    assert path == job / "report.html"
    text = path.read_text(encoding="utf-8")
    assert missing_sections(text) == []
    for key in SECTION_IDS:
        assert re.search(rf'<section id="{key}"><h2>[^<]+</h2>', text), key
    assert text == render_report_html(job)
    assert sorted(p.name for p in job.iterdir() if p.name.startswith(".")) == []   # no temporaries left


def test_nothing_is_fetched(job):
    text = write_report_html(job).read_text(encoding="utf-8")
    assert "http://" not in text and "https://" not in text
    srcs = re.findall(r'\ssrc="([^"]*)"', text)
    assert srcs and all(s.startswith("data:image/png;base64,") for s in srcs)
    assert all(h.startswith("#") for h in re.findall(r'\shref="([^"]*)"', text))
    assert "<link" not in text and "@import" not in text and "url(" not in text
    assert len(re.findall(r"<img\b", text)) == len(srcs) == len(_images(text))
    assert "default-src 'none'" in text    # the page's CSP forbids fetching anything else


def test_pictures_are_shrunk_and_target_shown_as_paint(job):
    text = render_report_html(job)
    images = _images(text)
    assert all(im is not None for im in images)
    assert max(im.shape[1] for im in images) == MAX_WIDTH_PX          # verify_gcode.png was 1500 px wide
    target = cv2.imread(str(job / "target.png"), cv2.IMREAD_UNCHANGED)
    shown = _images(_section(text, "canvases"))[0]
    assert shown.dtype == np.uint8 and shown.shape == target.shape
    assert np.abs(shown.astype(int) - (255 - np.round(target / 257.0))).max() <= 1   # paint dark, as preview.png


def test_layer_slider_steps_through_the_canvases(job):
    canvases = _section(render_report_html(job), "canvases")
    assert re.search(r'<input type="range" id="layer-slider" min="1" max="2" step="1" value="2">', canvases)
    assert "after layer 1 of 2 (27 mm)" in canvases and "after layer 2 of 2 (9 mm)" in canvases
    assert 'data-frame="1"' in canvases and 'data-frame="2"' in canvases
    assert "preview.png" in canvases      # the last frame is the plan's preview


def test_a_job_without_programs_says_so(tmp_path):
    report = _report()
    del report["programs"], report["verify"]
    text = write_report_html(_job(tmp_path / "job", report)).read_text(encoding="utf-8")
    programs = _section(text, "programs")
    assert "not in this job: programs (run paintcam post)" in programs
    assert "run paintcam verify" in programs
    assert missing_sections(text) == []


def test_a_program_not_verified_says_so(tmp_path):
    report = _report()
    del report["verify"]
    programs = _section(render_report_html(_job(tmp_path / "job", report)), "programs")
    assert "not in this job: the dry run of gcode (run paintcam verify)" in programs
    assert "25.3 s" in programs


def test_an_empty_report_still_has_every_section(tmp_path):
    folder = _job(tmp_path / "bare", report={}, pictures=False)
    text = write_report_html(folder).read_text(encoding="utf-8")
    assert missing_sections(text) == []
    assert "<img" not in text
    for key, missing in (("canvases", "target.png"), ("front", "front.png"), ("programs", "programs"),
                         ("cell", "the cell's checks"), ("paths", "layers")):
        assert f"not in this job: {missing}" in _text(_section(text, key)), key


def test_front_and_schedule(tmp_path):
    report = _report()
    cand = {"strokes_mm": [81.0, 9.0], "time_weight": 1.0, "over_weight": 0.0, "paint_time_s": 100.0, "rmse": 0.05,
            "ssim": 0.84, "overpaint_fraction": 0.03}
    report["schedule"] = {"quality": 1.1, "rmse_bound": 0.055, "met": True, "overpaint": None, "overpaint_bound": None,
                          "ssim_drop": None, "ssim_bound": None, "chosen": [81.0, 9.0], "chosen_time_weight": 1.0,
                          "chosen_over_weight": 0.0, "raster": dict(cand, strokes_mm=[9.0], paint_time_s=900.0),
                          "candidates": [cand, dict(cand, strokes_mm=[27.0, 9.0], paint_time_s=50.0, rmse=0.07)]}
    folder = _job(tmp_path / "job", report)
    cv2.imwrite(str(folder / "front.png"), np.dstack([_gray(40, 60, 5)] * 3))
    front = _section(render_report_html(folder), "front")
    assert "not in this job" not in front
    assert "front.png" in front and front.count("<tr") == 1 + 3      # head, two candidates, the raster
    assert re.search(r'<tr class="chosen"><td>81 / 9 mm</td>', front)
    assert "(raster)" in front


def test_report_strings_cannot_inject_markup(tmp_path):
    report = _report()
    report["image"] = EVIL
    report["messages"] = [EVIL]
    report["cell"].update(kind="robot", warning=EVIL, findings=[{"kind": EVIL, "layer": 1, "path": 0, "point": 3,
                                                                  "xyz_mm": [1.0, 2.0, 3.0], "detail": EVIL}])
    report["programs"][EVIL] = dict(report["programs"]["gcode"], main=EVIL, warnings=[EVIL])
    report["verify"][EVIL] = dict(report["verify"]["gcode"], problems=[EVIL], passed=False, picture=EVIL)
    report["layers"][0]["diameter_mm"] = EVIL    # not a number: shown as a dash
    text = render_report_html(_job(tmp_path / "job", report))
    assert EVIL not in text
    assert "&lt;script&gt;alert(1)&lt;/script&gt;" in text
    assert text.count("<script") == 1            # the page's own
    assert missing_sections(text) == []


def test_no_report_json_is_an_input_error(tmp_path):
    with pytest.raises(InputError, match="no report.json"):
        write_report_html(tmp_path)
    (tmp_path / "report.json").write_text("{not json", encoding="utf-8")
    with pytest.raises(InputError, match="JSON"):
        write_report_html(tmp_path)
    assert not (tmp_path / "report.html").exists()


@pytest.mark.parametrize("key", SECTION_IDS)
def test_missing_sections_notices_a_section_that_is_not_there(job, monkeypatch, key):
    monkeypatch.setattr(report_html, "_SECTIONS", tuple(s for s in report_html._SECTIONS if s[0] != key))
    assert missing_sections(render_report_html(job)) == [key]


def test_missing_sections_wants_a_heading():
    assert missing_sections('<section id="summary"><p>no heading</p></section>')[0] == "summary"
    headed = "".join(f'<section id="{k}"><h2>{k}</h2></section>' for k in SECTION_IDS)
    assert missing_sections(headed) == []


# ---------------------------------------------------------------------------------------------------------------------
# in a real browser


def chromium_missing() -> str | None:
    """None when headless Chromium can be run here, else the reason (for pytest.skip)."""
    if shutil.which("chromium") is None:
        return "Chromium is not installed (chromium not on PATH; Debian's chromium package: apt-get install chromium)"
    return None


def chromium_required() -> bool:
    """With PAINTCAM_REQUIRE_CHROMIUM=1 a missing Chromium fails the browser tests, else skips them."""
    return os.environ.get("PAINTCAM_REQUIRE_CHROMIUM", "") not in ("", "0")


def _chromium() -> str:
    """The chromium binary; skips the test where there is none (fails it with PAINTCAM_REQUIRE_CHROMIUM=1)."""
    reason = chromium_missing()
    if reason is not None:
        if chromium_required():
            pytest.fail(f"PAINTCAM_REQUIRE_CHROMIUM is set, but {reason}")
        pytest.skip(reason)
    return shutil.which("chromium") or "chromium"


def _headless(binary: str, profile: Path, *args: str) -> subprocess.CompletedProcess:
    cmd = [binary, "--headless=new", "--no-sandbox", "--disable-gpu", "--no-first-run", "--no-default-browser-check",
           "--disable-extensions", "--hide-scrollbars", f"--user-data-dir={profile}", "--enable-logging=stderr",
           "--v=0", *args]
    done = subprocess.run(cmd, capture_output=True, text=True, timeout=180, check=False)
    assert done.returncode == 0, f"chromium exited {done.returncode}: {done.stderr[-2000:]}"
    return done


def _console(stderr: str) -> list[str]:
    """What the page said on the console (errors, uncaught exceptions, refused loads): Chromium's log lines."""
    return [line for line in stderr.splitlines() if ":CONSOLE" in line or "Uncaught" in line]


@pytest.mark.parametrize("full", [True, False], ids=["full job", "empty report"])
def test_report_in_chromium(tmp_path, full):
    chromium = _chromium()
    folder = _job(tmp_path / "job", None if full else {}, pictures=full)
    url = write_report_html(folder).as_uri()
    dom = _headless(chromium, tmp_path / "profile", "--dump-dom", url)
    assert _console(dom.stderr) == []
    assert re.search(r'<body[^>]*\sdata-ready="1"', dom.stdout), "the page's script did not finish"
    assert missing_sections(dom.stdout) == []
    if full:   # the script shows the sliders and one frame of each at a time (two sliders of two layers)
        frames = re.findall(r'<div class="frame" data-frame="\d+"[^>]*>', dom.stdout)
        assert len(frames) == 4 and len([f for f in frames if " hidden" in f]) == 2, frames
        assert dom.stdout.count('<div class="controls">') == 2 and 'class="controls" hidden' not in dom.stdout
    shot = tmp_path / "page.png"
    done = _headless(chromium, tmp_path / "profile", f"--screenshot={shot}", "--window-size=1400,3000", url)
    assert _console(done.stderr) == []
    image = cv2.imread(str(shot), cv2.IMREAD_COLOR)
    assert image is not None and image.shape[:2] == (3000, 1400)
    assert len(np.unique(image.reshape(-1, 3), axis=0)) > 8, "blank screenshot"
    assert (image.min(axis=2) < 100).mean() > 0.002, "no text or pictures drawn"


def test_chromium_check_catches_a_script_error(tmp_path, monkeypatch):
    chromium = _chromium()
    monkeypatch.setattr(report_html, "_SCRIPT", report_html._SCRIPT.replace('"use strict";', '"use strict"; nope();'))
    url = write_report_html(_job(tmp_path / "job")).as_uri()
    dom = _headless(chromium, tmp_path / "profile", "--dump-dom", url)
    assert any("nope is not defined" in line for line in _console(dom.stderr))
    assert 'data-ready="1"' not in dom.stdout
