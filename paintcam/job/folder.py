"""One job folder: everything after planning (:func:`finish_job`, writes nothing), then the folder itself
(:func:`write_job`): plan.npz, the pictures, motion.npz, report.json last.

Nothing is written until every stage has succeeded, and every file is written atomically, so a failed
command leaves no partial output.
"""

from __future__ import annotations

import json

import math
import os
import resource
import time
from collections.abc import Callable
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from ..base import InputError, atomic_write_bytes, write_figure, write_json, write_png
from ..motion import MotionSettings
from ..plan import Plan, PlanSettings, Target, quality, simulate
from .planfile import write_plan
from .report import picture_scale, plan_report

__all__ = ["FinishedJob", "MotionOptions", "finish_job", "picture_tile_files", "write_job"]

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
    # the largest of this process and its workers (--strokes-mm auto plans in worker processes)
    own = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    return max(own, resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss) / 1024.0


@dataclass(frozen=True)
class FinishedJob:
    """A planned job, computed and not yet written (:func:`finish_job`, then :func:`write_job`)."""

    plan: Plan
    target: np.ndarray                 # intensity, canvas frame (the plan's grid)
    canvases: list[np.ndarray]         # the simulated canvas after each layer
    report: dict[str, Any]             # report.json without files, compute_s, plan_compute_s, peak_rss_mb
    executed: _Executed | None         # the motion stage and the cell's checks (None: --no-motion)
    compute_s: float                   # spent on this job so far (s)
    # a plan on a measured wall: (whole target, measured canvas, predicted canvas), drawn as closed_loop.png
    closed_loop: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None
    # more files of the job folder, by name: written (atomically) before report.json, listed in its files
    files: tuple[tuple[str, bytes], ...] = ()


def finish_job(result: Plan, target: Target, cell: Any, motion: MotionOptions,
               extra: dict[str, Any] | None = None, messages: list[str] | tuple[str, ...] = (),
               progress: Progress | None = None, started: float | None = None) -> FinishedJob:
    """Everything after planning, short of writing: the simulated canvases, the report (``extra`` merged in,
    ``messages`` added), and with ``motion.enabled`` and a ``cell`` the motion stage and the cell's checks
    (raising :class:`InputError` if a layer is closer to the wall than the cell allows). ``started``: the
    ``time.perf_counter()`` at which the job's compute began (default: now). Writes nothing."""
    t0 = time.perf_counter() if started is None else started
    canvases = simulate(result)
    final = canvases[-1] if canvases else np.zeros_like(target.intensity)
    report = plan_report(result, target.intensity, final, 0.0, **(extra or {}))
    report["messages"] += list(messages)
    executed = None
    if motion.enabled and cell is not None:
        executed = _execute(result, cell, motion, progress)
        # what the machine paints (modelled: the motion's canvas) against the picture
        executed.figures["quality_vs_target"] = quality(np.minimum(executed.execution.canvas, 1.0),
                                                        target.intensity).as_dict()
        report["execution"], report["cell"] = executed.figures, executed.cell_report
        if executed.cell_report.get("warning"):
            report["messages"].append(executed.cell_report["warning"])
    return FinishedJob(result, target.intensity, canvases, report, executed, time.perf_counter() - t0)


def write_job(out_dir: str | Path, job: FinishedJob) -> dict[str, Any]:
    """Write ``job``'s folder (every file atomically, report.json last); returns the report as written."""
    t0 = time.perf_counter()
    out = Path(out_dir)
    report = dict(job.report)
    files = _write_plan_folder(out, job.plan, job.target, job.canvases)
    if job.executed is not None:
        names, report["timelapse"] = _write_motion_files(out, job.plan, job.executed)
        files += names
    for name, data in job.files:
        atomic_write_bytes(out / name, data)
        files.append(name)
    if job.closed_loop is not None:
        from . import plots

        whole, measured, predicted = job.closed_loop
        write_figure(out / "closed_loop.png", plots.closed_loop_figure(job.plan, whole, measured, job.target, predicted))
        files.append("closed_loop.png")
    sch = report.get("schedule")
    if sch is not None:
        from . import plots

        write_figure(out / "front.png", plots.front_figure(sch["candidates"], sch["raster"], sch["chosen"],
                                                           sch["rmse_bound"], sch["chosen_time_weight"],
                                                           sch.get("chosen_over_weight"), sch.get("overpaint_bound"),
                                                           sch.get("ssim_bound")))
        files.append("front.png")
    report["files"] = sorted(files)
    report["compute_s"] = job.compute_s + (time.perf_counter() - t0)
    # the planning alone, without the motion stage (issue 3's bar is on this)
    report["plan_compute_s"] = report["compute_s"] - (job.executed.figures["compute_s"] if job.executed is not None
                                                      else 0.0)
    report["peak_rss_mb"] = _peak_rss_mb()
    write_report(out, report)
    return report


