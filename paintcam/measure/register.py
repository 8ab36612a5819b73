"""From a photograph of the wall to the canvas frame: find the ArUco markers, fit the model from canvas mm to photo
pixels (a homography and the lens), check it, and resample the photo onto a canvas grid.

Frames: the canvas is in mm, origin at the picture's bottom-left corner, +x right, +y up; a canvas ARRAY has
row 0 at the BOTTOM (pixel ``[j, i]`` is centred at ``x = (i + 0.5) / px_per_mm``, ``y = (j + 0.5) /
px_per_mm``). A photo has row 0 at the top; its pixel ``(u, v)`` is column ``u``, row ``v``, with integer
coordinates at pixel centres (OpenCV's convention, which the detected corners follow).

The model is a flat wall seen through a pinhole (a homography, canvas mm -> ideal photo px) and a lens with
radial distortion about the image centre (ideal px -> photo px, OpenCV's model with k1 and k2, the radius
normalised by a guessed focal length: the photo's longer side), fitted jointly to the markers' corners in photo
px, with one nuisance more: the detected corners' shift toward their marker's centre (see :func:`_fit`). The lens
is fitted only when the corners can carry it and it clearly pays: k1 from :data:`MIN_CORNERS_K1` corners, k2 from
:data:`MIN_CORNERS_K2`, each kept only if it cuts the corners' RMS reprojection error to :data:`LENS_GAIN` of what
it was without (otherwise the lens is none: the plain homography). A marker that does not fit the model of the
others is left out of the fit; what does not fit to within ``bound_mm`` is refused, never averaged away.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np
from scipy.optimize import least_squares

from ..base import InputError
from .layout import Layout
from .markers import aruco_dictionary

__all__ = ["Registration", "detect_markers", "photo_scale_px_per_mm", "register", "warp_to_canvas"]

MIN_MARKERS = 3   # 12 corners; two markers on one plane leave the homography ill-conditioned
MIN_CORNERS_K1 = 12   # 24 equations for 9 unknowns (8 of the homography, k1)
MIN_CORNERS_K2 = 20   # k2 against k1 needs markers at several radii: five of the six at least
LENS_GAIN = 0.8       # a lens parameter is kept only if the corners' RMS (px) falls below this fraction of it without


@dataclass(frozen=True)
class Registration:
    """A photo's registration to the canvas: canvas mm -> (``homography``) -> ideal photo px -> (lens) -> photo px.

    ``homography``: (3, 3) float64, canvas mm ``(x, y, 1)`` -> ideal photo pixel ``(u, v, 1)`` (u = column,
    v = row, row 0 at the top), scaled so that ``w > 0`` over the layout. The lens: ``distortion = (k1, k2)``,
    ideal ``q`` -> photo ``c + (q - c) (1 + k1 r^2 + k2 r^4)`` with ``r = |q - c| / scale_px``, ``c =
    centre_px`` (px); ``(0, 0)`` is no lens (the ideal pixel is the photo's). ``edge_shift_px``: how far inside
    the model's corners the detected ones lie (px; the blur of a gamma-encoded photo, or clipping: every marker
    alike), fitted alongside. ``residual_mm``: per marker found, the RMS over its 4 corners of the distance
    between the detected corner and where the whole model (the edge shift included) puts it, in mm at the
    marker's scale in the photo. ``mean_mm`` / ``max_mm``: the mean and the largest of those corner distances
    over all corners found. ``found`` / ``missing``: the layout's ids that were / were not detected. :attr:`model`
    names the model; :meth:`to_photo` and :meth:`to_canvas` apply it.
    """

    homography: np.ndarray
    residual_mm: dict[int, float]
    mean_mm: float
    max_mm: float
    found: tuple[int, ...]
    missing: tuple[int, ...]
    distortion: tuple[float, float] = (0.0, 0.0)
    centre_px: tuple[float, float] = (0.0, 0.0)
    scale_px: float = 1.0
    edge_shift_px: float = 0.0

    @property
    def model(self) -> str:
        """ "homography", "homography + radial k1" or "homography + radial k1 k2"."""
        k1, k2 = self.distortion
        if k2 != 0.0:
            return "homography + radial k1 k2"
        return "homography + radial k1" if k1 != 0.0 else "homography"

    def to_photo(self, xy_mm: np.ndarray) -> np.ndarray:
        """Canvas mm (..., 2) -> photo px (..., 2) through the whole model."""
        xy = np.asarray(xy_mm, np.float64)
        return self._lens().apply(_apply(self.homography, xy.reshape(-1, 2))).reshape(xy.shape)

    def to_canvas(self, uv_px: np.ndarray) -> np.ndarray:
        """Photo px (..., 2) -> canvas mm (..., 2): the lens undone, then the homography's inverse."""
        uv = np.asarray(uv_px, np.float64)
        ideal = self._lens().remove(uv.reshape(-1, 2))
        return _apply(np.linalg.inv(self.homography), ideal).reshape(uv.shape)

    def _lens(self) -> _Radial:
        return _Radial(*self.distortion, self.centre_px, self.scale_px)

    def as_dict(self) -> dict:
        k1, k2 = self.distortion
        return {"model": self.model,
                "homography": [[float(v) for v in row] for row in self.homography],
                "distortion": {"k1": float(k1), "k2": float(k2), "centre_px": [float(v) for v in self.centre_px],
                               "scale_px": float(self.scale_px)},
                "edge_shift_px": float(self.edge_shift_px),
                "residual_mm": {str(k): float(v) for k, v in sorted(self.residual_mm.items())},
                "mean_mm": float(self.mean_mm), "max_mm": float(self.max_mm),
                "found": list(self.found), "missing": list(self.missing)}


