"""Commands as functions: each reads its inputs, runs the pure stages, and writes one job folder.

Nothing is written until every stage has succeeded, and every file is written atomically, so a failed
command leaves no partial output.
"""

from __future__ import annotations

import resource
import time
from collections.abc import Callable
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np

from .errors import InputError
from .jobio import write_figure, write_json, write_png
from .planio import write_plan
from .planner import Plan, PlanSettings, plan, simulate, validate_settings
from .report import plan_report
from .spray import load_profile
from .target import load_gray, make_target

__all__ = ["plan_job"]

Progress = Callable[[str, float], None]


def _check_output_dir(out_dir: Path) -> None:
    if out_dir.exists() and not out_dir.is_dir():
        raise InputError(f"output '{out_dir}': exists and is not a folder")
    parent = out_dir.resolve().parent
    while not parent.exists():
        parent = parent.parent
    if not parent.is_dir():
        raise InputError(f"output '{out_dir}': its parent is not a folder")


def _peak_rss_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def plan_job(image: str | Path, out_dir: str | Path, settings: PlanSettings | None = None,
             spray: str = "paper-2015", width_mm: float | None = None, px_per_mm: float = 1.0,
             compare_raster: bool = False, progress: Progress | None = None) -> dict[str, Any]:
    """``paintcam plan``: image -> plan, simulated canvas, pictures and report in ``out_dir``.

    ``width_mm``: canvas width (default: one mm per image pixel); ``px_per_mm``: canvas grid density.
    Returns the report (also written as ``report.json``).
    """
    started = time.perf_counter()
    out = Path(out_dir)
    settings = settings or PlanSettings()
    validate_settings(settings)
    profile = load_profile(spray)
    for d in settings.strokes_mm:
        profile.stroke_for_diameter(d)
    _check_output_dir(out)
    gray = load_gray(image)
    target = make_target(gray, float(gray.shape[1]) if width_mm is None else width_mm, px_per_mm)
    share = 0.6 if compare_raster and settings.strategy != "raster" else 0.85

    def part(lo: float, hi: float, prefix: str = "") -> Progress | None:
        if progress is None:
            return None
        return lambda what, f: progress(f"{prefix}{what}", lo + (hi - lo) * f)

    result = plan(target, profile, settings, progress=part(0.0, share))
    canvases = simulate(result)
    final = canvases[-1] if canvases else np.zeros_like(target.intensity)
    extra: dict[str, Any] = {"image": str(image)}
    if compare_raster and settings.strategy != "raster":
        raster = plan(target, profile, replace(settings, strategy="raster"),
                      progress=part(share, 0.85, "raster baseline: "))
        raster_canvas = simulate(raster)[-1]
        from .canvas import quality

        rq = quality(raster_canvas, target.intensity).as_dict()
        extra["raster_baseline"] = {
            "paint_time_s": raster.paint_time_s,
            "path_length_mm": sum(layer.path_length_mm for layer in raster.layers),
            "quality": rq,
            "paint_time_ratio": result.paint_time_s / raster.paint_time_s if raster.paint_time_s else None,
        }
    if progress:
        progress("writing the job folder", 0.88)
    report = plan_report(result, target.intensity, final, 0.0, **extra)
    files = _write_plan_folder(out, result, target.intensity, canvases)
    if progress:
        progress("done", 1.0)
    report["files"] = sorted(files)
    report["compute_s"] = time.perf_counter() - started
    report["peak_rss_mb"] = _peak_rss_mb()
    write_json(out / "report.json", report)
    return report


def _write_plan_folder(out: Path, result: Plan, target: np.ndarray, canvases: list[np.ndarray]) -> list[str]:
    from . import plots

    files = []

    def keep(path: Path) -> None:
        files.append(path.name)

    keep(write_png(out / "target.png", plots.to_gray16(target)))
    final = canvases[-1] if canvases else np.zeros_like(target)
    keep(write_png(out / "preview.png", plots.to_gray8(final)))
    canvas = np.zeros_like(target)
    for k, layer in enumerate(result.layers):
        keep(write_png(out / f"canvas_layer{k + 1}.png", plots.to_gray8(canvases[k])))
        iti = np.maximum(target - canvas, 0.0)
        keep(write_figure(out / f"paths_layer{k + 1}.png", plots.paths_figure(result, k, iti)))
        canvas = canvases[k]
    if result.layers:
        keep(write_figure(out / "layers.png", plots.layers_figure(result, target, canvases)))
        keep(write_figure(out / "speed_profile.png", plots.speed_figure(result)))
    keep(write_plan(out / "plan.npz", result))
    files.append("report.json")
    return files
