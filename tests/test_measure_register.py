"""paintcam.measure: the marker prints and the registration of a wall photo to the canvas frame.

Most photos are synthetic and simple: the layout's markers (``marker_image``) on a white wall drawn in mm at 4 px/mm,
with a picture that has a dark square in its top-left quadrant only, seen through a known perspective homography
into a 1600 x 1200 px photo (about 2 px/mm), blurred a little and with gray noise: no lens. The lens model is tested
on :func:`paintcam.measure.synth.photograph`'s photos (radial distortion, sRGB, JPEG), against their exact truth.
"""

from __future__ import annotations

import json
import math
import re
import time
from dataclasses import replace

import cv2
import numpy as np
import pytest

from paintcam.base import InputError
from paintcam.measure.layout import Layout, Marker, default_layout
from paintcam.measure.markers import aruco_dictionary, marker_image, write_markers
from paintcam.measure.register import (
    Registration,
    detect_markers,
    photo_scale_px_per_mm,
    register,
    warp_to_canvas,
)
from paintcam.measure.synth import Camera, Gun, Shot, Wall, paint_wall, photograph, project
from paintcam.plan import load_profile

WALL_PPM = 4.0                 # the synthetic wall's resolution, px/mm
WALL_BOX = (-70.0, -70.0, 670.0, 470.0)   # the wall drawn, canvas mm (x0, y0, x1, y1)
PHOTO_SIZE = (1600, 1200)      # (width, height) px
PAPER, INK = 225, 25           # gray levels of the wall and of the markers' black
DARK = (60.0, 240.0, 260.0, 360.0)   # the dark square (x0, x1, y0, y1), mm: top-left quadrant of 600 x 400


@pytest.fixture(scope="module")
def layout() -> Layout:
    # 600 x 400 mm: six 24 mm markers, 10 mm clear of the picture (centres at x = -22 / 622, y = -22 / 200 / 422)
    return default_layout(600.0, 400.0, wedge_diameter_mm=10.0, wedge_peak_rate_per_s=0.5)


def true_homography() -> np.ndarray:
    """Canvas mm -> photo px of a camera a little off-axis: the wall's corners land on a skewed quadrilateral."""
    x0, y0, x1, y1 = WALL_BOX
    mm = np.float32([[x0, y0], [x1, y0], [x1, y1], [x0, y1]])
    px = np.float32([[40, 1170], [1575, 1120], [1530, 25], [70, 80]])   # bottom of the wall at the photo's bottom
    return cv2.getPerspectiveTransform(mm, px).astype(np.float64)


def wall_to_mm() -> np.ndarray:
    """Wall image pixel (c, r), row 0 at the top -> canvas mm (x, y, 1)."""
    x0, _, _, y1 = WALL_BOX
    s = 1.0 / WALL_PPM
    return np.array([[s, 0.0, x0 + 0.5 * s], [0.0, -s, y1 - 0.5 * s], [0.0, 0.0, 1.0]])


def render_photo(layout: Layout, moved: dict[int, tuple[float, float]] | None = None, seed: int = 0) -> np.ndarray:
    """A uint8 gray photo of the wall through :func:`true_homography`; ``moved`` displaces markers (mm)."""
    x0, y0, x1, y1 = WALL_BOX
    wall = np.full((round((y1 - y0) * WALL_PPM), round((x1 - x0) * WALL_PPM)), float(PAPER), np.float32)
    dx0, dx1, dy0, dy1 = DARK
    rows = slice(round((y1 - dy1) * WALL_PPM), round((y1 - dy0) * WALL_PPM))   # row 0 at the wall's top
    wall[rows, round((dx0 - x0) * WALL_PPM):round((dx1 - x0) * WALL_PPM)] = 70
    d = aruco_dictionary(layout.dictionary)
    for m in layout.markers:
        ddx, ddy = (moved or {}).get(m.id, (0.0, 0.0))
        img = marker_image(m, d, WALL_PPM).astype(np.float32)
        w = img.shape[1]
        # the square's centre is (w/2, w/2) from the image's top-left corner; wall px edges are at integers
        c = (m.x_mm + ddx - x0) * WALL_PPM - w / 2
        r = (y1 - (m.y_mm + ddy)) * WALL_PPM - w / 2
        assert abs(c - round(c)) < 1e-9 and abs(r - round(r)) < 1e-9
        c, r = round(c), round(r)
        wall[r:r + img.shape[0], c:c + w] = INK + (PAPER - INK) * img / 255.0
    wall = cv2.GaussianBlur(wall, (0, 0), 0.8)   # anti-alias before the ~2x reduction
    m_photo = true_homography() @ wall_to_mm()
    photo = cv2.warpPerspective(wall, m_photo, PHOTO_SIZE, flags=cv2.INTER_LINEAR, borderValue=120.0)
    photo = cv2.GaussianBlur(photo, (0, 0), 0.6)
    photo += np.random.default_rng(seed).normal(0.0, 2.0, photo.shape).astype(np.float32)
    return np.clip(photo + 0.5, 0, 255).astype(np.uint8)


