"""paintcam calibrate: known guns recovered from synthetic scans and videos, and the fitted profile planned with."""

from __future__ import annotations

import json
import math
import tomllib
from dataclasses import replace
from pathlib import Path

import cv2
import numpy as np
import pytest

from paintcam.base.resources import data_dir
from paintcam.calibrate import calibrate_job
from paintcam.calibrate.synth import SETTINGS, write_campaign
from paintcam.cli import main
from paintcam.plan.spray import known_profiles, load_profile

DEMO = data_dir("calibration") / "demo"


def _truth(folder: Path) -> dict:
    return tomllib.loads((folder / "truth.toml").read_text())


@pytest.fixture(scope="module")
def demo_fit(tmp_path_factory) -> dict:
    """The shipped demo campaign, calibrated."""
    out = tmp_path_factory.mktemp("demo") / "fit"
    return {"report": calibrate_job(DEMO / "manifest.toml", out), "out": out}


@pytest.fixture(scope="module")
def elliptic_fit(tmp_path_factory) -> dict:
    """A very different gun: 3-sigma truncation, elliptical spray, constant total flow."""
    folder = tmp_path_factory.mktemp("elliptic")
    write_campaign(folder, SETTINGS["elliptic"], seed=3)
    return {"report": calibrate_job(folder / "manifest.toml", folder / "fit"), "truth": _truth(folder),
            "out": folder / "fit"}


def test_demo_recovers_the_known_gun(demo_fit):
    rep, truth = demo_fit["report"], _truth(DEMO)
    for scan in rep["scans"]:
        d = scan["distance_mm"]
        sigma = truth["sigma_at_0_mm"] + truth["slope"] * d
        assert scan["sigma_mm"] == pytest.approx(sigma, rel=0.02)          # sigma within 2 %
        assert scan["peak_rate_per_s"] == pytest.approx(truth["peak_rate_per_s"], rel=0.05)  # rate within 5 %
        assert scan["ellipticity"] < 0.05 and scan["truncation_suggested"] == 2.0
        assert len(scan["bursts"]) == 2
    assert rep["cone"]["slope"] == pytest.approx(truth["slope"], rel=0.03)  # cone slope within 3 %
    assert rep["cone"]["residual_mm"] < 0.2
    assert rep["flow_law"] == "constant_peak" and rep["truncation_sigma"] == 2.0
    (video,) = rep["videos"]
    assert abs(video["saturation"] - truth["saturation"]) < 0.02           # saturation within 0.02
    assert video["start_s"] == pytest.approx(0.5, abs=0.05)
    # the centre leaves its linear range when the camera's soft ceiling bends it by 3 %: about 1.3 s in
    assert 0.9 < video["linear_until_s"] < 1.6
    assert video["disagreement_rms"] < 0.05 and video["sigma_ratio"] == pytest.approx(1.0, abs=0.05)


def test_demo_report_and_files(demo_fit):
    rep, out = demo_fit["report"], demo_fit["out"]
    assert sorted(p.name for p in out.iterdir()) == ["cone.png", "deposition_1.png", "profile.toml",
                                                     "profiles.png", "report.json"]
    assert json.loads((out / "report.json").read_text())["flow_law"] == rep["flow_law"]
    for key in ("file", "distance_mm", "sigma_mm", "peak_rate_per_s", "ellipticity", "sigma_mm_err",
                "axis_angle_deg", "truncation_suggested"):
        assert key in rep["scans"][0]
    assert {"sigma_at_0_mm", "slope", "residual_mm"} <= set(rep["cone"])
    assert {"file", "distance_mm", "saturation", "linear_until_s", "disagreement_rms"} <= set(rep["videos"][0])
    p = load_profile(out / "profile.toml")
    assert (p.standoff_min_mm, p.standoff_max_mm) == pytest.approx((24.0, 216.0))  # 40-200 mm, +-10 % span
    for stroke in rep["strokes"]:  # the standoff for a wanted diameter, and back
        s = p.stroke_for_diameter(stroke["diameter_mm"])
        assert s.standoff_mm == pytest.approx(stroke["standoff_mm"])
        assert p.stroke_at(s.standoff_mm).diameter_mm == pytest.approx(stroke["diameter_mm"])


def test_shipped_demo_profile_is_what_calibrate_fits(demo_fit):
    shipped = load_profile(DEMO / "profile.toml")
    fitted = load_profile(demo_fit["out"] / "profile.toml")
    assert shipped == fitted
    assert "profile" not in known_profiles() and "manifest" not in known_profiles()


def test_far_outside_the_calibrated_range_is_refused(demo_fit):
    from paintcam.base.errors import ProfileError

    p = load_profile(demo_fit["out"] / "profile.toml")
    p.stroke_at(210.0)  # within the 10 % margin
    with pytest.raises(ProfileError, match="outside its calibrated range"):
        p.stroke_at(300.0)


