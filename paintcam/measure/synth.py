"""Photographs of a simulated painted wall, as a real camera would take them: the measure stage without hardware.

A :class:`Gun` says how the real gun differs from its calibration (rate, width, a shift of the whole pattern);
:func:`paint_wall` lays the picture's canvas and the layout's step wedge (sprayed by that gun) onto a
:class:`Wall` raster; :func:`photograph` takes a :class:`Shot` of it with a :class:`Camera`.

The simulated physics, each an assumption of the simulation (and the ones :mod:`.photometry` inverts):

- **Linear coverage.** The wall's reflectance, relative to the bare wall, is ``R = 1 - (1 - rho_sat) * I``:
  an intensity ``I`` (0 bare, 1 saturated) covers that fraction of the wall with paint of reflectance
  ``rho_sat``. Real paint is only roughly so (a thin film is not a partial cover); the wedge tests it.
- **Markers.** Printed on paper of the bare wall's white, their black at reflectance ``marker_black``
  (0.04), stuck over the wall (nothing is painted on them). They are rendered from ``cv2.aruco`` sharp at the
  photo's resolution, not at the wall raster's: the black square exactly ``size_mm`` wide, centred at the
  marker's place, upright (its top edge toward +y), with a one-module white quiet zone.
- **The wall raster** is sampled bicubically (a smooth surface through its samples: the linear
  interpolation's blur would widen the bursts by a sizeable fraction of a pixel), clipped to [rho_sat, 1].
- **Camera.** A pinhole at a pose (yaw, pitch, roll about the wall's centre, the layout filling ``fill``
  of the frame), OpenCV's radial lens distortion (``k1``, ``k2``, applied ideal -> photo, normalised by the
  focal length), a slight optical blur, ``cos^4`` vignetting, an uneven light on the wall (a linear
  gradient and a soft hot spot), the exposure, Gaussian read and shot noise in linear units, the sRGB
  transfer function, 8 bits and a JPEG round trip. The bare wall beyond the raster continues bare.

Photo pixel coordinates are OpenCV's: ``(x, y)`` = (column, row), row 0 at the top, pixel centres at integers.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import cv2
import numpy as np

from ..base import InputError
from ..plan import Stroke
from .layout import Layout
from .photometry import srgb_encode

__all__ = ["Camera", "Distortion", "Gun", "Shot", "Wall", "paint_wall", "photograph", "project", "real_stroke"]


@dataclass(frozen=True)
class Gun:
    """How the real gun differs from its calibration.

    ``dose_factor``: its peak rate over the calibrated one (0.8-1.2 typical); ``sigma_factor``: its sigma over
    the calibrated one (within about 15 %; the truncation radius scales with it); ``offset_mm``: the whole
    pattern shifted by this (x, y) in canvas mm (up to about 3 mm: a TCP or frame error).
    """

    dose_factor: float = 1.0
    sigma_factor: float = 1.0
    offset_mm: tuple[float, float] = (0.0, 0.0)


def real_stroke(stroke: Stroke, gun: Gun) -> Stroke:
    """``stroke`` as ``gun`` really lays it: sigma and peak rate scaled (the truncation radius follows sigma)."""
    for name, v in (("dose_factor", gun.dose_factor), ("sigma_factor", gun.sigma_factor)):
        if not (math.isfinite(v) and v > 0):
            raise InputError(f"gun: {name} must be a positive number, got {v}")
    return replace(stroke, sigma_mm=stroke.sigma_mm * gun.sigma_factor,
                   peak_rate_per_s=stroke.peak_rate_per_s * gun.dose_factor)


@dataclass(frozen=True)
class Wall:
    """An intensity raster over a box of the canvas frame: pixel ``[j, i]`` has its centre at
    ``(x0_mm + (i + 0.5) / px_per_mm, y0_mm + (j + 0.5) / px_per_mm)``; row 0 at the bottom; float32 in [0, 1]."""

    x0_mm: float
    y0_mm: float
    px_per_mm: float
    intensity: np.ndarray = field(repr=False)

    def box_mm(self) -> tuple[float, float, float, float]:
        h, w = self.intensity.shape
        return self.x0_mm, self.y0_mm, self.x0_mm + w / self.px_per_mm, self.y0_mm + h / self.px_per_mm


def _burst(out: np.ndarray, x0: float, y0: float, ppm: float, cx: float, cy: float, stroke: Stroke,
           dwell_s: float) -> None:
    """Add one spot burst to ``out`` in place: the truncated Gaussian rate times the dwell, evaluated exactly
    at the pixel centres (the plan's point-sampled stroke model, without the bilinear splat of its centre)."""
    r = stroke.radius_mm
    h, w = out.shape
    i0, i1 = max(0, math.floor((cx - r - x0) * ppm)), min(w, math.ceil((cx + r - x0) * ppm) + 1)
    j0, j1 = max(0, math.floor((cy - r - y0) * ppm)), min(h, math.ceil((cy + r - y0) * ppm) + 1)
    if i0 >= i1 or j0 >= j1:
        return
    dx = x0 + (np.arange(i0, i1) + 0.5) / ppm - cx
    dy = y0 + (np.arange(j0, j1) + 0.5) / ppm - cy
    r2 = dx[None, :] ** 2 + dy[:, None] ** 2
    rate = stroke.peak_rate_per_s * np.exp(-r2 / (2.0 * stroke.sigma_mm**2))
    rate[r2 > r * r + 1e-12] = 0.0
    out[j0:j1, i0:i1] += (dwell_s * rate).astype(out.dtype)


def paint_wall(layout: Layout, canvas: np.ndarray, px_per_mm: float, wedge_stroke: Stroke, gun: Gun = Gun()) -> Wall:
    """The wall after painting: ``canvas`` (the picture's intensity, (h, w) at ``px_per_mm``, row 0 at the
    bottom, covering ``[0, width_mm] x [0, height_mm]``) pasted at its place, and the layout's wedge bursts
    sprayed with ``real_stroke(wedge_stroke, gun)`` at their places shifted by ``gun.offset_mm``; clamped at 1.

    The raster covers ``layout.extent_mm()`` plus a 5 % border, on a grid aligned with the canvas's pixels.
    The caller paints ``canvas`` with the real gun itself.
    """
    ppm = float(px_per_mm)
    if not (math.isfinite(ppm) and ppm > 0):
        raise InputError(f"wall: px_per_mm must be a positive number, got {px_per_mm}")
    canvas = np.asarray(canvas)
    want = (round(layout.height_mm * ppm), round(layout.width_mm * ppm))
    if canvas.ndim != 2 or canvas.shape != want:
        raise InputError(f"wall: the canvas must be {want[0]} x {want[1]} px (the {layout.width_mm:g} x "
                         f"{layout.height_mm:g} mm picture at {ppm:g} px/mm), got shape {canvas.shape}")
    if not np.all(np.isfinite(canvas)):
        raise InputError("wall: the canvas has NaN or infinite intensities")
    x0, y0, x1, y1 = layout.extent_mm()
    bx, by = 0.05 * (x1 - x0), 0.05 * (y1 - y0)
    i_lo, j_lo = math.floor((x0 - bx) * ppm), math.floor((y0 - by) * ppm)
    i_hi, j_hi = math.ceil((x1 + bx) * ppm), math.ceil((y1 + by) * ppm)
    wall = np.zeros((j_hi - j_lo, i_hi - i_lo), dtype=np.float32)
    wall[-j_lo:-j_lo + want[0], -i_lo:-i_lo + want[1]] = np.clip(canvas, 0.0, 1.0)
    wx0, wy0 = i_lo / ppm, j_lo / ppm
    real = real_stroke(wedge_stroke, gun)
    dx, dy = gun.offset_mm
    for step in layout.wedge:
        _burst(wall, wx0, wy0, ppm, step.x_mm + dx, step.y_mm + dy, real, step.dwell_s)
    np.clip(wall, 0.0, 1.0, out=wall)
    return Wall(wx0, wy0, ppm, wall)


@dataclass(frozen=True)
class Camera:
    """A photo of the wall: size, pose, lens, light, sensor and encoding.

    Pose: the camera looks at the centre of the layout's extent; the wall is turned by ``yaw_deg`` (about its
    vertical axis) and ``pitch_deg`` (about its horizontal axis) against the camera, which is rolled by
    ``roll_deg`` about its axis; the distance is chosen so that the extent's image spans ``fill`` of the frame
    (in its tighter dimension); ``fov_deg`` is the horizontal field of view (it sets the focal length, so the
    strength of the perspective). Lens: radial distortion ``k1``, ``k2`` (OpenCV's model, ideal -> photo,
    radius normalised by the focal length), optical blur ``blur_px`` (Gaussian sigma, photo px), vignetting
    (``cos^4``-like, the corners ``vignetting`` darker than the centre). Light on the wall: a linear gradient
    (``light_gradient``: the relative change across the extent, rising toward ``light_angle_deg``, counter-
    clockwise from +x) and a soft hot spot (``hot_spot`` relative strength at ``hot_spot_at``, fractions of
    the extent, Gaussian of sigma ``hot_spot_size`` times the extent's diagonal). Paint: ``rho_sat``, the
    saturated paint's reflectance relative to the bare wall; ``marker_black``, the markers' black.
    Sensor: ``exposure`` is the linear value of the bare wall at the frame's centre under unit light,
    ``tint_bgr`` the light's colour (per channel gain), ``noise`` the read noise sigma and ``shot_noise`` the
    shot-noise sigma at linear 1.0 (it scales with the square root of the signal); values clip at 1.
    ``jpeg_quality``: 1-100 (0: no JPEG). ``seed``: the noise's.
    """

    width_px: int = 2400
    height_px: int = 1800
    yaw_deg: float = 15.0
    pitch_deg: float = 8.0
    roll_deg: float = 2.0
    fill: float = 0.85
    fov_deg: float = 50.0
    k1: float = -0.05
    k2: float = 0.0
    blur_px: float = 0.6
    vignetting: float = 0.25
    light_gradient: float = 0.2
    light_angle_deg: float = 30.0
    hot_spot: float = 0.1
    hot_spot_at: tuple[float, float] = (0.65, 0.6)
    hot_spot_size: float = 0.35
    rho_sat: float = 0.08
    marker_black: float = 0.04
    exposure: float = 0.7
    tint_bgr: tuple[float, float, float] = (0.96, 1.0, 1.03)
    noise: float = 0.01
    shot_noise: float = 0.005
    jpeg_quality: int = 90
    seed: int = 0

    def problems(self) -> list[str]:
        out = []
        if not (16 <= self.width_px <= 20000 and 16 <= self.height_px <= 20000):
            out.append(f"the photo must be 16-20000 px a side, not {self.width_px} x {self.height_px}")
        if not 0.05 <= self.fill <= 3.0:
            out.append(f"fill must be within 0.05-3, not {self.fill:g}")
        if not 5.0 <= self.fov_deg <= 120.0:
            out.append(f"fov_deg must be within 5-120, not {self.fov_deg:g}")
        if max(abs(self.yaw_deg), abs(self.pitch_deg)) >= 60.0:
            out.append("yaw_deg and pitch_deg must be within +-60")
        if not (0.0 <= self.vignetting < 1.0 and 0.0 <= self.light_gradient < 2.0 and self.hot_spot >= 0.0):
            out.append("vignetting must be within [0, 1), light_gradient within [0, 2), hot_spot >= 0")
        if not (0.0 <= self.rho_sat < 1.0 and 0.0 <= self.marker_black < 1.0):
            out.append("rho_sat and marker_black must be within [0, 1)")
        if not (len(self.tint_bgr) == 3 and all(t > 0 for t in self.tint_bgr)):
            out.append(f"tint_bgr must be three positive gains, not {self.tint_bgr}")
        if not (self.exposure > 0 and self.noise >= 0 and self.shot_noise >= 0 and self.blur_px >= 0):
            out.append("exposure must be positive; noise, shot_noise and blur_px not negative")
        if not 0 <= self.jpeg_quality <= 100:
            out.append(f"jpeg_quality must be within 0-100, not {self.jpeg_quality}")
        return out


@dataclass(frozen=True)
class Distortion:
    """Radial lens distortion, ideal (undistorted) photo px -> photo px (OpenCV's model with p1 = p2 = k3 = 0):
    ``p = c + (q - c) * (1 + k1 r^2 + k2 r^4)``, ``r = |q - c| / scale_px``, ``c = centre_px``."""

    k1: float
    k2: float
    centre_px: tuple[float, float]
    scale_px: float

    def apply(self, ideal_px: np.ndarray) -> np.ndarray:
        """Ideal photo px (n, 2) -> photo px (n, 2)."""
        q = np.asarray(ideal_px, dtype=np.float64)
        d = (q - np.asarray(self.centre_px)) / self.scale_px
        r2 = np.sum(d * d, axis=-1, keepdims=True)
        return np.asarray(self.centre_px) + self.scale_px * d * (1.0 + self.k1 * r2 + self.k2 * r2 * r2)

    def camera_matrix(self) -> np.ndarray:
        """The 3x3 matrix that, with :meth:`coefficients`, gives this model to ``cv2.undistortPoints``."""
        cx, cy = self.centre_px
        return np.array([[self.scale_px, 0.0, cx], [0.0, self.scale_px, cy], [0.0, 0.0, 1.0]])

    def coefficients(self) -> np.ndarray:
        return np.array([self.k1, self.k2, 0.0, 0.0])

    def _inverse_table(self, r_max: float) -> tuple[np.ndarray, np.ndarray]:
        """Distorted radius (normalised) -> ideal radius over it, tabulated (Newton on each entry)."""
        rd = np.linspace(0.0, r_max, 4097)
        ru = rd.copy()
        for _ in range(30):
            g = ru * (1.0 + self.k1 * ru**2 + self.k2 * ru**4) - rd
            dg = 1.0 + 3.0 * self.k1 * ru**2 + 5.0 * self.k2 * ru**4
            ru -= g / dg
        dg = 1.0 + 3.0 * self.k1 * ru**2 + 5.0 * self.k2 * ru**4
        if np.any(dg <= 0.05) or not np.all(np.isfinite(ru)):
            raise InputError(f"camera: the distortion k1={self.k1:g}, k2={self.k2:g} folds the image over "
                             "the frame (not monotone): use smaller coefficients")
        scale = np.ones_like(rd)
        scale[1:] = ru[1:] / rd[1:]
        return rd, scale

    def remove(self, photo_px: np.ndarray) -> np.ndarray:
        """Photo px (n, 2) -> ideal px (n, 2): the numerical inverse of :meth:`apply` (to ~1e-6 px)."""
        p = np.asarray(photo_px, dtype=np.float64)
        d = (p - np.asarray(self.centre_px)) / self.scale_px
        rd = np.sqrt(np.sum(d * d, axis=-1))
        table = self._inverse_table(max(1e-9, float(rd.max(initial=0.0))) * 1.01)
        s = np.interp(rd, *table)
        return np.asarray(self.centre_px) + self.scale_px * d * s[..., None]


@dataclass(frozen=True)
class Shot:
    """A photograph: ``photo`` (uint8 BGR, row 0 at the top); ``homography`` (3x3, canvas mm -> ideal photo px:
    the truth); ``distortion`` (ideal photo px -> photo px); ``bare_photo``: the same shot of the bare wall
    with the markers (no paint, no wedge): the flat-field reference; ``camera``: what took it."""

    photo: np.ndarray = field(repr=False)
    homography: np.ndarray
    distortion: Distortion
    bare_photo: np.ndarray = field(repr=False)
    camera: Camera

    def project(self, xy_mm: np.ndarray) -> np.ndarray:
        """Canvas mm (n, 2) -> photo px (n, 2): the true homography, then the lens distortion."""
        return project(self, xy_mm)


def project(shot: Shot, xy_mm: np.ndarray) -> np.ndarray:
    """Canvas mm (..., 2) -> photo px (..., 2) (column, row; row 0 at the top): the exact truth of ``shot``."""
    return _project(shot.homography, shot.distortion, xy_mm)


def _project(hom: np.ndarray, lens: Distortion, xy_mm: np.ndarray) -> np.ndarray:
    xy = np.asarray(xy_mm, dtype=np.float64)
    w = xy[..., 0:1] * hom[2, 0] + xy[..., 1:2] * hom[2, 1] + hom[2, 2]
    u = (xy[..., 0:1] * hom[0, 0] + xy[..., 1:2] * hom[0, 1] + hom[0, 2]) / w
    v = (xy[..., 0:1] * hom[1, 0] + xy[..., 1:2] * hom[1, 1] + hom[1, 2]) / w
    return lens.apply(np.concatenate([u, v], axis=-1))


_LUT_LEVELS = 16384
_SRGB_LUT = np.round(255.0 * srgb_encode(np.arange(_LUT_LEVELS) / (_LUT_LEVELS - 1))).astype(np.uint8)


def _rot(axis: str, deg: float) -> np.ndarray:
    c, s = math.cos(math.radians(deg)), math.sin(math.radians(deg))
    if axis == "x":
        return np.array([[1, 0, 0], [0, c, -s], [0, s, c]])
    if axis == "y":
        return np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])


