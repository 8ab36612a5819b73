"""The closed loop: the gun fitted from a measured canvas, plans on a measured wall, and the commands.

A 240 x 240 mm cameraman (the sample) planned with 27/9 mm strokes, painted by a gun off its calibration
(:mod:`paintcam.measure.synth`'s real gun), photographed by the synthetic camera, measured, touched up.
Figures when written (``python benchmarks/closed_loop.py`` prints the same on bigger pictures): the fit
recovers dose, sigma and offset exactly on the simulated canvas (0.05 %, 0.05 %, 0.01 mm) and within 1.5 %,
1 % and 0.1 mm through a photo.
"""

from __future__ import annotations

import dataclasses
import json

import cv2
import numpy as np
import pytest

from paintcam.base import InputError, data_dir, read_image
from paintcam.cli import main
from paintcam.measure import (Camera, Gun, corrected_profile, default_layout, fit_gun, measure_photo, paint_wall,
                              paint_with, photograph)
from paintcam.plan import (TOLERANCE, PlanSettings, load_gray, load_profile, make_target, missing, plan, quality,
                           simulate)

PROFILE = load_profile("paper-2015")
SETTINGS = PlanSettings(strokes_mm=(27.0, 9.0))
CAMERA = Camera(width_px=1600, height_px=1200)


@pytest.fixture(scope="module")
def job():
    target = make_target(load_gray(read_image(data_dir("samples") / "cameraman.png")), 240.0, 1.0)
    p = plan(target, PROFILE, SETTINGS)
    finest = p.layers[-1].stroke
    layout = default_layout(target.width_mm, target.height_mm, finest.diameter_mm, finest.peak_rate_per_s)
    return target, p, layout


def _photo(job, gun: Gun, layers: int | None = None, seed: int = 0):
    target, p, layout = job
    real = paint_with(p, gun, layers=layers)
    shot = photograph(paint_wall(layout, real, 1.0, p.layers[-1].stroke, gun), layout, dataclasses.replace(CAMERA, seed=seed))
    return real, shot


@pytest.mark.parametrize("gun", [Gun(0.85, 1.08, (1.5, -1.0)), Gun(1.1, 0.92, (-1.0, 2.0))])
def test_the_gun_is_recovered_exactly_from_a_simulated_canvas(job, gun):
    _, p, _ = job
    fit = fit_gun(p, paint_with(p, gun))
    assert fit.dose_factor == pytest.approx(gun.dose_factor, rel=0.005)
    assert fit.sigma_factor == pytest.approx(gun.sigma_factor, rel=0.005)
    assert np.allclose(fit.offset_mm, gun.offset_mm, atol=0.05)
    assert fit.rmse_fitted < 0.1 * fit.rmse_calibrated


def test_paint_from_off_the_canvas_still_lands_on_its_edge(job):
    """A gun 2 mm off moves the whole pattern: the canvas it paints is the calibrated one shifted (but at its
    last 2 columns, whose paint comes from beyond the plan's paths), not one that lost the strokes whose
    centres left the canvas."""
    _, p, _ = job
    moved = paint_with(p, Gun(1.0, 1.0, (2.0, 0.0)))
    shifted = np.roll(paint_with(p, Gun()), 2, axis=1)
    assert np.abs(moved[:, 2:] - shifted[:, 2:]).max() < 1e-4


def test_through_a_photo_the_factors_are_within_the_issues_bounds(job):
    gun = Gun(0.85, 1.1, (1.0, -0.5))
    target, p, layout = job
    real, shot = _photo(job, gun)
    m = measure_photo(shot.photo, layout, p.shape, 1.0, p.layers[-1].stroke)
    assert np.isfinite(m.intensity).all()
    assert float(np.sqrt(np.mean((m.intensity - real) ** 2))) < 0.012
    fit = fit_gun(p, m.intensity)
    assert fit.dose_factor == pytest.approx(0.85, rel=0.03)
    assert fit.sigma_factor == pytest.approx(1.1, rel=0.05)
    assert np.allclose(fit.offset_mm, gun.offset_mm, atol=0.3)
    wedge = m.photometry.wedge
    assert wedge.dose_factor == pytest.approx(0.85, rel=0.03)
    assert wedge.sigma_factor == pytest.approx(1.1, rel=0.05)


