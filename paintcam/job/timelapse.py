"""``timelapse.mp4``: the simulated canvas over the execution time, layer by layer, with the gun and the clock.

Frame ``f`` of ``F`` shows the canvas the executed motion has painted by robot time ``T f / (F - 1)``, ``T`` the
motion's whole time (its layers one after the other): the first frame is the bare wall, the last the canvas
of :func:`paintcam.motion.executed_canvas` (grey as in ``executed.png``, :func:`~paintcam.job.plots.to_gray8`;
picture row 0 at the top). Each layer's trajectory is sampled once (:func:`paintcam.motion.sample`) and its
sample intervals split among the frames: each frame adds the deposit of the intervals that end in it
(:func:`paintcam.motion.layer_deposit` of that run of samples, one convolution per frame), and the layer is
clamped at 1 onto the canvas before it, as ``executed_canvas`` does, so the last frame is that canvas within
float rounding. An interval still running at a frame's time shows from the next frame on (at most
``sample_dt_s`` late).

The gun is drawn at each frame's time: a cross, and a circle of the layer's stroke diameter, red while the
paint is on, blue while it is off. A band under the picture gives ``layer k/N (D mm)`` (the plan's numbering)
and the robot's time ``h:mm:ss / h:mm:ss``, over a bar of the time done with a tick at each layer's start.

The video is MPEG-4 part 2 (OpenCV's ``mp4v``: the headless wheel has no H.264) in an MP4 file, written into
a temporary folder beside it and renamed into place when complete (a failure or a kill leaves no file
under the final name; the next write sweeps the folder). ``<stem>_last.png`` beside it is the last frame
without the gun marker. A motion with nothing to paint (an empty plan) gives a video of the bare wall, the
band saying so: a job folder needs no special case for a white picture.
"""

from __future__ import annotations

import math
import os
import shutil
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, fields
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from ..base import InputError, temp_folder_for, write_png
from ..motion import LayerMotion, Motion, Samples, layer_deposit, sample
from ..plan import Layer, Plan

__all__ = ["FOURCC", "write_timelapse"]

Progress = Callable[[str, float], None]

FOURCC = "mp4v"
_FONT = cv2.FONT_HERSHEY_SIMPLEX
_BAND_FRACTION = 0.065           # the band's height, of the frame's width ...
_BAND_MIN_PX = 24                # ... at least this
_ON_BGR, _OFF_BGR = (40, 40, 230), (230, 150, 30)


@dataclass(frozen=True)
class _State:
    """What one frame shows: the canvas (canvas frame) and, while a layer runs, the gun."""

    canvas: np.ndarray
    layer: int | None            # 0-based in the plan; None: nothing to paint
    gun_xy_mm: np.ndarray | None
    spraying: bool


@dataclass(frozen=True)
class _Geometry:
    """The frame: the picture ``width_px`` x ``picture_px`` over a band ``band_px`` high (every one even)."""

    width_px: int
    picture_px: int
    band_px: int
    scale_x: float               # frame pixels per canvas pixel
    scale_y: float

    @property
    def height_px(self) -> int:
        return self.picture_px + self.band_px


def _check(seconds: float, fps: int, width_px: int) -> None:
    if isinstance(seconds, bool) or not (isinstance(seconds, (int, float)) and math.isfinite(seconds) and seconds > 0):
        raise InputError(f"timelapse: seconds must be positive and finite, not {seconds!r}")
    if isinstance(fps, bool) or not isinstance(fps, (int, np.integer)) or not 1 <= fps <= 240:
        raise InputError(f"timelapse: fps must be a whole number from 1 to 240, not {fps!r}")
    if isinstance(width_px, bool) or not isinstance(width_px, (int, np.integer)) or not 64 <= width_px <= 7680:
        raise InputError(f"timelapse: width_px must be a whole number from 64 to 7680, not {width_px!r}")


def _geometry(plan: Plan, width_px: int) -> _Geometry:
    w = int(width_px) // 2 * 2
    h = max(2, 2 * round(w * plan.height_px / plan.width_px / 2))
    band = max(_BAND_MIN_PX, 2 * round(w * _BAND_FRACTION / 2))
    return _Geometry(w, h, band, w / plan.width_px, h / plan.height_px)


def _picture(gray: np.ndarray, geo: _Geometry) -> np.ndarray:
    """``executed.png``'s grey image (:func:`~paintcam.job.plots.to_gray8`) scaled to the frame's picture."""
    enlarge = geo.width_px > gray.shape[1]
    return cv2.resize(gray, (geo.width_px, geo.picture_px), interpolation=cv2.INTER_LINEAR if enlarge else cv2.INTER_AREA)


def _part(smp: Samples, a: int, b: int) -> Samples:
    """Samples ``a`` to ``b - 1``: the intervals from ``a`` to ``b - 2`` (each interval's figures, the flow
    weight included, depend only on its two ends)."""
    return Samples(*(getattr(smp, f.name)[a:b] for f in fields(Samples)))


