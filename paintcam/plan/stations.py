"""Stations: a wall wider than the robot's reach, split into overlapping stations with blended seams.

A robot on a rail (or a lift) paints the wall from several stations side by side. Station k covers
``[x0_k, x1_k)`` mm of the canvas; neighbours overlap by ``overlap_mm``. Deposition is linear, so the
target is split, not the canvas: the stations are planned left to right, each on what is still missing on
its strip, faded out by a smoothstep across its overlap with the next (:func:`plan_stations`). Each station
gets its own plan (its own program), in its own frame (x shifted by ``x0_k``); their canvases add up to the
wall's. The seam is spread over the whole overlap, and no stroke stops at a hard edge.
(:func:`blend_weights` gives the fixed partition of unity of the same ramps, for a plan split up front.)

A façade painted from a lift or a rail at a grid of positions is split the other way round
(:func:`split_plan`): the whole wall is planned first (by tiles, :mod:`paintcam.plan.tiles`), and each
station of a grid of rectangles that tile the wall without overlap takes the points inside its rectangle,
the lines cut at its edges. Nothing is planned twice and there is no seam to blend: the stations' points
are the wall plan's, so their canvases add up to its canvas exactly.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass, replace

import numpy as np

from ..base import InputError
from .planner import Plan, PlanSettings, plan, simulate
from .spray import SprayProfile
from .target import Target

__all__ = ["Station", "blend_weights", "plan_stations", "split_plan", "split_stations", "station_grid", "stitch"]

Progress = Callable[[str, float], None]


@dataclass(frozen=True)
class Station:
    """One station: its strip of the canvas (mm, canvas frame) and its plan (in the station's own frame, whose
    origin is at ``x0_mm`` on the wall); ``target``: what it was given to paint, in that frame (the residual
    left by the stations before it, faded across its overlap with the next)."""

    x0_mm: float
    x1_mm: float
    plan: Plan
    target: Target | None = None
    compute_s: float = 0.0           # the time its plan took
    y0_mm: float = 0.0               # a station of a grid (split_plan): its rectangle's bottom and top;
    y1_mm: float | None = None       # None: the whole wall's height


def split_stations(width_mm: float, reach_mm: float, overlap_mm: float) -> list[tuple[float, float]]:
    """The fewest strips at most ``reach_mm`` wide that cover ``width_mm`` with ``overlap_mm`` of overlap,
    spread evenly."""
    if not (reach_mm > 0 and 0 <= overlap_mm < reach_mm and width_mm > 0):
        raise InputError(f"stations: need 0 <= overlap ({overlap_mm:g} mm) < reach ({reach_mm:g} mm) and a "
                         f"positive wall width ({width_mm:g} mm)")
    if width_mm <= reach_mm:
        return [(0.0, width_mm)]
    n = math.ceil((width_mm - overlap_mm) / (reach_mm - overlap_mm))
    strip = (width_mm + (n - 1) * overlap_mm) / n
    return [(k * (strip - overlap_mm), k * (strip - overlap_mm) + strip) for k in range(n)]


def blend_weights(x_mm: np.ndarray, strips: list[tuple[float, float]]) -> np.ndarray:
    """Weights (stations, len(x)) that add up to 1: smoothstep ramps across every overlap."""
    w = np.zeros((len(strips), len(x_mm)))
    for k, (a, b) in enumerate(strips):
        up = np.ones(len(x_mm))
        if k > 0:
            lo, hi = a, strips[k - 1][1]
            up = _smooth((x_mm - lo) / (hi - lo))
        down = np.ones(len(x_mm))
        if k < len(strips) - 1:
            lo, hi = strips[k + 1][0], b
            down = 1.0 - _smooth((x_mm - lo) / (hi - lo))
        w[k] = np.where((x_mm >= a) & (x_mm < b), up * down, 0.0)
    return w / np.maximum(w.sum(axis=0), 1e-12)


def _smooth(u: np.ndarray) -> np.ndarray:
    u = np.clip(u, 0.0, 1.0)
    return u * u * (3.0 - 2.0 * u)


def plan_stations(target: Target, profile: SprayProfile, settings: PlanSettings, reach_mm: float,
                  overlap_mm: float, progress: Progress | None = None) -> list[Station]:
    """One plan per station, left to right. Station k plans what is still missing on its strip,
    ``max(T - canvas so far, 0)``, faded out by a smoothstep across its overlap with station k + 1: so it
    fills what the previous stations left below target in their overlap (the solver leaves out intensities
    below its tolerance, and the fade tails are such), and leaves the far part of its own overlap to the
    next. ``progress(what, fraction)`` is told as each station plans."""
    ppm = target.px_per_mm
    h, w = target.intensity.shape
    strips = split_stations(w / ppm, reach_mm, overlap_mm)
    x = (np.arange(w) + 0.5) / ppm
    out: list[Station] = []
    canvas = np.zeros((h, w), dtype=np.float32)
    for k, (a, b) in enumerate(strips):
        fade = np.ones(w)
        if k < len(strips) - 1:
            lo = strips[k + 1][0]
            fade = 1.0 - _smooth((x - lo) / (b - lo))
        i0, i1 = math.floor(a * ppm), min(w, math.ceil(b * ppm))
        residual = np.maximum(target.intensity - canvas, 0.0) * fade[None, :]
        sub = Target(residual[:, i0:i1].astype(np.float32), ppm)
        t0 = time.perf_counter()
        result = plan(sub, profile, settings, progress=_part(progress, k, len(strips)))
        out.append(Station(i0 / ppm, i1 / ppm, result, sub, time.perf_counter() - t0))
        canvas = stitch(out, (h, w), ppm)
    return out


def _part(progress: Progress | None, k: int, n: int) -> Progress | None:
    if progress is None:
        return None
    return lambda what, f: progress(f"station {k + 1}/{n}: {what}", (k + f) / n)


def stitch(stations: list[Station], shape: tuple[int, int], px_per_mm: float) -> np.ndarray:
    """The wall's canvas: every station's plan simulated on the whole wall at its place (strokes near a
    strip's edge spill onto the neighbour's strip, as on the real wall), clamped at 1."""
    from dataclasses import replace

    from .paths import Toolpath

    layers = []
    for st in stations:
        for la in st.plan.layers:
            tp = la.paths
            layers.append(replace(la, paths=Toolpath(tp.xy + np.array([st.x0_mm, st.y0_mm]), tp.offsets,
                                                     tp.closed)))
    if not stations:
        return np.zeros(shape, dtype=np.float32)
    p0 = stations[0].plan
    wall = Plan(shape[1], shape[0], px_per_mm, tuple(layers), p0.settings, p0.spray_name)
    return simulate(wall)[-1] if layers else np.zeros(shape, dtype=np.float32)


def station_grid(width_mm: float, height_mm: float, station_w_mm: float, station_h_mm: float | None
                 ) -> list[tuple[float, float, float, float]]:
    """The fewest rectangles ``(x0, x1, y0, y1)`` (mm) at most ``station_w_mm`` wide and ``station_h_mm`` high
    (None: the wall's height) that tile the wall without overlap, row by row from the bottom, each row left
    to right."""
    cols = split_stations(width_mm, station_w_mm, 0.0)
    rows = split_stations(height_mm, height_mm if station_h_mm is None else station_h_mm, 0.0)
    return [(x0, x1, y0, y1) for y0, y1 in rows for x0, x1 in cols]


def split_plan(plan: Plan, rects_mm: list[tuple[float, float, float, float]]) -> list[Plan]:
    """``plan`` cut into one plan per rectangle ``(x0, x1, y0, y1)`` (mm, canvas frame; they tile the canvas):
    each the points inside its rectangle with their dwells, the lines cut at its edges, in the rectangle's
    own frame (origin at its ``(x0, y0)``) and on its own grid (the canvas pixels inside it)."""
    from .paths import Toolpath

    ppm = plan.px_per_mm
    out = []
    for x0, x1, y0, y1 in rects_mm:
        i0, j0 = round(y0 * ppm), round(x0 * ppm)
        i1, j1 = round(y1 * ppm), round(x1 * ppm)
        layers = []
        for la in plan.layers:
            xy = la.paths.xy
            inside = (xy[:, 0] >= j0 / ppm) & (xy[:, 0] < j1 / ppm) & (xy[:, 1] >= i0 / ppm) & (xy[:, 1] < i1 / ppm)
            kept, order = la.paths.keep(inside)
            moved = Toolpath(kept.xy - np.array([j0 / ppm, i0 / ppm]), kept.offsets, kept.closed)
            dwell = np.asarray(la.dwell_s)[order].copy()
            dwell.setflags(write=False)
            seg = None
            if la.segment_s is not None:
                # a segment stays where both its ends do (a cut line's last point starts none)
                seg = np.asarray(la.segment_s)[order].copy()
                seg[moved.offsets[1:] - 1] = 0.0
                seg.setflags(write=False)
            layers.append(replace(la, paths=moved, dwell_s=dwell,
                                  flow=None if la.flow is None else np.asarray(la.flow)[order],
                                  speed=None if la.speed is None else np.asarray(la.speed)[order],
                                  segment_s=seg))
        out.append(Plan(j1 - j0, i1 - i0, ppm, tuple(layers), plan.settings, plan.spray_name, plan.flow_law))
    return out