def _touch_up(job, gun: Gun, measured: np.ndarray, real: np.ndarray, strokes: tuple[float, ...]):
    target, p, _ = job
    fit = fit_gun(p, measured)
    fixed = corrected_profile(PROFILE, fit.dose_factor, fit.sigma_factor)
    touch = plan(missing(target, measured), fixed, dataclasses.replace(SETTINGS, strokes_mm=strokes))
    return touch, paint_with(touch, dataclasses.replace(gun, offset_mm=(0.0, 0.0)), start=real, calibrated=PROFILE)


def test_a_weak_gun_touched_up_comes_back_within_ten_percent_of_the_plan(job):
    target, p, layout = job
    gun = Gun(0.85)
    real, shot = _photo(job, gun, seed=1)
    m = measure_photo(shot.photo, layout, p.shape, 1.0, p.layers[-1].stroke)
    q_plan = quality(simulate(p)[-1], target.intensity)
    q_open = quality(real, target.intensity)
    touch, final = _touch_up(job, gun, m.intensity, real, (9.0,))
    q_final = quality(final, target.intensity)
    assert q_open.rmse > 1.3 * q_plan.rmse          # the weak gun is visibly off
    assert q_final.rmse < 1.10 * q_plan.rmse
    assert touch.paint_time_s < 0.8 * p.paint_time_s


def test_a_gun_that_matches_its_calibration_does_no_harm(job):
    target, p, layout = job
    real, shot = _photo(job, Gun(), seed=2)
    m = measure_photo(shot.photo, layout, p.shape, 1.0, p.layers[-1].stroke)
    _, final = _touch_up(job, Gun(), m.intensity, real, (9.0,))
    assert quality(final, target.intensity).rmse <= quality(real, target.intensity).rmse


def test_the_touch_up_adds_next_to_no_paint_where_the_wall_already_has_enough(job):
    """On a measured wall that is at or over the target on 77 % of its pixels (a gun 15 % strong), the plan of
    what is missing adds paint there only as the tails of strokes that paint the pixels beside: a 9 mm stroke
    cannot paint a pixel without touching its neighbours, and the lsq solve prices that at its over-paint
    weight. Measured when written: mean 0.0002, 99th percentile 0.006, max 0.030; 1.9 % of those pixels get
    more than one gray level."""
    target, p, _ = job
    measured = paint_with(p, Gun(1.15))
    full = measured >= target.intensity
    assert 0.5 < full.mean() < 0.9
    touch = plan(missing(target, measured), PROFILE, dataclasses.replace(SETTINGS, strokes_mm=(9.0,)))
    added = simulate(touch)[-1]
    assert touch.paint_time_s > 0
    assert float(added[full].mean()) < TOLERANCE / 4
    assert float(np.percentile(added[full], 99)) < 2.5 * TOLERANCE
    assert float(np.mean(added[full] > TOLERANCE)) < 0.03
    assert float(added[full].max()) < 0.05
    # and it is a touch-up: it does improve the wall
    assert quality(np.minimum(measured + added, 1.0), target.intensity).rmse < quality(measured, target.intensity).rmse


# the commands, on a job folder

@pytest.fixture(scope="module")
def job_dir(tmp_path_factory):
    out = tmp_path_factory.mktemp("cl") / "job"
    assert main(["plan", str(data_dir("samples") / "cameraman.png"), "-o", str(out), "--width-mm", "240",
                 "--strokes-mm", "27,9", "--no-motion", "-q"]) == 0
    return out


def _shot_of(job_dir, gun: Gun, tmp_path, seed: int = 3):
    from paintcam.job import job_layout, read_plan

    p = read_plan(job_dir / "plan.npz")
    layout = job_layout(job_dir)
    real = paint_with(p, gun)
    shot = photograph(paint_wall(layout, real, 1.0, p.layers[-1].stroke, gun), layout, dataclasses.replace(CAMERA, seed=seed))
    path = tmp_path / "wall.jpg"
    cv2.imwrite(str(path), shot.photo, [cv2.IMWRITE_JPEG_QUALITY, 95])
    return path, shot


