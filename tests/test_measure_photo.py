"""The photo simulator (measure/synth) and the photometry (measure/photometry) against the simulated truth.

A 300 x 200 mm picture at 1 px/mm (a smooth gradient, bands, spots of the 9 mm stroke and two big blobs, one
saturating), the default layout (six 20 mm markers, the eight-step wedge of the 9 mm paper-2015 stroke),
photographed at 1600 x 1200 px with the default pose, lens, light and sensor. The photo is warped back to the
canvas frame from the shot's true geometry (``project``), averaging 4 x 4 samples per canvas pixel: what a
registration would give, without depending on one.

Figures at the time of writing (seeds fixed): intensity RMSE over the picture 0.0070 (polynomial flat field)
and 0.0071 (bare-wall photo), 0.006 inside a 3 px border (0.0066-0.0077 over other noise seeds); dose factor
0.8545 for a gun of 0.85 (+0.5 %), sigma factor 1.113 for 1.1 (+1.2 %); the wedge's per-step residuals within
0.006, RMS 0.002-0.003.
"""

from __future__ import annotations

import functools
from dataclasses import replace

import cv2
import numpy as np
import pytest

from paintcam.base import InputError
from paintcam.measure.layout import default_layout
from paintcam.measure.photometry import (crop_to_picture, fit_wedge, flat_field, linearise, measure_intensity,
                                         to_intensity, unpainted_mask)
from paintcam.measure.synth import Camera, Gun, paint_wall, photograph, project, real_stroke
from paintcam.plan import deposit, load_profile, mm_to_px, stroke_kernel

PROFILE = load_profile("paper-2015")
STROKE = PROFILE.stroke_for_diameter(9.0)
LAYOUT = default_layout(300.0, 200.0, 9.0, STROKE.peak_rate_per_s)
PPM = 1.0
CAMERA = Camera(width_px=1600, height_px=1200)
_X0, _Y0, _X1, _Y1 = LAYOUT.extent_mm()
ORIGIN = (_X0, _Y0)
SHAPE = (round((_Y1 - _Y0) * PPM), round((_X1 - _X0) * PPM))
MASK = unpainted_mask(LAYOUT, SHAPE, ORIGIN, PPM)


def picture(gun: Gun) -> np.ndarray:
    """The truth: a canvas painted by ``gun`` (its real strokes, its offset), row 0 at the bottom."""
    h, w = round(200 * PPM), round(300 * PPM)
    xx, yy = np.meshgrid((np.arange(w) + 0.5) / PPM, (np.arange(h) + 0.5) / PPM)
    base = 0.05 + 0.5 * (xx / 300) * (0.6 + 0.4 * yy / 200) + 0.1 * np.sin(yy / 23.0) ** 2
    off = np.array(gun.offset_mm)
    spots = np.array([[x, y] for x in np.arange(20, 290, 18) for y in np.arange(20, 190, 18)], float) + off
    small = deposit(mm_to_px(spots, PPM), np.full(len(spots), 1.2), stroke_kernel(real_stroke(STROKE, gun), PPM),
                    (h, w))
    big = stroke_kernel(real_stroke(PROFILE.stroke_for_diameter(45.0), gun), PPM)
    blobs = deposit(mm_to_px(np.array([[220.0, 130.0], [80.0, 60.0]]) + off, PPM), np.array([4.0, 1.5]), big, (h, w))
    return np.clip(base + small + blobs, 0.0, 1.0).astype(np.float32)