def write_report(job: Path, report: dict[str, Any]) -> None:
    """``report.html`` from ``report`` and the folder's pictures (listed in ``files``), then ``report.json``,
    last (DESIGN.md §4: what the report lists is already there)."""
    from .html import write_report_html

    files = report.get("files")
    if isinstance(files, list) and "report.html" not in files:
        report["files"] = sorted([*files, "report.html"])
    write_report_html(job, json.loads(json.dumps(report, default=str)))
    write_json(job / "report.json", report)


@dataclass(frozen=True)
class MotionOptions:
    """The motion stage's options from the command line (times in s)."""

    enabled: bool = True
    valve_delay_s: float = 0.0
    loop_iterations: int | None = None   # None: the cell's painting.loop_iterations, else MotionSettings' default
    loop_time_weight: float = MotionSettings.loop_time_weight   # speed mode: the loop's price of a second of spray


@dataclass(frozen=True)
class _Executed:
    execution: Any
    figures: dict[str, Any]
    cell_report: dict[str, Any]
    cell: Any
    reach: tuple | None


def _cell_painting(cell, settings: PlanSettings, motion: MotionOptions) -> tuple[PlanSettings, MotionOptions, list[str]]:
    """The cell's ``[painting]``: plan no faster than its speed, and re-time with its loop iterations unless
    ``--loop-iterations`` was given."""
    from dataclasses import replace

    notes = []
    speed = getattr(cell, "painting_speed_mm_s", None)
    if settings.modulate == "flow":
        # constant speed along stretches, changes within the cell's acceleration: no painting cap needed
        # (without a cell, --no-motion: the default gantry's)
        from ..motion import default_gantry

        lim = (cell if cell is not None else default_gantry()).limits
        from ..plan import FLOW_PRESETS, flow_preset

        a = lim.accel_mm_s2[0] if lim.isotropic else min(lim.accel_mm_s2[:2])
        j = lim.jerk_mm_s3[0] if lim.isotropic else min(lim.jerk_mm_s3[:2])
        settings = replace(settings, **FLOW_PRESETS[flow_preset(a, j)])
        f = settings.flow_accel_fraction
        settings = replace(settings, accel_mm_s2=f * a, jerk_mm_s3=f * j, gap_accel_mm_s2=a)
        v = lim.speed_mm_s[0] if lim.isotropic else min(lim.speed_mm_s[:2])
        if v < settings.vmax_mm_s:   # the gaps inside a line go at the machine's speed, at most
            settings = replace(settings, vmax_mm_s=v)
        speed = None
    elif settings.speed_accel_mm_s2 is None:
        # speed mode: the plan's speed changes along a line within the cell's acceleration (no cell, --no-motion:
        # the default gantry's); its jerk only if the motion then misses the plan (plan_target_job)
        from ..motion import default_gantry

        lim = (cell if cell is not None else default_gantry()).limits
        a = lim.accel_mm_s2[0] if lim.isotropic else min(lim.accel_mm_s2[:2])
        settings = replace(settings, speed_accel_mm_s2=float(a))
    if speed is not None and speed < settings.vmax_mm_s:
        notes.append(f"planned at most {speed:g} mm/s, cell '{cell.name}''s painting speed (painting.speed_mm_s), "
                     f"not {settings.vmax_mm_s:g} mm/s: its dynamics cannot follow faster speed changes")
        settings = replace(settings, vmax_mm_s=speed)
    if motion.loop_iterations is None:
        cell_its = getattr(cell, "loop_iterations", None)
        motion = replace(motion, loop_iterations=MotionSettings.loop_iterations if cell_its is None else cell_its)
    return settings, motion, notes


