"""A wall in stations as a job: ``paintcam plan --station-width-mm W``.

A wall wider than the machine's reach (a robot on a rail or a lift) is planned as overlapping stations
(:mod:`paintcam.plan.stations`): left to right, each on what is still missing on its strip, faded across its
overlap with the next. Each station is a complete job of its own, in its own canvas frame (x shifted by
the station's ``x0_mm``), under ``JOB/stations/NN/``: plan.npz, motion.npz, the cell's checks, pictures,
report.json, and later its programs. The wall folder holds the stitched wall: report.json (the stations,
the wall's quality against the target, the seam figures), target.png, preview.png and stations.png.

Every station is planned, moved and checked before anything is written; the station folders are written
to a temporary folder beside ``JOB/stations`` and put in its place whole, then the wall's files, each
atomically, report.json last.
"""

from __future__ import annotations

import itertools
import json
import math
import shutil
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from ..base import (InputError, ResourceError, atomic_write_bytes, replace_folder, submit, temp_folder_for,
                    write_figure, write_json, write_png)
from ..plan import (AutoSettings, Plan, PlanSettings, SprayProfile, Station, Target, plan, plan_stations,
                    reference_raster, simulate, split_plan, station_grid, stitch)
from .folder import _baseline, _peak_rss_mb, _reduced, finish_job, picture_tile_files, write_job

__all__ = ["DEFAULT_OVERLAP_MM", "StationOptions", "is_wall", "plan_grid_wall", "plan_tiled_wall", "plan_wall",
           "seam_figures", "station_dirs", "station_seams", "validate_stations"]

Progress = Callable[[str, float], None]
DEFAULT_OVERLAP_MM = 300.0


@dataclass(frozen=True)
class StationOptions:
    """The widest strip one station paints and the overlap of neighbouring strips (mm)."""

    width_mm: float
    overlap_mm: float = DEFAULT_OVERLAP_MM
    height_mm: float | None = None   # a grid of stations (a lift, or a rail at several heights): the highest
                                     # rectangle one station paints (None: the wall's height)
    grid: bool = False               # the wall planned whole and cut into stations without overlap
                                     # (plan_grid_wall): with height_mm, or with --tile-px


def validate_stations(opts: StationOptions, settings: PlanSettings, auto: AutoSettings | None = None) -> None:
    """Raise :class:`InputError` naming the first wrong station option."""
    w, o = opts.width_mm, opts.overlap_mm
    if not (isinstance(w, (int, float)) and math.isfinite(w) and w > 0):
        raise InputError(f"--station-width-mm must be a positive finite number, not {w!r}")
    if not (isinstance(o, (int, float)) and math.isfinite(o) and o >= 0):
        raise InputError(f"--station-overlap-mm must be a finite number >= 0, not {o!r}")
    if o >= w:
        raise InputError(f"--station-overlap-mm ({o:g} mm) must be less than --station-width-mm ({w:g} mm)")
    hh = opts.height_mm
    if hh is not None and not (isinstance(hh, (int, float)) and math.isfinite(hh) and hh > 0):
        raise InputError(f"--station-height-mm must be a positive finite number, not {hh!r}")
    if auto is not None:
        raise InputError("--strokes-mm auto does not plan stations; choose the strokes on a one-piece plan "
                         "(or a part of the wall) and give them to --strokes-mm")
    strokes = settings.strokes_mm[-1:] if settings.strategy == "raster" else settings.strokes_mm
    for name, v in (("--station-width-mm", w), ("--station-height-mm", hh)):
        if v is not None and v < max(strokes):
            raise InputError(f"{name} ({v:g} mm) must be at least the largest stroke diameter ({max(strokes):g} mm)")