@dataclass(frozen=True)
class _Radial:
    """Radial distortion about ``centre_px``, ideal px -> photo px (see :class:`Registration`)."""

    k1: float
    k2: float
    centre_px: tuple[float, float]
    scale_px: float

    def fold_radius(self) -> float:
        """The smallest ideal radius (normalised) where the distorted radius stops growing; inf if it never does."""
        # d/dr [r (1 + k1 r^2 + k2 r^4)] = 1 + 3 k1 s + 5 k2 s^2 with s = r^2
        a, b = 5.0 * self.k2, 3.0 * self.k1
        if a == 0.0:
            roots = [-1.0 / b] if b != 0.0 else []
        else:
            disc = b * b - 4.0 * a
            roots = [] if disc < 0 else [(-b - math.sqrt(disc)) / (2 * a), (-b + math.sqrt(disc)) / (2 * a)]
        s = min((r for r in roots if r > 0), default=math.inf)
        return math.sqrt(s)

    def apply(self, ideal_px: np.ndarray) -> np.ndarray:
        """Ideal px (n, 2) -> photo px (n, 2)."""
        c = np.asarray(self.centre_px)
        d = (ideal_px - c) / self.scale_px
        r2 = np.sum(d * d, axis=1, keepdims=True)
        return c + self.scale_px * d * (1.0 + r2 * (self.k1 + self.k2 * r2))

    def remove(self, photo_px: np.ndarray) -> np.ndarray:
        """Photo px (n, 2) -> ideal px (n, 2): Newton on the radius, within the lens's monotone range."""
        if self.k1 == 0.0 and self.k2 == 0.0:
            return np.array(photo_px, np.float64)
        c = np.asarray(self.centre_px)
        d = (photo_px - c) / self.scale_px
        rd = np.sqrt(np.sum(d * d, axis=1))
        ru = rd.copy()
        for _ in range(8):   # quadratic convergence from ru = rd: 1e-12 after 4 for |k r^2| < 0.2
            s = ru * ru
            ru -= (ru * (1.0 + s * (self.k1 + self.k2 * s)) - rd) / (1.0 + s * (3.0 * self.k1 + 5.0 * self.k2 * s))
        ratio = np.divide(ru, rd, out=np.ones_like(rd), where=rd > 0)
        return c + self.scale_px * d * ratio[:, None]

    def jacobian(self, ideal_px: np.ndarray) -> np.ndarray:
        """d(photo px)/d(ideal px) at one ideal point (2,): (2, 2)."""
        d = (ideal_px - np.asarray(self.centre_px)) / self.scale_px
        r2 = float(d @ d)
        g = 1.0 + r2 * (self.k1 + self.k2 * r2)
        dg = self.k1 + 2.0 * self.k2 * r2   # dg / d(r^2)
        return g * np.eye(2) + 2.0 * dg * np.outer(d, d)