@pytest.fixture(scope="module")
def photo(layout: Layout) -> np.ndarray:
    return render_photo(layout)


@pytest.fixture(scope="module")
def registration(photo: np.ndarray, layout: Layout) -> Registration:
    return register(photo, layout)


def canvas_errors_mm(reg: Registration, h_true: np.ndarray, box: tuple[float, float, float, float]) -> np.ndarray:
    """Over a 41 x 41 grid of canvas points in ``box``: the distance (mm) between each point and where the fitted
    registration places the photo pixel that the true camera sees it at, |fit^-1(H_true(p)) - p|."""
    xs, ys = np.meshgrid(np.linspace(box[0], box[2], 41), np.linspace(box[1], box[3], 41))
    p = np.column_stack([xs.ravel(), ys.ravel(), np.ones(xs.size)])
    uv = p @ h_true.T
    return np.linalg.norm(reg.to_canvas(uv[:, :2] / uv[:, 2:3]) - p[:, :2], axis=1)


# ---- registration -------------------------------------------------------------------------------------------------

# Measured on this photo (about 2.1 px/mm, seeds 0-3): over the picture mean 0.0006-0.0015 mm, max 0.0016-0.0032 mm;
# over the whole marker ring max 0.004 mm; corner distances mean 0.010-0.013 mm, max 0.026-0.030 mm. With
# OpenCV's CORNER_REFINE_SUBPIX alone (no edge fit) the picture's errors were mean 0.018, max 0.042 mm, and the
# corners' mean 0.145 mm: cornerSubPix puts blurred convex corners 0.3 px inside the marker.
MEAN_MM, MAX_MM = 0.005, 0.012
CORNER_MEAN_MM, CORNER_MAX_MM = 0.03, 0.06


def test_registration_recovers_the_known_geometry(registration: Registration, layout: Layout):
    assert registration.found == (0, 1, 2, 3, 4, 5) and registration.missing == ()
    picture = canvas_errors_mm(registration, true_homography(), (0.0, 0.0, layout.width_mm, layout.height_mm))
    ring = canvas_errors_mm(registration, true_homography(), layout.extent_mm())
    assert picture.mean() < MEAN_MM and picture.max() < MAX_MM, (picture.mean(), picture.max())
    assert ring.mean() < MEAN_MM and ring.max() < MAX_MM, (ring.mean(), ring.max())
    assert registration.mean_mm < CORNER_MEAN_MM and registration.max_mm < CORNER_MAX_MM
    assert set(registration.residual_mm) == set(registration.found)
    assert max(registration.residual_mm.values()) < CORNER_MAX_MM
    # the local scale, about 2.1 px/mm, against a finite difference of the true map (an area ratio, px^2 per mm^2)
    h, e = true_homography(), 0.01
    a, b, c = (np.array(q) for q in ([300.0, 200.0], [300.0 + e, 200.0], [300.0, 200.0 + e]))
    pa, pb, pc = (h @ [*q, 1.0] for q in (a, b, c))
    ua, ub, uc = pa[:2] / pa[2], pb[:2] / pb[2], pc[:2] / pc[2]
    (p, q), (r, t) = ub - ua, uc - ua
    s_true = math.sqrt(abs(p * t - q * r) / e**2)
    assert 2.0 < s_true < 2.3
    assert photo_scale_px_per_mm(registration, (300.0, 200.0)) == pytest.approx(s_true, rel=1e-3)