def test_elliptic_constant_flow_gun_is_recognised(elliptic_fit):
    rep, truth = elliptic_fit["report"], elliptic_fit["truth"]
    assert rep["flow_law"] == "constant_flow"
    assert rep["rate"]["constant_flow_rms"] < 0.05 < rep["rate"]["constant_peak_rms"]
    assert rep["rate"]["exponent"] == pytest.approx(2.0, abs=0.2)
    assert rep["truncation_sigma"] == 3.0
    q = math.sqrt(1 - truth["ellipticity"])
    for scan in rep["scans"]:
        sigma = truth["sigma_at_0_mm"] + truth["slope"] * scan["distance_mm"]
        assert scan["ellipticity"] == pytest.approx(truth["ellipticity"], abs=0.03)
        assert scan["axis_angle_deg"] == pytest.approx(truth["axis_angle_deg"], abs=5.0)
        for b in scan["bursts"]:
            assert b["sigma_major_mm"] == pytest.approx(sigma / q, rel=0.04)
            assert b["sigma_minor_mm"] == pytest.approx(sigma * q, rel=0.04)
    assert any("elliptical spray" in w for w in rep["warnings"])
    assert rep["cone"]["slope"] == pytest.approx(truth["slope"], rel=0.06)  # the mean profile of an ellipse


@pytest.mark.parametrize("which", ["demo_fit", "elliptic_fit"])
def test_plan_with_the_fitted_profile(which, request, tmp_path, capsys):
    fit = request.getfixturevalue(which)
    profile = load_profile(fit["out"] / "profile.toml")
    lo, hi = profile.diameter_range_mm
    strokes = [math.floor(hi * 0.9), math.ceil(0.4 * lo + 0.6 * hi)]
    g = np.full((60, 80), 230, np.uint8)
    cv2.circle(g, (40, 30), 20, 80, -1)
    cv2.imwrite(str(tmp_path / "pic.png"), g)
    out = tmp_path / "job"
    code = main(["plan", str(tmp_path / "pic.png"), "-o", str(out), "--width-mm", "400", "--px-per-mm", "0.5",
                 "--spray", str(fit["out"] / "profile.toml"), "--strokes-mm", ",".join(map(str, strokes)), "-q"])
    assert code == 0, capsys.readouterr().err
    rep = json.loads((out / "report.json").read_text())
    assert rep["paint_time_s"] > 0
    for layer, d in zip(rep["layers"], strokes):  # the report shows each layer's standoff
        s = profile.stroke_for_diameter(d)
        assert layer["standoff_mm"] == pytest.approx(s.standoff_mm)
        assert layer["peak_rate_per_s"] == pytest.approx(s.peak_rate_per_s)
    big, small = rep["layers"]
    assert small["standoff_mm"] < big["standoff_mm"]
    if profile.law == "constant_flow":  # the smaller stroke is more intense, with the same ink per second
        ratio = (big["sigma_mm"] / small["sigma_mm"]) ** 2
        assert small["peak_rate_per_s"] == pytest.approx(big["peak_rate_per_s"] * ratio, rel=1e-6)
    else:
        assert small["peak_rate_per_s"] == pytest.approx(big["peak_rate_per_s"])


def test_calibrate_cli_summary_and_help(tmp_path, capsys):
    code = main(["calibrate", str(DEMO / "manifest.toml"), "-o", str(tmp_path / "fit")])
    out, err = capsys.readouterr()
    assert code == 0
    assert "constant_peak" in out and "saturation 0.4" in out and "scan_140" in out
    assert "paintcam: warning: scan 'scan_040.png': masked" in err
    code = main(["calibrate", "--help"])
    out, _ = capsys.readouterr()
    for words in ("distance_mm (nozzle to paper, mm)", "duration_s", "px_per_mm", "intensity/s", "fps"):
        assert words in out


def test_rerun_replaces_the_folder_whole(tmp_path, capsys):
    folder = tmp_path / "c"
    small = replace(SETTINGS["demo"], distances_mm=(40.0, 70.0, 100.0), px_per_mm=(1.0, 1.0, 1.0),
                    video_distances_mm=())
    write_campaign(folder, small, seed=1)
    out = tmp_path / "fit"
    assert main(["calibrate", str(folder / "manifest.toml"), "-o", str(out), "-q"]) == 0
    (out / "deposition_1.png").write_bytes(b"from an earlier run with a video")
    assert main(["calibrate", str(folder / "manifest.toml"), "-o", str(out), "-q"]) == 0
    assert not (out / "deposition_1.png").exists()
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".")]
