"""Video analysis (paper §3.2): a film of one burst -> deposition against time at radii, linear range, saturation.

1. Frames -> gray -> linear (gamma or tone curve), cropped to the ``roi``. The reference is the median of
   the frames before the burst starts, per pixel, so uneven lighting and paper texture divide out:
   ``I = 1 - linear / reference``.
2. The burst's centre: the barycentre of the last frame; outlier spots (non-adhesion) are masked.
3. At each radius (default 5 ... 55 mm, the paper's), ``I(t)`` is the median over a ring 1 mm wide (a
   median: robust to spots the mask missed).
4. The start ``t0``: where the line through the fastest radius' early rise crosses zero.
5. Per radius, ``I = rate * (t - t0)`` is fitted by least squares; the linear range ends where the data
   fall below that line by more than 4 x the ring's noise plus 3 % of the line (two frames in a row);
   the rate is refitted on the linear range, or its lower 60 % for a curve that bends (four rounds).
   Points above the line by as much are outliers and left out.
6. The saturation level: the mean of the last frames of every radius that left its linear range and then
   stayed flat (slope below 10 % of its rate), the median over those radii. If every radius with paint
   leaves its linear range at the same moment, the spray stopped: no saturation is claimed.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import cv2
import numpy as np
from scipy import ndimage

from ..base import InputError, ResourceError, available_memory_bytes
from .fit import barycentre, find_spots, robust_std
from .manifest import VideoEntry

__all__ = ["VideoResult", "analyse_video", "read_video"]


@dataclass(frozen=True)
class VideoResult:
    entry: VideoEntry
    start_s: float                  # burst start, from the video's first frame
    times_s: np.ndarray             # (T,) since the start
    radii_mm: np.ndarray            # (n,)
    curves: np.ndarray              # (T, n) intensity at each radius
    rate_per_s: np.ndarray          # (n,) linear deposition rate
    rate_err: np.ndarray            # (n,) its standard error
    linear_until_s: np.ndarray      # (n,) end of each radius' linear range, since the start
    left_linear: np.ndarray         # (n,) bool: the radius left its linear range within the video
    saturation: float | None        # the camera's (or paint's) ceiling, None if not reached
    noise: float                    # per-pixel noise of one frame's intensity
    outliers: int                   # samples left out of the rate fits
    warnings: tuple[str, ...] = field(default=())

    @property
    def linear_until_all_s(self) -> float:
        """Until when every radius is still linear (s since the start)."""
        if self.left_linear.any():
            return float(self.linear_until_s[self.left_linear].min())
        return float(self.times_s[-1])

    def as_dict(self) -> dict:
        return {
            "file": self.entry.file, "distance_mm": self.entry.distance_mm, "fps": self.entry.fps,
            "px_per_mm": self.entry.px_per_mm, "saturation": self.saturation,
            "linear_until_s": self.linear_until_all_s, "start_s": self.start_s, "noise": self.noise,
            "frames": len(self.times_s), "outlier_samples": self.outliers,
            "radii_mm": self.radii_mm.tolist(), "rate_per_s": self.rate_per_s.tolist(),
            "rate_per_s_err": self.rate_err.tolist(), "linear_until_s_per_radius": self.linear_until_s.tolist(),
            "left_linear_range": self.left_linear.tolist(),
        }


def read_video(entry: VideoEntry) -> np.ndarray:
    """All frames as gray in [0, 1], (T, rows, cols), cropped to the roi; errors name the file."""
    where = f"video '{entry.file}'"
    cap = cv2.VideoCapture(str(entry.path))
    frames = []
    try:
        if not cap.isOpened():
            raise InputError(f"{where}: cannot be read as a video (OpenCV cannot open or decode it)")
        # the frames are held as float32: a long or large video (a pixel bomb of its kind) is refused by its
        # header's size, and by what has been read if the header does not say (or lies)
        budget = 0.5 * available_memory_bytes()
        w, h = int(cap.get(cv2.CAP_PROP_FRAME_WIDTH)), int(cap.get(cv2.CAP_PROP_FRAME_HEIGHT))
        n = max(int(cap.get(cv2.CAP_PROP_FRAME_COUNT)), 0)
        if 4.0 * w * h * n > budget:
            raise ResourceError(f"{where}: {n:,} frames of {w} x {h} px need about {4.0 * w * h * n / 2**30:,.1f} "
                                f"GiB, more than half the memory available ({budget / 2**30 * 2:,.1f} GiB); trim "
                                "the video to the burst, or crop it (the manifest's roi only applies after reading)")
        held = 0
        while True:
            ok, frame = cap.read()
            if not ok:
                break
            held += 4 * frame.shape[0] * frame.shape[1]
            if held > budget:
                raise ResourceError(f"{where}: more frames than the memory holds ({held / 2**30:,.1f} GiB after "
                                    f"{len(frames) + 1:,} frames); trim the video to the burst")
            if frame.ndim == 3:
                frame = cv2.cvtColor(frame, cv2.COLOR_BGR2GRAY)
            frames.append(frame.astype(np.float32) / (65535.0 if frame.dtype == np.uint16 else 255.0))
    finally:
        cap.release()
    if not frames:
        raise InputError(f"{where}: cannot be read as a video (no frame could be decoded)")
    video = np.stack(frames)
    if entry.roi is not None:
        x, y, w, h = entry.roi
        if x + w > video.shape[2] or y + h > video.shape[1]:
            raise InputError(f"{where}: roi {list(entry.roi)} reaches outside the {video.shape[2]} x "
                             f"{video.shape[1]} px frame")
        video = video[:, y:y + h, x:x + w]
    if len(video) < 5:
        raise InputError(f"{where}: only {len(video)} frame(s); the linear range needs at least 5")
    return video


def _rings(shape: tuple[int, int], cy: float, cx: float, radii_mm: tuple[float, ...], ppm: float,
           usable: np.ndarray) -> tuple[list[np.ndarray], list[float]]:
    """Flat pixel indices of a 1 mm wide ring at each radius that lies wholly in the frame."""
    rows, cols = np.mgrid[0:shape[0], 0:shape[1]]
    dist = np.hypot(rows - cy, cols - cx) / ppm
    reach = min(cy, cx, shape[0] - 1 - cy, shape[1] - 1 - cx) / ppm
    half = max(0.5, 0.5 / ppm)
    rings, kept = [], []
    for r in radii_mm:
        if r + half > reach:
            continue
        ring = np.flatnonzero(((np.abs(dist - r) <= half) & usable).ravel())
        if ring.size >= 3:
            rings.append(ring)
            kept.append(r)
    return rings, kept


def _linear_fit(tau: np.ndarray, y: np.ndarray, noise: float, ceiling: float) -> tuple[float, float, int, int]:
    """Line through the origin on the linear range: (rate, its error, last linear index, outliers).

    The range ends where the data fall below the line by more than ``4 noise + 3 %`` two frames in a row;
    for a curve that bends, the rate comes from the lower 60 % of its range, where the bend is negligible.
    """
    use = y <= 0.5 * ceiling
    if use.sum() < 2:
        use = np.arange(len(y)) < 3
    idx = np.arange(len(y))
    end, outliers, rate = len(y) - 1, 0, 0.0
    for _ in range(4):
        t, v = tau[use], y[use]
        rate = float((t * v).sum() / max((t * t).sum(), 1e-12))
        tol = 4.0 * noise + 0.03 * np.abs(rate * tau)
        below = (rate * tau - y) > tol
        bends = np.flatnonzero(below[:-1] & below[1:])
        end = max(int(bends[0]) - 1 if bends.size else len(y) - 1, 1)
        above = (y - rate * tau) > tol
        outliers = int(above[: end + 1].sum())
        use = (idx <= end) & ~above
        if end < len(y) - 1:
            use &= y <= 0.6 * max(y[end], 0.0)
        if use.sum() < 2:
            use = idx <= max(end, 1)
    t, v = tau[use], y[use]
    resid = v - rate * t
    err = float(math.sqrt((resid @ resid) / max(1, len(t) - 1) / max((t * t).sum(), 1e-12)))
    return rate, err, end, outliers


def analyse_video(frames: np.ndarray, entry: VideoEntry) -> VideoResult:
    """Deposition against time at ``entry.radii_mm`` from ``frames`` (T, rows, cols) gray in [0, 1]."""
    where = f"video '{entry.file}'"
    warn: list[str] = []
    ppm, fps = entry.px_per_mm, entry.fps
    lin = entry.tone.linear(frames)
    ref = np.maximum(np.median(lin[:2], axis=0), 1e-3)
    inten = 1.0 - lin / ref
    diff = (lin[1] - lin[0]).ravel()
    # compressed video often repeats pixel values exactly, which zeroes the MAD: floor at 8-bit rounding
    noise = max(robust_std(diff), float(np.std(np.clip(diff, *np.percentile(diff, [5, 95])))),
                1.0 / (255.0 * math.sqrt(6.0))) / math.sqrt(2.0) / float(np.median(ref))
    last = ndimage.gaussian_filter(inten[-1], max(1.0, 0.5 * ppm))
    top = float(last.max())
    if top < max(8.0 * noise, 0.03):
        raise InputError(f"{where}: no burst in it: the intensity never rises more than {top:.3f} above the "
                         f"first frames (noise {noise:.3f})")
    row, col = np.unravel_index(int(np.argmax(last)), last.shape)
    half_area = np.count_nonzero(last > 0.5 * top)
    cy, cx = barycentre(last, float(row), float(col), 1.5 * math.sqrt(half_area / math.pi) + 2.0)
    usable = ~find_spots(inten[-1], noise, max(7, round(6.0 * ppm) | 1))
    rings, radii = _rings(last.shape, cy, cx, entry.radii_mm, ppm, usable)
    if not rings:
        raise InputError(f"{where}: none of radii_mm {list(entry.radii_mm)} fits in the frame around the "
                         f"burst at ({cx:.0f}, {cy:.0f}) px; give smaller radii or a larger roi")
    flat = inten.reshape(len(inten), -1)
    times = np.arange(len(inten)) / fps

    def curves_of(values: np.ndarray) -> np.ndarray:
        return np.stack([np.median(values[:, ring], axis=1) for ring in rings], axis=1)

    curves = curves_of(flat)
    ring_noise = 1.25 * noise / math.sqrt(min(len(r) for r in rings))
    fastest = curves[:, 0]
    risen = np.flatnonzero(fastest > max(5.0 * ring_noise, 0.01))
    if risen.size == 0:
        raise InputError(f"{where}: no burst in it at {radii[0]:g} mm from the darkest point")
    i1 = int(risen[0])
    rising = np.arange(i1, len(times))[fastest[i1:] <= 0.5 * fastest.max()]
    if rising.size >= 2:
        slope, icpt = np.polyfit(times[rising[:6]], fastest[rising[:6]], 1)
        t0 = float(-icpt / slope) if slope > 0 else times[i1] - 0.5 / fps
    else:
        t0 = times[i1] - 0.5 / fps
    t0 = min(max(t0, times[max(i1 - 1, 0)]), times[i1])
    before = times < t0
    if before.sum() >= 1:
        ref = np.maximum(np.median(lin[before], axis=0), 1e-3)
        curves = curves_of((1.0 - lin / ref).reshape(len(lin), -1))
    else:
        warn.append(f"{where}: the burst is already on in the first frame; its start is extrapolated")
    after = times > t0
    tau, y = times[after] - t0, curves[after]
    n = len(radii)
    rate, err, until = np.zeros(n), np.zeros(n), np.zeros(n)
    left = np.zeros(n, bool)
    ceiling = float(y.max())
    outliers = 0
    ends = np.zeros(n, int)
    for k in range(n):
        rate[k], err[k], end, o = _linear_fit(tau, y[:, k], ring_noise, ceiling)
        ends[k] = end
        outliers += o
        until[k] = tau[ends[k]]
        left[k] = ends[k] < len(tau) - 1
    plateaus = []
    tail = max(3, len(tau) // 7)
    for j in np.flatnonzero(left):
        k = int(j)
        if len(tau) - 1 - ends[k] < tail:
            continue
        s = np.polyfit(tau[-tail:], y[-tail:, k], 1)[0]
        if abs(s) < 0.1 * rate[k]:
            plateaus.append(float(y[-tail:, k].mean()))
    painted = rate > 10.0 * np.maximum(err, 1e-9)
    saturation = float(np.median(plateaus)) if plateaus else None
    if left[painted].all() and painted.sum() >= 2 and np.ptp(until[painted]) <= 1.5 / fps:
        warn.append(f"{where}: every radius stops growing at {t0 + until[painted].min():.2f} s: the spray "
                    "stopped, so no saturation level is read from it")
        saturation = None
        left[:] = False
    elif saturation is None:
        warn.append(f"{where}: the intensity did not level off (highest {ceiling:.3f}): no saturation level; "
                    "film a longer burst to see it")
    if outliers:
        warn.append(f"{where}: left {outliers} outlier sample(s) out of the rate fits (non-adhesion spots?)")
    return VideoResult(entry, t0, times - t0, np.array(radii), curves, rate, err, until, left, saturation,
                       noise, outliers, tuple(warn))