def warp(photo: np.ndarray, shot, ss: int = 4) -> np.ndarray:
    """The photo on the canvas grid (ORIGIN, SHAPE, PPM; row 0 at the bottom), the mean of ss x ss samples per
    pixel at the shot's true geometry; float32 BGR 0-255, NaN outside the photo."""
    h, w = SHAPE
    sub = (np.arange(ss) + 0.5) / ss
    xs = ORIGIN[0] + (np.arange(w)[:, None] + sub[None, :]).ravel() / PPM
    ys = ORIGIN[1] + (np.arange(h)[:, None] + sub[None, :]).ravel() / PPM
    p = project(shot, np.stack(np.meshgrid(xs, ys), axis=-1)).astype(np.float32)
    out = cv2.remap(photo.astype(np.float32), p[..., 0], p[..., 1], cv2.INTER_LINEAR,
                    borderMode=cv2.BORDER_CONSTANT, borderValue=(np.nan,) * 4)
    return out.reshape(h, ss, w, ss, -1).mean(axis=(1, 3))


@functools.lru_cache(maxsize=None)
def scene(gun: Gun = Gun(), camera: Camera = CAMERA):
    """(truth, shot, warped photo, warped bare photo) for a gun and a camera."""
    truth = picture(gun)
    shot = photograph(paint_wall(LAYOUT, truth, PPM, STROKE, gun), LAYOUT, camera)
    return truth, shot, warp(shot.photo, shot), warp(shot.bare_photo, shot)


def measure(gun: Gun = Gun(), camera: Camera = CAMERA, bare: bool = False):
    truth, shot, values, bare_values = scene(gun, camera)
    return measure_intensity(values, MASK, layout=LAYOUT, origin_mm=ORIGIN, px_per_mm=PPM, wedge_stroke=STROKE,
                             bare_values=bare_values if bare else None)


def sample_lum(photo: np.ndarray, px: np.ndarray) -> np.ndarray:
    """Linear luminance of ``photo`` at photo px (n, 2), bilinear."""
    p = np.asarray(px, np.float32).reshape(-1, 1, 2)
    v = cv2.remap(photo.astype(np.float32), p[..., 0], p[..., 1], cv2.INTER_LINEAR)
    return linearise(v.reshape(-1, 1, 3)).ravel()


# --- the generator ------------------------------------------------------------------------------------------

def test_project_lands_on_the_marker_corners():
    _, shot, _, _ = scene()
    for m in LAYOUT.markers:
        corners = m.corners_mm()
        centre = np.array([m.x_mm, m.y_mm])
        diag = (centre - corners) / np.linalg.norm(centre - corners, axis=1, keepdims=True)
        inside = sample_lum(shot.photo, project(shot, corners + 1.0 * diag))
        outside = sample_lum(shot.photo, project(shot, corners - 1.0 * diag))
        wall = sample_lum(shot.photo, project(shot, centre + np.array([[m.size_mm, 0.0]])))
        assert np.all(inside < 0.15 * outside), (m.name, inside, outside)
        assert np.all(outside > 0.9 * wall), (m.name, outside, wall)
        # each side's edge (50 % of the way from black to white, in linear light) where project puts it
        for a, b in zip(corners, np.roll(corners, -1, axis=0)):
            mid = (a + b) / 2
            normal = (mid - centre) / np.linalg.norm(mid - centre)
            t = np.linspace(-1.2, 1.2, 97)
            lum = sample_lum(shot.photo, project(shot, mid + t[:, None] * normal))
            half = (lum[:10].mean() + lum[-10:].mean()) / 2
            k = int(np.argmax(lum > half))
            t_edge = t[k - 1] + (half - lum[k - 1]) / (lum[k] - lum[k - 1]) * (t[k] - t[k - 1])
            err_px = np.linalg.norm(project(shot, mid + t_edge * normal) - project(shot, mid))
            assert err_px < 0.3, (m.name, err_px)


def test_the_markers_are_detected_where_project_puts_them():
    _, shot, _, _ = scene()
    detector = cv2.aruco.ArucoDetector(cv2.aruco.getPredefinedDictionary(cv2.aruco.DICT_4X4_50))
    params = detector.getDetectorParameters()
    params.cornerRefinementMethod = cv2.aruco.CORNER_REFINE_SUBPIX
    detector.setDetectorParameters(params)
    corners, ids, _ = detector.detectMarkers(cv2.cvtColor(shot.photo, cv2.COLOR_BGR2GRAY))
    assert sorted(ids.ravel().tolist()) == [m.id for m in LAYOUT.markers]
    for c, i in zip(corners, ids.ravel()):
        # OpenCV's order (top-left first, as printed) matches Marker.corners_mm; its sub-pixel corners of an
        # L-shaped corner sit ~0.3 px inside
        assert np.abs(c[0] - project(shot, LAYOUT.marker(int(i)).corners_mm())).max() < 1.0


