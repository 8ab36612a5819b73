"""Command line: parses options, shows progress, calls one function per command (see paintcam.job).

Every user mistake ends in one line, ``paintcam: error: ...``, and a non-zero exit (2: bad input,
3: does not fit this machine); never a traceback.
"""

from __future__ import annotations

import json
import math
import os
import sys
from pathlib import Path
from typing import Any

import click

from . import __version__, summaries
from .base import InputError, PaintcamError
from .job import DEFAULT_OVERLAP_MM
from .motion import MotionSettings
from .plan import MODULATIONS, OVER_WEIGHTS, SOLVERS, SPEED_TIMINGS, STRATEGIES, PlanSettings

__all__ = ["cli", "main"]


def _parse_strokes(text: str, option: str = "--strokes-mm") -> tuple[float, ...]:
    try:
        values = tuple(float(v) for v in text.split(",") if v.strip())
    except ValueError:
        raise click.BadParameter(f"expected comma-separated diameters in mm such as 81,27,9, not '{text}'",
                                 param_hint=f"'{option}'") from None
    if not values:
        raise click.BadParameter("give at least one diameter (mm)", param_hint=f"'{option}'")
    return values


class _OutPath(click.Path):
    """A folder to write. An empty value is refused: ``Path("")`` would be the current folder."""

    def convert(self, value, param, ctx):
        if isinstance(value, str) and not value.strip():
            self.fail("the path is empty; give the folder to write", param, ctx)
        return super().convert(value, param, ctx)


_FORCE = click.option("--force", is_flag=True,
                      help="Write into the output folder although it holds files that are not a paintcam job's "
                           "(they are left as they are; paintcam's own files in it are replaced).")


def _is_paintcam_job(folder: Path) -> bool:
    """Empty, or holding the report.json of a paintcam job (its canvas, layers and paint time)."""
    if not any(folder.iterdir()):
        return True
    try:
        report = json.loads((folder / "report.json").read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, ValueError):
        return False
    return (isinstance(report, dict) and isinstance(report.get("canvas"), dict)
            and isinstance(report.get("layers"), list) and "paint_time_s" in report)


def _check_out_dir(out_dir: Path, force: bool = False, contents: bool = True) -> None:
    """Refuse, before any work, an output folder that cannot be written; with ``contents`` (unless ``force``)
    also one that holds anything but a paintcam job."""
    where = f"output '{out_dir}'"
    if out_dir.is_symlink() and not out_dir.exists():
        raise InputError(f"{where}: is a link to nothing")
    if out_dir.exists():
        if not out_dir.is_dir():
            raise InputError(f"{where}: exists and is not a folder")
        if not os.access(out_dir, os.W_OK | os.X_OK):
            raise InputError(f"{where}: the folder is not writable")
        if contents and not force and not _is_paintcam_job(out_dir):
            names = sorted(p.name for p in out_dir.iterdir())
            shown = ", ".join(names[:3]) + (f" and {len(names) - 3} more" if len(names) > 3 else "")
            raise InputError(f"{where}: holds files that are not a paintcam job's ({shown}); give a new or empty "
                             "folder or a previous job's, or add --force to write into it")
        return
    parent = next(p for p in out_dir.absolute().parents if p.exists())
    if not parent.is_dir():
        raise InputError(f"{where}: cannot be created: '{parent}' is not a folder")
    if not os.access(parent, os.W_OK | os.X_OK):
        raise InputError(f"{where}: cannot be created: '{parent}' is not writable")


class _Bar:
    """A rich progress bar on stderr, fed by the core's ``progress(what, fraction)`` callback."""

    def __init__(self, title: str, quiet: bool):
        self.quiet = quiet or not sys.stderr.isatty()
        self.title = title
        self._last = ""

    def __enter__(self):
        if self.quiet:
            return self
        from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn

        self._progress = Progress(TextColumn("{task.description}"), BarColumn(), TextColumn("{task.percentage:>3.0f}%"),
                                  TimeElapsedColumn(), transient=False)
        self._progress.__enter__()
        self._task = self._progress.add_task(self.title, total=1.0)
        return self

    def __call__(self, what: str, fraction: float) -> None:
        if self.quiet:
            return
        self._progress.update(self._task, completed=min(max(fraction, 0.0), 1.0),
                              description=f"{self.title}: {what}")

    def __exit__(self, *exc):
        if not self.quiet:
            self._progress.__exit__(*exc)
        return False


@click.group(context_settings={"help_option_names": ["-h", "--help"], "max_content_width": 100})
@click.version_option(__version__, prog_name="paintcam")
def cli() -> None:
    """paintcam: turn a gray-scale picture into spray-painting robot programs.

    Units everywhere: lengths in mm, times in s, speeds in mm/s. The canvas frame has its origin at the
    picture's bottom-left corner, +X right, +Y up.
    """