def is_wall(job_dir: str | Path) -> bool:
    """Whether ``job_dir`` holds a wall in stations (its report.json lists ``stations``)."""
    f = Path(job_dir) / "report.json"
    try:
        return "stations" in json.loads(f.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return False


def station_dirs(job_dir: str | Path) -> list[Path]:
    """The station folders of a wall job, left to right (from its report.json)."""
    job = Path(job_dir)
    report = json.loads((job / "report.json").read_text(encoding="utf-8"))
    return [job / s["folder"] for s in report["stations"]]


def seam_figures(target: np.ndarray, wall: np.ndarray, px_per_mm: float,
                 bands_mm: list[tuple[float, float]], y_bands_mm: list[tuple[float, float]] | tuple = ()
                 ) -> dict[str, Any]:
    """RMSE of ``wall`` against ``target`` (both (h, w), canvas frame) in the seam bands (``[a, b)`` mm:
    whole columns, and with ``y_bands_mm`` whole rows) and elsewhere, and their ratio; None where a part is
    empty."""
    x = (np.arange(target.shape[1]) + 0.5) / px_per_mm
    y = (np.arange(target.shape[0]) + 0.5) / px_per_mm
    cols = np.zeros(len(x), bool)
    for a, b in bands_mm:
        cols |= (x >= a) & (x < b)
    rows = np.zeros(len(y), bool)
    for a, b in y_bands_mm:
        rows |= (y >= a) & (y < b)
    seam = cols[None, :] | rows[:, None]

    def rmse(m: np.ndarray) -> float | None:
        if not m.any():
            return None
        d = wall[m].astype(np.float64) - target[m]
        return float(np.sqrt(np.mean(d * d)))

    inside, rest = rmse(seam), rmse(~seam)
    out = {"bands_mm": [[float(a), float(b)] for a, b in bands_mm], "rmse_in_seams": inside,
           "rmse_elsewhere": rest,
           "seam_to_elsewhere": inside / rest if inside is not None and rest else None}
    if len(y_bands_mm):
        out["y_bands_mm"] = [[float(a), float(b)] for a, b in y_bands_mm]
    return out


def plan_wall(out: Path, target: Target, profile: SprayProfile, settings: PlanSettings, opts: StationOptions,
              cell: Any, motion: Any, compare_raster: bool = False, extra: dict[str, Any] | None = None,
              progress: Progress | None = None, started: float | None = None) -> dict[str, Any]:
    """Plan ``target`` in stations, then write the wall's job folder ``out`` and one job per station under
    ``out/stations/NN/`` (:func:`paintcam.job.finish_job` and :func:`paintcam.job.write_job` per station).
    ``cell`` applies to every station, its base pose in the station's frame (the robot moves with the
    station). Returns the wall's report (also written as ``out/report.json``)."""
    started = time.perf_counter() if started is None else started
    share = 0.5 if compare_raster and settings.strategy != "raster" else 0.7

    def part(lo: float, hi: float, prefix: str = "") -> Progress | None:
        if progress is None:
            return None
        return lambda what, f: progress(f"{prefix}{what}", lo + (hi - lo) * f)

    stations = plan_stations(target, profile, settings, opts.width_mm, opts.overlap_mm, part(0.0, share))
    n = len(stations)
    finished = []
    for k, st in enumerate(stations):
        assert st.target is not None
        t0 = time.perf_counter() - st.compute_s
        sub_extra: dict[str, Any] = dict(extra or {})
        sub_extra["station"] = {"index": k + 1, "of": n, "x0_mm": st.x0_mm, "x1_mm": st.x1_mm, "wall": "../.."}
        if compare_raster and settings.strategy != "raster":
            raster = plan(st.target, profile, reference_raster(settings),
                          progress=part(share + (0.7 - share) * k / n, share + (0.7 - share) * (k + 1) / n,
                                        f"station {k + 1}/{n}: raster baseline: "))
            sub_extra["raster_baseline"] = _baseline(st.plan, raster, st.target.intensity)
        finished.append(finish_job(st.plan, st.target, cell, motion, sub_extra,
                                   progress=part(0.7 + 0.25 * k / n, 0.7 + 0.25 * (k + 1) / n,
                                                 f"station {k + 1}/{n}: motion: "),
                                   started=t0))
    bands = [(b.x0_mm, a.x1_mm) for a, b in itertools.pairwise(stations)]
    title = f"{n} station(s) of at most {opts.width_mm:g} mm, overlapping by {opts.overlap_mm:g} mm (shaded)"
    report = _write_wall(out, target, stations, finished, settings, opts, extra or {}, bands, (), title, started,
                         progress)
    return report


def plan_grid_wall(out: Path, target: Target, wall_plan: Plan, opts: StationOptions, cell: Any, motion: Any,
                   extra: dict[str, Any] | None = None, progress: Progress | None = None,
                   started: float | None = None, client: Any = None) -> dict[str, Any]:
    """A wall planned whole (``wall_plan``, e.g. by tiles) cut into a grid of stations
    (:func:`paintcam.plan.split_plan`: rectangles at most ``opts.width_mm`` wide and ``opts.height_mm`` high,
    no overlap), each moved, checked and written as a job of its own under ``out/stations/NN/`` (row by row
    from the bottom); on ``client`` (a Dask client) the stations' motion and checks run in parallel. A
    station's target is what it is to paint: the wall's target on its rectangle less the other stations'
    paint there. Returns the wall's report."""
    started = time.perf_counter() if started is None else started
    ppm = target.px_per_mm
    h, w = target.intensity.shape
    rects = station_grid(w / ppm, h / ppm, opts.width_mm, opts.height_mm)
    plans = split_plan(wall_plan, rects)
    wall = simulate(wall_plan)[-1] if wall_plan.layers else np.zeros((h, w), np.float32)
    stations, jobs = [], []
    n = len(plans)
    for k, ((x0, x1, y0, y1), sp) in enumerate(zip(rects, plans)):
        i0, j0 = round(y0 * ppm), round(x0 * ppm)
        own = simulate(sp)[-1] if sp.layers else np.zeros((sp.height_px, sp.width_px), np.float32)
        others = wall[i0:i0 + sp.height_px, j0:j0 + sp.width_px] - own
        sub = Target(np.maximum(target.intensity[i0:i0 + sp.height_px, j0:j0 + sp.width_px] - np.maximum(others, 0),
                                0.0).astype(np.float32), ppm)
        st = Station(j0 / ppm, (j0 + sp.width_px) / ppm, sp, sub, 0.0, i0 / ppm, (i0 + sp.height_px) / ppm)
        stations.append(st)
        sub_extra: dict[str, Any] = dict(extra or {})
        sub_extra["station"] = {"index": k + 1, "of": n, "x0_mm": st.x0_mm, "x1_mm": st.x1_mm, "y0_mm": st.y0_mm,
                                "y1_mm": st.y1_mm, "wall": "../.."}
        jobs.append((sp, sub, sub_extra))
    if progress:
        progress(f"motion of {n} station(s)" + (" on the cluster" if client is not None else ""), 0.75)
    if client is not None:
        futures = [submit(client, finish_job, sp, sub, cell, motion, sub_extra, pure=False, retries=1)
                   for sp, sub, sub_extra in jobs]
        finished = []
        for k, f in enumerate(futures):
            finished.append(_station_result(f, k, stations[k]))
            if progress:
                progress(f"motion: station {k + 1}/{n} done", 0.75 + 0.2 * (k + 1) / n)
    else:
        finished = [finish_job(sp, sub, cell, motion, sub_extra,
                               progress=None if progress is None else
                               (lambda what, f, k=k: progress(f"station {k + 1}/{n}: motion: {what}",
                                                              0.75 + 0.2 * (k + f) / n)))
                    for k, (sp, sub, sub_extra) in enumerate(jobs)]
    reach = max((la.stroke.radius_mm for la in wall_plan.layers), default=0.0)
    bands, y_bands = station_seams(rects, reach)
    title = (f"{n} station(s), {len(y_bands) + 1} row(s) of {len(bands) + 1}, at most {opts.width_mm:g} x "
             f"{(opts.height_mm or h / ppm):g} mm, the wall planned whole\nseams: within {reach:g} mm (the largest "
             f"stroke's radius) of a station's edge")
    return _write_wall(out, target, stations, finished, wall_plan.settings, opts, extra or {}, bands, y_bands,
                       title, started, progress)


def station_seams(rects_mm: list[tuple[float, float, float, float]], reach_mm: float
                  ) -> tuple[list[tuple[float, float]], list[tuple[float, float]]]:
    """The seam bands (mm) of a grid of station rectangles: within ``reach_mm`` (the largest stroke's
    radius) of an edge two stations share, as columns and as rows."""
    xs = sorted({x for r in rects_mm for x in (r[0], r[1])})[1:-1]
    ys = sorted({y for r in rects_mm for y in (r[2], r[3])})[1:-1]
    return [(x - reach_mm, x + reach_mm) for x in xs], [(y - reach_mm, y + reach_mm) for y in ys]


def _tiled_station(sp: Plan, origin_px: tuple[int, int], folder: str, grid: Any, cell: Any, motion: Any,
                   extra: dict[str, Any], out_dir: str) -> dict[str, Any]:
    """One station of a tiled wall, on a worker: its target (the wall's target on its rectangle, less the
    other stations' paint there: both read from the tile files), motion and checks, and its job folder
    written to ``out_dir``; returns its report."""
    from ..plan import tile_region

    i0, j0 = origin_px
    region = (i0, i0 + sp.height_px, j0, j0 + sp.width_px)
    own = simulate(sp)[-1] if sp.layers else np.zeros((sp.height_px, sp.width_px), np.float32)
    others = np.minimum(tile_region(folder, grid, "canvas", region), 1.0) - own
    sub = Target(np.maximum(tile_region(folder, grid, "target", region) - np.maximum(others, 0), 0.0
                            ).astype(np.float32), sp.px_per_mm)
    return write_job(out_dir, finish_job(sp, sub, cell, motion, extra))


def plan_tiled_wall(out: Path, wall_plan: Plan, record: Any, opts: StationOptions, cell: Any, motion: Any,
                    client: Any, extra: dict[str, Any] | None = None, progress: Progress | None = None,
                    started: float | None = None, picture_tiles: bool = False) -> dict[str, Any]:
    """:func:`plan_grid_wall` for a wall planned by tiles (``record``: its
    :class:`paintcam.plan.TiledRecord`, whose tile files are still in ``record.folder``): the wall's target
    and canvas stay in the tile files. Each station reads its part of them on a worker and writes its own
    job folder there; the wall's quality and seams are the tiles' sums (``plan_tiled``'s ``bands_px`` must
    be this grid's :func:`station_seams`), and its pictures are assembled from the tiles at their reduced
    size (``picture_tiles``: also at full size, in pieces, :func:`paintcam.job.folder.picture_tile_files`).
    The client never holds a canvas."""
    from ..plan import tile_canvas, tile_region
    from .report import picture_scale

    started = time.perf_counter() if started is None else started
    ppm = wall_plan.px_per_mm
    h, w = wall_plan.height_px, wall_plan.width_px
    rects = station_grid(w / ppm, h / ppm, opts.width_mm, opts.height_mm)
    plans = split_plan(wall_plan, rects)
    reach = max((la.stroke.radius_mm for la in wall_plan.layers), default=0.0)
    bands, y_bands = station_seams(rects, reach)
    n = len(plans)
    out.mkdir(parents=True, exist_ok=True)
    tmp = temp_folder_for(out / "stations")
    tmp.mkdir(parents=True, exist_ok=True)
    if progress:
        progress(f"motion of {n} station(s) on the cluster", 0.75)
    try:
        futures, stations = [], []
        for k, ((x0, x1, y0, y1), sp) in enumerate(zip(rects, plans)):
            i0, j0 = round(y0 * ppm), round(x0 * ppm)
            st = Station(j0 / ppm, (j0 + sp.width_px) / ppm, sp, None, 0.0, i0 / ppm, (i0 + sp.height_px) / ppm)
            stations.append(st)
            sub_extra: dict[str, Any] = dict(extra or {})
            sub_extra["station"] = {"index": k + 1, "of": n, "x0_mm": st.x0_mm, "x1_mm": st.x1_mm,
                                    "y0_mm": st.y0_mm, "y1_mm": st.y1_mm, "wall": "../.."}
            futures.append(submit(client, _tiled_station, sp, (i0, j0), record.folder, record.grid, cell, motion,
                                  sub_extra, str(tmp / f"{k + 1:02d}"), pure=False, retries=1))
        del plans
        written = []
        for k, f in enumerate(futures):
            written.append(_station_result(f, k, stations[k]))
            if progress:
                progress(f"motion: station {k + 1}/{n} done", 0.75 + 0.2 * (k + 1) / n)
        replace_folder(tmp, out / "stations")
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    entries = [_station_entry(k, st, rep) for k, (st, rep) in enumerate(zip(stations, written))]
    step = max(1, math.ceil(1.0 / picture_scale((h, w))))
    q = record.quality
    sq_all, n_all = q["rmse"] ** 2 * h * w, float(h * w)
    sq_b, n_b = record.bands["sq"], record.bands["n"]
    inside = math.sqrt(sq_b / n_b) if n_b else None
    rest = math.sqrt(max(sq_all - sq_b, 0.0) / (n_all - n_b)) if n_all > n_b else None
    seams = {"bands_mm": [[float(a), float(b)] for a, b in bands], "rmse_in_seams": inside, "rmse_elsewhere": rest,
             "seam_to_elsewhere": inside / rest if inside is not None and rest else None,
             "from": "the tiles' sums (plan.tiles.evaluate_tile)"}
    if y_bands:
        seams["y_bands_mm"] = [[float(a), float(b)] for a, b in y_bands]
    fig = _WallFigures((h, w), ppm, q, seams, record.ink / ppm**2,
                       tile_canvas(Path(record.folder), record.grid, step, "target"),
                       tile_canvas(Path(record.folder), record.grid, step))
    title = (f"{n} station(s), {len(y_bands) + 1} row(s) of {len(bands) + 1}, at most {opts.width_mm:g} x "
             f"{(opts.height_mm or h / ppm):g} mm, the wall planned by tiles\nseams: within {reach:g} mm (the "
             f"largest stroke's radius) of a station's edge")
    if progress:
        progress("writing the job folder", 0.95)
    pieces: tuple = ()
    if picture_tiles:
        folder, grid = record.folder, record.grid
        pieces = picture_tile_files((h, w), ppm, lambda *r: tile_region(folder, grid, "target", r),
                                    lambda *r: np.minimum(tile_region(folder, grid, "canvas", r), 1.0))
    return _wall_folder(out, fig, entries, written, wall_plan.settings, opts, extra or {}, title, True, started,
                        progress, pieces)


def _station_result(future: Any, k: int, st: Any) -> Any:
    """A station's result from the cluster; its failure as one line naming it."""
    try:
        return future.result()
    except InputError:
        raise
    except Exception as e:  # one line naming the station
        reason = str(e).splitlines()[0] if str(e) else ""
        raise ResourceError(f"station {k + 1} ({st.x0_mm:.0f}-{st.x1_mm:.0f} x {st.y0_mm:.0f}-{st.y1_mm:.0f} mm): "
                            f"its motion failed: {type(e).__name__}{': ' + reason if reason else ''}") from None


def _write_wall(out: Path, target: Target, stations: list, finished: list, settings: PlanSettings,
                opts: StationOptions, extra: dict[str, Any], bands: list, y_bands: list, title: str,
                started: float, progress: Progress | None) -> dict[str, Any]:
    """The wall's folder: every station's job under ``out/stations/NN/``, then the wall's pictures and
    report.json (last)."""
    from ..plan import quality

    shape = target.intensity.shape
    ppm = target.px_per_mm
    wall = stitch(stations, shape, ppm)
    seams = seam_figures(target.intensity, wall, ppm, bands, y_bands)
    if progress:
        progress("writing the job folder", 0.95)
    out.mkdir(parents=True, exist_ok=True)
    tmp = temp_folder_for(out / "stations")
    try:
        written = [write_job(tmp / f"{k + 1:02d}", job) for k, job in enumerate(finished)]
        replace_folder(tmp, out / "stations")
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    entries = [_station_entry(k, st, rep) for k, (st, rep) in enumerate(zip(stations, written))]
    return _wall_folder(out, _WallFigures(shape, ppm, quality(wall, target.intensity).as_dict(), seams,
                                          float(target.intensity.sum()) / ppm**2, _reduced(target.intensity),
                                          _reduced(wall)),
                        entries, written, settings, opts, extra, title, bool(y_bands), started, progress)


@dataclass(frozen=True)
class _WallFigures:
    """What the wall's report and pictures need of its target and canvas: the canvas's shape (px) and
    density, the quality against the target, the seam figures, the ink (mm^2), and both pictures at the
    size they are written (reduced past MAX_PICTURE_PX)."""

    shape: tuple[int, int]
    px_per_mm: float
    quality: dict[str, Any]
    seams: dict[str, Any]
    ink_mm2: float
    target_picture: np.ndarray
    wall_picture: np.ndarray


def _wall_folder(out: Path, fig: _WallFigures, entries: list[dict[str, Any]], written: list[dict[str, Any]],
                 settings: PlanSettings, opts: StationOptions, extra: dict[str, Any], title: str, grid: bool,
                 started: float, progress: Progress | None,
                 pieces: tuple[list[tuple[str, bytes]], list[dict[str, Any]]] | tuple = ()) -> dict[str, Any]:
    """The wall's pictures and report.json (last), the stations already in ``out/stations``; ``pieces``: the
    full-size pictures in pieces and their index (:func:`paintcam.job.folder.picture_tile_files`)."""
    from . import plots

    n = len(entries)
    report = _wall_report(fig, settings, opts, entries, written, extra)
    piece_names = []
    if pieces:
        for name, data in pieces[0]:
            atomic_write_bytes(out / name, data)
            piece_names.append(name)
        report["picture_tiles"] = pieces[1]
    if n == 1:
        report["messages"].append(f"the wall ({fig.shape[1] / fig.px_per_mm:g} mm) fits one station of "
                                  f"{opts.width_mm:g} mm: one station, no seam")
    labels = [f"{e['index']:02d}: {e['x0_mm']:.0f}-{e['x1_mm']:.0f} mm, {e['paint_time_s']:,.0f} s"
              if not grid else f"{e['index']:02d}: {e['paint_time_s']:,.0f} s" for e in entries]
    rs, re_ = fig.seams["rmse_in_seams"], fig.seams["rmse_elsewhere"]
    seam_text = f"; RMSE {rs:.4f} in the seams, {re_:.4f} elsewhere" if rs is not None and re_ is not None else ""
    scale = fig.wall_picture.shape[1] / fig.shape[1]
    files = [write_png(out / "target.png", plots.to_gray16(fig.target_picture)).name,
             write_png(out / "preview.png", plots.to_gray8(fig.wall_picture)).name,
             write_figure(out / "stations.png", plots.stations_figure(
                 fig.wall_picture, fig.px_per_mm * scale, [(e["x0_mm"], e["x1_mm"]) for e in entries], labels,
                 title + seam_text, [(e["y0_mm"], e["y1_mm"]) for e in entries])).name]
    report["files"] = sorted(files + piece_names + ["report.json", "stations/"])
    report["compute_s"] = time.perf_counter() - started
    report["plan_compute_s"] = report["compute_s"] - sum(
        (rep.get("execution") or {}).get("compute_s", 0.0) for rep in written)
    report["peak_rss_mb"] = _peak_rss_mb()
    write_json(out / "report.json", report)
    if progress:
        progress("done", 1.0)
    return report


def _station_entry(k: int, st: Any, rep: dict[str, Any]) -> dict[str, Any]:
    ex, cell = rep.get("execution"), rep.get("cell")
    y1 = st.y1_mm if st.y1_mm is not None else rep["canvas"]["height_mm"] + st.y0_mm
    return {"index": k + 1, "folder": f"stations/{k + 1:02d}", "x0_mm": st.x0_mm, "x1_mm": st.x1_mm,
            "y0_mm": st.y0_mm, "y1_mm": y1, "width_mm": st.x1_mm - st.x0_mm, "height_mm": y1 - st.y0_mm, "paint_time_s": rep["paint_time_s"],
            "quality_vs_station_target": rep["quality"],
            "execution_time_s": ex["time_s"] if ex else None,
            "rmse_executed_vs_plan": ex["rmse_vs_plan"] if ex else None,
            "cell_findings": cell["findings_total"] if cell else None,
            "reachable_fraction": cell["reachable_fraction"] if cell else None,
            "compute_s": rep["compute_s"]}


def _wall_layers(reports: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """Per layer (the same strokes in every station): the stroke, and the stations' sums."""
    out = []
    for k, first in enumerate(reports[0]["layers"]):
        same = [r["layers"][k] for r in reports]
        entry = {key: first[key] for key in ("diameter_mm", "sigma_mm", "standoff_mm", "peak_rate_per_s",
                                             "truncation_sigma")}
        for key in ("path_length_mm", "paint_time_s", "paths", "points", "travel_length_mm"):
            entry[key] = sum(la[key] for la in same)
        entry["passes"] = max(la["passes"] for la in same)
        out.append(entry)
    return out


def _wall_report(fig: _WallFigures, settings: PlanSettings, opts: StationOptions, entries: list[dict[str, Any]],
                 reports: list[dict[str, Any]], extra: dict[str, Any]) -> dict[str, Any]:
    h, w = fig.shape
    ppm = fig.px_per_mm
    travel = sum(r["travel_length_mm"] for r in reports)
    report: dict[str, Any] = {
        "canvas": {"width_mm": w / ppm, "height_mm": h / ppm, "px_per_mm": ppm, "width_px": w, "height_px": h},
        "strategy": settings.strategy, "solver": settings.solver, "spray": reports[0]["spray"],
        "vmax_mm_s": settings.vmax_mm_s,
        "station_width_mm": opts.width_mm, "station_overlap_mm": opts.overlap_mm,
        "stations": entries,
        "layers": _wall_layers(reports),
        "paint_time_s": sum(r["paint_time_s"] for r in reports),
        "travel_length_mm": travel,
        "travel_time_s_at_vmax": travel / settings.vmax_mm_s,
        "ink": fig.ink_mm2,
        "quality": fig.quality,
        "seams": fig.seams,
        "messages": [f"station {e['index']}: {m}" for e, r in zip(entries, reports) for m in r["messages"]],
    }
    if all("execution" in r for r in reports):
        # the stations' own motion; moving the robot between stations (rail, lift) is not in it
        report["execution"] = {"time_s": sum(r["execution"]["time_s"] for r in reports),
                               "rmse_vs_plan_max": max(r["execution"]["rmse_vs_plan"] for r in reports)}
        cells = [r["cell"] for r in reports]
        checked = sum(c["checked_points"] for c in cells)
        report["cell"] = {"name": cells[0]["name"], "kind": cells[0]["kind"], "source": cells[0]["source"],
                          "checked_points": checked,
                          "findings_total": sum(c["findings_total"] for c in cells),
                          "counts": {key: sum(c["counts"][key] for c in cells) for key in cells[0]["counts"]},
                          "reachable_fraction": (sum(c["reachable_fraction"] * c["checked_points"] for c in cells)
                                                 / checked if checked else 1.0)}
    report.update(extra)
    return report