def test_a_colour_photo_registers_alike(photo: np.ndarray, layout: Layout, registration: Registration):
    bgr = cv2.cvtColor(photo, cv2.COLOR_GRAY2BGR)
    found = detect_markers(bgr, layout)
    assert sorted(found) == [0, 1, 2, 3, 4, 5]
    assert all(c.shape == (4, 2) and c.dtype == np.float64 for c in found.values())
    np.testing.assert_allclose(register(bgr, layout).homography, registration.homography, rtol=1e-6, atol=1e-9)


def test_registration_as_dict_is_json(registration: Registration):
    d = json.loads(json.dumps(registration.as_dict(), allow_nan=False))
    assert len(d["homography"]) == 3 and d["found"] == [0, 1, 2, 3, 4, 5] and set(d["residual_mm"]) == set("012345")
    # no lens in this photo: the plain homography is kept
    assert d["model"] == "homography" and d["distortion"]["k1"] == 0.0 and d["distortion"]["k2"] == 0.0


# ---- the y-flip ---------------------------------------------------------------------------------------------------

def test_warp_puts_the_dark_square_in_the_canvas_top_left_at_high_rows(photo, registration, layout):
    ppm = 0.5
    rows, cols = int(layout.height_mm * ppm), int(layout.width_mm * ppm)   # 200 x 300
    canvas = warp_to_canvas(photo, registration, (rows, cols), ppm)
    assert canvas.shape == (rows, cols) and canvas.dtype == np.float32 and not np.isnan(canvas).any()
    dark = canvas < (70 + PAPER) / 2
    jj, ii = np.nonzero(dark)
    # row 0 is the BOTTOM: the top-left quadrant is at high rows and low columns
    assert jj.min() >= rows // 2 and ii.max() < cols // 2
    dx0, dx1, dy0, dy1 = DARK
    assert dark.sum() == pytest.approx((dx1 - dx0) * (dy1 - dy0) * ppm * ppm, rel=0.05)
    assert jj.mean() == pytest.approx((dy0 + dy1) / 2 * ppm - 0.5, abs=1.0)   # ~154.5, not ~45
    assert ii.mean() == pytest.approx((dx0 + dx1) / 2 * ppm - 0.5, abs=1.0)
    # the bottom-left quadrant of the canvas array (low rows) is paper
    assert np.nanmin(canvas[: rows // 2, : cols // 2]) > (70 + PAPER) / 2


def test_warp_samples_at_pixel_centres(photo, registration):
    # at 1 px/mm, column i is centred at x = i + 0.5 mm: the dark square's left edge (x = 60 mm) falls midway
    # between columns 59 and 60, its top edge (y = 360 mm) midway between rows 359 and 360; half a pixel off
    # would put either pair's mean 60 gray levels away from the midpoint
    canvas = warp_to_canvas(photo, registration, (400, 600), 1.0)
    mid = (70 + PAPER) / 2
    assert canvas[310, 59:61].mean() == pytest.approx(mid, abs=6)
    assert canvas[359:361, 150].mean() == pytest.approx(mid, abs=6)
    assert canvas[310, 59] > mid > canvas[310, 60] and canvas[359, 150] < mid < canvas[360, 150]


def test_warp_takes_a_strip_below_the_picture_and_nan_outside_the_photo(photo, registration, layout):
    m0 = layout.marker(0)
    ppm = 2.0
    # a strip from y = -40 to 0 mm across x = -40 .. 640: marker 0 (centre (-22, -22)) is in it
    strip = warp_to_canvas(photo, registration, (80, 1360), ppm, origin_mm=(-40.0, -40.0))
    j, i = int((m0.y_mm + 40.0) * ppm), int((m0.x_mm + 40.0) * ppm)
    assert strip[j - 2:j + 3, i - 2:i + 3].size == 25
    # the marker's black border, 1 module (4 mm) inside its edge
    e = int((m0.x_mm - m0.size_mm / 2 + 2.0 + 40.0) * ppm)
    assert strip[j, e] < 80
    far = warp_to_canvas(photo, registration, (10, 10), 1.0, origin_mm=(2000.0, 0.0))
    assert np.isnan(far).all()
    colour = warp_to_canvas(cv2.cvtColor(photo, cv2.COLOR_GRAY2BGR), registration, (20, 30), 0.5)
    assert colour.shape == (20, 30, 3) and colour.dtype == np.float32


# ---- the lens: photos from paintcam.measure.synth -----------------------------------------------------------------

SYNTH_PPM = 2.0   # the synthetic wall's picture raster, px/mm


@pytest.fixture(scope="module")
def synth_layout() -> Layout:
    return default_layout(300.0, 237.0, 9.0, 0.3)


@pytest.fixture(scope="module")
def synth_wall(synth_layout: Layout) -> Wall:
    rows, cols = round(synth_layout.height_mm * SYNTH_PPM), round(synth_layout.width_mm * SYNTH_PPM)
    jj, ii = np.mgrid[0:rows, 0:cols]
    canvas = (0.5 + 0.4 * np.sin(ii / 37.0) * np.cos(jj / 23.0)).astype(np.float32)
    stroke = load_profile("paper-2015").stroke_for_diameter(9.0)
    return paint_wall(synth_layout, canvas, SYNTH_PPM, stroke, Gun())


@pytest.fixture(scope="module")
def distorted(synth_wall: Wall, synth_layout: Layout) -> Shot:
    return photograph(synth_wall, synth_layout, Camera())   # k1 = -0.05: barrel


@pytest.fixture(scope="module")
def pinhole(synth_wall: Wall, synth_layout: Layout) -> Shot:
    return photograph(synth_wall, synth_layout, Camera(k1=0.0))


def picture_errors_mm(reg: Registration, shot: Shot, layout: Layout) -> np.ndarray:
    """Over a 41 x 41 grid of the picture: |fit(p) - truth(p)| (photo px, fit through the whole model) over the true
    local scale (px per mm, sqrt|det J| of the truth by finite differences): the registration's error in mm."""
    xs, ys = np.meshgrid(np.linspace(0.0, layout.width_mm, 41), np.linspace(0.0, layout.height_mm, 41))
    p = np.column_stack([xs.ravel(), ys.ravel()])
    truth = project(shot, p)
    e = 0.01
    jx, jy = ((project(shot, p + d) - truth) / e for d in ([e, 0.0], [0.0, e]))
    scale = np.sqrt(np.abs(jx[:, 0] * jy[:, 1] - jx[:, 1] * jy[:, 0]))
    return np.linalg.norm(reg.to_photo(p) - truth, axis=1) / scale


def focal_px(shot: Shot) -> float:
    return shot.distortion.scale_px


# Measured (the default camera, 2400 x 1800 px, about 4.6 px/mm over the picture; seeds 0-2 and two other poses):
# with the lens mean 0.0015-0.0025 mm, max 0.0045-0.0061 mm; the plain homography mean 0.50-0.54, max 0.70-0.75 mm.
# Without the edge shift in the fit (marker shrink read as distortion) the lens gave mean 0.057, max 0.076 mm.
LENS_MEAN_MM, LENS_MAX_MM = 0.004, 0.008


def test_the_lens_model_registers_a_distorted_photo(distorted: Shot, synth_layout: Layout):
    reg = register(distorted.photo, synth_layout)
    assert reg.model == "homography + radial k1" and reg.found == (0, 1, 2, 3, 4, 5)
    rows, cols = distorted.photo.shape[:2]
    assert reg.centre_px == ((cols - 1) / 2, (rows - 1) / 2) and reg.scale_px == max(rows, cols)
    # the same lens as the camera's, in units of the guessed focal length: k1 scales with its square
    k1_true = distorted.camera.k1 * (reg.scale_px / focal_px(distorted)) ** 2
    assert reg.distortion[0] == pytest.approx(k1_true, rel=0.03) and reg.distortion[1] == 0.0
    err = picture_errors_mm(reg, distorted, synth_layout)
    print(f"\nlens: mean {err.mean():.4f} mm, max {err.max():.4f} mm; k1 {reg.distortion[0]:.4f} ({k1_true:.4f})")
    assert err.mean() < LENS_MEAN_MM and err.max() < LENS_MAX_MM, (err.mean(), err.max())
    # the residuals that remain are the markers' shrink (blur in gamma-encoded gray), fitted as the edge shift
    assert 0.3 < reg.edge_shift_px < 1.0
    assert reg.max_mm < 0.25 and max(reg.residual_mm.values()) < 0.2
    # the local scale through the lens, against the truth's
    at = np.array([[150.0, 118.5]])
    jx, jy = ((project(distorted, at + d) - project(distorted, at))[0] / 0.01 for d in ([0.01, 0.0], [0.0, 0.01]))
    assert photo_scale_px_per_mm(reg, (150.0, 118.5)) == pytest.approx(math.sqrt(abs(jx[0] * jy[1] - jx[1] * jy[0])),
                                                                      rel=1e-3)


def test_without_the_lens_model_the_error_is_many_times_larger(distorted: Shot, synth_layout: Layout):
    lens = picture_errors_mm(register(distorted.photo, synth_layout), distorted, synth_layout)
    plain_reg = register(distorted.photo, synth_layout, bound_mm=1.0, lens=False)
    assert plain_reg.model == "homography" and plain_reg.distortion == (0.0, 0.0)
    plain = picture_errors_mm(plain_reg, distorted, synth_layout)
    print(f"\nplain homography: mean {plain.mean():.4f} mm, max {plain.max():.4f} mm")
    assert plain.mean() > 0.3 and plain.max() > 0.5
    assert plain.mean() > 50 * lens.mean() and plain.max() > 50 * lens.max()
    # and the markers say so: their residuals are more than twice the lens model's (0.32 against 0.13 mm)
    assert plain_reg.mean_mm > 2 * register(distorted.photo, synth_layout).mean_mm


def test_an_undistorted_photo_keeps_the_plain_homography(pinhole: Shot, synth_layout: Layout):
    reg = register(pinhole.photo, synth_layout)
    assert reg.model == "homography" and reg.distortion == (0.0, 0.0)
    err = picture_errors_mm(reg, pinhole, synth_layout)
    print(f"\nk1 = 0: mean {err.mean():.4f} mm, max {err.max():.4f} mm")
    assert err.mean() < LENS_MEAN_MM and err.max() < LENS_MAX_MM, (err.mean(), err.max())
    np.testing.assert_allclose(register(pinhole.photo, synth_layout, lens=False).homography, reg.homography)


def test_the_warp_goes_through_the_lens(distorted: Shot, synth_layout: Layout):
    reg = register(distorted.photo, synth_layout)
    rows, cols = distorted.photo.shape[:2]
    # a photo whose two channels are their own coordinates: bilinear sampling returns where it sampled
    vv, uu = np.mgrid[0:rows, 0:cols].astype(np.float32)
    ramp = np.dstack([uu, vv])
    ppm = 0.5
    grid = warp_to_canvas(ramp, reg, (round(synth_layout.height_mm * ppm), round(synth_layout.width_mm * ppm)), ppm)
    jj, ii = np.mgrid[0:grid.shape[0], 0:grid.shape[1]]
    centres = np.column_stack([(ii.ravel() + 0.5) / ppm, (jj.ravel() + 0.5) / ppm])
    at = grid.reshape(-1, 2)
    assert np.abs(at - reg.to_photo(centres)).max() < 1.0 / 32 + 1e-3   # remap's interpolation table: 1/32 px
    # the truth, within what the registration's errors and that table allow (4.6 px/mm)
    assert np.linalg.norm(at - project(distorted, centres), axis=1).max() < LENS_MAX_MM * 4.7 + 1.0 / 32
    # a 800 x 800 mm canvas at 2 px/mm, off the photo for the most part
    t = time.perf_counter()
    big = warp_to_canvas(distorted.photo, reg, (1600, 1600), 2.0, origin_mm=(-250.0, -280.0))
    elapsed = time.perf_counter() - t
    assert big.shape == (1600, 1600, 3) and 0.1 < np.isnan(big[..., 0]).mean() < 0.9
    assert elapsed < 1.0, elapsed


def test_the_lens_is_in_the_registration_as_dict(distorted: Shot, synth_layout: Layout):
    reg = register(distorted.photo, synth_layout)
    d = json.loads(json.dumps(reg.as_dict(), allow_nan=False))
    assert d["model"] == "homography + radial k1"
    assert d["distortion"]["k1"] == reg.distortion[0] and d["distortion"]["k2"] == 0.0
    assert d["distortion"]["centre_px"] == [1199.5, 899.5] and d["distortion"]["scale_px"] == 2400.0
    assert d["edge_shift_px"] == pytest.approx(reg.edge_shift_px)


SMALL = Camera(width_px=1200, height_px=900)   # about 2.3 px/mm over the picture: 4 times faster to render


def test_a_strong_lens_takes_k2(synth_wall: Wall, synth_layout: Layout):
    shot = photograph(synth_wall, synth_layout, replace(SMALL, k1=-0.1, k2=0.1))
    reg = register(shot.photo, synth_layout)
    assert reg.model == "homography + radial k1 k2"
    err = picture_errors_mm(reg, shot, synth_layout)
    plain = picture_errors_mm(register(shot.photo, synth_layout, bound_mm=2.0, lens=False), shot, synth_layout)
    # measured: mean 0.006, max 0.010 mm; k1 alone 0.08 / 0.11 mm; the plain homography 0.80 / 1.09 mm
    assert err.mean() < 0.01 and err.max() < 0.02, (err.mean(), err.max())
    assert plain.mean() > 0.5


def test_three_markers_fit_k1_only(synth_wall: Wall, synth_layout: Layout):
    three = Layout(synth_layout.width_mm, synth_layout.height_mm,
                   tuple(m for m in synth_layout.markers if m.id in (0, 2, 4)), synth_layout.wedge,
                   synth_layout.wedge_diameter_mm)
    shot = photograph(synth_wall, three, SMALL)
    reg = register(shot.photo, synth_layout)
    assert reg.found == (0, 2, 4) and reg.model == "homography + radial k1"
    err = picture_errors_mm(reg, shot, synth_layout)
    plain = picture_errors_mm(register(shot.photo, synth_layout, bound_mm=2.0, lens=False), shot, synth_layout)
    # measured: mean 0.042, max 0.075 mm (12 corners, far from the opposite corner); plain 0.54 / 1.01 mm
    assert err.mean() < 0.07 and err.max() < 0.12, (err.mean(), err.max())
    assert plain.mean() > 5 * err.mean()


def test_a_moved_marker_is_named_through_a_distorted_lens(synth_wall: Wall, synth_layout: Layout):
    # fitted to all six, the lens bends to take in a marker moved by a millimetre or two (and a homography alone
    # cannot tell a moved mid-side marker from barrel distortion): each is tried against the model of the others
    lay = synth_layout
    for marker_id, words in ((2, r"marker 2 \(top-right\) 1\.[45]\d mm does not"),
                             (4, r"marker 4 \(mid-left\) 1\.[45]\d mm does not")):
        moved = Layout(lay.width_mm, lay.height_mm,
                       tuple(replace(m, x_mm=m.x_mm + 1.5) if m.id == marker_id else m for m in lay.markers),
                       lay.wedge, lay.wedge_diameter_mm)
        shot = photograph(synth_wall, moved, SMALL)
        with pytest.raises(InputError, match=words) as err:
            register(shot.photo, lay)
        one_line(err)


def test_a_mirrored_layout_is_refused_through_a_distorted_lens(synth_wall: Wall, synth_layout: Layout):
    lay = synth_layout
    flipped = Layout(lay.width_mm, lay.height_mm,
                     tuple(Marker(m.id, lay.width_mm - m.x_mm, m.y_mm, m.size_mm, m.name) for m in lay.markers),
                     lay.wedge, lay.wedge_diameter_mm)
    shot = photograph(synth_wall, flipped, SMALL)
    with pytest.raises(InputError, match="mirrored") as err:
        register(shot.photo, lay)
    one_line(err)


# ---- refusals -----------------------------------------------------------------------------------------------------

def one_line(err: pytest.ExceptionInfo) -> str:
    text = str(err.value)
    assert text and "\n" not in text
    return text


def test_a_mirrored_photo_never_registers(photo: np.ndarray, layout: Layout):
    mirrored = cv2.flip(photo, 1)
    with pytest.raises(InputError) as err:
        register(mirrored, layout)
    one_line(err)


def test_a_mirrored_layout_that_decodes_is_refused_as_mirrored(layout: Layout):
    # Markers that read right (printed normally) on a wall whose layout is mirrored: the homography fits,
    # with a positive Jacobian; this is the case the determinant's sign exists for.
    flipped = Layout(layout.width_mm, layout.height_mm,
                     tuple(Marker(m.id, layout.width_mm - m.x_mm, m.y_mm, m.size_mm, m.name) for m in layout.markers),
                     layout.wedge, layout.wedge_diameter_mm)
    photo = render_photo(flipped)
    with pytest.raises(InputError, match="mirrored") as err:
        register(photo, layout)
    one_line(err)


def test_a_moved_marker_is_named(layout: Layout):
    photo = render_photo(layout, moved={2: (5.0, 0.0)})
    with pytest.raises(InputError) as err:
        register(photo, layout)
    text = one_line(err)
    assert "marker 2 (top-right)" in text and "bound 0.5 mm" in text
    for k in (0, 1, 3, 4, 5):
        assert f"{k} (" not in text
    assert re.search(r"top-right\) (4\.[5-9]|5\.[0-4])\d mm", text), text


def test_a_marker_printed_twice_is_named(layout: Layout):
    twice = Layout(layout.width_mm, layout.height_mm, layout.markers + (Marker(3, 300.0, 422.0, 24.0, "x"),),
                   layout.wedge, layout.wedge_diameter_mm)
    photo = render_photo(twice)
    with pytest.raises(InputError, match=r"marker 3 \(top-left\) appears twice") as err:
        detect_markers(photo, layout)
    one_line(err)


def blank(photo: np.ndarray) -> np.ndarray:
    return np.full_like(photo, PAPER)


def blurred(photo: np.ndarray) -> np.ndarray:
    return cv2.GaussianBlur(photo, (0, 0), 12.0)


def over_exposed(photo: np.ndarray) -> np.ndarray:
    return np.clip(photo.astype(np.float32) * 12.0, 0, 255).astype(np.uint8)   # the markers' black at 255


def over_exposed_4x(photo: np.ndarray) -> np.ndarray:
    # paper and half the blur clipped: every marker found, but every one 1.5 px (0.7 mm) too small
    return np.clip(photo.astype(np.float32) * 4.0, 0, 255).astype(np.uint8)


def white(photo: np.ndarray) -> np.ndarray:
    return np.full_like(photo, 255)


@pytest.mark.parametrize("spoil, words", [
    (blank, "no ArUco markers of DICT_4X4_50 found"),
    (blurred, "no ArUco markers"),
    (over_exposed, "no ArUco markers"),
    (white, "no ArUco markers"),
])
def test_a_photo_without_markers_is_refused(photo, layout, tmp_path, monkeypatch, spoil, words):
    monkeypatch.chdir(tmp_path)
    with pytest.raises(InputError, match=words) as err:
        register(spoil(photo), layout)
    one_line(err)
    assert list(tmp_path.iterdir()) == []


def test_markers_shrunk_alike_by_clipping_still_register(photo, layout):
    """Paper and half the blur clipped (4 x over-exposed) shrink every marker alike by about 1.5 px: the edge
    shift takes it up, the geometry stays right, and the residual stays small. (Photometry refuses such a
    photo, for its clipped bare wall.)"""
    reg = register(over_exposed_4x(photo), layout)
    assert reg.edge_shift_px > 1.0
    assert reg.max_mm < 0.2
    x0, y0, x1, y1 = 0.0, 0.0, layout.width_mm, layout.height_mm
    assert float(canvas_errors_mm(reg, true_homography(), (x0, y0, x1, y1)).max()) < 0.1


def cover(photo: np.ndarray, layout: Layout, ids: set[int]) -> np.ndarray:
    """``photo`` with the markers ``ids`` covered by paper (their print, quiet zone and label, and some more)."""
    out = photo.copy()
    for m in layout.markers:
        if m.id in ids:
            grown = Marker(m.id, m.x_mm, m.y_mm - 0.2 * m.size_mm, 1.8 * m.size_mm, m.name).corners_mm()
            quad = cv2.perspectiveTransform(grown[None], true_homography())[0]
            cv2.fillConvexPoly(out, np.round(quad).astype(np.int32), PAPER)
    return out


def test_two_markers_are_too_few_and_named(photo, layout, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    photo = cover(photo, layout, {1, 3, 4, 5})
    with pytest.raises(InputError) as err:
        register(photo, layout)
    text = one_line(err)
    assert "only 2 of the 6" in text and "0 (bottom-left), 2 (top-right)" in text
    assert "missing 1 (bottom-right), 3 (top-left), 4 (mid-left), 5 (mid-right)" in text
    assert list(tmp_path.iterdir()) == []


def test_three_markers_are_enough(photo, layout):
    reg = register(cover(photo, layout, {2, 4, 5}), layout)
    assert reg.found == (0, 1, 3) and reg.missing == (2, 4, 5)
    err = canvas_errors_mm(reg, true_homography(), (0.0, 0.0, layout.width_mm, layout.height_mm))
    assert err.max() < 0.15   # measured 0.085 mm, at the corner far from the three


# ---- the prints ---------------------------------------------------------------------------------------------------

def test_write_markers_writes_prints_of_exact_size_that_decode(layout, tmp_path):
    out = tmp_path / "new" / "markers"
    paths = write_markers(layout, out, dpi=300)
    names = {p.name for p in paths}
    assert names == {f"marker-{m.id}.png" for m in layout.markers} | {"markers.json", "sheet.png", "sheet.txt"}
    assert all(p.parent == out and p.is_file() for p in paths)
    assert sorted(q.name for q in out.iterdir()) == sorted(names)   # no temporaries left

    assert Layout.from_dict(json.loads((out / "markers.json").read_text())) == layout
    text = (out / "sheet.txt").read_text()
    assert "marker 0 bottom-left: centre (-22, -22) mm, side 24 mm" in text and "300 dpi" in text
    assert text.count("wedge step") == len(layout.wedge)
    sheet = cv2.imread(str(out / "sheet.png"))
    assert sheet is not None and sheet.shape[0] > 500

    ppm = 300 / 25.4
    detector = cv2.aruco.ArucoDetector(aruco_dictionary(layout.dictionary), cv2.aruco.DetectorParameters())
    for m in layout.markers:
        data = (out / f"marker-{m.id}.png").read_bytes()
        assert b"pHYs" in data[:64]
        img = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_GRAYSCALE)
        w = (m.size_mm + 2 * m.size_mm / 6) * ppm   # the square and one quiet module on each side
        assert abs(img.shape[1] - w) <= 1.0
        side = np.nonzero(img[: img.shape[1]].min(axis=0) < 128)[0]   # the black square's columns
        assert abs(side.size - m.size_mm * ppm) <= 1.0
        _, ids, _ = detector.detectMarkers(img)
        assert ids is not None and ids.ravel().tolist() == [m.id]


def test_marker_image_square_is_exact_at_odd_scales():
    m = Marker(7, 0.0, 0.0, 33.0, "test")
    for ppm in (1.7, 3.3, 11.811):
        img = marker_image(m, "DICT_4X4_50", ppm)
        w = img.shape[1]
        assert abs(w - 33.0 * 8 / 6 * ppm) <= 0.5
        cols = np.nonzero(img[:w].min(axis=0) < 128)[0]
        rows = np.nonzero(img[:w].min(axis=1) < 128)[0]
        assert abs(cols.size - 33.0 * ppm) <= 1.0 and abs(rows.size - 33.0 * ppm) <= 1.0
        assert abs((cols[0] + cols[-1] + 1) / 2 - w / 2) <= 0.5   # centred in the quiet zone


def test_bad_inputs_are_one_line(layout, tmp_path):
    for call in (lambda: marker_image(layout.markers[0], "DICT_NOPE", 10.0),
                 lambda: marker_image(layout.markers[0], "DICT_4X4_50", 0.0),
                 lambda: marker_image(Marker(99, 0, 0, 20, "x"), "DICT_4X4_50", 10.0),
                 lambda: write_markers(layout, tmp_path / "x", dpi=-1),
                 lambda: register(np.zeros((10, 10), np.float64), layout)):
        with pytest.raises(InputError) as err:
            call()
        one_line(err)
    assert not (tmp_path / "x").exists()

