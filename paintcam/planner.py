"""Stage 2: target + spray profile + layer schedule -> Plan (tool-paths in mm, dwell in s).

Layers go from the largest stroke to the smallest. Each layer runs up to ``max_passes`` sub-iterations
(passes): ITI = max(T - canvas, 0) -> region -> paths (rings for the paper's solver, lines for lsq) ->
dwell times -> simulated canvas. A pass starts
only while the layer's region still holds at least one stroke disk of area. The raster baseline is one
layer of serpentine lines at the smallest stroke over everything still to paint, timed by the same solver.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import cv2
import numpy as np

from .canvas import TOLERANCE, mm_to_px
from .errors import InputError
from .lsq import LsqRecord, LsqSettings, solve_lsq
from .paths import Toolpath, disk, min_fill, pocket_paths, raster_paths, region_mask
from .spray import SprayProfile, Stroke, stroke_kernel
from .target import Target
from .timing import DepositOperator, PaperSolverSettings, SolveRecord, solve_paper

__all__ = ["SOLVERS", "STRATEGIES", "Layer", "Plan", "PlanSettings", "plan", "simulate", "validate_settings"]

STRATEGIES = ("layered", "raster")
SOLVERS = ("paper", "lsq")
# passes per layer when PlanSettings.max_passes is None: the paper's critical-point solver leaves
# under-paint that a second pass fills; lsq fills its layer in one solve, and a second pass on its spiky
# leftovers mostly over-paints (cameraman, 800 mm: 6.8 % against 4.3 % of pixels)
PASSES = {"paper": 2, "lsq": 1}

Progress = Callable[[str, float], None]


@dataclass(frozen=True)
class PlanSettings:
    """What to plan. Lengths in mm, speeds in mm/s."""

    strokes_mm: tuple[float, ...] = (81.0, 27.0, 9.0)
    vmax_mm_s: float = 1000.0
    strategy: str = "layered"
    solver: str = "lsq"
    spacing_sigma: float = 1.5      # ring / line spacing, in sigmas of the layer's stroke
    max_passes: int | None = None   # sub-iterations per layer; None: the solver's own (PASSES)
    step_px: float = 1.0            # path points at most this far apart (canvas pixels)
    tolerance: float = TOLERANCE
    max_refinements: int = 10       # paper solver: over-paint refinements per pass
    over_weight: float = 80.0       # lsq solver, last layer: weight of over-paint against under-paint
    over_weight_early: float = 300.0  # lsq solver, earlier layers (their under-paint is left to the next)
    headroom: float = 0.3           # lsq solver: an early layer aims at the least need within this many
                                    # of the next stroke's diameters


def validate_settings(s: PlanSettings) -> None:
    """Raise :class:`InputError` naming the first wrong setting."""
    def positive(name: str, value: float) -> None:
        if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
            raise InputError(f"{name} must be a positive finite number, not {value!r}")

    if not s.strokes_mm:
        raise InputError("--strokes-mm: give at least one stroke diameter (mm)")
    for d in s.strokes_mm:
        positive("--strokes-mm", d)
    if any(b >= a for a, b in zip(s.strokes_mm, s.strokes_mm[1:])):
        raise InputError(f"--strokes-mm must strictly decrease (largest stroke first), not "
                         f"{','.join(f'{d:g}' for d in s.strokes_mm)}")
    positive("--vmax-mm-s", s.vmax_mm_s)
    positive("spacing_sigma", s.spacing_sigma)
    positive("over_weight", s.over_weight)
    positive("over_weight_early", s.over_weight_early)
    positive("--headroom", s.headroom)
    positive("step_px", s.step_px)
    if s.step_px > 1.0:
        raise InputError(f"step_px must be at most 1 canvas pixel, not {s.step_px:g}")
    if s.strategy not in STRATEGIES:
        raise InputError(f"--strategy must be one of {', '.join(STRATEGIES)}, not '{s.strategy}'")
    if s.solver not in SOLVERS:
        raise InputError(f"--solver must be one of {', '.join(SOLVERS)}, not '{s.solver}'")
    if (s.max_passes is not None and s.max_passes < 1) or s.max_refinements < 0:
        raise InputError("max_passes must be >= 1 and max_refinements >= 0")


@dataclass(frozen=True)
class Layer:
    """One stroke size: its paths (mm, canvas frame) in painting order and the dwell (s) at every point."""

    stroke: Stroke
    paths: Toolpath
    dwell_s: np.ndarray
    passes: int
    spacing_mm: float
    threshold: float                 # least ITI this layer paints (intensity)
    solver_records: tuple[SolveRecord | LsqRecord, ...] = ()

    @property
    def paint_time_s(self) -> float:
        return float(self.dwell_s.sum())

    @property
    def path_length_mm(self) -> float:
        return float(self.paths.step_lengths().sum())

    def speed_mm_s(self) -> np.ndarray:
        """Speed at every point, ``ds / dwell`` (mm/s); a point with no length is a stationary dwell (0)."""
        ds = self.paths.step_lengths()
        return np.divide(ds, self.dwell_s, out=np.zeros_like(ds), where=self.dwell_s > 0)


@dataclass(frozen=True)
class Plan:
    """The job's plan: canvas grid, layers in painting order, and what produced it."""

    width_px: int
    height_px: int
    px_per_mm: float
    layers: tuple[Layer, ...]
    settings: PlanSettings
    spray_name: str

    @property
    def shape(self) -> tuple[int, int]:
        return self.height_px, self.width_px

    @property
    def paint_time_s(self) -> float:
        return float(sum(layer.paint_time_s for layer in self.layers))

    @property
    def is_empty(self) -> bool:
        return all(len(layer.paths) == 0 for layer in self.layers)


