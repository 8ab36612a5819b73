"""Stage 1-2, the plan: a picture and a spray profile in, a :class:`Plan` out (tool-paths, dose per point).

**In.** An image file (:func:`load_gray`: PNG, JPEG or TIFF, 8/16-bit, gray, RGB or RGBA on white) made into
a :class:`Target` on the canvas grid (:func:`make_target`: intensity ``T = 1 - gray`` in [0, 1], width in mm,
``px_per_mm`` pixels per mm); a :class:`SprayProfile` (:func:`load_profile`, ``calibration/*.toml``: stroke
sigma, peak rate and truncation against the standoff); :class:`PlanSettings` (stroke diameters in mm,
largest first, speed limit in mm/s, strategy, solver and its weights), or :class:`AutoSettings` to choose the
strokes (:func:`choose_schedule`).

**Out.** A :class:`Plan`: per :class:`Layer` a :class:`Stroke` (diameter, sigma, standoff in mm, peak rate in
intensity per s) and its :class:`Toolpath` s, points in mm with a dwell in s at each. Canvas frame: origin at
the picture's bottom-left corner, +X right, +Y up; arrays are (rows, columns) with row 0 at the bottom.
:func:`simulate` gives the canvas after each layer (linear deposition, the stroke convolved along the
dwell-weighted path); :func:`quality` compares a canvas with the target (RMSE, SSIM, over-paint).
Flow mode (``PlanSettings.modulate = "flow"``, the profile's :class:`FlowLaw`): every layer's points also
carry a speed (constant stretches, a few levels) and a rate fraction (``Layer.flow``: the regulator's
command through its law; 0 where the spray is off), and deposit ``dwell x flow``.

Inside: ``target`` (image -> target), ``spray`` (the stroke model), ``canvas`` (deposition and quality),
``paths`` (ITI -> tool-paths: offset rings, serpentine lines), ``timing`` (the paper's critical-point dwell
solver), ``lsq`` (the full-pixel dwell optimiser), ``planner`` (the layers), ``schedule`` (choosing the
strokes and searching the solver's weights), ``stations`` (a wall wider than the reach, in overlapping
strips), ``tiles`` (a large canvas planned by tiles on a Dask cluster: :func:`plan_tiled`). This stage imports only :mod:`paintcam.base`.
"""

from __future__ import annotations

from .canvas import TOLERANCE, Quality, convolve, deposit, gather, mm_to_px, quality, splat
from .lsq import LsqSettings
from .paths import Toolpath
from .planner import (FLOW_PRESETS, MODULATIONS, OVER_WEIGHTS, SOLVERS, SPEED_TIMINGS, STRATEGIES, Layer, Plan, PlanSettings, Warm, flow_preset,
                      free_dwell, plan,
                      reference_raster, simulate, validate_settings)
from .schedule import AutoSettings, Candidate, Choice, choose_schedule, validate_auto
from .spray import FlowLaw, SprayProfile, Stroke, corrected_profile_text, known_profiles, load_profile, profile_path, stroke_kernel
from .stations import Station, plan_stations, split_plan, split_stations, station_grid, stitch
from .target import Target, check_memory, estimate_memory_bytes, load_gray, make_target, missing, target_shape
from .tiles import PictureTarget, TileGrid, TiledRecord, plan_tiled, tile_canvas, tile_region, validate_tiles
from .timing import DepositOperator, PaperSolverSettings

__all__ = [
    "FLOW_PRESETS", "MODULATIONS", "OVER_WEIGHTS", "FlowLaw", "SOLVERS", "SPEED_TIMINGS", "STRATEGIES", "TOLERANCE", "AutoSettings", "Candidate", "Choice", "DepositOperator", "Layer",
    "LsqSettings", "PaperSolverSettings", "Plan", "PlanSettings", "Quality", "SprayProfile", "Station", "Stroke",
    "Target", "Toolpath", "check_memory", "choose_schedule", "convolve", "deposit", "estimate_memory_bytes",
    "corrected_profile_text", "flow_preset", "gather", "known_profiles", "profile_path", "load_gray", "load_profile", "make_target", "missing", "mm_to_px", "plan", "plan_stations",
    "quality", "reference_raster", "simulate", "splat", "split_plan", "split_stations", "station_grid", "stitch", "stroke_kernel",
    "validate_auto", "validate_settings", "Warm", "free_dwell", "TileGrid", "TiledRecord", "plan_tiled",
    "tile_canvas", "validate_tiles", "PictureTarget", "tile_region", "target_shape",
]