def _gray8(photo: np.ndarray) -> np.ndarray:
    if not isinstance(photo, np.ndarray) or photo.ndim not in (2, 3) or photo.size == 0:
        raise InputError("photo: expected a gray or colour image array (rows, columns[, channels])")
    if photo.dtype == np.uint16:
        photo = (photo.astype(np.float32) / 257.0 + 0.5).astype(np.uint8)
    elif photo.dtype != np.uint8:
        raise InputError(f"photo: expected 8- or 16-bit pixels, got {photo.dtype}")
    if photo.ndim == 2:
        return photo
    channels = photo.shape[2]
    if channels == 1:
        return photo[:, :, 0]
    if channels == 3:
        return cv2.cvtColor(photo, cv2.COLOR_BGR2GRAY)
    if channels == 4:
        return cv2.cvtColor(photo, cv2.COLOR_BGRA2GRAY)
    raise InputError(f"photo: expected 1, 3 or 4 channels, got {channels}")


def _detector(layout: Layout) -> cv2.aruco.ArucoDetector:
    params = cv2.aruco.DetectorParameters()
    params.cornerRefinementMethod = cv2.aruco.CORNER_REFINE_SUBPIX
    params.cornerRefinementMinAccuracy = 0.01   # px; the default 0.1 stops short of what the corners allow
    params.cornerRefinementMaxIterations = 50
    return cv2.aruco.ArucoDetector(aruco_dictionary(layout.dictionary), params)


