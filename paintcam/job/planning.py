"""``paintcam plan`` as a function: an image in, one job folder out (or, with stations, a wall of them).

It reads its inputs, runs the pure stages (target, plan, motion, cell checks) and writes the job folder
(:mod:`paintcam.job.folder`; a wall in stations: :mod:`paintcam.job.wall`). Nothing is written until every
stage has succeeded, and every file is written atomically, so a failed command leaves no partial output.
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any

from ..base import read_image
from ..plan import (
    AutoSettings,
    PlanSettings,
    choose_schedule,
    load_gray,
    load_profile,
    make_target,
    plan,
    reference_raster,
    validate_auto,
    validate_settings,
)
from .folder import (
    MotionOptions,
    Progress,
    _baseline,
    _cell_painting,
    _check_output_dir,
    _load_cell,
    finish_job,
    write_job,
)
from .wall import StationOptions, plan_wall, validate_stations

__all__ = ["plan_job"]


def plan_job(image: str | Path, out_dir: str | Path, settings: PlanSettings | None = None,
             spray: str = "paper-2015", width_mm: float | None = None, px_per_mm: float = 1.0,
             compare_raster: bool = False, progress: Progress | None = None,
             auto: AutoSettings | None = None, cell: str | Path | None = None,
             motion: MotionOptions | None = None, stations: StationOptions | None = None) -> dict[str, Any]:
    """``paintcam plan``: image -> plan, simulated canvas, pictures and report in ``out_dir``.

    ``width_mm``: canvas width (default: one mm per image pixel); ``px_per_mm``: canvas grid density.
    ``auto``: choose the strokes (``settings.strokes_mm`` is ignored); the raster baseline comes with it.
    ``cell``: a robot cell TOML (default: :func:`paintcam.motion.default_gantry`); ``motion``: valve delay and
    loop options of the motion stage (None: the defaults; ``MotionOptions(enabled=False)`` skips it).
    ``stations``: split the wall into overlapping stations, each a job of its own under
    ``out_dir/stations/NN/`` (:func:`paintcam.job.wall.plan_wall`); None: one piece.
    Returns the report (also written as ``report.json``).
    """
    started = time.perf_counter()
    out = Path(out_dir)
    settings = settings or PlanSettings()
    validate_settings(settings)
    motion = motion or MotionOptions()
    the_cell = _load_cell(cell, motion)
    settings, motion, cell_notes = _cell_painting(the_cell, settings, motion)
    profile = load_profile(spray)
    if auto is not None:
        validate_auto(auto, profile)
    else:
        for d in settings.strokes_mm:
            profile.stroke_for_diameter(d)
    if stations is not None:
        validate_stations(stations, settings, auto)
    _check_output_dir(out)
    picture = read_image(image)  # checked: size before decoding, finite pixels, EXIF orientation
    gray = load_gray(picture)
    target = make_target(gray, float(gray.shape[1]) if width_mm is None else width_mm, px_per_mm)
    if stations is not None:
        return plan_wall(out, target, profile, settings, stations, the_cell, motion, compare_raster,
                         {"image": str(image), "image_orientation": picture.orientation_report()}, progress, started)
    share = 0.6 if compare_raster and settings.strategy != "raster" else 0.85

    def part(lo: float, hi: float, prefix: str = "") -> Progress | None:
        if progress is None:
            return None
        return lambda what, f: progress(f"{prefix}{what}", lo + (hi - lo) * f)

    extra: dict[str, Any] = {"image": str(image), "image_orientation": picture.orientation_report()}
    messages = list(cell_notes)
    if auto is not None:
        choice = choose_schedule(target, profile, settings, auto, progress=part(0.0, 0.85, "auto: "))
        result = choice.plan
        extra["schedule"] = choice.as_dict()
        extra["raster_baseline"] = _baseline(result, choice.raster_plan, target.intensity)
        if not choice.met:
            bounds = f"RMSE {choice.quality:g} x the raster's ({choice.quality * choice.raster.rmse:.4f})"
            if choice.overpaint_bound is not None:
                bounds += (f" and over-paint {choice.overpaint:g} x the raster's "
                           f"({100 * choice.overpaint_bound:.2f} %)")
            if choice.ssim_floor is not None:
                bounds += f" and SSIM at least {choice.ssim_floor:.4f} (the raster's - {choice.ssim_drop:g})"
            messages.append(
                f"no plan reached {bounds}; kept the closest, {choice.chosen.label} (mm @ time weight; RMSE "
                f"{choice.chosen.rmse:.4f}, SSIM {choice.chosen.ssim:.4f}, over-paint "
                f"{100 * choice.chosen.overpaint_fraction:.2f} %); raise --quality, --max-overpaint or "
                f"--max-ssim-drop, or widen --stroke-range-mm")
    else:
        result = plan(target, profile, settings, progress=part(0.0, share))
        if compare_raster and settings.strategy != "raster":
            raster = plan(target, profile, reference_raster(settings),
                          progress=part(share, 0.85, "raster baseline: "))
            extra["raster_baseline"] = _baseline(result, raster, target.intensity)
    if progress:
        progress("writing the job folder", 0.88)
    job = finish_job(result, target, the_cell, motion, extra, messages, part(0.88, 0.97, "motion: "),
                     started=started)
    report = write_job(out, job)
    if progress:
        progress("done", 1.0)
    return report