_PLAN_OPTIONS = [
    click.option("-o", "--out", "out_dir", required=True, type=_OutPath(path_type=Path),
                  help="Job folder to write: new, empty, or a previous job's (its files are replaced); "
                       "another folder only with --force."),
    click.option("--width-mm", type=float, default=None,
                  help="Canvas width in mm; the height follows the picture's aspect ratio. "
                       "[default: 1 mm per image pixel]"),
    click.option("--px-per-mm", type=float, default=1.0, show_default=True,
                  help="Simulation grid density, pixels per mm. Memory grows with its square."),
    click.option("--spray", default="paper-2015", show_default=True,
                  help="Spray profile: a name under calibration/ or the path of a profile .toml."),
    click.option("--strokes-mm", default="81,27,9", show_default=True,
                  help="Stroke diameters in mm (twice the truncation radius), largest first, comma-separated; "
                       "or 'auto': plan schedules of 3, 5 and 7 diameters across --stroke-range-mm (with lsq, "
                       "each at 1, 1.25 and 1.6 x --time-weight) and keep the "
                       "fastest within --quality (several times the work; draws front.png)."),
    click.option("--stroke-range-mm", default="9,81", show_default=True,
                  help="With --strokes-mm auto: smallest and largest stroke diameter in mm."),
    click.option("--quality", type=float, default=None,
                  help="The largest RMSE allowed, as a multiple of the RMSE of the raster at the smallest "
                       "stroke (1 = as good as the raster; higher = faster). With --strokes-mm auto it bounds "
                       "the choice; on fixed strokes it searches --time-weight and --over-weight for the "
                       "fastest plan within it (about 5-12 plans). [default: 1.1]"),
    click.option("--max-overpaint", type=float, default=None,
                  help="The largest over-paint fraction allowed (pixels more than one gray level above the "
                       "target), as a multiple of the raster's: searches --time-weight and --over-weight per "
                       "schedule for the fastest plan within it and --quality (about 5-12 plans each)."),
    click.option("--max-ssim-drop", type=float, default=None,
                  help="The largest drop of SSIM (structural similarity to the target, 1 = the same structure) "
                       "allowed below the raster's, as an SSIM difference such as 0.03: searches the weights "
                       "like --max-overpaint, within --quality too."),
    click.option("--vmax-mm-s", type=float, default=1000.0, show_default=True,
                  help="Speed limit of the gun along the path, mm/s. Sets the shortest dwell per point."),
    click.option("--strategy", type=click.Choice(STRATEGIES), default="layered", show_default=True,
                  help="layered: strokes of decreasing size, largest first. raster: printer-like "
                       "serpentine lines at the smallest stroke (the paper's comparator)."),
    click.option("--solver", type=click.Choice(SOLVERS), default="lsq", show_default=True,
                  help="Dwell-time solver. lsq: all layers at once, by least squares over every pixel "
                       "(over-paint weighs more than under-paint) plus the price of paint time. paper: the "
                       "2015 paper's critical points on offset rings, layer by layer (slower to paint, "
                       "coarser; see docs/benchmarks.md)."),
    click.option("--modulate", type=click.Choice(MODULATIONS), default=PlanSettings.modulate, show_default=True,
                  help="How the dose is varied along a path. speed: full flow, the speed changes from point to "
                       "point (mm/s). flow: the path runs at a few constant speeds and an analog flow command "
                       "(0-1 of the regulator's range) varies the paint; needs the spray profile's [flow] "
                       "law and a target profile with a [flow] output (--solver lsq)."),
    click.option("--speed-timing", type=click.Choice(SPEED_TIMINGS), default=PlanSettings.speed_timing,
                  show_default=True,
                  help="--modulate speed, --solver lsq: what the solver times. segments: one time per segment "
                       "between path points, each run at its own speed (mm/s), so the plan's time is what the "
                       "machine runs before its accelerations. points: one dwell per point (s); the machine "
                       "runs each segment at the slower of its two ends' speeds, longer than planned."),
    click.option("--ramp-accel-mm-s2", type=click.FloatRange(min=0.0), default=None,
                  help="--modulate speed, --solver lsq: the acceleration (mm/s^2) within which the planned "
                       "speed may change along a line, so that the machine can run the plan as planned. 0: "
                       "unlimited (a plan the machine runs slower than planned). [default: the cell's x/y "
                       "acceleration]"),
    click.option("--ramp-jerk-mm-s3", type=click.FloatRange(min=0.0), default=None,
                  help="--modulate speed, --solver lsq: the jerk (mm/s^3) of those speed changes, which the plan "
                       "then makes as the machine's motion does (window by window, at zero acceleration "
                       "between). 0: no jerk limit (acceleration only). [default: none; if the cell's motion then "
                       "runs the plan more than RMSE 0.005 from it, the job plans again with the cell's x/y jerk "
                       "and keeps whichever executed wall is closer to the picture]"),
    click.option("--max-passes", type=click.IntRange(1, 10), default=None,
                  help="--solver paper: sub-iterations per layer, while regions at that stroke size remain "
                       "[default: 2]."),
    click.option("--time-weight", type=float, default=PlanSettings.time_weight, show_default=True,
                  help="--solver lsq: what a second of paint time is worth, in mm^2 of squared intensity "
                       "error. Higher: faster and coarser; 0: the best picture whatever the time "
                       "(docs/benchmarks.md has the trade-off)."),
    click.option("--over-weight", type=float, default=None,
                  help="--solver lsq: how much more a unit of over-paint costs than a unit of under-paint (paint "
                       "cannot be taken off). Higher: less over-paint, more under-paint and paint time. "
                       f"Default: {OVER_WEIGHTS['speed']:g} in speed mode, {OVER_WEIGHTS['flow']:g} in flow "
                       "mode (whose speed stays constant, so it over-paints far less at the same weight)."),
    click.option("--lsq-iterations", type=int, default=PlanSettings.lsq_iterations, show_default=True,
                  help="--solver lsq: L-BFGS iterations per layer for the solve without the speed floor (at "
                       "least three layers' worth; the solve with the floor gets half). More: closer to the "
                       "optimum (less paint time at the same quality), compute about in proportion."),
    click.option("--compare-raster", is_flag=True, default=False,
                  help="Also plan the raster baseline and report the paint-time ratio (doubles the work)."),
    click.option("--cell", "cell", type=click.Path(path_type=Path, dir_okay=False), default=None,
                  help="Robot cell TOML (docs/cells.md; samples/cells/ur10.toml, gantry.toml): the machine's "
                       "limits, kinematics and safety. [default: a 4 x 4 m gantry, 1000 mm/s, 5000 mm/s^2, "
                       "250,000 mm/s^3 on x and y]"),
    click.option("--valve-delay-s", type=float, default=0.0, show_default=True,
                  help="Spray valve delay in s: the commands are sent this much early, so the paint starts and "
                       "stops where the plan says."),
    click.option("--loop-iterations", type=int, default=None,
                  help="Re-timings of the motion so that the executed canvas matches the plan (0: open loop). "
                       f"[default: the cell's painting.loop_iterations, else {MotionSettings.loop_iterations}]"),
    click.option("--loop-time-weight", type=float, default=MotionSettings.loop_time_weight, show_default=True,
                  help="Speed mode: the loop's price of a second of spray, in mm^2 of squared intensity error "
                       "against the plan's canvas. Higher runs faster and follows the plan less closely; 0 "
                       "matches the canvas alone (slower: 1.1 x the default's time on the paper case, 1.2 x 0.01's)."),
    click.option("--station-width-mm", type=float, default=None,
                  help="A wall wider than the machine's reach (a robot on a rail or a lift): split it into "
                       "stations at most this wide, in mm, each planned, moved, checked and posted as a job of "
                       "its own under JOB/stations/NN/ (in its own frame: x from the station's left edge). "
                       "[default: one piece]"),
    click.option("--start-canvas", type=click.Path(path_type=Path, dir_okay=False), default=None,
                  help="Plan on a measured wall: the measured.npz of paintcam measure (the paint already there, "
                       "on this job's canvas grid). The plan paints what is missing, max(target - measured, 0), "
                       "never more where the wall already has enough."),
    click.option("--from-layer", type=int, default=None,
                  help="With --start-canvas: the first of --strokes-mm to plan (1-based), e.g. 2 when the photo "
                       "was taken after the first layer. [default: 1]"),
    click.option("--station-height-mm", type=float, default=None,
                  help="With --station-width-mm: a facade painted from a lift or a rail at several heights, in a "
                       "grid of stations at most this high, in mm (rows from the bottom). The wall is planned "
                       "whole (by tiles with --tile-px) and cut into stations that do not overlap, each its own "
                       "job; with --tile-px their motion and checks run on the cluster. [default: one row]"),
    click.option("--tile-px", type=int, default=None,
                  help="Plan by square tiles this many canvas pixels wide (1000-4000 for a facade), solved on a "
                       "Dask cluster: neighbouring tiles overlap by the largest stroke's reach and are solved in "
                       "turns (2 x 2 colours, --sweeps times). Without --scheduler, on this machine, one worker "
                       "process per core. [default: one piece]"),
    click.option("--scheduler", default=None,
                  help="With --tile-px: the address of a running Dask scheduler (tcp://host:8786) to plan on; its "
                       "workers must see this job's folder. [default: a local cluster]"),
    click.option("--workers", type=int, default=None,
                  help="With --tile-px and no --scheduler: worker processes of the local cluster. [default: one "
                       "per core]"),
    click.option("--sweeps", type=int, default=3, show_default=True,
                  help="With --tile-px: the most sweeps over the tiles (each solves every tile once, its "
                       "neighbours' paint held fixed); fewer once the objective changes by less than 0.1 %."),
    click.option("--picture-tiles", is_flag=True, default=False,
                  help="With --tile-px: also write the target and the planned canvas at full size, in pieces of at "
                       "most 4000 x 4000 px (JOB/pictures/, rows counted from the top; report.json "
                       "'picture_tiles' gives each piece's place in mm). Pictures of a canvas over 4000 px are "
                       "otherwise written reduced."),
    click.option("--station-overlap-mm", type=float, default=None,
                  help="With --station-width-mm: how far neighbouring stations overlap, in mm; the seam is "
                       f"blended across it. Less than the station width. [default: {DEFAULT_OVERLAP_MM:g}]"),
]
_NO_MOTION = click.option("--no-motion", is_flag=True, help="Skip the motion stage and the cell checks (no motion.npz).")