def _refine_edges(gray: np.ndarray, corners: np.ndarray, modules: int, passes: int = 2) -> np.ndarray:
    """Corners (4, 2) px as the intersections of the marker's four edges, each a line fitted to its 50 % crossings.

    cornerSubPix, at a convex corner that blur has rounded, settles inside the marker: 0.3 px on a photo with
    0.8 px of blur, 0.4 px with 2 px (a uniform shrink that the homography cannot absorb, so it shows as
    residual). The crossing of a blurred straight edge does not move; sampled on the middle 70 % of each side,
    well clear of the corners, and within 0.4 module of it (the black border on one side, the quiet zone on the
    other), its lines meet at the true corner. Returns ``corners`` unchanged where an edge has too little
    contrast or the result strays by more than 0.35 module.
    """
    img = gray.astype(np.float32)
    c = corners.copy()
    for _ in range(passes):
        centre = c.mean(axis=0)
        lines = []
        for k in range(4):
            a, b = c[k], c[(k + 1) % 4]
            length = float(np.linalg.norm(b - a))
            d = (b - a) / length
            n = np.array([-d[1], d[0]])
            if np.dot(n, (a + b) / 2 - centre) < 0:
                n = -n   # outward: dark inside, paper outside
            r = max(1.5, 0.4 * length / modules)
            t = np.linspace(0.15, 0.85, max(8, int(0.7 * length))) * length
            step = 0.25
            s = np.arange(-r, r + 1e-9, step)
            pts = (a + t[:, None, None] * d + s[None, :, None] * n).astype(np.float32)
            prof = cv2.remap(img, pts[..., 0], pts[..., 1], cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
            q = max(2, len(s) // 5)
            lo, hi = prof[:, :q].mean(axis=1), prof[:, -q:].mean(axis=1)
            contrast = hi - lo
            ok = contrast > max(8.0, 0.3 * float(np.median(contrast)))
            if ok.sum() < 4:
                return corners
            frac = np.clip((prof[ok] - lo[ok, None]) / contrast[ok, None], 0.0, 1.0)
            # for a step from 0 to 1 at s*, the integral of frac over [s0, s1] is s1 - s*
            off = s[-1] - step * (frac.sum(axis=1) - 0.5 * (frac[:, 0] + frac[:, -1]))   # trapezoid rule
            p = a + t[ok, None] * d + off[:, None] * n
            mu = p.mean(axis=0)
            lines.append((mu, np.linalg.svd(p - mu)[2][0]))
        new = np.empty_like(c)
        for k in range(4):
            (p1, d1), (p2, d2) = lines[(k - 1) % 4], lines[k]
            m = np.column_stack([d1, -d2])
            if abs(np.linalg.det(m)) < 1e-6:
                return corners
            new[k] = p1 + np.linalg.solve(m, p2 - p1)[0] * d1
        c = new
    module = float(np.mean(np.linalg.norm(corners - np.roll(corners, -1, axis=0), axis=1))) / modules
    if not np.all(np.isfinite(c)) or np.max(np.linalg.norm(c - corners, axis=1)) > 0.35 * module:
        return corners
    return c


def _label(layout: Layout, marker_id: int) -> str:
    m = layout.marker(marker_id)
    return f"{marker_id} ({m.name})" if m is not None else str(marker_id)


def detect_markers(photo: np.ndarray, layout: Layout) -> dict[int, np.ndarray]:
    """The layout's markers found in ``photo`` (uint8 or uint16, gray, BGR or BGRA; row 0 at the top).

    Returns ``{id: corners}``, corners (4, 2) float64 photo pixels ``(u, v)`` in OpenCV's order (top-left,
    top-right, bottom-right, bottom-left of the upright marker, as :meth:`Marker.corners_mm`), refined to
    sub-pixel: OpenCV's CORNER_REFINE_SUBPIX, then the edges' lines (:func:`_refine_edges`). Ids outside the
    layout are ignored; an id of the layout found twice is an error.
    """
    gray = _gray8(photo)
    detector = _detector(layout)
    corners, ids, _ = detector.detectMarkers(gray)
    found: dict[int, np.ndarray] = {}
    if ids is None:
        return found
    wanted = {m.id for m in layout.markers}
    modules = int(detector.getDictionary().markerSize) + 2
    for c, i in zip(corners, ids.ravel()):
        k = int(i)
        if k not in wanted:
            continue
        if k in found:
            raise InputError(f"photo: marker {_label(layout, k)} appears twice; each id must be printed and "
                             f"placed once")
        found[k] = _refine_edges(gray, np.asarray(c, np.float64).reshape(4, 2), modules)
    return found


def _apply(h: np.ndarray, pts: np.ndarray) -> np.ndarray:
    """(N, 2) points through the homography ``h``."""
    q = np.column_stack([pts, np.ones(len(pts))]) @ h.T
    return q[:, :2] / q[:, 2:3]


def _jacobian(h: np.ndarray, x_mm: float, y_mm: float) -> np.ndarray:
    """d(u, v)/d(x, y) of ``h`` at ``(x, y)``: (2, 2), px per mm."""
    p = h @ np.array([x_mm, y_mm, 1.0])
    uv = p[:2] / p[2]
    return (h[:2, :2] - np.outer(uv, h[2, :2])) / p[2]


def photo_scale_px_per_mm(registration: Registration, at_mm: tuple[float, float]) -> float:
    """The photo's local scale at canvas point ``at_mm = (x, y)``: ``sqrt(|det J|)`` of the whole model (homography
    and lens), photo px per canvas mm."""
    h = registration.homography
    ideal = _apply(h, np.array([at_mm], np.float64))[0]
    j = registration._lens().jacobian(ideal) @ _jacobian(h, *at_mm)
    return math.sqrt(abs(float(np.linalg.det(j))))


@dataclass(frozen=True)
class _Fit:
    """One fit of the model to the corners: homography, lens, edge shift (px) and the RMS reprojection (px)."""

    h: np.ndarray
    lens: _Radial
    shift_px: float
    rms_px: float


def _corners_px(h: np.ndarray, lens: _Radial, shift_px: float, known: np.ndarray, centres: np.ndarray) -> np.ndarray:
    """Where the model puts the corners ``known`` (n, 2) mm in the photo (px): through ``h`` and ``lens``, then moved
    ``shift_px`` toward the centre of their marker (``centres``, (n, 2) mm)."""
    p = lens.apply(_apply(h, known))
    toward = lens.apply(_apply(h, centres)) - p
    return p + shift_px * toward / np.linalg.norm(toward, axis=1, keepdims=True)


def _fit(known: np.ndarray, centres: np.ndarray, seen: np.ndarray, start: _Fit, n_k: int) -> _Fit:
    """Least squares (photo px) of the homography, the first ``n_k`` (0-2) lens coefficients and the edge shift to the
    corners: ``known`` (n, 2) mm of markers centred at ``centres`` (n, 2) mm, detected at ``seen`` (n, 2) px; from
    ``start``. The coefficients beyond ``n_k`` stay 0.

    The edge shift is a nuisance: in gamma-encoded gray levels a blurred edge's 50 % crossing lies on its dark side
    (0.6 px on :mod:`.synth`'s default camera, 1.2 px with 1.5 px of blur), so every marker shows smaller than it
    is. Left out, that shrink of the markers at the frame's edge reads as barrel distortion: k1 came out 12 % too
    strong there and the picture 0.06 mm off on average (0.0025 mm with it). It costs one unknown and moves no
    marker's centre."""
    lens0 = start.lens
    c = np.asarray(lens0.centre_px)
    f = lens0.scale_px
    m = known.mean(axis=0)
    sm = float(np.sqrt(np.mean(np.sum((known - m) ** 2, axis=1))))
    # the homography between normalised ends, so that the unknowns are all of order 1
    t_mm = np.array([[1 / sm, 0.0, -m[0] / sm], [0.0, 1 / sm, -m[1] / sm], [0.0, 0.0, 1.0]])
    t_px = np.array([[1 / f, 0.0, -c[0] / f], [0.0, 1 / f, -c[1] / f], [0.0, 0.0, 1.0]])
    t_px_inv = np.linalg.inv(t_px)
    hn = t_px @ start.h @ np.linalg.inv(t_mm)
    hn = hn / hn[2, 2]   # w at the markers' centroid: positive, never 0

    def model(x: np.ndarray) -> tuple[np.ndarray, _Radial, float]:
        h = t_px_inv @ np.append(x[:8], 1.0).reshape(3, 3) @ t_mm
        k1, k2 = (float(v) for v in (*x[8:8 + n_k], 0.0, 0.0)[:2])
        return h, _Radial(k1, k2, lens0.centre_px, f), float(x[-1])

    def residual(x: np.ndarray) -> np.ndarray:
        return (_corners_px(*model(x), known, centres) - seen).ravel()

    x0 = np.concatenate([hn.ravel()[:8], [lens0.k1, lens0.k2][:n_k], [start.shift_px]])
    sol = least_squares(residual, x0, method="lm", xtol=1e-12, ftol=1e-12)
    h, lens, shift = model(sol.x)
    return _Fit(h / h[2, 2], lens, shift, float(np.sqrt(np.sum(sol.fun ** 2) / len(known))))


def _lens_holds(lens: _Radial, corner_radius: float) -> bool:
    """Whether ``lens`` stays one-to-one over the photo: its distorted radius still grows 10 % beyond the frame's
    corner (``corner_radius``, normalised)."""
    r = lens.fold_radius()
    return not math.isfinite(r) or r * (1.0 + r * r * (lens.k1 + lens.k2 * r * r)) > 1.1 * corner_radius


def _choose(known: np.ndarray, centres: np.ndarray, seen: np.ndarray, start: _Fit, corner_radius: float,
            max_k: int) -> _Fit:
    """The homography alone (with the edge shift), then with k1, then with k1 and k2 (up to ``max_k`` coefficients;
    ``corner_radius``: the frame's, normalised by the focal length): each step taken only with enough corners, a
    one-to-one lens, and an RMS (px) below :data:`LENS_GAIN` of the step's before. A parameter that does not
    clearly pay is left out: it would fit the corners' noise and bend the picture between them."""
    best = _fit(known, centres, seen, start, 0)
    for n_k, need in ((1, MIN_CORNERS_K1), (2, MIN_CORNERS_K2))[:max_k]:
        if len(known) < need:
            break
        fit = _fit(known, centres, seen, best, n_k)
        if not (np.all(np.isfinite(fit.h)) and _lens_holds(fit.lens, corner_radius)
                and fit.rms_px < LENS_GAIN * best.rms_px):
            break
        best = fit
    return best


def _robust_fit(known: np.ndarray, centres: np.ndarray, seen: np.ndarray, start: _Fit, corner_radius: float,
                max_k: int, threshold_px: float) -> _Fit:
    """The model chosen (:func:`_choose`) on the markers that fit the others (4 corners a marker, in order).

    A marker fits the others if the model fitted without it puts its corners within ``threshold_px`` (RMS, px, the
    edge shift included). Each round leaves out, on trial, each marker still in, with the model of the round; the
    one without which the rest fit best goes if it does not fit them; then the model is chosen again. The lens
    makes the test a must: fitted to all the markers it bends to take in one that was moved (by 1 mm, say), and
    a homography alone cannot tell a moved marker from a lens at all. Down to :data:`MIN_MARKERS` markers.
    """
    used = np.ones(len(known) // 4, bool)
    fit = _choose(known, centres, seen, start, corner_radius, max_k)
    while used.sum() > MIN_MARKERS:
        n_k = 2 if fit.lens.k2 != 0.0 else 1 if fit.lens.k1 != 0.0 else 0
        trials = []
        for m in np.flatnonzero(used):
            keep = used.copy()
            keep[m] = False
            sel = np.repeat(keep, 4)
            trial = _fit(known[sel], centres[sel], seen[sel], fit, n_k)
            out = slice(4 * m, 4 * m + 4)
            miss = _corners_px(trial.h, trial.lens, trial.shift_px, known[out], centres[out]) - seen[out]
            trials.append((trial.rms_px, float(np.sqrt(np.mean(np.sum(miss**2, axis=1)))), int(m)))
        _, held_px, worst = min(trials)
        if held_px <= threshold_px:
            break
        used[worst] = False
        sel = np.repeat(used, 4)
        fit = _choose(known[sel], centres[sel], seen[sel], start, corner_radius, max_k)
    return fit


def _check_fold(h: np.ndarray, box: np.ndarray) -> None:
    """Refuse ``h`` unless it is finite and keeps the layout's corners ``box`` ((4, 3) mm, homogeneous) in front."""
    if not np.all(np.isfinite(h)) or np.any(box @ h[2] <= 0):
        raise InputError("photo: the markers give a perspective that folds the wall over the horizon; "
                         "were they moved or misread?")


def register(photo: np.ndarray, layout: Layout, bound_mm: float = 0.5, lens: bool = True) -> Registration:
    """Fit the model from canvas mm to ``photo`` pixels (a homography, then the lens) through the corners of the
    layout's markers.

    A homography first (RANSAC, threshold ``bound_mm`` at the markers' scale in the photo, at least 1 px, then a
    least-squares refit on its inliers), for a start and for the checks of its sense; then the model (see the
    module's docstring; ``lens=False``: the homography alone, with the edge shift), fitted by least squares in
    photo px to the markers that fit the others (:func:`_robust_fit`, at the same threshold). Refused with one
    :class:`InputError` line naming what is wrong with the photo: no markers, fewer than :data:`MIN_MARKERS`, a
    mirrored photo, a fit that does not hold over the layout, or markers whose residual is over ``bound_mm`` (mm).
    """
    if not (math.isfinite(bound_mm) and bound_mm > 0):
        raise InputError(f"register: bound_mm must be a positive number, got {bound_mm}")
    found = detect_markers(photo, layout)
    ids_all = [m.id for m in layout.markers]
    missing = tuple(k for k in ids_all if k not in found)
    if not found:
        raise InputError(f"photo: no ArUco markers of {layout.dictionary} found; is the whole wall in the picture, "
                         f"in focus and lit?")
    if len(found) < MIN_MARKERS:
        got = ", ".join(_label(layout, k) for k in sorted(found))
        lost = ", ".join(_label(layout, k) for k in missing)
        raise InputError(f"photo: only {len(found)} of the {len(ids_all)} markers found ({got}; missing {lost}); "
                         f"at least {MIN_MARKERS} are needed ({4 * MIN_MARKERS} corners), since two markers on one "
                         f"plane leave the homography ill-conditioned")
    ids = tuple(sorted(found))
    known = np.vstack([layout.marker(k).corners_mm() for k in ids])   # type: ignore[union-attr]
    seen = np.vstack([found[k] for k in ids])
    sizes = np.array([layout.marker(k).size_mm for k in ids])   # type: ignore[union-attr]
    sides_px = np.array([math.sqrt(abs(cv2.contourArea(found[k].astype(np.float32)))) for k in ids])
    scale = float(np.median(sides_px / sizes))
    threshold_px = max(1.0, bound_mm * scale)

    # a homography alone, for a start and for the checks of its sense; the model's fit chooses the markers again
    h, mask = cv2.findHomography(known, seen, cv2.RANSAC, threshold_px, maxIters=2000, confidence=0.999)
    if h is None or mask is None:
        raise InputError(f"photo: the corners of markers {', '.join(map(str, ids))} do not determine a homography; "
                         f"are the markers on one flat wall?")
    inliers = mask.ravel().astype(bool)
    if inliers.reshape(len(ids), 4).all(axis=1).sum() < MIN_MARKERS:
        # no consensus of whole markers (every corner off by about as much, e.g. clipped highlights shrinking
        # every marker, or a lens): RANSAC's pick of a few corners would extrapolate wildly; start from them all
        inliers[:] = True
    refit, _ = cv2.findHomography(known[inliers], seen[inliers], 0)
    if refit is not None:
        h = refit
    h = np.asarray(h, np.float64)

    x0, y0, x1, y1 = layout.extent_mm()
    cx, cy = layout.width_mm / 2, layout.height_mm / 2
    if (h @ np.array([cx, cy, 1.0]))[2] < 0:
        h = -h   # the same map; w > 0 at the centre
    box = np.array([[x0, y0, 1.0], [x1, y0, 1.0], [x1, y1, 1.0], [x0, y1, 1.0]])
    _check_fold(h, box)
    # canvas y is up and photo v is down, so a true photo reverses orientation: det J < 0
    if np.linalg.det(_jacobian(h, cx, cy)) > 0:
        raise InputError("photo: the picture is mirrored (the markers' layout reads right to left); take the "
                         "photo directly, not through a mirror, and do not flip it")

    rows, cols = photo.shape[:2]
    centre = ((cols - 1) / 2.0, (rows - 1) / 2.0)
    focal = float(max(rows, cols))   # a guess; it only sets the units of k1, k2
    centres = np.repeat(known.reshape(len(ids), 4, 2).mean(axis=1), 4, axis=0)   # each corner's marker's centre
    start = _Fit(h, _Radial(0.0, 0.0, centre, focal), 0.0, math.inf)
    fit = _robust_fit(known, centres, seen, start, math.hypot(*centre) / focal, 2 if lens else 0, threshold_px)
    h, radial = fit.h, fit.lens
    if (h @ np.array([cx, cy, 1.0]))[2] < 0:
        h = -h
    _check_fold(h, box)

    # each corner's miss against the whole model (the edge shift included: a uniform shrink of every marker is
    # the detector's, not the geometry's), in mm at its marker's scale in the photo
    miss_px = np.linalg.norm(_corners_px(h, radial, fit.shift_px, known, centres) - seen, axis=1)
    dist = (miss_px / np.repeat(sides_px / sizes, 4)).reshape(len(ids), 4)
    residual = {k: float(np.sqrt(np.mean(dist[n] ** 2))) for n, k in enumerate(ids)}
    bad = sorted((k for k in ids if residual[k] > bound_mm), key=lambda k: -residual[k])
    if bad:
        named = ", ".join(f"{_label(layout, k)} {residual[k]:.2f} mm" for k in bad)
        if len(bad) == len(ids):
            raise InputError(f"photo: no marker fits the others within {bound_mm:g} mm ({named}); is the photo "
                             f"blurred or over-exposed, or the lens distorted?")
        verb = "does" if len(bad) == 1 else "do"
        raise InputError(f"photo: marker{'s' if len(bad) > 1 else ''} {named} {verb} not fit the others "
                         f"(bound {bound_mm:g} mm); was a marker moved or is the lens distorted?")
    return Registration(homography=h, residual_mm=residual, mean_mm=float(dist.mean()), max_mm=float(dist.max()),
                        found=ids, missing=missing, distortion=(radial.k1, radial.k2), centre_px=centre,
                        scale_px=focal, edge_shift_px=fit.shift_px)


def _photo_maps(registration: Registration, rows: int, cols: int, px_per_mm: float, origin_mm: tuple[float, float],
                photo_size: tuple[int, int]) -> tuple[np.ndarray, np.ndarray]:
    """For each output pixel ``[j, i]``, where it is in the photo: (map_u, map_v), float32 (rows, cols) px, for
    ``cv2.remap``; points behind the camera or beyond the lens's one-to-one range are sent outside the photo."""
    ox, oy = origin_mm
    x = ox + (np.arange(cols) + 0.5) / px_per_mm
    y = (oy + (np.arange(rows) + 0.5) / px_per_mm)[:, None]
    h = registration.homography
    w = h[2, 0] * x + (h[2, 1] * y + h[2, 2])
    bad = w <= 0
    w[bad] = 1.0
    inv_w = np.reciprocal(w, out=w)
    u = (h[0, 0] * x + (h[0, 1] * y + h[0, 2])) * inv_w
    v = (h[1, 0] * x + (h[1, 1] * y + h[1, 2])) * inv_w
    k1, k2 = registration.distortion
    if k1 != 0.0 or k2 != 0.0:
        lens = registration._lens()
        (cu, cv), f = lens.centre_px, lens.scale_px
        u -= cu
        u /= f
        v -= cv
        v /= f
        r2 = u * u + v * v
        bad |= r2 > lens.fold_radius() ** 2
        g = r2 * k2
        g += k1
        g *= r2
        g += 1.0
        g *= f
        u *= g
        u += cu
        v *= g
        v += cv
    # far outside is outside: keeps the coordinates within what remap's fixed point holds
    pw, ph = photo_size
    u[bad] = -8.0
    map_u = np.clip(u, -8.0, pw + 8.0).astype(np.float32)
    map_v = np.clip(v, -8.0, ph + 8.0).astype(np.float32)
    return map_u, map_v


def warp_to_canvas(photo: np.ndarray, registration: Registration, shape: tuple[int, int], px_per_mm: float,
                   origin_mm: tuple[float, float] = (0.0, 0.0)) -> np.ndarray:
    """Resample ``photo`` onto a canvas grid: float32, ``shape`` = (rows, columns) (+ the photo's channels).

    Row 0 is at the BOTTOM: output pixel ``[j, i]`` is the photo (bilinear) at ``registration.to_photo((origin_x +
    (i + 0.5) / px_per_mm, origin_y + (j + 0.5) / px_per_mm))`` (the homography, then the lens); ``origin_mm`` (mm)
    places the grid's bottom-left corner, so that a strip outside the picture (the wedge's margin, y < 0) can be
    taken. Values are the photo's, unscaled; pixels that fall outside the photo are NaN.
    """
    rows, cols = (int(v) for v in shape)
    if rows <= 0 or cols <= 0 or rows != shape[0] or cols != shape[1]:
        raise InputError(f"warp: shape must be two positive integers (rows, columns), got {shape}")
    if not (math.isfinite(px_per_mm) and px_per_mm > 0):
        raise InputError(f"warp: px_per_mm must be a positive number, got {px_per_mm}")
    if not isinstance(photo, np.ndarray) or photo.ndim not in (2, 3) or photo.size == 0:
        raise InputError("photo: expected a gray or colour image array (rows, columns[, channels])")
    origin = (float(origin_mm[0]), float(origin_mm[1]))
    map_u, map_v = _photo_maps(registration, rows, cols, float(px_per_mm), origin, (photo.shape[1], photo.shape[0]))
    src = photo.astype(np.float32)
    planes = [src] if src.ndim == 2 or src.shape[2] <= 4 else [src[:, :, c] for c in range(src.shape[2])]
    out = [cv2.remap(p, map_u, map_v, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT,
                     borderValue=(math.nan,) * 4) for p in planes]
    res = out[0] if len(out) == 1 else np.stack(out, axis=2)
    if photo.ndim == 3 and res.ndim == 2:   # one channel: cv2 drops the axis
        res = res[:, :, None]
    return res
