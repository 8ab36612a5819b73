"""``paintcam plan`` as a function: an image in, one job folder out (or, with stations, a wall of them).

It reads its inputs, runs the pure stages (target, plan, motion, cell checks) and writes the job folder
(:mod:`paintcam.job.folder`; a wall in stations: :mod:`paintcam.job.wall`). Nothing is written until every
stage has succeeded, and every file is written atomically, so a failed command leaves no partial output.
"""

from __future__ import annotations

import dataclasses
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from ..base import InputError, read_image
from ..plan import (
    TOLERANCE,
    AutoSettings,
    PictureTarget,
    SprayProfile,
    Target,
    PlanSettings,
    choose_schedule,
    load_gray,
    load_profile,
    make_target,
    missing,
    plan,
    quality,
    reference_raster,
    validate_auto,
    target_shape,
    validate_settings,
)
from .folder import (
    FinishedJob,
    MotionOptions,
    Progress,
    _baseline,
    _cell_painting,
    _check_output_dir,
    _load_cell,
    finish_job,
    picture_tile_files,
    write_job,
)
from .programs import MODELLED_RMSE
from .wall import StationOptions, plan_grid_wall, plan_tiled_wall, plan_wall, station_seams, validate_stations

__all__ = ["StartCanvas", "TileOptions", "plan_job", "plan_target_job"]


@dataclass(frozen=True)
class TileOptions:
    """``--tile-px``: plan by tiles this many pixels square on a Dask cluster (:mod:`paintcam.plan.tiles`):
    the one at ``scheduler`` (an address such as tcp://host:8786), or a local cluster of ``workers`` processes
    (None: one per core); at most ``sweeps`` sweeps, fewer once the objective changes by less than ``tol``."""

    tile_px: int
    scheduler: str | None = None
    workers: int | None = None
    sweeps: int = 3
    tol: float = 1e-3
    picture_tiles: bool = False   # also the target and the canvas at full size, in pieces (JOB/pictures/)


@dataclass(frozen=True)
class StartCanvas:
    """A measured wall to plan on: the intensity already there (float32, canvas frame, row 0 at the bottom,
    on the job's grid), the first layer to plan (1-based, of the job's strokes), and where it came from."""

    intensity: np.ndarray
    from_layer: int = 1
    source: str = ""
    measurement: dict[str, Any] | None = None   # how it was measured (registration, photometry, the gun)


def _residual(target: Target, start: StartCanvas, settings: PlanSettings,
              auto: AutoSettings | None) -> tuple[Target, PlanSettings]:
    """The target of a plan on ``start``: what is still missing, and the strokes from ``from_layer`` on."""
    where = f"--start-canvas {start.source}".strip()
    if auto is not None:
        raise InputError(f"{where}: give the strokes (--strokes-mm), not a search, for a plan on a measured canvas")
    if start.intensity.shape != target.intensity.shape:
        h, w = target.intensity.shape
        sh, sw = start.intensity.shape[:2]
        raise InputError(f"{where}: the measured canvas is {sw}x{sh} px, the picture's canvas {w}x{h} px; measure "
                         "with the same --width-mm and --px-per-mm")
    n = len(settings.strokes_mm)
    if not 1 <= start.from_layer <= n:
        raise InputError(f"--from-layer {start.from_layer}: must be 1-{n} (the strokes {settings.strokes_mm})")
    measured = np.asarray(start.intensity, np.float32)
    unknown = ~np.isfinite(measured)
    if unknown.mean() > 0.001:
        raise InputError(f"{where}: {100 * unknown.mean():.1f} % of the canvas was not in the photo; photograph "
                         "the whole picture")
    strokes = settings.strokes_mm[start.from_layer - 1:]
    return missing(target, np.where(unknown, 0.0, measured)), dataclasses.replace(settings, strokes_mm=strokes)


def _with_closed_loop(job: FinishedJob, original: Target, start: StartCanvas) -> FinishedJob:
    """``job`` with the report's ``closed_loop``: the measured wall and the predicted one (measured plus the
    plan, clamped at saturation) against the whole target."""
    measured = np.clip(np.nan_to_num(start.intensity, nan=0.0), 0.0, 1.0).astype(np.float32)
    added = job.canvases[-1] if job.canvases else np.zeros_like(measured)
    predicted = np.minimum(measured + added, 1.0)
    at_target = measured >= original.intensity + TOLERANCE
    report = dict(job.report)
    report["closed_loop"] = {
        "start_canvas": start.source, "from_layer": start.from_layer, "measurement": start.measurement,
        "measured": quality(measured, original.intensity).as_dict(),
        "predicted": quality(predicted, original.intensity).as_dict(),
        "added_where_already_at_target": {
            "pixels": int(at_target.sum()),
            "mean": float(added[at_target].mean()) if at_target.any() else 0.0,
            "max": float(added[at_target].max()) if at_target.any() else 0.0},
        "note": "target.png and the report's quality are the missing part the plan paints; 'predicted' is the "
                "measured wall plus the plan's simulated paint, against the whole target",
    }
    return dataclasses.replace(job, report=report, closed_loop=(original.intensity, measured, predicted))


