"""The job's ``report.json``: figures in the units of DESIGN.md §4."""

from __future__ import annotations

import math
from dataclasses import asdict, replace
from typing import Any

import numpy as np

from ..plan import Plan, quality

__all__ = ["plan_report"]


def _switches(layer) -> int:
    """Valve switches: every path on at its start and off at its end (speed mode); in flow mode, every run
    of sprayed points along a path (the gaps are crossed with the spray off)."""
    if layer.flow is None:
        return 2 * layer.paths.n_paths
    on = np.asarray(layer.flow) > 0
    runs = 0
    for a, b in zip(layer.paths.offsets[:-1], layer.paths.offsets[1:]):
        seg = on[a:b].astype(np.int8)
        runs += int(np.count_nonzero(np.diff(np.concatenate([[0], seg])) == 1))
    return 2 * runs


def _layer_entry(plan: Plan, k: int) -> dict[str, Any]:
    layer = plan.layers[k]
    speed = layer.speed_mm_s()
    return {
        "diameter_mm": layer.stroke.diameter_mm,
        "sigma_mm": layer.stroke.sigma_mm,
        "standoff_mm": layer.stroke.standoff_mm,
        "peak_rate_per_s": layer.stroke.peak_rate_per_s,
        "truncation_sigma": layer.stroke.truncation_sigma,
        "path_length_mm": layer.path_length_mm,
        "paint_time_s": layer.paint_time_s,
        "paths": layer.paths.n_paths,
        "spray_switches": _switches(layer),
        "points": len(layer.paths),
        "passes": layer.passes,
        "spacing_mm": layer.spacing_mm,
        "threshold": layer.threshold,
        "travel_length_mm": layer.paths.travel_length(),
        "speed_mm_s": {"min": float(speed.min()) if len(speed) else 0.0,
                       "median": float(np.median(speed)) if len(speed) else 0.0,
                       "max": float(speed.max()) if len(speed) else 0.0},
        # the solver's record but its arrays (the lsq warm start, ``free_dwell``: one number per point)
        "solver": [asdict(replace(r, free_dwell=None)) if getattr(r, "free_dwell", None) is not None else asdict(r)
                   for r in layer.solver_records],
    }


MAX_PICTURE_PX = 4000   # a canvas picture (target.png, preview.png, canvas_layerN.png) longer than this is
                        # written reduced to it (area-averaged): a 20 m facade at 0.5 px/mm is 10,000 px wide


def picture_scale(shape: tuple[int, int]) -> float:
    """The factor the job's canvas pictures are written at (1: full size)."""
    return min(1.0, MAX_PICTURE_PX / max(max(shape), 1))


def _speed_timing(plan: Plan) -> dict[str, Any]:
    """Speed mode: how the plan was timed (by segments or by points) and the acceleration its speed changes
    keep within (None: unlimited), from what its layers carry."""
    if plan.settings.modulate != "speed" or plan.settings.solver != "lsq":
        return {}
    segments = any(layer.segment_s is not None for layer in plan.layers)
    accel, jerk = plan.settings.speed_accel_mm_s2, plan.settings.speed_jerk_mm_s3
    ramps = accel is not None and math.isfinite(accel)
    return {"speed_timing": "segments" if segments else "points",
            "ramp_accel_mm_s2": accel if ramps else None,
            "ramp_jerk_mm_s3": jerk if ramps and jerk is not None and math.isfinite(jerk) else None}


def plan_report(plan: Plan, target: np.ndarray, final_canvas: np.ndarray, compute_s: float,
                **extra: Any) -> dict[str, Any]:
    travel_mm = sum(layer.paths.travel_length() for layer in plan.layers)
    report: dict[str, Any] = {
        "canvas": {"width_mm": plan.width_px / plan.px_per_mm, "height_mm": plan.height_px / plan.px_per_mm,
                   "px_per_mm": plan.px_per_mm, "width_px": plan.width_px, "height_px": plan.height_px,
                   "pictures_scale": picture_scale(plan.shape)},
        "strategy": plan.settings.strategy,
        "solver": plan.settings.solver,
        "spray": plan.spray_name,
        "vmax_mm_s": plan.settings.vmax_mm_s,
        **_speed_timing(plan),
        "layers": [_layer_entry(plan, k) for k in range(len(plan.layers))],
        "paint_time_s": plan.paint_time_s,
        "travel_length_mm": travel_mm,
        "travel_time_s_at_vmax": travel_mm / plan.settings.vmax_mm_s,
        "ink": float(target.sum()) / plan.px_per_mm**2,
        "quality": quality(final_canvas, target).as_dict(),
        "compute_s": compute_s,
        "messages": [],
    }
    if plan.settings.modulate == "flow":
        st = plan.settings
        report["flow_speeds"] = {"level_steps": st.level_steps, "accel_mm_s2": st.accel_mm_s2,
                                 "jerk_mm_s3": st.jerk_mm_s3, "piece_diameters": st.flow_piece,
                                 "level_ratio": st.level_ratio, "pass_time_s": sum(la.pass_time_s for la in plan.layers)}
    if plan.is_empty:
        report["messages"].append("nothing to paint: the picture is white (every target intensity below "
                                  "the layers' thresholds); the plan is empty")
    report.update(extra)
    return report
