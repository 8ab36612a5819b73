"""The plan file, ``plan.npz``: what later stages (motion, post-processors, verify) read back.

A NumPy ``.npz`` archive (``numpy.load``) with these entries; lengths in mm, times in s, canvas frame
(origin bottom-left, +X right, +Y up):

``format``            str, ``"paintcam-plan/1"``
``meta``              str, JSON: ``canvas {width_px, height_px, px_per_mm}``, ``spray``, ``settings``,
                      ``layers[] {sigma_mm, peak_rate_per_s, truncation_sigma, standoff_mm, passes,
                      spacing_mm, threshold}``
``layerK_xy_mm``      float64 (n, 2): path points of layer K (1-based), in painting order
``layerK_dwell_s``    float64 (n,): dwell at each point; the speed there is ``ds / dwell``
``layerK_offsets``    int64 (paths + 1,): path p is points ``offsets[p]`` to ``offsets[p+1] - 1``
``layerK_closed``     bool (paths,): path p is a ring, sprayed back from its last point to its first
``layerK_flow``       float64 (n,), flow mode only (``--modulate flow``): the rate fraction at each point, 0
                      where the spray is off; the point deposits ``dwell x flow`` at the full-flow rate
``layerK_speed_mm_s`` float64 (n,), flow mode only: each point's speed (a segment runs at its slower end's)

Between paths the spray is off (travel). ``ds`` of a point is half the distance to each neighbour on its
path (:meth:`paintcam.plan.paths.Toolpath.step_lengths`).
"""

from __future__ import annotations

import json
from dataclasses import asdict
from pathlib import Path

import numpy as np

from ..base import InputError, write_npz
from ..plan import FlowLaw, Layer, Plan, PlanSettings, Stroke, Toolpath

__all__ = ["FORMAT", "read_plan", "write_plan"]

FORMAT = "paintcam-plan/1"


def write_plan(path: str | Path, plan: Plan) -> Path:
    meta = {
        "canvas": {"width_px": plan.width_px, "height_px": plan.height_px, "px_per_mm": plan.px_per_mm},
        "spray": plan.spray_name,
        **({"flow_law": asdict(plan.flow_law)} if plan.flow_law is not None else {}),
        "settings": asdict(plan.settings),
        "layers": [
            {**asdict(layer.stroke), "passes": layer.passes, "spacing_mm": layer.spacing_mm,
             "threshold": layer.threshold}
            for layer in plan.layers
        ],
    }
    arrays: dict[str, np.ndarray] = {"format": np.array(FORMAT), "meta": np.array(json.dumps(meta))}
    for k, layer in enumerate(plan.layers, start=1):
        arrays[f"layer{k}_xy_mm"] = layer.paths.xy
        arrays[f"layer{k}_dwell_s"] = np.asarray(layer.dwell_s, dtype=np.float64)
        arrays[f"layer{k}_offsets"] = layer.paths.offsets
        arrays[f"layer{k}_closed"] = layer.paths.closed
        if layer.flow is not None:
            arrays[f"layer{k}_flow"] = np.asarray(layer.flow, dtype=np.float64)
        if layer.speed is not None:
            arrays[f"layer{k}_speed_mm_s"] = np.asarray(layer.speed, dtype=np.float64)
        if layer.segment_s is not None:
            arrays[f"layer{k}_segment_s"] = np.asarray(layer.segment_s, dtype=np.float64)
    return write_npz(path, arrays)


def read_plan(path: str | Path) -> Plan:
    """Read a plan written by :func:`write_plan`; raises :class:`InputError` if it is not one."""
    try:
        with np.load(path, allow_pickle=False) as z:
            if "format" not in z or str(z["format"]) != FORMAT:
                raise InputError(f"plan '{path}': not a {FORMAT} file")
            meta = json.loads(str(z["meta"]))
            layers = []
            for k, lm in enumerate(meta["layers"], start=1):
                stroke = Stroke(lm["sigma_mm"], lm["peak_rate_per_s"], lm["truncation_sigma"], lm["standoff_mm"])
                paths = Toolpath(z[f"layer{k}_xy_mm"], z[f"layer{k}_offsets"], z[f"layer{k}_closed"])
                flow = z[f"layer{k}_flow"] if f"layer{k}_flow" in z else None
                speed = z[f"layer{k}_speed_mm_s"] if f"layer{k}_speed_mm_s" in z else None
                seg = z[f"layer{k}_segment_s"] if f"layer{k}_segment_s" in z else None
                layers.append(Layer(stroke, paths, z[f"layer{k}_dwell_s"], lm["passes"], lm["spacing_mm"],
                                    lm["threshold"], flow=flow, speed=speed, segment_s=seg))
        settings = dict(meta["settings"])
        settings["strokes_mm"] = tuple(settings["strokes_mm"])
        plan_settings = PlanSettings(**settings)
    except (OSError, ValueError, KeyError, TypeError) as exc:
        raise InputError(f"plan '{path}': cannot be read ({exc}); was it written by another paintcam "
                         "version?") from None
    c = meta["canvas"]
    law = meta.get("flow_law")
    flow_law = FlowLaw(**{k: tuple(v) if isinstance(v, list) else v for k, v in law.items()}) if law else None
    return Plan(c["width_px"], c["height_px"], c["px_per_mm"], tuple(layers), plan_settings, meta["spray"], flow_law)