def _plan_options(f):
    """The options of ``paintcam plan``, declared once: ``run`` and ``demo`` take them too."""
    for option in reversed(_PLAN_OPTIONS):
        f = option(f)
    return f


def _plan_arguments(strokes_mm: str, stroke_range_mm: str, quality: float | None, max_overpaint: float | None,
                    max_ssim_drop: float | None,
                    vmax_mm_s: float, strategy: str, solver: str, max_passes: int | None, time_weight: float,
                    over_weight: float | None, lsq_iterations: int, valve_delay_s: float, modulate: str,
                    loop_iterations: int | None, station_width_mm: float | None, station_overlap_mm: float | None,
                    no_motion: bool = False, loop_time_weight: float = MotionSettings.loop_time_weight,
                    start_canvas: Path | None = None, from_layer: int | None = None, tile_px: int | None = None,
                    scheduler: str | None = None, workers: int | None = None, sweeps: int = 3,
                    station_height_mm: float | None = None, picture_tiles: bool = False,
                    speed_timing: str = PlanSettings.speed_timing, ramp_accel_mm_s2: float | None = None,
                    ramp_jerk_mm_s3: float | None = None, **rest) -> dict:
    """The keyword arguments of :func:`paintcam.job.plan_job` from the plan options."""
    from .job import MotionOptions, StartCanvas, StationOptions, TileOptions
    from .measure import measured_figures, read_measured
    from .plan import AutoSettings

    start = None
    if start_canvas is not None:
        intensity, ppm = read_measured(start_canvas)
        if "px_per_mm" in rest and abs(ppm - rest["px_per_mm"]) > 1e-9:
            raise click.BadParameter(f"{start_canvas} was measured at {ppm:g} px/mm; plan at the same --px-per-mm",
                                     param_hint="'--start-canvas'")
        start = StartCanvas(intensity, 1 if from_layer is None else from_layer, str(start_canvas),
                            measured_figures(start_canvas) or None)
    elif from_layer is not None:
        raise click.BadParameter("needs --start-canvas (the measured wall to start from)", param_hint="'--from-layer'")

    stations = None
    if station_width_mm is not None:
        grid = station_height_mm is not None or tile_px is not None
        if grid and station_overlap_mm is not None:
            raise click.BadParameter("stations of a wall planned whole (--station-height-mm or --tile-px) do not "
                                     "overlap: leave it out", param_hint="'--station-overlap-mm'")
        stations = StationOptions(station_width_mm, 0.0 if grid else DEFAULT_OVERLAP_MM if station_overlap_mm is None
                                  else station_overlap_mm, station_height_mm, grid)
    elif station_overlap_mm is not None or station_height_mm is not None:
        name = "--station-overlap-mm" if station_overlap_mm is not None else "--station-height-mm"
        raise click.BadParameter("needs --station-width-mm (the stations' width)", param_hint=f"'{name}'")

    tiles = None
    if tile_px is not None:
        tiles = TileOptions(tile_px, scheduler, workers, sweeps, picture_tiles=bool(picture_tiles))
    else:
        for name, value, default in (("--scheduler", scheduler, None), ("--workers", workers, None),
                                     ("--sweeps", sweeps, 3), ("--picture-tiles", bool(picture_tiles), False)):
            if value != default:
                raise click.BadParameter("needs --tile-px (plan by tiles)", param_hint=f"'{name}'")

    auto = None
    if strokes_mm.strip().lower() == "auto":
        if strategy == "raster":
            raise click.BadParameter("'auto' chooses layered schedules; give a diameter with --strategy raster",
                                     param_hint="'--strokes-mm'")
        lo_hi = _parse_strokes(stroke_range_mm, "--stroke-range-mm")
        if len(lo_hi) != 2:
            raise click.BadParameter(f"expected two diameters, smallest first, such as 9,81, not '{stroke_range_mm}'",
                                     param_hint="'--stroke-range-mm'")
        auto = AutoSettings(range_mm=(lo_hi[0], lo_hi[1]), quality=AutoSettings.quality if quality is None else quality,
                            overpaint=max_overpaint, ssim_drop=max_ssim_drop,
                            search=max_overpaint is not None or max_ssim_drop is not None)
        strokes = PlanSettings.strokes_mm
    else:
        strokes = _parse_strokes(strokes_mm)
        searched = {"--quality": quality, "--max-overpaint": max_overpaint, "--max-ssim-drop": max_ssim_drop}
        given = [name for name, value in searched.items() if value is not None]
        if given:
            hint = f"'{given[0]}'"
            if strategy == "raster" or len(strokes) < 2:
                raise click.BadParameter("searches a layered plan's weights: give at least two diameters, "
                                         "without --strategy raster", param_hint=hint)
            auto = AutoSettings(range_mm=(min(strokes), max(strokes)),
                                quality=AutoSettings.quality if quality is None else quality,
                                overpaint=max_overpaint, ssim_drop=max_ssim_drop, search=True,
                                schedules=(strokes,))
    settings = PlanSettings(strokes_mm=strokes, vmax_mm_s=vmax_mm_s, strategy=strategy,
                            solver=solver, max_passes=max_passes, time_weight=time_weight, over_weight=over_weight,
                            lsq_iterations=lsq_iterations, modulate=modulate, speed_timing=speed_timing,
                            speed_accel_mm_s2=None if ramp_accel_mm_s2 is None else
                            math.inf if ramp_accel_mm_s2 == 0 else ramp_accel_mm_s2,
                            speed_jerk_mm_s3=None if ramp_jerk_mm_s3 is None else
                            math.inf if ramp_jerk_mm_s3 == 0 else ramp_jerk_mm_s3)
    return dict(settings=settings, auto=auto, motion=MotionOptions(not no_motion, valve_delay_s, loop_iterations,
                                                                loop_time_weight),
                stations=stations, start=start, tiles=tiles, **rest)