def test_markers_measure_and_touchup_from_the_command_line(job_dir, tmp_path, capsys):
    sheet = tmp_path / "markers"
    assert main(["markers", str(job_dir), "-o", str(sheet)]) == 0
    assert (job_dir / "markers.json").is_file() and (sheet / "sheet.png").is_file()
    assert len(list(sheet.glob("marker-*.png"))) == 6
    photo, _ = _shot_of(job_dir, Gun(0.85), tmp_path)
    measured = tmp_path / "m" / "measured.npz"
    assert main(["measure", str(photo), "--job", str(job_dir), "-o", str(measured), "--update-profile",
                 str(tmp_path / "measured-gun.toml")]) == 0
    assert measured.is_file() and measured.with_suffix(".png").is_file()
    assert load_profile(tmp_path / "measured-gun.toml").peak_rate_per_s == pytest.approx(0.255, rel=0.03)
    text = capsys.readouterr().out
    assert "dose x 0.8" in text
    out = tmp_path / "touch"
    assert main(["touchup", str(job_dir), "--photo", str(photo), "-o", str(out), "--no-post", "-q",
                 "--update-profile", str(tmp_path / "gun.toml")]) == 0
    report = json.loads((out / "report.json").read_text())
    assert report["measurement"]["gun"]["dose_factor"] == pytest.approx(0.85, rel=0.03)
    assert [la["diameter_mm"] for la in report["layers"]] == [27.0, 9.0]
    cl = report["closed_loop"]
    assert cl["predicted"]["rmse"] < 0.8 * cl["measured"]["rmse"]
    assert (out / "closed_loop.png").is_file() and (out / "spray_corrected.toml").is_file()
    page = (out / "report.html").read_text()
    assert 'id="closed-loop"' in page and "dose x 0.8" in page and "closed_loop.png" in page
    fixed = load_profile(tmp_path / "gun.toml")
    assert fixed.peak_rate_per_s == pytest.approx(0.85 * PROFILE.peak_rate_per_s, rel=0.03)
    # the same measured canvas through paintcam plan --start-canvas, from layer 2 of the job's strokes
    again = tmp_path / "again"
    assert main(["plan", str(data_dir("samples") / "cameraman.png"), "-o", str(again), "--width-mm", "240",
                 "--strokes-mm", "27,9", "--start-canvas", str(measured), "--from-layer", "2", "--no-motion",
                 "-q"]) == 0
    again_cl = json.loads((again / "report.json").read_text())["closed_loop"]
    assert again_cl["from_layer"] == 2
    assert again_cl["measurement"]["gun"]["dose_factor"] == pytest.approx(0.85, rel=0.03)


def test_the_samples_photo_measures_a_gun_fifteen_percent_weak(job_dir, tmp_path, capsys):
    """samples/closed-loop/ (benchmarks/make_loop_samples.py): the README's example stays measurable."""
    photos = data_dir("samples") / "closed-loop"
    measured = tmp_path / "measured.npz"
    assert main(["measure", str(photos / "wall-weak-gun.jpg"), "--job", str(job_dir), "-o", str(measured),
                 "--bare-photo", str(photos / "bare-wall.jpg")]) == 0
    from paintcam.measure import read_measured

    intensity, ppm = read_measured(measured)
    assert ppm == 1.0 and intensity.shape == (240, 240) and np.isfinite(intensity).all()
    text = capsys.readouterr().out
    dose = float(text.split("gun against its calibration: dose x ")[1].split(",")[0])
    assert dose == pytest.approx(0.85, rel=0.03)


def test_touchup_from_layer_two_replans_on_a_photo_after_the_first(job_dir, tmp_path, capsys):
    """A strong gun 1.5 mm off, photographed after layer 1: the fit uses layer 1 alone, the re-plan paints the
    job's layers from 2 on, and the offset is a warning to fix the frame."""
    from paintcam.job import job_layout, read_plan, touchup_job

    p = read_plan(job_dir / "plan.npz")
    layout = job_layout(job_dir)
    gun = Gun(1.1, 1.0, (1.5, 0.0))
    real = paint_with(p, gun, layers=1)
    shot = photograph(paint_wall(layout, real, 1.0, p.layers[-1].stroke, gun), layout, CAMERA)
    photo = tmp_path / "after1.png"
    cv2.imwrite(str(photo), shot.photo)
    report = touchup_job(job_dir, photo, tmp_path / "t2", from_layer=2)
    m = report["measurement"]
    assert m["after_layer"] == 1 and [la["diameter_mm"] for la in report["layers"]] == [9.0]
    assert m["gun"]["dose_factor"] == pytest.approx(1.1, rel=0.03)
    assert m["gun"]["offset_mm"][0] == pytest.approx(1.5, abs=0.3)
    assert any("off its programmed place" in w for w in m["warnings"])
    assert any("off its programmed place" in w for w in report["messages"])
    with pytest.raises(InputError, match="--from-layer 1: must be 2-2"):
        touchup_job(job_dir, photo, tmp_path / "t3", from_layer=1)