def _pose(layout: Layout, cam: Camera) -> tuple[np.ndarray, Distortion]:
    """The true homography (canvas mm -> ideal photo px) and the lens, from the camera's pose."""
    w, h = cam.width_px, cam.height_px
    f = (w / 2.0) / math.tan(math.radians(cam.fov_deg) / 2.0)
    c = ((w - 1) / 2.0, (h - 1) / 2.0)
    k = np.array([[f, 0.0, c[0]], [0.0, f, c[1]], [0.0, 0.0, 1.0]])
    x0, y0, x1, y1 = layout.extent_mm()
    mx, my = (x0 + x1) / 2.0, (y0 + y1) / 2.0
    # world (wall, +y up, +z toward the camera) -> camera (x right, y down, z forward)
    m = _rot("z", cam.roll_deg) @ np.diag([1.0, -1.0, -1.0]) @ _rot("y", cam.yaw_deg) @ _rot("x", cam.pitch_deg)
    centre = np.array([[1.0, 0.0, -mx], [0.0, 1.0, -my], [0.0, 0.0, 1.0]])
    corners = np.array([[x0, y0], [x1, y0], [x1, y1], [x0, y1]])

    def homography(dist: float) -> np.ndarray:
        return k @ np.column_stack([m[:, 0], m[:, 1], [0.0, 0.0, dist]]) @ centre

    dist = f * max((x1 - x0) / w, (y1 - y0) / h) / cam.fill
    for _ in range(30):
        hh = homography(dist)
        p = np.column_stack([corners, np.ones(4)]) @ hh.T
        p = p[:, :2] / p[:, 2:]
        span = max(np.ptp(p[:, 0]) / w, np.ptp(p[:, 1]) / h)
        dist *= span / cam.fill
    hh = homography(dist)
    return hh / hh[2, 2], Distortion(cam.k1, cam.k2, c, f)