@cli.command("plan")
@click.argument("image", type=click.Path(path_type=Path, dir_okay=True))
@_plan_options
@_NO_MOTION
@_FORCE
@click.option("-q", "--quiet", is_flag=True, help="No progress bar and no summary.")
def plan_cmd(image: Path, out_dir: Path, quiet: bool, force: bool, **options) -> None:
    """Plan IMAGE (PNG, JPEG or TIFF; 8/16-bit; gray, RGB or RGBA on white) into layered tool-paths.

    Writes to the job folder: report.json (paint time in s, quality, per-layer figures), plan.npz (paths
    in mm, dwell in s per point; see docs/plan-format.md), target.png (16-bit, value/65535 = target
    intensity), preview.png (the simulated canvas), canvas_layerN.png, paths_layerN.png, layers.png
    and speed_profile.png; with --strokes-mm auto, --quality, --max-overpaint or --max-ssim-drop also
    front.png (paint time against RMSE, over-paint and SSIM of every plan tried);
    with the motion stage motion.npz, executed.png (and reach.png for a robot cell).

    With --station-width-mm: one such job per station under stations/01/, 02/ ..., and in the job folder
    the stitched wall: report.json (the stations, the wall's quality, the seams), target.png, preview.png
    and stations.png (the strips and their overlaps).
    """
    from .job import plan_job

    _check_out_dir(out_dir, force)
    with _Bar("planning", quiet) as bar:
        report = plan_job(image, out_dir, progress=bar, **_plan_arguments(**options))
    _cell_warning(report)
    if not quiet:
        (summaries.wall_summary if "stations" in report else summaries.plan_summary)(report, out_dir)
        if "closed_loop" in report:
            summaries.closed_loop_line(report)


_TARGET_HELP = ("Target: gcode (LinuxCNC .ngc), abb_rapid (.mod), kuka_krl (.src + .dat), ur_script (.script), "
                "a folder name under --post-dir, or all (the four shipped ones). Repeat or comma-separate.")


