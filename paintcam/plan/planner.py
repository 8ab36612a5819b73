"""Stage 2: target + spray profile + layer schedule -> Plan (tool-paths in mm, dwell in s).

Layers go from the largest stroke to the smallest.

- ``--solver lsq`` (default): every layer gets serpentine lines over the picture's ink, spaced
  ``spacing_sigma`` of its stroke (the finest) or ``large_spacing_sigma`` (the others), and all layers' dwells are solved together (:mod:`paintcam.plan.lsq`); points
  the optimiser switches off split the lines into spray-on paths.
- ``--solver paper``: each layer runs up to ``max_passes`` sub-iterations (passes): ITI = max(T - canvas,
  0) -> region (opened with the stroke) -> offset rings -> dwell times by the paper's critical-point solver
  -> simulated canvas. A pass starts only while the layer's region still holds one stroke disk of area.

The raster baseline is one layer of serpentine lines at the smallest stroke, timed by the same solver.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, replace

import cv2
import numpy as np

from ..base import InputError
from .canvas import TOLERANCE, mm_to_px
from .lsq import LsqRecord, LsqSettings, Segments, segment_variables, solve_flow, solve_lsq
from .paths import Toolpath, disk, min_fill, pocket_paths, raster_paths, region_mask
from .spray import FlowLaw, SprayProfile, Stroke, stroke_kernel
from .target import Target
from .timing import DepositOperator, PaperSolverSettings, SolveRecord, solve_paper

__all__ = ["MODULATIONS", "OVER_WEIGHTS", "SOLVERS", "SPEED_TIMINGS", "STRATEGIES", "Layer", "Plan", "PlanSettings", "plan", "reference_raster", "simulate",
           "validate_settings"]

STRATEGIES = ("layered", "raster")
SOLVERS = ("paper", "lsq")
MODULATIONS = ("speed", "flow")
SPEED_TIMINGS = ("segments", "points")
# passes per layer when PlanSettings.max_passes is None: the paper's critical-point solver leaves
# under-paint that a second pass fills (lsq solves all layers at once, in one pass)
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
    large_spacing_sigma: float = 0.75  # lsq: line spacing of every layer but the finest, in its sigmas
    max_passes: int | None = None   # sub-iterations per layer; None: the solver's own (PASSES)
    step_px: float = 1.0            # path points at most this far apart (canvas pixels)
    tolerance: float = TOLERANCE
    max_refinements: int = 10       # paper solver: over-paint refinements per pass
    over_weight: float | None = None  # lsq solver: weight of over-paint against under-paint; None: the mode's
                                      # own (OVER_WEIGHTS), set when the settings are made
    time_weight: float = LsqSettings.time_weight   # lsq solver: price of a second of paint time (mm^2 of
                                                   # squared intensity error); higher is faster and coarser
    lsq_iterations: int = LsqSettings.iterations_per_layer  # lsq solver: free iterations per layer (at least
                                                   # three layers' worth; the floored re-solve gets half)
    modulate: str = "speed"         # speed: the dose through the speed, full flow; flow: constant speed along
                                    # stretches of a path (a few levels), the dose through the flow command
    flow_levels: int = 32           # flow: the most distinct path speeds per layer, at least level_ratio apart
    level_ratio: float = 1.2
    accel_mm_s2: float = 2500.0     # flow: the acceleration a speed change along a path may use, mm/s^2 (the
                                    # job sets it from the cell: flow_accel_fraction of its smallest x/y one)
    jerk_mm_s3: float = 125_000.0   # flow: and the jerk, mm/s^3 (the same fraction of the cell's)
    level_steps: bool = False       # flow: a sprayed point at most one level faster than its neighbour per
                                    # step length (each level change from rest acceleration to rest)
    flow_accel_fraction: float = 0.5  # flow: of the cell's acceleration and jerk, what the plan's ramps use
    flow_piece: float = 0.05        # flow: the shortest stretch at one speed, in stroke diameters
                                    # (these three: the job sets them from the cell, FLOW_PRESETS)
    speed_timing: str = "segments"  # speed mode, lsq: what the solver times: "segments" (a time per segment
                                    # between points, each run at its own speed: the plan's time is the
                                    # machine's) or "points" (a dwell per point; the motion runs a segment at
                                    # the slower of its ends', so it takes longer than the plan says)
    speed_accel_mm_s2: float | None = None  # speed mode, lsq: the acceleration (mm/s^2) the planned speeds
                                    # change within along a line (solve_lsq's ramp rounds); None: the
                                    # job sets it to the cell's x/y one (no cell: the default gantry's);
                                    # inf: unlimited (the plan then asks for speed changes no machine makes)
    speed_jerk_mm_s3: float | None = None   # speed mode, lsq: the jerk (mm/s^3) of those ramps, which change
                                    # speed as the motion does, at zero acceleration every
                                    # ``speed_window_sigma`` stroke sigmas; None or inf: no jerk limit
                                    # (the job plans again with the cell's if its motion misses the plan)
    speed_window_sigma: float = 0.5 # the motion's painting window (paintcam.motion.MotionSettings.window_sigma)
    gap_accel_mm_s2: float = 5000.0 # flow: the acceleration across a spray-off gap inside a line, mm/s^2 (the
                                    # job sets it to the cell's full x/y one); the gap's speed is vmax_mm_s

    def __post_init__(self) -> None:
        if self.over_weight is None:
            object.__setattr__(self, "over_weight", OVER_WEIGHTS.get(self.modulate, LsqSettings.over_weight))


# Each mode's default over-paint weight, where it sits on its own front. Speed mode within the acceleration
# over-paints wherever the machine cannot slow down or speed up in time (cameraman 800 mm: 9.0 % of the pixels
# over by more than a grey level at 80, against 2.9 % before the ramps); flow mode changes the dose without
# changing speed, so a lighter weight buys RMSE with over-paint still at or below speed mode's. At 30, flow
# mode's plan is better than speed mode's default in RMSE, SSIM and over-paint on the sample, a 200 mm crop
# of it, moon and rocket, at 1.04-1.13 x its paint time; on coins and astronaut (fine detail) it over-paints
# more, and matches speed mode's over-paint at 40 and 60 (docs/benchmarks.md, "The free solve before the
# ramps"). At 20 it over-paints more than speed mode on three of six pictures.
OVER_WEIGHTS = {"speed": LsqSettings.over_weight, "flow": 30.0}

# Flow mode's speed changes, by how stiff the cell's dynamics are (its acceleration over its jerk, the time a
# change of acceleration takes). Measured on the paper case and three photographs (docs/benchmarks.md, "Flow
# mode"): on the default gantry (a / j = 0.02 s) ramps alone (several levels at once, half the acceleration,
# stretches of 0.05 of a stroke diameter) paint in 7,048 s against 9,103 s with the step rule, the motion 0.0023
# from the plan; on the UR10 (a / j = 0.1 s) they leave the motion 0.0045-0.0072 from the plan, the step rule
# (0.7 of the acceleration, quarter-diameter stretches) 0.0008-0.0020.
FLOW_STIFF_S = 0.05     # a / j below this: ramps; at or above: steps
FLOW_PRESETS = {"ramps": {"level_steps": False, "flow_accel_fraction": 0.5, "flow_piece": 0.05},
                "steps": {"level_steps": True, "flow_accel_fraction": 0.7, "flow_piece": 0.25}}


def flow_preset(accel_mm_s2: float, jerk_mm_s3: float) -> str:
    """The :data:`FLOW_PRESETS` entry for a cell of this acceleration and jerk (its x/y ones)."""
    return "ramps" if jerk_mm_s3 > 0 and accel_mm_s2 / jerk_mm_s3 < FLOW_STIFF_S else "steps"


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
    positive("large_spacing_sigma", s.large_spacing_sigma)
    positive("--over-weight", s.over_weight)
    if not (isinstance(s.time_weight, (int, float)) and math.isfinite(s.time_weight) and s.time_weight >= 0):
        raise InputError(f"--time-weight must be a finite number >= 0, not {s.time_weight!r}")
    positive("step_px", s.step_px)
    if s.step_px > 1.0:
        raise InputError(f"step_px must be at most 1 canvas pixel, not {s.step_px:g}")
    if s.strategy not in STRATEGIES:
        raise InputError(f"--strategy must be one of {', '.join(STRATEGIES)}, not '{s.strategy}'")
    if s.solver not in SOLVERS:
        raise InputError(f"--solver must be one of {', '.join(SOLVERS)}, not '{s.solver}'")
    if not (isinstance(s.lsq_iterations, int) and 1 <= s.lsq_iterations <= 10_000):
        raise InputError(f"--lsq-iterations must be a whole number from 1 to 10000, not {s.lsq_iterations!r}")
    if s.modulate not in MODULATIONS:
        raise InputError(f"--modulate must be one of {', '.join(MODULATIONS)}, not '{s.modulate}'")
    if s.speed_timing not in SPEED_TIMINGS:
        raise InputError(f"--speed-timing must be one of {', '.join(SPEED_TIMINGS)}, not '{s.speed_timing}'")
    if s.modulate == "flow" and s.solver != "lsq":
        raise InputError("--modulate flow needs --solver lsq (the paper's solver times the dwell only)")
    if not (isinstance(s.flow_levels, int) and 1 <= s.flow_levels <= 32):
        raise InputError(f"flow_levels must be a whole number from 1 to 32, not {s.flow_levels!r}")
    positive("accel_mm_s2", s.accel_mm_s2)
    positive("jerk_mm_s3", s.jerk_mm_s3)
    positive("gap_accel_mm_s2", s.gap_accel_mm_s2)
    if s.speed_accel_mm_s2 is not None and not (isinstance(s.speed_accel_mm_s2, (int, float))
                                                and s.speed_accel_mm_s2 > 0 and not math.isnan(s.speed_accel_mm_s2)):
        raise InputError(f"--ramp-accel-mm-s2 must be a positive number of mm/s^2 (0 on the command line: "
                         f"unlimited), not {s.speed_accel_mm_s2!r}")
    if s.speed_jerk_mm_s3 is not None and not (isinstance(s.speed_jerk_mm_s3, (int, float))
                                               and s.speed_jerk_mm_s3 > 0 and not math.isnan(s.speed_jerk_mm_s3)):
        raise InputError(f"--ramp-jerk-mm-s3 must be a positive number of mm/s^3 (0 on the command line: "
                         f"no jerk limit), not {s.speed_jerk_mm_s3!r}")
    if not (isinstance(s.speed_window_sigma, (int, float)) and 0.0 < s.speed_window_sigma <= 100.0):
        raise InputError(f"speed_window_sigma must be within 0-100 stroke sigmas, not {s.speed_window_sigma!r}")
    if not (isinstance(s.flow_accel_fraction, (int, float)) and 0.05 <= s.flow_accel_fraction <= 1.0):
        raise InputError(f"flow_accel_fraction must be within 0.05-1, not {s.flow_accel_fraction!r}")
    if not (isinstance(s.flow_piece, (int, float)) and 0.0 <= s.flow_piece <= 4.0):
        raise InputError(f"flow_piece must be within 0-4 stroke diameters, not {s.flow_piece!r}")
    if not (isinstance(s.level_ratio, (int, float)) and 1.01 <= s.level_ratio <= 4.0):
        raise InputError(f"level_ratio must be within 1.01-4, not {s.level_ratio!r}")
    if (s.max_passes is not None and s.max_passes < 1) or s.max_refinements < 0:
        raise InputError("max_passes must be >= 1 and max_refinements >= 0")


def reference_raster(settings: PlanSettings, diameter_mm: float | None = None) -> PlanSettings:
    """The raster baseline that layered plans are measured against: serpentine lines at the smallest stroke
    (or ``diameter_mm``), painted for the best picture it can give (lsq: no price on paint time), at the
    default iterations (the same reference whatever ``lsq_iterations`` the layered plans get)."""
    d = settings.strokes_mm[-1] if diameter_mm is None else diameter_mm
    return replace(settings, strategy="raster", strokes_mm=(d,), time_weight=0.0,
                   lsq_iterations=PlanSettings.lsq_iterations)


@dataclass(frozen=True)
class Layer:
    """One stroke size: its paths (mm, canvas frame) in painting order and the dwell (s) at every point.

    Flow mode: ``flow`` is the rate fraction at every point (0: the spray is off there, the gun passes at
    the path's speed; else within the regulator's range), ``speed`` the point's speed (its stretch's
    level), ``dwell_s`` the time at the point (the half-segments beside it, each at the slower of its two
    ends' speeds), and the point deposits ``dwell_s * flow`` at the full-flow rate. Speed
    mode: ``flow`` is None (full flow wherever the spray is on)."""

    stroke: Stroke
    paths: Toolpath
    dwell_s: np.ndarray
    passes: int
    spacing_mm: float
    threshold: float                 # least ITI this layer paints (intensity)
    solver_records: tuple[SolveRecord | LsqRecord, ...] = ()
    flow: np.ndarray | None = None
    speed: np.ndarray | None = None   # flow mode: each point's speed (mm/s); a segment runs at its slower end's
    segment_s: np.ndarray | None = None  # speed mode timed by segments: at every point the time (s) of the
                                         # segment from it to the next point of its path (0 at a path's end);
                                         # the segment runs at its length over that time, and ``dwell_s`` is
                                         # half of each sprayed segment beside the point

    @property
    def deposit_dwell_s(self) -> np.ndarray:
        """The dwell at the full-flow rate that lays each point's paint (``dwell_s`` x ``flow``)."""
        return self.dwell_s if self.flow is None else self.dwell_s * self.flow

    @property
    def on(self) -> np.ndarray:
        """Where the spray is on."""
        return self.dwell_s > 0 if self.flow is None else self.flow > 0

    @property
    def paint_time_s(self) -> float:
        """The time the spray is on (s)."""
        return float(self.dwell_s.sum() if self.flow is None else self.dwell_s[self.flow > 0].sum())

    @property
    def pass_time_s(self) -> float:
        """The time along the paths, spray on or off between their points (s)."""
        return float(self.dwell_s.sum())

    @property
    def path_length_mm(self) -> float:
        return float(self.paths.step_lengths().sum())

    def speed_mm_s(self) -> np.ndarray:
        """Speed at every point, ``ds / dwell`` (mm/s; flow mode: its stretch's); a point with no length is a
        stationary dwell (0)."""
        if self.speed is not None:
            return np.asarray(self.speed, np.float64)
        ds = self.paths.step_lengths()   # (timed by segments: the mean of the two segments' paces)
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
    flow_law: FlowLaw | None = None   # flow mode: the regulator the flows were planned for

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
    return DepositOperator(mm_to_px(layer.paths.xy, px_per_mm), kernel, shape).apply(layer.deposit_dwell_s)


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


def _to_mm(parts: list[Toolpath], ppm: float) -> Toolpath:
    """Pixel coordinates -> canvas mm (pixel centre i sits at (i + 0.5) / px_per_mm)."""
    return _concat(parts).scaled(1.0 / ppm, 0.5 / ppm)


def _frozen(dwells: list[np.ndarray]) -> np.ndarray:
    dwell = np.concatenate(dwells) if dwells else np.zeros(0)
    dwell.setflags(write=False)
    return dwell


def _plan_paper_layer(target: Target, canvas: np.ndarray, stroke: Stroke, s: PlanSettings, raster: bool,
                      report: Callable[[str, float], None]) -> tuple[Layer, np.ndarray]:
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
    for p in range(passes):
        iti = np.maximum(target.intensity - canvas, 0.0)
        if raster:
            mask = region_mask(iti, threshold, None)
            if not mask.any():
                break
            tp = raster_paths(mask, spacing_px, s.step_px)
        else:
            # the paper removes details smaller than the stroke and follows the region with offset rings
            mask = region_mask(iti, threshold, stroke.diameter_mm * ppm)
            if mask.sum() < disk_area_px:
                break
            tp = pocket_paths(mask, spacing_px, s.step_px, start=position)
        if len(tp) == 0:
            break
        op = DepositOperator(tp.xy, kernel, canvas.shape)
        settings = PaperSolverSettings(max_refinements=s.max_refinements, tolerance=s.tolerance)

        def solver_progress(f: float, p: int = p) -> None:
            report(f"pass {p + 1}", (p + f) / passes)

        dwell, record = solve_paper(iti, op, tp.step_lengths(), vmax_px, settings, progress=solver_progress)
        canvas = np.minimum(canvas + op.apply(dwell), 1.0)
        parts.append(tp)
        dwells.append(dwell)
        records.append(record)
        position = tp.xy[-1]
    layer = Layer(stroke, _to_mm(parts, ppm), _frozen(dwells), len(parts), spacing_mm, threshold, tuple(records))
    return layer, canvas


def _flow_layers(target: Target, strokes: list[Stroke], paths: list[Toolpath], spacings: list[float],
                 s: PlanSettings, settings: LsqSettings, progress: Callable[[float], None],
                 valve_s: tuple[float, float], flow: FlowLaw) -> list[Layer]:
    """Flow mode: :func:`solve_flow` on whole lines; each line trimmed to one point beyond its first and
    last sprayed ones."""
    ppm = target.px_per_mm
    times, rates, speeds, record = solve_flow(target.intensity, [tp.xy for tp in paths], [tp.step_lengths() for tp in paths],
                                      [tp.offsets for tp in paths], strokes, ppm, s.vmax_mm_s * ppm, flow.min_rate,
                                      settings, s.flow_levels, s.level_ratio, progress, valve_s,
                                      accel_px_s2=s.accel_mm_s2 * ppm, jerk_px_s3=s.jerk_mm_s3 * ppm,
                                      step_rule=s.level_steps, piece=s.flow_piece,
                                      gap_accel_px_s2=s.gap_accel_mm_s2 * ppm)
    layers = []
    for stroke, tp, tau, q, v, spacing in zip(strokes, paths, times, rates, speeds, spacings):
        keep = np.zeros(len(tp), bool)
        for a, b in zip(tp.offsets[:-1], tp.offsets[1:]):
            on = np.flatnonzero(q[a:b] > 0)
            if len(on):
                # one spray-off point beyond the first and the last sprayed one: those keep both halves of
                # their segments (their time was solved with them)
                keep[max(a, a + on[0] - 1):min(b, a + on[-1] + 2)] = True
        kept, order = tp.keep(keep)
        spacing_mm = spacing * stroke.sigma_mm
        threshold = max(min_fill(stroke.ink_rate, spacing_mm, s.vmax_mm_s) * flow.min_rate, s.tolerance)
        parts = [kept] if len(kept) else []
        fl = q[order] if parts else np.zeros(0)
        fl.setflags(write=False)
        layers.append(Layer(stroke, _to_mm(parts, ppm), _frozen([tau[order]] if parts else []), len(parts),
                            spacing_mm, threshold, (record,), fl, _frozen([v[order] / ppm] if parts else [])))
    return layers


def lsq_paths(target: Target, strokes: list[Stroke], s: PlanSettings, progress: Progress | None = None
              ) -> tuple[list[Toolpath], list[float]]:
    """The lsq solver's lines: per stroke, serpentine lines over the picture's ink (canvas pixels), and their
    spacing in sigmas of the stroke."""
    return lsq_lines(region_mask(target.intensity, s.tolerance, None), strokes, s, target.px_per_mm, progress)


def lsq_lines(mask: np.ndarray, strokes: list[Stroke], s: PlanSettings, ppm: float,
              progress: Progress | None = None) -> tuple[list[Toolpath], list[float]]:
    """:func:`lsq_paths` from the picture's ink ``mask`` (uint8, 1 = paint) on a grid of ``ppm`` px/mm."""
    paths = []
    spacings = [s.large_spacing_sigma] * (len(strokes) - 1) + [s.spacing_sigma]
    for k, (stroke, spacing) in enumerate(zip(strokes, spacings)):
        if progress:
            progress(f"paths {stroke.diameter_mm:g} mm", 0.02 * k / len(strokes))
        paths.append(raster_paths(mask, spacing * stroke.sigma_mm * ppm, s.step_px, bridge=s.modulate == "flow"))
    return paths, spacings


def lsq_settings(s: PlanSettings, warm: Warm | None = None) -> LsqSettings:
    """The lsq solver's settings of a plan's."""
    return LsqSettings(over_weight=s.over_weight, time_weight=s.time_weight,
                       max_iterations=3 * s.lsq_iterations, iterations_per_layer=s.lsq_iterations,
                       warm_fraction=1.0 if warm is None else warm.fraction)


def speed_layers(strokes: list[Stroke], paths: list[Toolpath], spacings: list[float], dwells: list[np.ndarray],
                 ons: list[np.ndarray], records: tuple, s: PlanSettings, ppm: float) -> list[Layer]:
    """Speed mode's layers from the solved dwells (s) and spray masks at every point of ``paths`` (pixels):
    the points switched off split the lines into spray-on paths (mm)."""
    layers = []
    for stroke, tp, dwell, on, spacing in zip(strokes, paths, dwells, ons, spacings):
        kept, order = tp.keep(on)
        spacing_mm = spacing * stroke.sigma_mm
        threshold = max(min_fill(stroke.ink_rate, spacing_mm, s.vmax_mm_s), s.tolerance)
        parts = [kept] if len(kept) else []
        layers.append(Layer(stroke, _to_mm(parts, ppm), _frozen([dwell[order]] if parts else []), len(parts),
                            spacing_mm, threshold, records))
    return layers


def _plan_lsq(target: Target, strokes: list[Stroke], s: PlanSettings, progress: Progress | None,
              valve_s: tuple[float, float] = (0.0, 0.0), flow: FlowLaw | None = None,
              warm: Warm | None = None) -> list[Layer]:
    """All layers at once: lines over the picture's ink for every stroke, dwells by :func:`solve_lsq`;
    ``valve_s``: the gun's shortest spray-on and spray-off (s), which the switched paths respect; ``warm``
    (speed mode): where the free solve starts."""
    ppm = target.px_per_mm
    paths, spacings = lsq_paths(target, strokes, s, progress)

    def solver_progress(f: float) -> None:
        if progress:
            progress(f"solving {len(strokes)} layer(s) together", 0.02 + 0.98 * f)

    settings = lsq_settings(s, warm)
    if s.modulate == "flow" and flow is not None:
        return _flow_layers(target, strokes, paths, spacings, s, settings, solver_progress, valve_s, flow)
    ramp = math.inf if s.speed_accel_mm_s2 is None else s.speed_accel_mm_s2 * ppm
    jerk = math.inf if s.speed_jerk_mm_s3 is None else s.speed_jerk_mm_s3 * ppm
    windows = [s.speed_window_sigma * st.sigma_mm * ppm for st in strokes]
    if s.speed_timing == "segments" and not any(tp.closed.any() for tp in paths):
        segs = [segment_variables(tp.xy, tp.offsets) for tp in paths]
        times, ons, record = solve_lsq(target.intensity, [tp.xy for tp in paths], [sg.length for sg in segs],
                                       strokes, ppm, s.vmax_mm_s * ppm, settings, progress=solver_progress,
                                       path_offsets=[sg.offsets for sg in segs], valve_s=valve_s,
                                       warm=None if warm is None else warm.dwell,
                                       columns=[sg.columns for sg in segs], ramp_accel_px_s2=ramp,
                                       ramp_jerk_px_s3=jerk, ramp_window_px=windows)
        return segment_layers(strokes, paths, spacings, segs, times, ons, (record,), s, ppm)
    dwells, ons, record = solve_lsq(target.intensity, [tp.xy for tp in paths], [tp.step_lengths() for tp in paths],
                                    strokes, ppm, s.vmax_mm_s * ppm, settings, progress=solver_progress,
                                    path_offsets=[tp.offsets for tp in paths], valve_s=valve_s,
                                    warm=None if warm is None else warm.dwell, ramp_accel_px_s2=ramp,
                                    ramp_jerk_px_s3=jerk, ramp_window_px=windows)
    return speed_layers(strokes, paths, spacings, dwells, ons, (record,), s, ppm)


def segment_layers(strokes: list[Stroke], paths: list[Toolpath], spacings: list[float], segs: list[Segments],
                   times: list[np.ndarray], ons: list[np.ndarray], records: tuple, s: PlanSettings, ppm: float
                   ) -> list[Layer]:
    """Speed mode's layers from solved segment times (s) and spray masks (:func:`paintcam.plan.lsq.
    segment_variables`): the sprayed segments' points, split into paths where a segment is off, each point's
    dwell half of every sprayed segment beside it (a burst's its own), each point's ``segment_s`` the time
    of the sprayed segment that starts at it (mm)."""
    layers = []
    for stroke, tp, sg, tau, on, spacing in zip(strokes, paths, segs, times, ons, spacings):
        n = len(tp)
        t_on = np.where(on, np.asarray(tau, np.float64), 0.0)
        dwell = sg.columns @ t_on
        after = np.zeros(n, bool)
        after[sg.start[~sg.burst]] = on[~sg.burst]
        seg_t = np.zeros(n)
        seg_t[sg.start[~sg.burst]] = t_on[~sg.burst]
        before = np.concatenate([[False], after[:-1]])
        bursting = np.zeros(n, bool)
        bursting[sg.start[sg.burst]] = on[sg.burst] & (t_on[sg.burst] > 0)
        kept = after | before | bursting
        idx = np.flatnonzero(kept)
        spacing_mm = spacing * stroke.sigma_mm
        threshold = max(min_fill(stroke.ink_rate, spacing_mm, s.vmax_mm_s), s.tolerance)
        first = ~before[idx]                      # a kept point not reached by a sprayed segment starts a path
        offsets = np.concatenate([np.flatnonzero(first), [len(idx)]]).astype(np.int64)
        kept_tp = Toolpath(tp.xy[idx], offsets, np.zeros(len(offsets) - 1, bool))
        parts = [kept_tp] if len(idx) else []
        layers.append(Layer(stroke, _to_mm(parts, ppm), _frozen([dwell[idx]] if parts else []), len(parts),
                            spacing_mm, threshold, records, segment_s=_frozen([seg_t[idx]] if parts else [])))
    return layers


@dataclass(frozen=True)
class Warm:
    """A warm start for the lsq solver (speed mode): the free solve's dwells of a plan of the same picture
    and strokes with other weights (:func:`free_dwell`), and the fraction of the free iterations to run
    from there."""

    dwell: np.ndarray
    fraction: float = 1.0


def free_dwell(p: Plan) -> np.ndarray | None:
    """The lsq free solve's dwell at every path point of ``p`` (before switching), or None (not lsq, or
    flow mode): the :class:`Warm` start of a plan on the same paths."""
    for layer in p.layers:
        for record in layer.solver_records:
            if isinstance(record, LsqRecord) and record.free_dwell is not None and layer.flow is None:
                return record.free_dwell
    return None


def plan(target: Target, profile: SprayProfile, settings: PlanSettings = PlanSettings(),
         progress: Progress | None = None, warm: Warm | None = None) -> Plan:
    """Plan ``target`` with ``profile``: layered (largest stroke first) or the raster baseline. ``warm``:
    the lsq solver's start (a plan of the same strokes with other weights; :func:`free_dwell`)."""
    validate_settings(settings)
    strokes = [profile.stroke_for_diameter(d) for d in settings.strokes_mm]
    raster = settings.strategy == "raster"
    if raster:
        strokes = strokes[-1:]
    h, w = target.intensity.shape
    if settings.solver == "lsq":
        if settings.modulate == "flow" and profile.flow is None:
            raise InputError(f"--modulate flow: spray profile '{profile.name}' has no [flow] table (its regulator's "
                             "law); calibrate one with flow bursts (docs/calibration.md) or use --modulate speed")
        layers = _plan_lsq(target, strokes, settings, progress, (profile.min_on_s, profile.min_off_s), profile.flow,
                           warm)
    else:
        canvas = np.zeros(target.intensity.shape, dtype=np.float32)
        layers = []
        for k, stroke in enumerate(strokes):
            label = f"layer {k + 1}/{len(strokes)} ({stroke.diameter_mm:g} mm)"

            def report(what: str, fraction: float, k: int = k, label: str = label) -> None:
                if progress:
                    progress(f"{label} {what}", (k + fraction) / len(strokes))

            layer, canvas = _plan_paper_layer(target, canvas, stroke, settings, raster, report)
            layers.append(layer)
    if progress:
        progress("done", 1.0)
    flowing = any(layer.flow is not None for layer in layers)
    return Plan(w, h, target.px_per_mm, tuple(layers), settings, profile.name, profile.flow if flowing else None)