def _upsample(coarse: np.ndarray, step: int, w: int, h: int) -> np.ndarray:
    """A field sampled at photo px ``step * (k - 1) + (step - 1) / 2`` (k = 0 .. n + 1) -> every photo px."""
    full = cv2.resize(coarse, (coarse.shape[1] * step, coarse.shape[0] * step), interpolation=cv2.INTER_LINEAR)
    return full[step:step + h, step:step + w]


def _marker_layers(layout: Layout, ppm_photo: float) -> list[tuple[np.ndarray, np.ndarray, float, float, float]]:
    """Each marker's paper as (alpha * reflectance, alpha) images, row 0 at the top, and where they go:
    (left mm, top mm, mm per image px). Pre-blurred by the photo's pixel footprint (anti-aliasing)."""
    name = layout.dictionary
    if not hasattr(cv2.aruco, name):
        raise InputError(f"markers: unknown ArUco dictionary '{name}'")
    dictionary = cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, name))
    modules = dictionary.markerSize + 2
    per = 16                                     # image px per module
    out = []
    for mk in layout.markers:
        img = cv2.aruco.generateImageMarker(dictionary, mk.id, modules * per, borderBits=1)
        paper = np.pad(img, per, constant_values=255).astype(np.float32) / 255.0
        alpha = np.ones_like(paper)
        refl = np.pad(paper, 2, constant_values=0.0)        # 1 white, 0 black (made marker_black later)
        alpha = np.pad(alpha, 2, constant_values=0.0)
        mm_per_px = mk.size_mm / (modules * per)
        footprint = 1.0 / (ppm_photo * mm_per_px)        # image px per photo px
        if footprint > 1.0:
            s = 0.5 * footprint
            refl = cv2.GaussianBlur(refl, (0, 0), s)
            alpha = cv2.GaussianBlur(alpha, (0, 0), s)
        half = mk.size_mm / 2 + mk.size_mm / modules
        left, top = mk.x_mm - half - 2 * mm_per_px, mk.y_mm + half + 2 * mm_per_px
        out.append((refl, alpha, left, top, mm_per_px))
    return out