def _split_targets(targets: tuple[str, ...]) -> list[str]:
    out = [t.strip() for item in targets for t in item.split(",") if t.strip()]
    if not out:
        raise click.BadParameter("give at least one target", param_hint="'--target'")
    return out


@cli.command("post")
@click.argument("job_dir", type=click.Path(path_type=Path, file_okay=False))
@click.option("-t", "--target", "targets", multiple=True, default=("all",), show_default=True, help=_TARGET_HELP)
@click.option("--post-dir", type=click.Path(path_type=Path, file_okay=False), default=None,
              help="A folder of your own targets or overrides: <name>/profile.toml and templates "
                   "(postprocessors/README.md); searched before the shipped ones.")
@click.option("--name", default=None,
              help="The program's name in the robot code [default: the job folder's name]; made a valid "
                   "identifier of each language.")
@click.option("--accept-findings", is_flag=True,
              help="Write the programs although the cell check found points the robot cannot reach (or only past "
                   "a joint limit, or outside its envelope or travel).")
@click.option("-q", "--quiet", is_flag=True, help="No progress bar and no summary.")
def post_cmd(job_dir: Path, targets: tuple[str, ...], post_dir: Path | None, name: str | None,
             accept_findings: bool, quiet: bool) -> None:
    """Write robot programs for the job in JOB_DIR (a folder paintcam plan wrote, with its motion.npz; for
    a wall in stations, every station's, named <name>_NN, in JOB_DIR/stations/NN/programs/).

    Programs go to JOB_DIR/programs/<target>/: one file, or a main file (first in name order) that calls
    numbered parts when the program is longer than the target's limits. Before a line is written, every
    move is checked against the cell's limits (speed, position, standoff); nothing is written if one fails.
    Positions are in the canvas frame (mm; the program declares that frame on the robot), speeds in the
    controller's unit (mm/s for ABB, m/s for KUKA and UR, mm/min for G-code).
    """
    from .job import is_wall, post_job, post_stations

    if is_wall(job_dir):
        with _Bar("post", quiet) as bar:
            per_station = post_stations(job_dir, _split_targets(targets), post_dir, name, progress=bar,
                                        accept_findings=accept_findings)
        _station_warnings(per_station)
        if not quiet:
            summaries.programs_table(_flat(per_station), {}, job_dir)
        return
    with _Bar("post", quiet) as bar:
        out = post_job(job_dir, _split_targets(targets), post_dir, name, progress=bar, accept_findings=accept_findings)
    _warn(out)
    if not quiet:
        summaries.programs_table(out, {}, job_dir)


def _cell_warning(report: dict) -> None:
    """The cell check's warning (some points out of reach) at once, on stderr, even with -q."""
    if (report.get("cell") or {}).get("warning"):
        _say(f"paintcam: warning: {report['cell']['warning']}")


def _warn(programs: dict, prefix: str = "") -> None:
    """Every target's warnings, each once (the cell's are the same for every target)."""
    for w in dict.fromkeys(w for p in programs.values() for w in p.get("warnings", [])):
        _say(f"paintcam: warning: {prefix}{w}")


def _station_warnings(per_station: dict) -> None:
    for st, out in per_station.items():
        _warn(out, f"station {st}: ")


def _flat(per_station: dict) -> dict:
    """``{station: {target: entry}}`` -> ``{"station NN target": entry}``, folders from the wall's."""
    return {f"{st} {t}": dict(p, folder=f"stations/{st}/{p['folder']}") if "folder" in p else p
            for st, progs in per_station.items() for t, p in progs.items()}


@cli.command("verify")
@click.argument("programs", nargs=-1, required=True, type=click.Path(path_type=Path, dir_okay=False))
@click.option("--job", "job_dir", required=True, type=click.Path(path_type=Path, file_okay=False),
              help="The job folder the programs were made from (its plan, motion and target).")
@click.option("-q", "--quiet", is_flag=True, help="No progress bar and no summary.")
def verify_cmd(programs: tuple[Path, ...], job_dir: Path, quiet: bool) -> None:
    """Dry run: read PROGRAM files back (each a main file; its parts are read from beside it), run them
    through the model of the controller that executes them (the target profile's [controller]: its
    interpolation cycle, look-ahead, blends, shortest move, I/O grid; sampled every cycle) and through
    the ideal one (every move at its programmed speed), and compare the canvas with the target, the plan
    and the executed motion: RMSE, time (s), predicted stops, the largest deviation and where (mm). Draws
    JOB_DIR/verify_<target>.png (dose-error maps, achieved/programmed speed per move) and adds `verify`
    to report.json. Exits 1 if a program does not paint the executed motion's canvas within RMSE 0.005 on
    its controller model, or does not take its time within 2 % (0.002 and 1 % with no model).
    """
    from .job import verify_job

    with _Bar("verify", quiet) as bar:
        results = verify_job(list(programs), job_dir, progress=bar)
    if not quiet:
        summaries.verify_table(results)
    failed = [k for k, r in results.items() if not r["passed"]]
    for k in failed:
        _say(f"paintcam: verify failed: {k}: {'; '.join(results[k]['problems'])}")
    if failed:
        raise click.exceptions.Exit(1)


def _run(image: Path, out_dir: Path, targets: list[str], post_dir: Path | None, name: str | None, quiet: bool,
         options: dict, accept_findings: bool = False) -> None:
    from .job import plan_job

    import contextlib

    from .base import open_cluster

    kwargs = _plan_arguments(**options)
    tiles = kwargs.get("tiles")
    # with --tile-px, one cluster plans the wall and posts and dry-runs its stations
    with open_cluster(tiles.scheduler, tiles.workers) if tiles is not None else contextlib.nullcontext() as client:
        with _Bar("plan", quiet) as bar:
            report = plan_job(image, out_dir, progress=bar, client=client, **kwargs)
        _cell_warning(report)
        if "stations" in report:
            _run_stations(report, out_dir, targets, post_dir, name, quiet, accept_findings, client)
            return
    _post_and_verify(report, out_dir, targets, post_dir, name, quiet, accept_findings)