def _layer_deposit(layer: Layer, px_per_mm: float, shape: tuple[int, int]) -> np.ndarray:
    kernel = stroke_kernel(layer.stroke, px_per_mm)
    return DepositOperator(mm_to_px(layer.paths.xy, px_per_mm), kernel, shape).apply(layer.dwell_s)


def simulate(plan: Plan) -> list[np.ndarray]:
    """The simulated canvas after each layer (float32, canvas frame, clamped at 1 = saturation)."""
    canvas = np.zeros(plan.shape, dtype=np.float32)
    out = []
    for layer in plan.layers:
        if len(layer.paths):
            canvas = np.minimum(canvas + _layer_deposit(layer, plan.px_per_mm, plan.shape), 1.0)
        out.append(canvas)
    return out


def _concat(parts: list[Toolpath]) -> Toolpath:
    paths, closed = [], []
    for tp in parts:
        paths += [tp.path(p) for p in range(tp.n_paths)]
        closed += list(tp.closed)
    return Toolpath.from_paths(paths, closed)


def _plan_layer(target: Target, canvas: np.ndarray, stroke: Stroke, s: PlanSettings, raster: bool,
                next_stroke: Stroke | None, report: Callable[[str, float], None]) -> tuple[Layer, np.ndarray]:
    ppm = target.px_per_mm
    spacing_mm = s.spacing_sigma * stroke.sigma_mm
    spacing_px = spacing_mm * ppm
    vmax_px = s.vmax_mm_s * ppm
    threshold = max(min_fill(stroke.ink_rate, spacing_mm, s.vmax_mm_s), s.tolerance)
    kernel = stroke_kernel(stroke, ppm)
    disk_area_px = math.pi * (stroke.radius_mm * ppm) ** 2
    parts: list[Toolpath] = []
    dwells: list[np.ndarray] = []
    records: list[SolveRecord | LsqRecord] = []
    position = np.zeros(2)
    passes = 1 if raster else (s.max_passes or PASSES[s.solver])
    lsq = s.solver == "lsq"
    for p in range(passes):
        iti = np.maximum(target.intensity - canvas, 0.0)
        if lsq and next_stroke is not None:
            # headroom: aim at the least need within a disk of `headroom` next-stroke diameters, so that
            # this stroke leaves the variation at that scale to the finer strokes instead of over-painting
            iti = cv2.erode(iti, disk(s.headroom * next_stroke.diameter_mm * ppm), borderType=cv2.BORDER_REPLICATE)
        if raster:
            mask = region_mask(iti, threshold, None)
            if not mask.any():
                break
            tp = raster_paths(mask, spacing_px, s.step_px)
        else:
            # the paper removes details smaller than the stroke and follows the region with offset rings.
            # lsq decides itself how much of a narrow detail a stroke can paint, so its region is not
            # opened; parallel lines cover such a ragged region evenly, where its rings crowd and gap
            # (81/27/9, 800 mm: 7-9 % less paint time at the same RMSE and over-paint; docs/method.md)
            mask = region_mask(iti, threshold, None if lsq else stroke.diameter_mm * ppm)
            if mask.sum() < disk_area_px:
                break
            tp = raster_paths(mask, spacing_px, s.step_px) if lsq else \
                pocket_paths(mask, spacing_px, s.step_px, start=position)
        if len(tp) == 0:
            break
        record: SolveRecord | LsqRecord
        if s.solver == "paper":
            op = DepositOperator(tp.xy, kernel, canvas.shape)
            settings = PaperSolverSettings(max_refinements=s.max_refinements, tolerance=s.tolerance)

            def solver_progress(f: float, p: int = p) -> None:
                report(f"pass {p + 1}", (p + f) / passes)

            dwell, record = solve_paper(iti, op, tp.step_lengths(), vmax_px, settings, progress=solver_progress)
        else:
            report(f"pass {p + 1}", p / passes)
            dwell, on, record = solve_lsq(iti, tp.xy, tp.step_lengths(), stroke, ppm, vmax_px,
                                          LsqSettings(over_weight=s.over_weight if next_stroke is None
                                                      else s.over_weight_early))
            tp, order = tp.keep(on)
            dwell = dwell[order]
            op = DepositOperator(tp.xy, kernel, canvas.shape)
            if len(tp) == 0:
                break
        canvas = np.minimum(canvas + op.apply(dwell), 1.0)
        parts.append(tp)
        dwells.append(dwell)
        records.append(record)
        position = tp.xy[-1]
    # pixel coordinates -> canvas mm (pixel centre i sits at (i + 0.5) / px_per_mm)
    paths_mm = _concat(parts).scaled(1.0 / ppm, 0.5 / ppm)
    dwell = np.concatenate(dwells) if dwells else np.zeros(0)
    dwell.setflags(write=False)
    layer = Layer(stroke, paths_mm, dwell, len(parts), spacing_mm, threshold, tuple(records))
    return layer, canvas


def plan(target: Target, profile: SprayProfile, settings: PlanSettings = PlanSettings(),
         progress: Progress | None = None) -> Plan:
    """Plan ``target`` with ``profile``: layered (largest stroke first) or the raster baseline."""
    validate_settings(settings)
    strokes = [profile.stroke_for_diameter(d) for d in settings.strokes_mm]
    raster = settings.strategy == "raster"
    if raster:
        strokes = strokes[-1:]
    canvas = np.zeros(target.intensity.shape, dtype=np.float32)
    layers = []
    for k, stroke in enumerate(strokes):
        label = f"layer {k + 1}/{len(strokes)} ({stroke.diameter_mm:g} mm)"

        def report(what: str, fraction: float, k: int = k, label: str = label) -> None:
            if progress:
                progress(f"{label} {what}", (k + fraction) / len(strokes))

        report("paths", 0.0)
        following = strokes[k + 1] if k + 1 < len(strokes) else None
        layer, canvas = _plan_layer(target, canvas, stroke, settings, raster, following, report)
        layers.append(layer)
    if progress:
        progress("done", 1.0)
    h, w = target.intensity.shape
    return Plan(w, h, target.px_per_mm, tuple(layers), settings, profile.name)