def _load_cell(cell: str | Path | None, motion: MotionOptions):
    from ..motion import default_gantry, load_cell

    if not (math.isfinite(motion.valve_delay_s) and motion.valve_delay_s >= 0):
        raise InputError(f"--valve-delay-s must be a finite number >= 0, not {motion.valve_delay_s!r}")
    if not (isinstance(motion.loop_time_weight, (int, float)) and 0 <= motion.loop_time_weight <= 1000):
        raise InputError(f"--loop-time-weight must be a number from 0 to 1000 (mm^2 per s), "
                         f"not {motion.loop_time_weight!r}")
    if motion.loop_iterations is not None and motion.loop_iterations < 0:
        raise InputError(f"--loop-iterations must be >= 0, not {motion.loop_iterations}")
    if not motion.enabled:
        return None
    return default_gantry() if cell is None else load_cell(cell)


def _execute(result: Plan, cell, motion: MotionOptions, progress: Progress | None) -> _Executed:
    """Motion (jerk-limited, loop closed) and the cell's pre-flight checks of ``result``."""
    from ..motion import check_motion, check_standoffs, execute, reach_map

    check_standoffs(cell, [layer.stroke.standoff_mm for layer in result.layers if len(layer.paths)])
    iterations = motion.loop_iterations
    if iterations is None:
        iterations = cell.loop_iterations if cell.loop_iterations is not None else MotionSettings.loop_iterations
    ms = MotionSettings(limits=cell.limits, valve_on_delay_s=motion.valve_delay_s,
                        valve_off_delay_s=motion.valve_delay_s, loop_iterations=iterations, flow=result.flow_law,
                        loop_time_weight=motion.loop_time_weight,
                        bounds_mm=cell.travel_mm if cell.kind == "gantry" else cell.envelope_mm)
    t0 = time.perf_counter()
    ex = execute(result, ms, loop=iterations > 0, progress=progress)
    figures = dict(ex.figures)
    cell_report = check_motion(cell, ex.motion)
    reach = None
    painted = [layer for layer in result.layers if len(layer.paths)]
    if cell.kind == "robot" and painted:
        w, h = result.width_px / result.px_per_mm, result.height_px / result.px_per_mm
        # the worst over every layer's standoff (reach changes with it)
        maps = [reach_map(cell, w, h, layer.stroke.standoff_mm, step_mm=max(w, h) / 40.0) for layer in painted]
        worst = np.max(np.stack([m[2] for m in maps]), axis=0)
        reach = (maps[0][0], maps[0][1], worst, [layer.stroke.standoff_mm for layer in painted])
    figures["compute_s"] = time.perf_counter() - t0
    return _Executed(ex, figures, cell_report, cell, reach)