def _states(plan: Plan, motion: Motion, times_s: np.ndarray) -> Iterator[_State]:
    """The canvas and the gun at each time (s from the first layer's start, ascending; the last one the end)."""
    painted = [k for k, layer in enumerate(plan.layers) if len(layer.paths)]
    dt = motion.settings.sample_dt_s
    canvas = np.zeros(plan.shape, dtype=np.float32)
    if not motion.layers:
        for _ in times_s:
            yield _State(canvas, None, None, False)
        return
    offsets = np.concatenate([[0.0], np.cumsum([lm.time_s for lm in motion.layers])])
    f, n_frames = 0, len(times_s)
    for i, (k, lm) in enumerate(zip(painted, motion.layers)):
        layer = plan.layers[k]
        last = i == len(motion.layers) - 1
        smp = sample(lm, dt)
        n = len(smp.t_s)
        laid = np.zeros(plan.shape, dtype=np.float32)
        done = 0   # the intervals before this sample are in ``laid``
        while f < n_frames and (times_s[f] < offsets[i + 1] or last):
            t = float(times_s[f] - offsets[i])
            upto = n - 1 if f == n_frames - 1 else int(np.clip(np.searchsorted(smp.t_s, t, side="right") - 1, 0, n - 1))
            if upto > done:
                laid += _deposit(lm, layer, plan, dt, _part(smp, done, upto + 1))
                done = upto
            at = int(np.clip(np.searchsorted(smp.t_s, t, side="right") - 1, 0, max(n - 2, 0)))
            yield _State(np.minimum(canvas + laid, 1.0), k, _gun(smp, at, t), bool(smp.spray[at]))
            f += 1
        if done < n - 1:   # the frames after this layer see all of it
            laid += _deposit(lm, layer, plan, dt, _part(smp, done, n))
        canvas = np.minimum(canvas + laid, 1.0)


def _gun(smp: Samples, at: int, t: float) -> np.ndarray:
    """The gun's position (x, y mm) at layer time ``t``, between samples ``at`` and ``at + 1``."""
    if len(smp.t_s) < 2:
        return smp.xyz_mm[0, :2].copy()
    t0, t1 = smp.t_s[at], smp.t_s[at + 1]
    u = min(max((t - t0) / (t1 - t0), 0.0), 1.0) if t1 > t0 else 0.0
    return smp.xyz_mm[at, :2] + u * (smp.xyz_mm[at + 1, :2] - smp.xyz_mm[at, :2])


def _deposit(lm: LayerMotion, layer: Layer, plan: Plan, dt: float, part: Samples) -> np.ndarray:
    return layer_deposit(lm, layer, plan.px_per_mm, plan.shape, dt, samples=part)


def _hms(t_s: float) -> str:
    s = round(t_s)
    return f"{s // 3600}:{s // 60 % 60:02d}:{s % 60:02d}"


def _text_scale(texts: list[str], height_px: float, width_px: float) -> tuple[float, int]:
    """The font scale at which the texts are ``height_px`` high and fit side by side in ``width_px``."""
    (_, h1), _ = cv2.getTextSize("0", _FONT, 1.0, 1)
    scale = height_px / h1
    widest = sum(cv2.getTextSize(t, _FONT, 1.0, 1)[0][0] for t in texts)
    scale = min(scale, width_px / max(widest, 1))
    return scale, max(1, round(scale * 1.6))