def _post_and_verify(report: dict, out_dir: Path, targets: list[str], post_dir: Path | None, name: str | None,
                     quiet: bool, accept_findings: bool = False) -> None:
    """paintcam run's programs for every target and their dry run, after the plan; exits 1 if one fails."""
    from .job import post_job, verify_job

    with _Bar("post", quiet) as bar:
        programs = post_job(out_dir, targets, post_dir, name, progress=bar, accept_findings=accept_findings)
    _warn(programs)
    mains = [out_dir / p["folder"] / p["main"] for p in programs.values()]
    with _Bar("dry run", quiet) as bar:
        verified = verify_job(mains, out_dir, progress=bar)
    if not quiet:
        summaries.run_summary(report, programs, verified, out_dir)
    failed = [k for k, r in verified.items() if not r["passed"]]
    for k in failed:
        _say(f"paintcam: verify failed: {k}: {'; '.join(verified[k]['problems'])}")
    if failed:
        raise click.exceptions.Exit(1)


def _run_stations(report: dict, out_dir: Path, targets: list[str], post_dir: Path | None, name: str | None,
                  quiet: bool, accept_findings: bool = False, client: Any = None) -> None:
    """paintcam run's post and dry run for a wall in stations: every station's programs, then their dry runs;
    with ``client`` (``--tile-px``: the Dask cluster that planned the wall) the stations in parallel."""
    from .job import post_stations, verify_stations

    with _Bar("post", quiet) as bar:
        programs = post_stations(out_dir, targets, post_dir, name, progress=bar, accept_findings=accept_findings,
                                 client=client)
    _station_warnings(programs)
    with _Bar("dry run", quiet) as bar:
        verified = verify_stations(out_dir, programs, progress=bar, client=client)
    if not quiet:
        summaries.run_wall_summary(report, programs, verified, out_dir)
    failed = [(st, t) for st, res in verified.items() for t, r in res.items() if not r["passed"]]
    for st, t in failed:
        _say(f"paintcam: verify failed: station {st} {t}: {'; '.join(verified[st][t]['problems'])}")
    if failed:
        raise click.exceptions.Exit(1)


@cli.command("run")
@click.argument("image", type=click.Path(path_type=Path, dir_okay=True))
@_plan_options
@click.option("-t", "--targets", "targets", multiple=True, default=("all",), show_default=True, help=_TARGET_HELP)
@click.option("--post-dir", type=click.Path(path_type=Path, file_okay=False), default=None,
              help="A folder of your own targets or overrides (see paintcam post --help).")
@click.option("--name", default=None, help="The program's name in the robot code [default: the job folder's name].")
@click.option("--accept-findings", is_flag=True,
              help="Write the programs although the cell check found points the robot cannot reach.")
@_FORCE
@click.option("-q", "--quiet", is_flag=True, help="No progress bar and no summary.")
def run_cmd(image: Path, out_dir: Path, targets: tuple[str, ...], post_dir: Path | None, name: str | None,
            accept_findings: bool, quiet: bool, force: bool, **options) -> None:
    """The whole job on IMAGE: plan, motion and cell checks, programs for every target, and their dry run.

    Takes every option of paintcam plan (units: mm, s, mm/s). Ends with one summary: paint and execution
    time, quality, the cell's findings, and per target the files and the dry run's result. Exits 1 if a
    dry run fails.
    """
    _check_out_dir(out_dir, force)
    _run(image, out_dir, _split_targets(targets), post_dir, name, quiet, options, accept_findings)


@cli.command("demo")
@click.option("-o", "--out", "out_dir", default=Path("job"), show_default=True, type=_OutPath(path_type=Path),
              help="Job folder to write: new, empty, or a previous job's; another folder only with --force.")
@click.option("-t", "--targets", "targets", multiple=True, default=("all",), show_default=True, help=_TARGET_HELP)
@_FORCE
@click.option("-q", "--quiet", is_flag=True, help="No progress bar and no summary.")
def demo_cmd(out_dir: Path, targets: tuple[str, ...], quiet: bool, force: bool) -> None:
    """paintcam run on the bundled sample: the paper's experiment (samples/cameraman.png on an 800 x 800 mm
    canvas, strokes 81/27/9 mm, 1000 mm/s, the raster baseline for comparison) on the default gantry,
    with programs for every target and their dry run."""
    from .base import data_dir

    _check_out_dir(out_dir, force)
    image = data_dir("samples") / "cameraman.png"
    options = {name: param.default for name, param in _defaults().items()}
    options.update(width_mm=800.0, compare_raster=True)
    _run(image, out_dir, _split_targets(targets), None, None, quiet, options)


def _defaults() -> dict:
    """The plan options' defaults, by parameter name (from the one declaration in _PLAN_OPTIONS)."""
    def probe(**kw):
        return kw

    cmd = click.command()(_plan_options(probe))
    return {p.name: p for p in cmd.params if p.name != "out_dir"}


@cli.command("calibrate")
@click.argument("manifest", type=click.Path(path_type=Path, dir_okay=False))
@click.option("-o", "--out", "out_dir", required=True, type=_OutPath(path_type=Path),
              help="Folder to write: new, empty, or one a previous calibration wrote (it is replaced whole).")