def test_the_photo_has_jpeg_noise():
    truth, shot, _, _ = scene()
    raw = photograph(paint_wall(LAYOUT, truth, PPM, STROKE, Gun()), LAYOUT, replace(CAMERA, jpeg_quality=0))
    jpeg = shot.photo.astype(float) - raw.photo.astype(float)     # the same noise, before and after the JPEG
    assert 0.5 < np.sqrt(np.mean(jpeg**2)) < 4.0
    gray = cv2.cvtColor(shot.bare_photo, cv2.COLOR_BGR2GRAY).astype(float)
    patch = gray[560:640, 760:840]
    noise = patch - cv2.GaussianBlur(patch, (0, 0), 3.0)
    assert 0.3 < noise[8:-8, 8:-8].std() < 3.0                    # the sensor's noise, smoothed by the JPEG
    step = np.abs(np.diff(gray[100:-100, 100:-100], axis=1))
    at_block_edge = (np.arange(100, gray.shape[1] - 101) % 8) == 7
    assert step[:, at_block_edge].mean() > 1.3 * step[:, ~at_block_edge].mean()   # 8 x 8 blocks


def test_vignetting_darkens_the_corners_by_the_set_amount():
    camera = replace(CAMERA, yaw_deg=0.0, pitch_deg=0.0, roll_deg=0.0, light_gradient=0.0, hot_spot=0.0,
                     vignetting=0.25)
    _, shot, _, _ = scene(Gun(), camera)
    lum = linearise(shot.bare_photo.astype(np.float32))
    h, w = lum.shape
    centre = lum[h // 2 - 10:h // 2 + 10, w // 2 - 10:w // 2 + 10].mean()
    for corner in (lum[:8, :8], lum[:8, -8:], lum[-8:, :8], lum[-8:, -8:]):
        assert corner.mean() / centre == pytest.approx(0.75, abs=0.02)
    default = linearise(scene()[1].bare_photo.astype(np.float32))
    assert default[:8, :8].mean() < 0.9 * default[h // 2 - 10:h // 2 + 10, w // 2 - 10:w // 2 + 10].mean()


# --- photometry against the truth ----------------------------------------------------------------------------

@pytest.mark.parametrize("bare, bound", [(False, 0.011), (True, 0.011)], ids=["polynomial", "bare-photo"])
def test_measured_intensity_matches_the_truth(bare, bound):
    gun = Gun(dose_factor=0.9, sigma_factor=1.05, offset_mm=(1.0, -0.5))
    intensity, details = measure(gun, bare=bare)
    truth = scene(gun)[0]
    measured = crop_to_picture(intensity, ORIGIN, PPM, LAYOUT)
    assert measured.shape == truth.shape and measured.dtype == np.float32
    assert np.all(np.isfinite(measured)) and measured.min() >= 0.0 and measured.max() <= 1.0
    err = measured - truth
    rmse = float(np.sqrt(np.mean(err**2)))
    assert rmse < bound, rmse                                    # achieved: 0.0070 (polynomial), 0.0071 (bare)
    assert abs(float(np.mean(err))) < 0.006
    assert float(np.sqrt(np.mean(err[3:-3, 3:-3] ** 2))) < 0.009  # inside the picture's blurred edge: 0.006
    assert details.method == ("bare photo" if bare else "polynomial")
    assert details.flat_rms < 0.01 and details.clipped_fraction == 0.0
    assert details.wedge.rho_sat == pytest.approx(CAMERA.rho_sat, abs=0.004)


def test_wedge_measures_a_weak_gun():
    _, details = measure(Gun(dose_factor=0.85))
    fit = details.wedge
    assert fit.dose_factor == pytest.approx(0.85, rel=0.03)          # achieved 0.8545
    assert fit.sigma_factor == pytest.approx(1.0, rel=0.05)
    assert len(fit.residual) == len(LAYOUT.wedge) == len(fit.measured) == len(fit.expected)
    assert fit.anchor == (False,) * 6 + (True,) * 2
    assert fit.expected == pytest.approx([0.1, 0.2, 0.35, 0.5, 0.65, 0.8, 1.0, 1.0])
    assert max(abs(r) for r in fit.residual) < 0.012 and fit.rms_residual < 0.008
    assert fit.measured[:6] == pytest.approx([0.85 * e for e in fit.expected[:6]], abs=0.015)
    assert fit.offset_mm == pytest.approx((0.0, 0.0), abs=0.2)
    assert set(fit.as_dict()) >= {"rho_sat", "dose_factor", "sigma_factor", "steps"}


def test_wedge_measures_a_wide_gun_and_its_offset():
    _, details = measure(Gun(sigma_factor=1.1, offset_mm=(2.0, -1.5)))
    fit = details.wedge
    assert fit.sigma_factor == pytest.approx(1.1, rel=0.05)          # achieved 1.113
    assert fit.dose_factor == pytest.approx(1.0, rel=0.03)
    assert fit.offset_mm == pytest.approx((2.0, -1.5), abs=0.2)
    assert all(s == pytest.approx(1.1 * STROKE.sigma_mm, rel=0.06) for s in fit.sigma_mm[:6])
    assert fit.rms_residual < 0.008


def test_fit_wedge_and_to_intensity_directly():
    """The pieces without the composition: a polynomial flat field, the ratio strip, NaN kept."""
    _, _, values, _ = scene()
    lum = linearise(values)
    bare = flat_field(lum, MASK, degree=4)
    fit = fit_wedge(lum / bare, ORIGIN, PPM, LAYOUT, STROKE)
    assert fit.dose_factor == pytest.approx(1.0, rel=0.03)
    lum_nan = lum.copy()
    lum_nan[0, 0] = np.nan
    out = to_intensity(lum_nan, bare, fit)
    assert np.isnan(out[0, 0]) and out.dtype == np.float32 and np.nanmax(out) <= 1.0


def test_linearise_curves():
    codes = np.array([0.0, 128.0, 255.0])
    assert linearise(codes.reshape(1, 3)).ravel() == pytest.approx([0.0, 0.2158605, 1.0], abs=1e-6)
    bgr = np.zeros((1, 1, 3), np.float32)
    bgr[..., 1] = 255.0                                          # pure green: its Rec. 709 weight
    assert linearise(bgr)[0, 0] == pytest.approx(0.7152, abs=1e-6)
    table = (np.array([0.0, 255.0]), np.array([0.0, 1.0]))
    assert linearise(np.array([[51.0, np.nan]]), table)[0, 0] == pytest.approx(0.2)
    assert np.isnan(linearise(np.array([[51.0, np.nan]]), table)[0, 1])
    with pytest.raises(InputError, match="unknown tone curve"):
        linearise(codes.reshape(1, 3), "gamma")


# --- refusals -----------------------------------------------------------------------------------------------

def test_an_over_exposed_photo_is_refused():
    with pytest.raises(InputError) as err:
        measure(camera=replace(CAMERA, exposure=2.0))
    message = str(err.value)
    assert "\n" not in message
    assert message.startswith("photo: over-exposed: ") and "% of the bare wall is at 255" in message
    assert int(message.split(": ")[2].split(" %")[0]) > 90


def test_an_unsaturated_wedge_is_refused():
    with pytest.raises(InputError, match=r"^wedge: the saturating steps are not saturated") as err:
        measure(Gun(dose_factor=0.3))
    assert "\n" not in str(err.value)