def _write_motion_files(out: Path, result: Plan, ex: _Executed) -> tuple[list[str], dict[str, Any]]:
    """motion.npz, executed.png, reach.png and timelapse.mp4 (with its still); the names and the
    time-lapse's figures."""
    from ..motion import reach_figure
    from . import plots
    from .motionfile import write_motion
    from .timelapse import write_timelapse

    files = [write_motion(out / "motion.npz", ex.execution.motion, {"cell": ex.cell.name}).name,
             write_png(out / "executed.png", plots.to_gray8(ex.execution.canvas)).name]
    if ex.reach is not None:
        xs, ys, grid, z = ex.reach
        files.append(write_figure(out / "reach.png", reach_figure(xs, ys, grid, z, ex.cell.name)).name)
    # 720 px wide, or the canvas's own width up from 240 px for a small one (a quarter of the encoding time)
    width = min(720, max(240, 2 * (result.shape[1] // 2)))
    lapse = write_timelapse(result, ex.execution.motion, out / "timelapse.mp4", width_px=width)
    return files + list(lapse["files"]), {k: v for k, v in lapse.items() if k != "files"}


def _baseline(result: Plan, raster: Plan, target: np.ndarray) -> dict[str, Any]:
    """The raster baseline's figures for the report, and the plan's paint-time ratio to it."""
    from ..plan import quality

    return {
        "paint_time_s": raster.paint_time_s,
        "path_length_mm": sum(layer.path_length_mm for layer in raster.layers),
        "quality": quality(simulate(raster)[-1], target).as_dict(),
        "paint_time_ratio": result.paint_time_s / raster.paint_time_s if raster.paint_time_s else None,
    }


def _paths_pictures(out: Path, result: Plan, target: np.ndarray, canvases: list[np.ndarray]) -> list[str]:
    from . import plots

    names = []
    canvas = np.zeros_like(target)
    for k in range(len(result.layers)):
        iti = np.maximum(target - canvas, 0.0)
        names.append(write_figure(out / f"paths_layer{k + 1}.png", plots.paths_figure(result, k, iti)).name)
        canvas = canvases[k]
    return names


def picture_tile_files(shape: tuple[int, int], px_per_mm: float, target: Callable[..., np.ndarray],
                       canvas: Callable[..., np.ndarray]) -> tuple[list[tuple[str, bytes]], list[dict[str, Any]]]:
    """The target and the canvas at full size in pieces of at most MAX_PICTURE_PX square (``--picture-tiles``):
    ``pictures/target_rR_cC.png`` (16 bit) and ``pictures/preview_rR_cC.png`` (8 bit), R counted from the
    picture's top, as (name, PNG bytes); and the index for report.json (each piece's files and place in mm,
    canvas frame). ``target`` and ``canvas`` give rows ``y0:y1``, columns ``x0:x1`` of each (canvas frame)."""
    import cv2

    from . import plots
    from .report import MAX_PICTURE_PX

    h, w = shape
    step = MAX_PICTURE_PX
    rows = math.ceil(h / step)
    files, index = [], []
    for bi in range(rows):
        for bj in range(math.ceil(w / step)):
            y0, y1, x0, x1 = bi * step, min(h, (bi + 1) * step), bj * step, min(w, (bj + 1) * step)
            r = rows - 1 - bi
            names = (f"pictures/target_r{r}_c{bj}.png", f"pictures/preview_r{r}_c{bj}.png")
            for name, image in zip(names, (plots.to_gray16(target(y0, y1, x0, x1)),
                                           plots.to_gray8(canvas(y0, y1, x0, x1)))):
                ok, buf = cv2.imencode(".png", image)
                if not ok:
                    raise OSError(f"could not encode {name}")
                files.append((name, buf.tobytes()))
            index.append({"target": names[0], "preview": names[1], "x0_mm": x0 / px_per_mm, "x1_mm": x1 / px_per_mm,
                          "y0_mm": y0 / px_per_mm, "y1_mm": y1 / px_per_mm})
    return files, index


def _reduced(a: np.ndarray) -> np.ndarray:
    f = picture_scale(a.shape)
    if f >= 1.0:
        return a
    import cv2

    h, w = a.shape
    return cv2.resize(a.astype(np.float32), (max(1, round(w * f)), max(1, round(h * f))), interpolation=cv2.INTER_AREA)


def _write_plan_folder(out: Path, result: Plan, target: np.ndarray, canvases: list[np.ndarray]) -> list[str]:
    from . import plots

    files = []

    def keep(path: Path) -> None:
        files.append(path.name)

    # the paths pictures are drawn in a second process meanwhile (2 s of the 20 s of an 800 mm plan);
    # fork shares the plan without copying it. Not in a daemon process (a Dask worker's station): it may
    # have no children
    import multiprocessing

    pool = paths_job = None
    if not multiprocessing.current_process().daemon:
        try:
            from ..base import die_with_parent

            # a killed command's drawer must not write on into the folder the next command writes
            pool = ProcessPoolExecutor(1, mp_context=multiprocessing.get_context("fork"),
                                       initializer=die_with_parent, initargs=(os.getpid(),))
            paths_job = pool.submit(_paths_pictures, out, result, target, canvases)
        except (OSError, ValueError):
            paths_job = None
    keep(write_png(out / "target.png", plots.to_gray16(_reduced(target))))
    final = canvases[-1] if canvases else np.zeros_like(target)
    keep(write_png(out / "preview.png", plots.to_gray8(_reduced(final))))
    for k in range(len(result.layers)):
        keep(write_png(out / f"canvas_layer{k + 1}.png", plots.to_gray8(_reduced(canvases[k]))))
    if result.layers:
        keep(write_figure(out / "layers.png", plots.layers_figure(result, target, canvases)))
        keep(write_figure(out / "speed_profile.png", plots.speed_figure(result)))
    try:
        files += paths_job.result() if paths_job is not None else _paths_pictures(out, result, target, canvases)
    finally:
        if pool is not None:
            pool.shutdown()
    keep(write_plan(out / "plan.npz", result))
    files.append("report.json")
    return files