@click.option("-q", "--quiet", is_flag=True, help="No progress bar and no summary (warnings still show).")
def calibrate_cmd(manifest: Path, out_dir: Path, quiet: bool) -> None:
    """Fit a spray profile from scanned bursts and deposition videos listed in MANIFEST (TOML).

    Each [[scan]] gives file (PNG/TIFF), distance_mm (nozzle to paper, mm), duration_s (burst length, s),
    px_per_mm (scan resolution, pixels per mm), optionally gamma or tone_curve and paper_white (fraction
    of full scale). Each optional [[video]] gives file (mp4/avi), distance_mm, fps (frames per s),
    px_per_mm, optionally roi = [x, y, width, height] (px) and radii_mm. Paths are relative to the
    manifest; docs/calibration.md has the format and the method.

    Writes to the folder: profile.toml (for paintcam plan --spray), report.json (per scan sigma in mm and
    peak rate in intensity/s; the cone sigma = sigma_at_0_mm + slope * distance_mm; the flow law; per
    video the saturation level and linear range in s), profiles.png, cone.png and deposition_N.png.
    """
    from .calibrate import calibrate_job

    _check_out_dir(out_dir, contents=False)  # what it may hold: calibrate_job's rule (it replaces the folder)
    with _Bar("calibrating", quiet) as bar:
        report = calibrate_job(manifest, out_dir, progress=bar)
    for msg in report["warnings"]:
        _say(f"paintcam: warning: {msg}")
    if not quiet:
        summaries.calibration_summary(report, out_dir)


@cli.command("markers")
@click.argument("job_dir", type=click.Path(path_type=Path, file_okay=False))
@click.option("-o", "--out", "out_dir", required=True, type=_OutPath(path_type=Path),
              help="Folder to write the printable markers and the placement sheet into.")
@click.option("--size-mm", type=float, default=None,
              help="The markers' side in mm (the black square). [default: 6 % of the canvas's shorter edge, 20-100]")
@click.option("--gap-mm", type=float, default=None,
              help="Their clearance from the picture's edge in mm. [default: 2 % of the shorter edge, at least 10 "
                   "and at least the finest stroke's diameter]")
@click.option("--dpi", type=float, default=300.0, show_default=True,
              help="Print resolution of the marker PNGs (dots per inch); print them at 100 %.")
@click.option("-t", "--target", "targets", multiple=True, default=("all",), show_default=True,
              help="The wedge's programs for these targets. " + _TARGET_HELP)
@click.option("--post-dir", type=click.Path(path_type=Path, file_okay=False), default=None,
              help="A folder of your own targets or overrides (see paintcam post --help).")
@click.option("--name", default=None, help="The wedge program's name stem [default: the job folder's name].")
@click.option("--no-wedge", is_flag=True, help="The markers only: no programs for the step wedge.")
def markers_cmd(job_dir: Path, out_dir: Path, size_mm: float | None, gap_mm: float | None, dpi: float,
                targets: tuple[str, ...], post_dir: Path | None, name: str | None, no_wedge: bool) -> None:
    """Printable ArUco markers for the wall of the job in JOB_DIR, where each goes, and the step wedge's
    programs.

    Writes marker-<id>.png (print at 100 %, at --dpi), sheet.png and sheet.txt (each marker's centre in
    canvas mm: origin at the picture's bottom-left corner, +X right, +Y up; all outside the painted area)
    and markers.json. The layout is also kept as JOB_DIR/markers.json, which paintcam measure reads.

    The step wedge is eight spot bursts of the finest stroke in the top margin (their places in mm and
    dwells in s are on the sheet), which photometry needs: spray it with the programs written to
    JOB_DIR/wedge/programs/<target>/ before (or after) the job, so that it is on the photo.
    """
    from .job import markers_job

    _check_out_dir(out_dir, contents=False)
    out = markers_job(job_dir, out_dir, size_mm, gap_mm, dpi, None if no_wedge else _split_targets(targets),
                      post_dir, name)
    click.echo(f"{len(out['layout']['markers'])} markers and the sheet in {out_dir}; layout kept in {out['job_layout']}")
    if out["wedge"]:
        w = out["wedge"]
        click.echo(f"wedge: {len(w['steps'])} bursts, {w['spray_time_s']:.1f} s of spray; programs in "
                   f"{Path(job_dir) / w['folder']}")
    for warning in out["warnings"]:
        _say(f"paintcam: warning: {warning}")


_PHOTO_OPTIONS = [
    click.option("--bare-photo", type=click.Path(path_type=Path, dir_okay=False), default=None,
                 help="A photo of the bare wall with the markers, from the same place and light: the flat field. "
                      "[default: a smooth field fitted to the unpainted margin]"),
    click.option("--bound-mm", type=float, default=0.5, show_default=True,
                 help="The largest marker residual (mm) the registration accepts; a photo above it is refused, "
                      "naming the markers that do not fit."),
    click.option("--tone-curve", default=None,
                 help="The camera's tone curve: srgb (a camera's plain JPEG), linear (a raw developed linearly), "
                      "or a CSV file of two columns, the 8-bit code (0-255) and its linear value (0-1), e.g. "
                      "measured from a grey card's steps. [default: srgb]"),
]


def _photo_options(f):
    for option in reversed(_PHOTO_OPTIONS):
        f = option(f)
    return f


@cli.command("measure")
@click.argument("photo", type=click.Path(path_type=Path, dir_okay=False))
@click.option("--job", "job_dir", required=True, type=click.Path(path_type=Path, file_okay=False),
              help="The job whose wall the photo shows (its canvas, plan and markers).")
@click.option("-o", "--out", "out", required=True, type=_OutPath(path_type=Path),
              help="The measured canvas to write (.npz); a picture of it is written beside it (.png).")
@click.option("--after-layer", type=int, default=None,
              help="The photo was taken after this layer (1-based) [default: after the last].")
@click.option("--update-profile", type=click.Path(path_type=Path, dir_okay=False), default=None,
              help="Also write the job's spray profile corrected by the fitted dose and sigma (.toml) here, for "
                   "later jobs with this gun.")