def photograph(wall: Wall, layout: Layout, camera: Camera = Camera()) -> Shot:
    """A photo of ``wall`` with ``layout``'s markers, taken by ``camera``, and the same shot of the bare wall.

    Rendered by inverse mapping: each photo pixel is undistorted, mapped through the inverse of the true
    homography to canvas mm and the wall sampled there (bicubic; the smooth fields, the mapping, the light and
    the vignetting, computed every 4 px and interpolated). The bare shot has the same pose, light and lens and
    its own noise. See the module's docstring for the model.
    """
    problems = camera.problems()
    if problems:
        raise InputError(f"camera: {'; '.join(problems)}")
    hom, lens = _pose(layout, camera)
    w, h = camera.width_px, camera.height_px
    step = 4
    nx, ny = math.ceil(w / step) + 2, math.ceil(h / step) + 2
    gu = step * (np.arange(nx) - 1) + (step - 1) / 2.0
    gv = step * (np.arange(ny) - 1) + (step - 1) / 2.0
    pu, pv = np.meshgrid(gu, gv)
    photo_px = np.stack([pu, pv], axis=-1)
    ideal = lens.remove(photo_px.reshape(-1, 2)).reshape(ny, nx, 2)
    inv = np.linalg.inv(hom)
    q = np.concatenate([ideal, np.ones((ny, nx, 1))], axis=-1) @ inv.T
    ahead = q[..., 2] > 0
    xm = np.where(ahead, q[..., 0] / np.where(ahead, q[..., 2], 1.0), 1e9)
    ym = np.where(ahead, q[..., 1] / np.where(ahead, q[..., 2], 1.0), 1e9)
    ppm = wall.px_per_mm
    map_x = _upsample(((xm - wall.x0_mm) * ppm - 0.5).astype(np.float32), step, w, h)
    map_y = _upsample(((ym - wall.y0_mm) * ppm - 0.5).astype(np.float32), step, w, h)

    # light on the wall (mm) and vignetting on the sensor (photo px), both smooth: computed coarse
    ex0, ey0, ex1, ey1 = layout.extent_mm()
    ew, eh = ex1 - ex0, ey1 - ey0
    a = math.radians(camera.light_angle_deg)
    span = abs(ew * math.cos(a)) + abs(eh * math.sin(a))
    t = ((xm - (ex0 + ex1) / 2) * math.cos(a) + (ym - (ey0 + ey1) / 2) * math.sin(a)) / span
    sx, sy = ex0 + camera.hot_spot_at[0] * ew, ey0 + camera.hot_spot_at[1] * eh
    s = camera.hot_spot_size * math.hypot(ew, eh)
    light = (1.0 + camera.light_gradient * np.clip(t, -1.0, 1.0)
             + camera.hot_spot * np.exp(-((xm - sx) ** 2 + (ym - sy) ** 2) / (2 * s * s)))
    cx, cy = lens.centre_px
    r2 = ((pu - cx) ** 2 + (pv - cy) ** 2) / (cx * cx + cy * cy)
    aa = (1.0 - camera.vignetting) ** -0.5 - 1.0          # cos^4 law, 1 - vignetting at the corners
    vignette = 1.0 / (1.0 + aa * r2) ** 2
    gain = _upsample((camera.exposure * light * vignette).astype(np.float32), step, w, h)

    # the markers' papers: where each goes in the photo (its bounding box) and its image coordinates there
    probe = _project(hom, lens, np.array([[ex0, ey0], [ex0 + 1.0, ey0], [ex1, ey1], [ex1 - 1.0, ey1]]))
    px_per_mm_photo = 0.5 * float(np.linalg.norm(probe[1] - probe[0]) + np.linalg.norm(probe[3] - probe[2]))
    pasted = []
    for refl, alpha, left, top, mmpp in _marker_layers(layout, px_per_mm_photo):
        hgt, wid = refl.shape
        box = np.array([[left, top], [left + wid * mmpp, top], [left + wid * mmpp, top - hgt * mmpp],
                        [left, top - hgt * mmpp]])
        pb = _project(hom, lens, box)
        u0, v0 = np.floor(pb.min(axis=0)).astype(int) - 2
        u1, v1 = np.ceil(pb.max(axis=0)).astype(int) + 3
        u0, v0, u1, v1 = max(u0, 0), max(v0, 0), min(u1, w), min(v1, h)
        if u0 >= u1 or v0 >= v1:
            continue
        mx = map_x[v0:v1, u0:u1]
        my = map_y[v0:v1, u0:u1]
        # wall raster coords -> mm -> marker image coords (row 0 at its top)
        xx = wall.x0_mm + (mx + 0.5) / ppm
        yy = wall.y0_mm + (my + 0.5) / ppm
        ix = ((xx - left) / mmpp - 0.5).astype(np.float32)
        iy = ((top - yy) / mmpp - 0.5).astype(np.float32)
        kw = dict(interpolation=cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT, borderValue=0.0)
        ar = cv2.remap(refl, ix, iy, **kw)
        al = cv2.remap(alpha, ix, iy, **kw)
        # ar: alpha * (1 white, 0 black) -> reflectance alpha * (black + (1 - black) * white)
        pasted.append((v0, v1, u0, u1, al * camera.marker_black + (1.0 - camera.marker_black) * ar, al))

    reflectance = (1.0 - (1.0 - camera.rho_sat) * wall.intensity).astype(np.float32)
    # bicubic: the raster's samples as a smooth surface, not the blur of linear interpolation; its overshoot
    # at a sharp edge clipped to what paint can reflect
    painted = cv2.remap(reflectance, map_x, map_y, interpolation=cv2.INTER_CUBIC, borderMode=cv2.BORDER_REPLICATE)
    np.clip(painted, camera.rho_sat, 1.0, out=painted)
    bare = np.ones((h, w), dtype=np.float32)
    rng = np.random.default_rng(camera.seed)
    photos = []
    for r in (painted, bare):
        for v0, v1, u0, u1, premult, al in pasted:
            r[v0:v1, u0:u1] = r[v0:v1, u0:u1] * (1.0 - al) + premult
        photos.append(_sensor(r * gain, camera, rng))
    return Shot(photos[0], hom, lens, photos[1], camera)