def _band(geo: _Geometry, plan: Plan, state: _State, t_s: float, total_s: float, starts_s: np.ndarray) -> np.ndarray:
    band = np.full((geo.band_px, geo.width_px, 3), 32, dtype=np.uint8)
    bar = max(2, geo.band_px // 10)
    band[:bar, :] = 70
    band[:bar, : round(geo.width_px * (t_s / total_s if total_s > 0 else 1.0))] = 200
    for start in starts_s[1:]:
        x = min(geo.width_px - 1, round(geo.width_px * start / total_s))
        band[:bar + 2, max(0, x - 1):x + 1] = (40, 200, 255)
    if state.layer is None:
        left = "nothing to paint"
    else:
        left = f"layer {state.layer + 1}/{len(plan.layers)} ({plan.layers[state.layer].stroke.diameter_mm:g} mm)"
    right = f"{_hms(t_s)} / {_hms(total_s)}"
    margin = max(4, geo.width_px // 60)
    scale, thick = _text_scale([left, right], 0.42 * (geo.band_px - bar), geo.width_px - 4 * margin)
    base = bar + (geo.band_px - bar + cv2.getTextSize("0", _FONT, scale, thick)[0][1]) // 2
    cv2.putText(band, left, (margin, base), _FONT, scale, (235, 235, 235), thick, cv2.LINE_AA)
    w = cv2.getTextSize(right, _FONT, scale, thick)[0][0]
    cv2.putText(band, right, (geo.width_px - margin - w, base), _FONT, scale, (235, 235, 235), thick, cv2.LINE_AA)
    return band


def _draw_gun(image: np.ndarray, geo: _Geometry, plan: Plan, state: _State) -> None:
    if state.gun_xy_mm is None or state.layer is None:
        return
    shift = 4   # sub-pixel drawing: coordinates in 1/16 pixel
    one = 1 << shift
    x_mm, y_mm = state.gun_xy_mm
    u = x_mm * plan.px_per_mm * geo.scale_x - 0.5
    v = (plan.height_px - y_mm * plan.px_per_mm) * geo.scale_y - 0.5
    colour = _ON_BGR if state.spraying else _OFF_BGR
    centre = (round(u * one), round(v * one))
    radius = max(4.0, 0.5 * plan.layers[state.layer].stroke.diameter_mm * plan.px_per_mm * geo.scale_x)
    arm = max(4.0, 0.012 * geo.width_px)
    thick = 2 if state.spraying else 1
    cv2.circle(image, centre, round(radius * one), colour, thick, cv2.LINE_AA, shift)
    for du, dv in ((arm, 0.0), (0.0, arm)):
        cv2.line(image, (round((u - du) * one), round((v - dv) * one)), (round((u + du) * one), round((v + dv) * one)),
                 colour, thick, cv2.LINE_AA, shift)


def write_timelapse(plan: Plan, motion: Motion, path: str | Path, seconds: float = 20.0, fps: int = 25,
                    width_px: int = 720, progress: Progress | None = None) -> dict[str, Any]:
    """Film the executed ``motion`` of ``plan`` painting: ``round(seconds * fps)`` frames (at least 2) spread
    evenly over its whole time, ``width_px`` wide (made even; the picture keeps the canvas's aspect, its
    height even, with the band below), MP4 (``mp4v``) at ``path``, and ``<stem>_last.png`` beside it.

    ``motion``: one :class:`~paintcam.motion.LayerMotion` per layer of the plan with paths, in order (what
    :func:`paintcam.motion.plan_motion` and :func:`paintcam.motion.execute` give). ``progress(what, fraction)``
    is called after every frame. Returns the figures: ``files`` (the video's and the still's names),
    ``frames``, ``fps``, ``duration_s`` (frames / fps), ``width_px``, ``height_px``, ``bytes`` (the video's),
    ``execution_time_s`` (the robot time covered), ``robot_s_per_video_s`` and ``compute_s``.
    Raises :class:`~paintcam.base.InputError` on a bad option or a motion that is not the plan's, and
    ``OSError`` if no video writer opens.
    """
    from .plots import to_gray8  # matplotlib: imported when a picture is made, as folder.py does

    t_start = time.perf_counter()
    _check(seconds, fps, width_px)
    painted = sum(1 for layer in plan.layers if len(layer.paths))
    if len(motion.layers) != painted:
        raise InputError(f"timelapse: the motion has {len(motion.layers)} layers and the plan {painted} with paths: "
                         "they are not of one job")
    path = Path(path)
    still_path = path.with_name(f"{path.stem}_last.png")
    geo = _geometry(plan, width_px)
    n_frames = max(2, round(seconds * fps))
    total_s = motion.time_s
    times_s = total_s * np.arange(n_frames) / (n_frames - 1)
    starts_s = np.concatenate([[0.0], np.cumsum([lm.time_s for lm in motion.layers])])[:-1]

    tmp = temp_folder_for(path)
    try:
        video = tmp / f"{path.stem}.mp4"   # the writer picks the container by the name's suffix
        writer = cv2.VideoWriter(str(video), cv2.VideoWriter.fourcc(*FOURCC), float(fps),
                                 (geo.width_px, geo.height_px), True)
        if not writer.isOpened():
            raise OSError(f"'{path}': no video writer for {FOURCC} in MP4 opens (OpenCV {cv2.__version__})")
        try:
            for f, (t_s, state) in enumerate(zip(times_s, _states(plan, motion, times_s))):
                band = _band(geo, plan, state, float(t_s), total_s, starts_s)
                image = cv2.cvtColor(_picture(to_gray8(state.canvas), geo), cv2.COLOR_GRAY2BGR)
                shown = image.copy()
                _draw_gun(shown, geo, plan, state)
                writer.write(np.vstack([shown, band]))
                if progress:
                    progress("timelapse", (f + 1) / n_frames)
        finally:
            writer.release()
        with open(video, "rb") as fh:
            os.fsync(fh.fileno())
        size = video.stat().st_size
        os.replace(video, path)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    write_png(still_path, np.vstack([image, band]))   # the last frame, without the gun
    duration_s = n_frames / fps
    return {
        "files": [path.name, still_path.name],
        "frames": n_frames,
        "fps": int(fps),
        "duration_s": duration_s,
        "width_px": geo.width_px,
        "height_px": geo.height_px,
        "bytes": size,
        "fourcc": FOURCC,
        "execution_time_s": total_s,
        "robot_s_per_video_s": total_s / duration_s,
        "compute_s": time.perf_counter() - t_start,
    }