@_photo_options
def measure_cmd(photo: Path, job_dir: Path, out: Path, after_layer: int | None, update_profile: Path | None,
                bare_photo: Path | None, bound_mm: float, tone_curve: str | None) -> None:
    """Measure the paint on the wall from PHOTO (JPEG or PNG, sRGB): find the ArUco markers, register the
    photo to the canvas (a homography and a radial lens term; the residual in mm), correct the light, turn
    grey levels into paint intensity (0 bare wall, 1 saturated) with the step wedge, and compare with the
    plan: how far the gun was from its calibration (dose and sigma factors, offset in mm).

    The result is on the job's canvas grid (its px/mm), for paintcam plan --start-canvas and touchup.
    """
    from .job import measure_job

    if not (bound_mm > 0 and bound_mm < 100):
        raise click.BadParameter(f"must be a positive number of mm, not {bound_mm:g}", param_hint="'--bound-mm'")
    fig = measure_job(photo, job_dir, out, bare_photo, bound_mm, after_layer, tone_curve, update_profile)
    summaries.measure_summary(fig, out)
    for warning in fig["warnings"]:
        _say(f"paintcam: warning: {warning}")


@cli.command("touchup")
@click.argument("job_dir", type=click.Path(path_type=Path, file_okay=False))
@click.option("--photo", required=True, type=click.Path(path_type=Path, dir_okay=False),
              help="A photo of the painted wall with its markers (paintcam markers).")
@click.option("-o", "--out", "out_dir", required=True, type=_OutPath(path_type=Path),
              help="The touch-up's job folder: new, empty, or a previous job's.")
@click.option("--layers", type=int, default=2, show_default=True,
              help="Touch up with the job's last this many strokes (1: the finest alone; a job of one stroke: 1). "
                   "Two paint a 15 % weak gun's deficit in a quarter of the finest stroke's time, at about the "
                   "same quality (docs/closed-loop.md).")
@click.option("--from-layer", type=int, default=None,
              help="The photo was taken before this layer of the job (1-based, at least 2): re-plan the job's "
                   "layers from it on, on the measured wall.")
@click.option("--no-correct", is_flag=True,
              help="Plan with the calibrated spray profile, not the one corrected by the fitted dose and sigma.")
@click.option("--update-profile", type=click.Path(path_type=Path, dir_okay=False), default=None,
              help="Also write the corrected spray profile (.toml) here, for later jobs with this gun.")
@_photo_options
@click.option("-t", "--targets", "targets", multiple=True, default=("all",), show_default=True, help=_TARGET_HELP)
@click.option("--no-post", is_flag=True, help="Plan and move only: no programs and no dry run.")
@_FORCE
@click.option("-q", "--quiet", is_flag=True, help="No progress bar and no summary.")
def touchup_cmd(job_dir: Path, photo: Path, out_dir: Path, layers: int, from_layer: int | None, no_correct: bool,
                update_profile: Path | None, bare_photo: Path | None, bound_mm: float, tone_curve: str | None,
                targets: tuple[str, ...], no_post: bool, force: bool, quiet: bool) -> None:
    """Photograph, measure, touch up: plan what the wall in PHOTO still misses, max(target - measured, 0),
    with the job's last two strokes (--layers; or every layer from --from-layer), adding next to no paint
    where the wall already has enough; then motion, programs and the dry run as paintcam run does.

    The new job's report.json has closed_loop (the measured and the predicted wall against the whole target)
    and measurement (the registration residual in mm, the wedge's fit, the gun's dose and sigma factors).
    """
    from .job import touchup_job

    _check_out_dir(out_dir, force)
    if not (bound_mm > 0 and bound_mm < 100):
        raise click.BadParameter(f"must be a positive number of mm, not {bound_mm:g}", param_hint="'--bound-mm'")
    with _Bar("touch-up", quiet) as bar:
        report = touchup_job(job_dir, photo, out_dir, bare_photo, layers, from_layer, bound_mm, not no_correct,
                             update_profile, progress=bar, curve=tone_curve)
    _cell_warning(report)
    for warning in report["measurement"]["warnings"]:
        _say(f"paintcam: warning: {warning}")
    if not quiet:
        summaries.touchup_summary(report, out_dir)
    if not no_post and report.get("cell"):
        _post_and_verify(report, out_dir, _split_targets(targets), None, None, quiet)
    elif not no_post:
        _say("paintcam: note: no programs: the job was planned without the motion stage (--no-motion)")


def _say(line: str) -> None:
    """One line on stderr: control characters in it (a user's string may hold a newline) written as escapes."""
    click.echo("".join(ch if ch.isprintable() else ch.encode("unicode_escape").decode("ascii") for ch in line),
               err=True)


def main(argv: list[str] | None = None) -> int:
    """Entry point: one readable line and a non-zero exit for every user mistake."""
    try:
        rv = cli.main(args=argv, prog_name="paintcam", standalone_mode=False)
        return rv if isinstance(rv, int) else 0
    except click.exceptions.Exit as exc:
        return exc.exit_code
    except click.exceptions.NoArgsIsHelpError as exc:
        click.echo(exc.ctx.get_help() if exc.ctx else "paintcam --help")
        return 0
    except click.Abort:
        _say("paintcam: interrupted")
        return 130
    except click.ClickException as exc:
        _say(f"paintcam: error: {exc.format_message()}")
        return 2
    except PaintcamError as exc:
        _say(f"paintcam: error: {exc}")
        return exc.exit_code
    except MemoryError:
        _say("paintcam: error: out of memory; lower --width-mm or --px-per-mm")
        return 3
    except OSError as exc:
        _say(f"paintcam: error: {exc.filename or ''}: {exc.strerror or exc}")
        return 4


def _entry() -> None:
    sys.exit(main())


if __name__ == "__main__":
    _entry()