def plan_job(image: str | Path, out_dir: str | Path, settings: PlanSettings | None = None,
             spray: str = "paper-2015", width_mm: float | None = None, px_per_mm: float = 1.0,
             compare_raster: bool = False, progress: Progress | None = None,
             auto: AutoSettings | None = None, cell: str | Path | None = None,
             motion: MotionOptions | None = None, stations: StationOptions | None = None,
             start: StartCanvas | None = None, tiles: TileOptions | None = None, client: Any = None
             ) -> dict[str, Any]:
    """``paintcam plan``: image -> plan, simulated canvas, pictures and report in ``out_dir``.

    ``width_mm``: canvas width (default: one mm per image pixel); ``px_per_mm``: canvas grid density.
    ``auto``: choose the strokes (``settings.strokes_mm`` is ignored); the raster baseline comes with it.
    ``cell``: a robot cell TOML (default: :func:`paintcam.motion.default_gantry`); ``motion``: valve delay and
    loop options of the motion stage (None: the defaults; ``MotionOptions(enabled=False)`` skips it).
    ``stations``: split the wall into overlapping stations, each a job of its own under
    ``out_dir/stations/NN/`` (:func:`paintcam.job.wall.plan_wall`); None: one piece.
    ``start``: plan what a measured canvas still misses (:class:`StartCanvas`, :func:`plan_target_job`).
    ``tiles``: plan by tiles on a Dask cluster (:class:`TileOptions`); ``client``: on this
    ``dask.distributed`` client (None: the cluster ``tiles`` names, opened and closed here).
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
    if tiles is not None:
        _validate_tiles(tiles, settings, auto, stations, start, compare_raster)
    _check_output_dir(out)
    picture = read_image(image)  # checked: size before decoding, finite pixels, EXIF orientation
    gray = load_gray(picture)
    source = {"image": str(image), "image_orientation": picture.orientation_report()}
    if stations is not None and start is not None:
        raise InputError("--start-canvas: a wall in stations cannot start from a measured canvas yet; plan "
                         "it in one piece")
    width = float(gray.shape[1]) if width_mm is None else width_mm
    if tiles is not None and stations is not None:
        # a wall by tiles: the workers make the target tile by tile; no canvas is made whole here
        if not stations.grid:
            stations = dataclasses.replace(stations, overlap_mm=0.0, grid=True)
        h, w = target_shape(gray.shape, width, px_per_mm)
        with _cluster(tiles, client) as c:
            return _tiled_wall(out, PictureTarget(gray, h, w, float(px_per_mm)), profile, settings, stations,
                               the_cell, motion, source, tiles, c, progress, started)
    target = make_target(gray, width, px_per_mm)
    if tiles is None:
        if stations is not None and stations.grid:
            return _grid_wall(out, target, profile, settings, stations, the_cell, motion, source, progress, started)
        if stations is not None:
            return plan_wall(out, target, profile, settings, stations, the_cell, motion, compare_raster,
                             source, progress, started)
        return plan_target_job(target, out, profile, settings, the_cell, motion, cell_notes, source,
                               compare_raster, progress, auto, start, started)
    with _cluster(tiles, client) as c:
        return plan_target_job(target, out, profile, settings, the_cell, motion, cell_notes, source,
                               compare_raster, progress, auto, start, started, tiles=(tiles, c))


def _cluster(tiles: TileOptions, client: Any) -> Any:
    """A context giving ``client``, or the cluster ``tiles`` names (opened, and closed at its end)."""
    import contextlib

    from ..base import open_cluster

    return contextlib.nullcontext(client) if client is not None else open_cluster(tiles.scheduler, tiles.workers)


def _grid_wall(out: Path, target: Target, profile: SprayProfile, settings: PlanSettings, stations: StationOptions,
               the_cell: Any, motion: MotionOptions, source: dict[str, Any], progress: Progress | None,
               started: float) -> dict[str, Any]:
    """A wall planned whole, then cut into a grid of stations."""
    plan_progress = None if progress is None else (lambda what, f: progress(f"wall: {what}", 0.7 * f))
    wall_plan = plan(target, profile, settings, progress=plan_progress)
    return plan_grid_wall(out, target, wall_plan, stations, the_cell, motion, dict(source), progress, started)


def _tiled_wall(out: Path, target: PictureTarget, profile: SprayProfile, settings: PlanSettings,
                stations: StationOptions, the_cell: Any, motion: MotionOptions, source: dict[str, Any],
                tiles: TileOptions, client: Any, progress: Progress | None, started: float) -> dict[str, Any]:
    """A wall planned by tiles on ``client``, then cut into a grid of stations, each moved, checked and
    written on the cluster (:func:`paintcam.job.wall.plan_tiled_wall`); the tile files beside ``out`` are
    removed at the end."""
    import shutil

    from ..plan import plan_tiled, station_grid

    extra: dict[str, Any] = dict(source)
    ppm = target.px_per_mm
    rects = station_grid(target.width / ppm, target.height / ppm, stations.width_mm, stations.height_mm)
    reach = max(profile.stroke_for_diameter(d).radius_mm for d in settings.strokes_mm)
    bands, y_bands = station_seams(rects, reach)
    bands_px = (tuple((a * ppm, b * ppm) for a, b in bands), tuple((a * ppm, b * ppm) for a, b in y_bands))
    plan_progress = None if progress is None else (lambda what, f: progress(f"wall: {what}", 0.7 * f))
    work = out.parent / f".{out.name}.tiles"
    try:
        wall_plan, record = plan_tiled(target, profile, settings, tiles.tile_px, client, work, tiles.sweeps,
                                       tiles.tol, plan_progress, bands_px=bands_px)
        extra["tiles"] = record.as_dict()
        return plan_tiled_wall(out, wall_plan, record, stations, the_cell, motion, client, extra, progress, started,
                               tiles.picture_tiles)
    finally:
        shutil.rmtree(work, ignore_errors=True)


def _validate_tiles(tiles: TileOptions, settings: PlanSettings, auto: AutoSettings | None,
                    stations: StationOptions | None, start: StartCanvas | None, compare_raster: bool) -> None:
    from ..plan import validate_tiles

    validate_tiles(tiles.tile_px, settings)
    for given, name in ((auto is not None, "a search (--strokes-mm auto, --quality, --max-overpaint, "
                                           "--max-ssim-drop)"),
                        (start is not None, "--start-canvas"),
                        (compare_raster, "--compare-raster")):
        if given:
            raise InputError(f"--tile-px plans fixed strokes in one job; {name} is not tiled yet: leave one of "
                             "them out")
    if not (isinstance(tiles.sweeps, int) and 1 <= tiles.sweeps <= 20):
        raise InputError(f"--sweeps must be a whole number from 1 to 20, not {tiles.sweeps!r}")
    if not (isinstance(tiles.tol, (int, float)) and 0 <= tiles.tol < 1):
        raise InputError(f"--sweep-tol must be a number from 0 to 1 (a fraction of the objective), not {tiles.tol!r}")


def _plan_tiles(target: Target, profile: SprayProfile, settings: PlanSettings, tiles: TileOptions, out: Path,
                client: Any, progress: Progress | None) -> tuple[Any, dict[str, Any]]:
    """The tiled plan on ``client``, its tile files beside ``out`` (removed once it is planned)."""
    import shutil

    from ..plan import plan_tiled

    work = out.parent / f".{out.name}.tiles"
    try:
        result, record = plan_tiled(target, profile, settings, tiles.tile_px, client, work, tiles.sweeps,
                                    tiles.tol, progress)
    finally:
        shutil.rmtree(work, ignore_errors=True)
    return result, record.as_dict()


def _cell_jerk(cell: Any) -> float:
    lim = cell.limits
    return float(lim.jerk_mm_s3[0] if lim.isotropic else min(lim.jerk_mm_s3[:2]))


def _jerk_replan_wanted(job: FinishedJob, settings: PlanSettings, cell: Any) -> bool:
    """Speed mode planned within the acceleration alone (no ``--ramp-jerk-mm-s3``), and the cell's motion runs
    it more than :data:`MODELLED_RMSE` from it."""
    import math

    return (job.executed is not None and settings.modulate == "speed" and settings.solver == "lsq"
            and settings.strategy != "raster" and settings.speed_jerk_mm_s3 is None
            and settings.speed_accel_mm_s2 is not None and math.isfinite(settings.speed_accel_mm_s2)
            and math.isfinite(_cell_jerk(cell)) and job.report["execution"]["rmse_vs_plan"] > MODELLED_RMSE)


def _jerk_replan(job: FinishedJob, target: Target, profile: SprayProfile, settings: PlanSettings, cell: Any,
                 motion: MotionOptions, extra: dict[str, Any], messages: list[str], part, started: float
                 ) -> FinishedJob:
    """Plan again with the ramps the motion makes, the cell's jerk too (its windows start and end at zero
    acceleration, so a soft arm gains speed far more slowly than its acceleration says), and keep whichever
    executed wall is closer to the picture. Measured (docs/benchmarks.md, "Plans the machine can run"): the
    UR10 on the sample at 600 mm, 0.0111 -> 0.0028 from the plan and RMSE 0.0634 -> 0.0627 against the
    picture; where the acceleration alone already keeps the motion within 0.005 (moon, coins, rocket) the jerk
    costs quality (moon 0.0187 -> 0.0245: its floors over-paint around every dark spot), so it is not the
    default."""
    jerk = _cell_jerk(cell)
    first = job.report["execution"]
    again = plan(target, profile, dataclasses.replace(settings, speed_jerk_mm_s3=jerk),
                 progress=part(0.88, 0.94, f"planning again within the cell's jerk ({jerk:g} mm/s^3): "))
    second = finish_job(again, target, cell, motion, extra, messages, part(0.94, 0.97, "motion: "), started=started)
    then = second.report["execution"]

    def figures(e: dict[str, Any]) -> dict[str, float]:
        return {"rmse_vs_plan": e["rmse_vs_plan"], "rmse_vs_target": e["quality_vs_target"]["rmse"],
                "time_s": e["time_s"]}

    keep_jerk = then["quality_vs_target"]["rmse"] <= first["quality_vs_target"]["rmse"]
    kept = second if keep_jerk else job
    kept.report["jerk_replan"] = {"trigger_rmse_vs_plan": MODELLED_RMSE, "jerk_mm_s3": jerk,
                                  "acceleration_only": figures(first), "with_jerk": figures(then),
                                  "kept": "with_jerk" if keep_jerk else "acceleration_only"}
    kept.report["messages"].append(
        f"the motion ran the plan RMSE {first['rmse_vs_plan']:.4f} from it (over {MODELLED_RMSE:g}): planned again "
        f"with the cell's jerk ({jerk:g} mm/s^3) too, {then['rmse_vs_plan']:.4f} from it; executed RMSE against "
        f"the picture {then['quality_vs_target']['rmse']:.4f} against {first['quality_vs_target']['rmse']:.4f}: "
        f"kept the plan {'with' if keep_jerk else 'without'} the jerk (--ramp-jerk-mm-s3 chooses)")
    return dataclasses.replace(kept, compute_s=second.compute_s)


def plan_target_job(target: Target, out: Path, profile: SprayProfile, settings: PlanSettings, the_cell: Any,
                    motion: MotionOptions, cell_notes: list[str], source: dict[str, Any],
                    compare_raster: bool = False, progress: Progress | None = None, auto: AutoSettings | None = None,
                    start: StartCanvas | None = None, started: float | None = None,
                    files: tuple[tuple[str, bytes], ...] = (), tiles: tuple[TileOptions, Any] | None = None
                    ) -> dict[str, Any]:
    """The part of :func:`plan_job` after the target is made (inputs checked): plan, motion, job folder.
    ``start``: plan on a measured canvas (:class:`StartCanvas`): the solve's target is what is still
    missing, ``max(T - I_start, 0)``, from its ``from_layer`` on; the report's ``closed_loop`` gives the
    predicted wall, start plus plan, against the whole target. ``files``: more files for the job folder
    (name, bytes), written with it, before ``report.json``."""
    started = time.perf_counter() if started is None else started
    original = target
    if start is not None:
        target, settings = _residual(target, start, settings, auto)
    share = 0.6 if compare_raster and settings.strategy != "raster" else 0.85

    def part(lo: float, hi: float, prefix: str = "") -> Progress | None:
        if progress is None:
            return None
        return lambda what, f: progress(f"{prefix}{what}", lo + (hi - lo) * f)

    extra: dict[str, Any] = dict(source)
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
    elif tiles is not None:
        result, extra["tiles"] = _plan_tiles(target, profile, settings, tiles[0], out, tiles[1], part(0.0, share))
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
    if auto is None and tiles is None and _jerk_replan_wanted(job, settings, the_cell):
        job = _jerk_replan(job, target, profile, settings, the_cell, motion, extra, messages, part, started)
    if start is not None:
        job = _with_closed_loop(job, original, start)
    if tiles is not None and tiles[0].picture_tiles:
        names, job.report["picture_tiles"] = picture_tile_files(
            target.intensity.shape, target.px_per_mm, lambda y0, y1, x0, x1: target.intensity[y0:y1, x0:x1],
            lambda y0, y1, x0, x1: job.canvases[-1][y0:y1, x0:x1] if job.canvases else
            np.zeros((y1 - y0, x1 - x0), np.float32))
        files = tuple(files) + tuple(names)
    if files:
        job = dataclasses.replace(job, files=tuple(files))
    report = write_job(out, job)
    if progress:
        progress("done", 1.0)
    return report