def _sensor(irradiance: np.ndarray, cam: Camera, rng: np.random.Generator) -> np.ndarray:
    """Linear irradiance (h, w) -> uint8 BGR: optics blur, tint, noise, clip, sRGB, 8 bits, JPEG."""
    if cam.blur_px > 0:
        irradiance = cv2.GaussianBlur(irradiance, (0, 0), cam.blur_px)
    h, w = irradiance.shape
    v = irradiance[..., None] * np.asarray(cam.tint_bgr, dtype=np.float32)
    if cam.noise > 0 or cam.shot_noise > 0:
        sd = np.maximum(v, 0.0)
        sd *= np.float32(cam.shot_noise**2)
        sd += np.float32(cam.noise**2)
        np.sqrt(sd, out=sd)
        gauss = np.empty((h, w, 3), dtype=np.float32)
        cv2.setRNGSeed(int(rng.integers(1, 2**31 - 1)))      # OpenCV's generator: 4x numpy's speed here
        cv2.randn(gauss, (0.0, 0.0, 0.0), (1.0, 1.0, 1.0))
        sd *= gauss
        v += sd
    v *= np.float32(_LUT_LEVELS - 1)
    v += np.float32(0.5)
    np.clip(v, 0, _LUT_LEVELS - 1, out=v)
    out = _SRGB_LUT[v.astype(np.uint16)]
    if cam.jpeg_quality > 0:
        ok, buf = cv2.imencode(".jpg", out, [cv2.IMWRITE_JPEG_QUALITY, int(cam.jpeg_quality)])
        if not ok:
            raise InputError("camera: the JPEG encoder failed")
        out = cv2.imdecode(buf, cv2.IMREAD_COLOR)
    return out