def test_a_measured_tone_curve_reads_like_srgb_and_a_wrong_one_does_not(job_dir, tmp_path, capsys):
    """--tone-curve: the sRGB curve given as a table (what a user measures from a grey card's steps) measures
    the same gun as the built-in one; calling the sRGB photo linear misreads it; a table that is not a curve
    is one line."""
    from paintcam.measure.photometry import srgb_decode

    photo, _ = _shot_of(job_dir, Gun(0.85), tmp_path)
    codes = np.arange(0, 256, 5.0)
    table = tmp_path / "curve.csv"
    np.savetxt(table, np.column_stack([codes, srgb_decode(codes / 255.0)]), delimiter=",", header="code,linear")

    def dose(curve: str) -> float:
        capsys.readouterr()
        assert main(["measure", str(photo), "--job", str(job_dir), "-o", str(tmp_path / f"{len(curve)}.npz"),
                     "--tone-curve", curve]) == 0
        return float(capsys.readouterr().out.split("gun against its calibration: dose x ")[1].split(",")[0])

    assert dose(str(table)) == pytest.approx(dose("srgb"), abs=0.003)
    assert abs(dose("linear") - 0.85) > 0.05
    bad = tmp_path / "bad.csv"
    bad.write_text("0,0\n128,0.5\n100,0.6\n")
    capsys.readouterr()
    assert main(["measure", str(photo), "--job", str(job_dir), "-o", str(tmp_path / "x.npz"), "--tone-curve",
                 str(bad)]) == 2
    err = capsys.readouterr().err
    assert "--tone-curve" in err and "codes must increase" in err and err.strip().count("\n") == 0
    assert not (tmp_path / "x.npz").exists()


@pytest.mark.parametrize("make, words", [
    (lambda shot: np.full_like(shot.photo, 200), "no ArUco markers"),
    (lambda shot: cv2.GaussianBlur(shot.photo, (0, 0), 12), "marker"),
    (lambda shot: np.clip(shot.photo.astype(np.float32) * 3.0, 0, 255).astype(np.uint8), "photo"),
    (lambda shot: cv2.flip(shot.photo, 1), "photo"),
])
def test_a_bad_photo_gets_one_line_and_nothing_written(job_dir, tmp_path, capsys, make, words):
    _, shot = _shot_of(job_dir, Gun(), tmp_path)
    bad = tmp_path / "bad.png"
    cv2.imwrite(str(bad), make(shot))
    capsys.readouterr()
    measured = tmp_path / "out" / "measured.npz"
    assert main(["measure", str(bad), "--job", str(job_dir), "-o", str(measured)]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and words in err and "Traceback" not in err
    assert not measured.exists() and not measured.with_suffix(".png").exists()
    assert main(["touchup", str(job_dir), "--photo", str(bad), "-o", str(tmp_path / "t"), "--no-post", "-q"]) == 2
    assert not (tmp_path / "t" / "report.json").exists()


def test_an_unwritable_update_profile_is_refused_before_anything_is_written(job_dir, tmp_path, capsys):
    photo, _ = _shot_of(job_dir, Gun(0.9), tmp_path)
    out = tmp_path / "t"
    assert main(["touchup", str(job_dir), "--photo", str(photo), "-o", str(out), "--no-post", "-q",
                 "--update-profile", str(tmp_path / "no" / "such" / "gun.toml")]) == 2
    err = capsys.readouterr().err
    assert "--update-profile" in err and "not a writable folder" in err and err.strip().count("\n") == 0
    assert not out.exists() or not any(out.iterdir())


def test_a_measured_canvas_of_another_size_is_refused(job_dir, tmp_path, capsys):
    photo, _ = _shot_of(job_dir, Gun(), tmp_path)
    measured = tmp_path / "measured.npz"
    assert main(["measure", str(photo), "--job", str(job_dir), "-o", str(measured)]) == 0
    capsys.readouterr()
    assert main(["plan", str(data_dir("samples") / "cameraman.png"), "-o", str(tmp_path / "x"), "--width-mm", "200",
                 "--strokes-mm", "27,9", "--start-canvas", str(measured), "--no-motion", "-q"]) == 2
    err = capsys.readouterr().err
    assert "measured canvas is 240x240 px" in err and err.strip().count("\n") == 0
