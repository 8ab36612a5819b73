"""Tiled planning (``--tile-px``): the lsq plan of a large canvas as square tiles, solved a block at a time.

**The rule** (block Gauss-Seidel, i.e. multiplicative Schwarz, on the lsq objective of
:mod:`paintcam.plan.lsq`):

- The canvas is cut into tiles ``tile_px`` square (the last row and column smaller). The lines are the
  monolithic plan's own (:func:`paintcam.plan.planner.lsq_paths`); every point belongs to the one tile whose
  core holds it (``floor(x / tile_px)``, ``floor(y / tile_px)``).
- A tile's problem is the lsq objective over its core and a halo around it, with the deposit of every other
  tile's points held fixed: its target is ``T - F``. The halo (:func:`halo_px`) is the largest stroke's
  radius, plus its line spacing, plus 2 px (the bilinear splat): every pixel the tile's points reach is in
  it, so one tile's solve is an exact block step on the whole canvas's objective. One difference: the valve
  rule (:func:`paintcam.plan.lsq.valve_rule`) sees a line cut at a tile's border as two paths.
- Speed mode timed by segments (``PlanSettings.speed_timing``, the default): the variables are the lines'
  segments (:func:`paintcam.plan.lsq.segment_variables`), each owned by the tile that owns its first point;
  a tile's problem holds the points its segments touch (a segment across the border lays half its paint on
  the neighbour's point), and the paint held fixed is every other segment's, on the points around the tile
  and on the tile's own. The ramps (``speed_accel_mm_s2``, ``speed_jerk_mm_s3``) run along each tile's
  pieces of line: a piece starts and ends at its own speed at the tile's border, as a line does at the
  canvas's edge (the shifted grid's tiles hold the last grid's borders inside them, where the ramps see
  them; the last sweep's borders they do not). Timed by points (``speed_timing = "points"``), a point's
  dwell is the variable, without ramps.
- Colours: (tile row mod 2, tile column mod 2). Two tiles of one colour are a whole tile apart, and a tile
  is wider than two halos (checked), so their problems share no pixel: a colour's tiles are solved at once,
  in parallel, then the next colour's with their neighbours' new deposits.
- A sweep is the four colours. The first starts from nothing (each tile's halo unpainted by the tiles not
  yet solved). Every other sweep runs on the grid shifted by half a tile both ways, whose tiles hold the
  last sweep's seams inside them: on hubble_deep_field at 1600 mm in 400 px tiles, three sweeps on one grid
  left the tiled plan 2.7 % above the monolithic RMSE (the pixels within 30 px of a seam 0.035-0.040
  against 0.033), and grid, shifted, grid 1.0 % (0.034-0.035). A later sweep starts each tile's free solve
  from the last one (``LsqSettings.warm_fraction`` of its iterations) and runs the floored solve in full.
  The sweeps stop after ``sweeps``, or when the objective (misfit plus the price of paint time, summed
  over the tiles' cores) changes by less than ``tol`` of itself.

**Files** (in ``folder``, atomic ``.npy``): ``target_G_I_J`` (the target over tile (I, J) of grid G and its
halo), ``canvas_0_I_J`` (the planned paint over a tile's core, unclamped, written by the last evaluation).
The paint held fixed around a tile is laid on the worker from the other tiles' points that reach it and
their dwells, sent with the tile. Given a :class:`PictureTarget`, the workers make the target tiles from
the picture themselves and return each core's ink mask, from which the client cuts the lines: the client
then holds the picture, the mask (one byte a pixel), the lines and the dwells, never the target or a
canvas. The last evaluation sums the whole canvas's quality (:func:`paintcam.plan.canvas.quality`'s
figures, SSIM from each tile's map over its core and halo) and the squared error in bands given by the
caller (a grid of stations' seams); :func:`tile_region` and :func:`tile_canvas` read parts of the target and
the canvas back, and reduced pictures of them.

The work itself runs wherever ``submit`` sends it: :func:`plan_tiled` takes a ``dask.distributed`` client
(:func:`paintcam.base.cluster.cluster`). The functions it sends, :func:`solve_tile` and
:func:`evaluate_tile`, read and write only the tile files and take what all tiles share
(:class:`TileCommon`) once, scattered to every worker.
"""

from __future__ import annotations

import io
import math
import resource
import time
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from ..base import InputError, ResourceError, atomic_write_bytes, cluster_figures, submit
from .canvas import TOLERANCE, deposit
from .lsq import LsqRecord, LsqSettings, Segments, segment_variables, solve_lsq
from .paths import region_mask
from .planner import Plan, PlanSettings, lsq_lines, lsq_settings, segment_layers, speed_layers, validate_settings
from .spray import SprayProfile, Stroke, stroke_kernel
from .target import Target, canvas_region

__all__ = ["PictureTarget", "TileGrid", "TiledRecord", "halo_px", "plan_tiled", "predicted_wall_s", "tile_canvas",
           "tile_region", "validate_tiles"]

Progress = Callable[[str, float], None]
MIN_TILE_PX = 64


@dataclass(frozen=True)
class TileGrid:
    """Square tiles of ``tile`` px over an ``height`` x ``width`` canvas, each solved over its core and a
    ``halo`` around it."""

    height: int
    width: int
    tile: int
    halo: int
    offset: int = 0      # the grid shifted this many pixels left and down (0 <= offset < tile): its first
                         # row and column of tiles are ``tile - offset`` wide

    @property
    def rows(self) -> int:
        return math.ceil((self.height + self.offset) / self.tile)

    @property
    def cols(self) -> int:
        return math.ceil((self.width + self.offset) / self.tile)

    def indices(self) -> list[tuple[int, int]]:
        return [(i, j) for i in range(self.rows) for j in range(self.cols)]

    def core(self, i: int, j: int) -> tuple[int, int, int, int]:
        """Rows ``y0:y1`` and columns ``x0:x1`` of tile (i, j)'s core."""
        t, o = self.tile, self.offset
        return (max(0, i * t - o), min(self.height, (i + 1) * t - o), max(0, j * t - o),
                min(self.width, (j + 1) * t - o))

    def ext(self, i: int, j: int) -> tuple[int, int, int, int]:
        """The core and its halo, within the canvas."""
        y0, y1, x0, x1 = self.core(i, j)
        h = self.halo
        return max(0, y0 - h), min(self.height, y1 + h), max(0, x0 - h), min(self.width, x1 + h)

    @staticmethod
    def colour(i: int, j: int) -> int:
        return (i % 2) * 2 + j % 2

    def owner(self, uv: np.ndarray) -> np.ndarray:
        """The tile (``i * cols + j``) of every point ``uv`` (continuous pixels: x, y)."""
        i = np.clip(np.floor((uv[:, 1] + self.offset) / self.tile).astype(np.int64), 0, self.rows - 1)
        j = np.clip(np.floor((uv[:, 0] + self.offset) / self.tile).astype(np.int64), 0, self.cols - 1)
        return i * self.cols + j

    def neighbours(self, i: int, j: int) -> list[tuple[int, int]]:
        """The tiles whose halo reaches into (i, j)'s (the 3 x 3 block around it, itself included)."""
        return [(a, b) for a in range(max(0, i - 1), min(self.rows, i + 2))
                for b in range(max(0, j - 1), min(self.cols, j + 2))]

    def seam_mask(self, i: int, j: int) -> np.ndarray:
        """Bool over tile (i, j)'s core: the pixels within a halo of a border it shares with another tile."""
        y0, y1, x0, x1 = self.core(i, j)
        yy = np.arange(y0, y1)[:, None]
        xx = np.arange(x0, x1)[None, :]
        near = np.zeros((y1 - y0, x1 - x0), bool)
        h = self.halo
        if i > 0:
            near |= yy < y0 + h
        if i < self.rows - 1:
            near |= yy >= y1 - h
        if j > 0:
            near |= xx < x0 + h
        if j < self.cols - 1:
            near |= xx >= x1 - h
        return near


def halo_px(strokes: list[Stroke], spacings_sigma: list[float], px_per_mm: float) -> int:
    """The halo a tile needs: the largest stroke's radius, plus its line spacing, plus 2 px (pixels)."""
    return max(math.ceil(st.radius_mm * px_per_mm + sp * st.sigma_mm * px_per_mm) + 2
               for st, sp in zip(strokes, spacings_sigma))


@dataclass(frozen=True)
class PictureTarget:
    """A target not made whole: the picture (float gray, row 0 at the top, as :func:`load_gray` gives it)
    and the canvas it is resampled onto, ``height`` x ``width`` px at ``px_per_mm``. :func:`plan_tiled` has
    the workers make each tile's target from it (:func:`paintcam.plan.target.canvas_region`), so that
    neither the client nor a worker holds the whole canvas."""

    gray: np.ndarray
    height: int
    width: int
    px_per_mm: float


def validate_tiles(tile_px: int, settings: PlanSettings) -> None:
    if not (isinstance(tile_px, int) and tile_px >= MIN_TILE_PX):
        raise InputError(f"--tile-px must be a whole number of pixels >= {MIN_TILE_PX}, not {tile_px!r}")
    if settings.solver != "lsq" or settings.strategy != "layered":
        raise InputError("--tile-px plans the lsq solver's layered plan: use --solver lsq --strategy layered")
    if settings.modulate != "speed":
        raise InputError("--tile-px plans speed mode; flow mode (--modulate flow) is not tiled yet: plan it in "
                         "one piece")


@dataclass(frozen=True)
class TileCommon:
    """What every tile's solve shares (scattered to the workers once)."""

    grids: tuple[TileGrid, ...]
    folder: str
    strokes: tuple[Stroke, ...]
    px_per_mm: float
    vmax_px_s: float
    lsq: LsqSettings
    valve_s: tuple[float, float]
    ramp_accel_px_s2: float = math.inf       # speed mode timed by segments: the ramps (solve_lsq)
    ramp_jerk_px_s3: float = math.inf
    ramp_window_px: tuple[float, ...] | None = None


@dataclass(frozen=True)
class TileJob:
    """One tile of grid ``grid``: per layer its points (continuous canvas pixels), their arc length (px),
    where each of its pieces of line starts (local offsets), the free solve to start from (or None), and the
    other tiles' points whose strokes reach it with their dwells (s): the paint held fixed."""

    grid: int
    index: tuple[int, int]
    uv: tuple[np.ndarray, ...]
    ds: tuple[np.ndarray, ...]
    offsets: tuple[np.ndarray, ...]
    warm: np.ndarray | None
    fixed_uv: tuple[np.ndarray, ...]
    fixed_dwell: tuple[np.ndarray, ...]
    columns: tuple[Any, ...] | None = None   # timed by segments: per layer the tile's points x its segments
                                             # (``uv`` the points, ``ds`` and ``offsets`` the segments')


@dataclass
class TiledRecord:
    """What the tiled plan did: per sweep its objective, RMSE against the target (whole, in the seams,
    elsewhere) and wall time; per tile solve its sweep, grid, colour, time, points and the worker's peak
    memory."""

    grid: TileGrid
    sweeps: list[dict[str, float]] = field(default_factory=list)
    tasks: list[dict[str, Any]] = field(default_factory=list)
    stop: str = ""
    client: dict[str, Any] = field(default_factory=dict)
    wall_s: float = 0.0
    folder: str = ""                                         # the tile files (the caller removes them)
    quality: dict[str, float | None] = field(default_factory=dict)   # the final canvas, as Quality.as_dict()
    bands: dict[str, float] = field(default_factory=dict)    # squared error and pixels in ``bands_px``
    ink: float = 0.0                                         # the target's sum of intensity (px)
    speed_timing: str = "points"                             # what the tiles timed: "segments" or "points"

    @property
    def peak_worker_bytes(self) -> int:
        return max((t["peak_rss_bytes"] for t in self.tasks), default=0)

    def as_dict(self) -> dict[str, Any]:
        g = self.grid
        return {"tile_px": g.tile, "halo_px": g.halo, "grid": [g.rows, g.cols], "shift_px": g.tile // 2,
                "sweeps": self.sweeps, "stop": self.stop, "tile_solves": self.tasks, "cluster": self.client,
                "peak_worker_rss_bytes": self.peak_worker_bytes, "wall_s": self.wall_s,
                "speed_timing": self.speed_timing if self.speed_timing == "points" else
                "segments, ramps along each tile's pieces of line"}


def _save(path: Path, array: np.ndarray) -> None:
    buf = io.BytesIO()
    np.save(buf, array, allow_pickle=False)
    atomic_write_bytes(path, buf.getvalue())


def _name(kind: str, g: int, i: int, j: int) -> str:
    return f"{kind}_{g}_{i}_{j}.npy"


def _paint(uvs: tuple[np.ndarray, ...], dwells: tuple[np.ndarray, ...], strokes: tuple[Stroke, ...], ppm: float,
           origin: tuple[int, int], shape: tuple[int, int]) -> np.ndarray:
    """The deposit on a region (``origin`` = its first row and column, ``shape``) of points ``uvs`` (canvas
    pixels) with ``dwells``, every layer: laid on the region padded by each stroke's reach, so that a point
    outside it paints into it as on the canvas, then cut to it."""
    out = np.zeros(shape, np.float32)
    for uv, dwell, st in zip(uvs, dwells, strokes):
        if not len(uv):
            continue
        kernel = stroke_kernel(st, ppm)
        pad = kernel.shape[0] // 2 + 2
        shift = np.array([origin[1] - pad, origin[0] - pad], np.float64)
        big = deposit(np.asarray(uv, np.float64) - shift, dwell, kernel, (shape[0] + 2 * pad, shape[1] + 2 * pad))
        out += big[pad:pad + shape[0], pad:pad + shape[1]]
    return out


def _peak_rss_bytes() -> int:
    return int(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss) * 1024


def solve_tile(job: TileJob, common: TileCommon) -> dict[str, Any]:
    """Solve tile ``job.index`` of grid ``job.grid`` with the other tiles' paint held fixed; returns its dwells
    and spray masks per layer, its free solve, and its figures."""
    started = time.perf_counter()
    i, j = job.index
    g = common.grids[job.grid]
    y0, y1, x0, x1 = g.ext(i, j)
    shape = (y1 - y0, x1 - x0)
    shift = np.array([x0, y0], np.float64)
    uvs = [np.asarray(uv, np.float64) - shift for uv in job.uv]
    n = sum(len(u) for u in uvs)
    if n == 0:
        dwells, ons, record = [np.zeros(len(d)) for d in job.ds], [np.zeros(len(d), bool) for d in job.ds], LsqRecord()
    else:
        target = np.load(Path(common.folder) / _name("target", job.grid, i, j))
        fixed = _paint(job.fixed_uv, job.fixed_dwell, common.strokes, common.px_per_mm, (y0, x0), shape)
        dwells, ons, record = solve_lsq(target - fixed, uvs, list(job.ds), list(common.strokes), common.px_per_mm,
                                        common.vmax_px_s, common.lsq, path_offsets=list(job.offsets),
                                        valve_s=common.valve_s, warm=job.warm,
                                        columns=None if job.columns is None else list(job.columns),
                                        ramp_accel_px_s2=common.ramp_accel_px_s2 if job.columns is not None
                                        else math.inf, ramp_jerk_px_s3=common.ramp_jerk_px_s3,
                                        ramp_window_px=common.ramp_window_px)
    return {"index": (i, j), "dwell": [np.asarray(d, np.float32) for d in dwells], "on": list(ons),
            "free": record.free_dwell, "seconds": time.perf_counter() - started, "points": n,
            "peak_rss_bytes": _peak_rss_bytes()}


def make_target_tile(gray: np.ndarray, shape: tuple[int, int], grids: tuple[TileGrid, ...], grid: int,
                     index: tuple[int, int], folder: str, tolerance: float) -> dict[str, Any]:
    """Write ``target_G_I_J``, the target over tile ``index`` of grid ``grid`` and its halo, made from the
    picture ``gray`` (:func:`paintcam.plan.target.canvas_region`); for the first grid, also return the
    tile's core ink mask (``I >= tolerance``, bit-packed) and ink (the sum of its intensity)."""
    i, j = index
    g = grids[grid]
    e0, e1, u0, u1 = g.ext(i, j)
    target = canvas_region(gray, shape, (e0, e1, u0, u1))
    _save(Path(folder) / _name("target", grid, i, j), target)
    if grid != 0:
        return {"index": index}
    y0, y1, x0, x1 = g.core(i, j)
    core = target[y0 - e0:y1 - e0, x0 - u0:x1 - u0]
    return {"index": index, "mask": np.packbits(core >= tolerance), "ink": float(core.sum(dtype=np.float64))}


SSIM_WIN = 7   # paintcam.plan.canvas.quality's window


def evaluate_tile(index: tuple[int, int], uvs: tuple[np.ndarray, ...], dwells: tuple[np.ndarray, ...],
                  common: TileCommon, full: bool = False,
                  bands_px: tuple[tuple[tuple[float, float], ...], tuple[tuple[float, float], ...]] = ((), ()),
                  ) -> dict[str, float]:
    """Tile ``index``'s core canvas (of the first grid; the paint of every point that reaches it, clamped at
    1) against the target: the misfit of the objective and the squared error, over the seams and elsewhere.
    ``full`` (the last evaluation): also the sums of :func:`paintcam.plan.canvas.quality`'s figures (SSIM
    from its map over the core and halo, so the tile's border is not a border of the map), the squared
    error in ``bands_px`` (x bands, y bands: ``[a, b)`` px, whole columns and rows: the seams of a grid of
    stations), and write ``canvas_0_I_J``, the core's paint unclamped."""
    i, j = index
    g = common.grids[0]
    y0, y1, x0, x1 = g.core(i, j)
    e0, e1, u0, u1 = g.ext(i, j) if full else (y0, y1, x0, x1)
    folder = Path(common.folder)
    paint = _paint(uvs, dwells, common.strokes, common.px_per_mm, (e0, u0), (e1 - e0, u1 - u0))
    canvas_ext = np.minimum(paint, 1.0)
    t0, _, v0, _ = g.ext(i, j)
    target_ext = np.load(folder / _name("target", 0, i, j))[e0 - t0:e1 - t0, u0 - v0:u1 - v0]
    core = (slice(y0 - e0, y1 - e0), slice(x0 - u0, x1 - u0))
    canvas, target = canvas_ext[core], target_ext[core]
    r = canvas.astype(np.float64) - target
    w = np.where(r > 0, common.lsq.over_weight, 1.0)
    seam = g.seam_mask(i, j)
    sq = r * r
    out = {"misfit": float(0.5 * (w * sq).sum() / common.px_per_mm ** 2), "sq": float(sq.sum()),
           "n": float(sq.size), "sq_seam": float(sq[seam].sum()), "n_seam": float(seam.sum()),
           "over": float((r > TOLERANCE).sum())}
    if not full:
        return out
    from skimage.metrics import structural_similarity

    _save(folder / _name("canvas", 0, i, j), paint[core].astype(np.float32))
    out["excess"] = float(np.maximum(r, 0.0).sum())
    pad = (SSIM_WIN - 1) // 2
    yy = np.arange(y0, y1)[:, None]
    xx = np.arange(x0, x1)[None, :]
    inner = (yy >= pad) & (yy < g.height - pad) & (xx >= pad) & (xx < g.width - pad)
    if min(canvas_ext.shape) >= SSIM_WIN and inner.any():
        _, smap = structural_similarity(canvas_ext.astype(np.float64), target_ext.astype(np.float64),
                                        data_range=1.0, win_size=SSIM_WIN, full=True)
        out["ssim_sum"], out["ssim_n"] = float(smap[core][inner].sum()), float(inner.sum())
    cx, cy = (xx + 0.5), (yy + 0.5)
    band = np.zeros(canvas.shape, bool)
    for a, b in bands_px[0]:
        band |= (cx >= a) & (cx < b)
    for a, b in bands_px[1]:
        band |= (cy >= a) & (cy < b)
    out["sq_band"], out["n_band"] = float(sq[band].sum()), float(band.sum())
    return out


def tile_region(folder: str | Path, grid: TileGrid, kind: str, region: tuple[int, int, int, int]) -> np.ndarray:
    """Rows ``y0:y1`` and columns ``x0:x1`` of the canvas assembled from the first grid's tile files:
    ``kind`` "target" (written with each tile's halo) or "canvas" (the planned paint, unclamped, written by
    the last evaluation)."""
    y0, y1, x0, x1 = region
    out = np.zeros((y1 - y0, x1 - x0), np.float32)
    for i, j in grid.indices():
        c0, c1, d0, d1 = grid.core(i, j)
        a0, a1, b0, b1 = max(y0, c0), min(y1, c1), max(x0, d0), min(x1, d1)
        if a0 >= a1 or b0 >= b1:
            continue
        f0, _, g0, _ = grid.ext(i, j) if kind == "target" else (c0, c1, d0, d1)
        tile = np.load(Path(folder) / _name(kind, 0, i, j), mmap_mode="r")
        out[a0 - y0:a1 - y0, b0 - x0:b1 - x0] = tile[a0 - f0:a1 - f0, b0 - g0:b1 - g0]
    return out


def _pieces(owner: np.ndarray, offsets: np.ndarray, tile: int) -> tuple[np.ndarray, np.ndarray]:
    """The points of one tile (global indices, in order) and where each of its pieces of line starts."""
    idx = np.flatnonzero(owner == tile).astype(np.int32)
    if len(idx) == 0:
        return idx, np.zeros(1, np.int64)
    path = np.searchsorted(offsets, idx, side="right") - 1
    cut = np.flatnonzero((np.diff(path) != 0) | (np.diff(idx) != 1)) + 1
    return idx, np.concatenate([[0], cut, [len(idx)]]).astype(np.int64)


class _Points:
    """Every layer's points, binned by the tiles of one grid: which reach a region, fast."""

    def __init__(self, xy: list[np.ndarray], grid: TileGrid, reach_px: list[float]):
        self.xy, self.grid, self.reach = xy, grid, reach_px
        # 4-byte indices: the client holds these for every point of a façade (tens of millions)
        self.owner = [grid.owner(p).astype(np.int32) for p in xy]
        self.by_tile = []
        for o in self.owner:
            order = np.argsort(o, kind="stable").astype(np.int32)
            starts = np.searchsorted(o[order], np.arange(grid.rows * grid.cols + 1))
            self.by_tile.append((order, starts))

    def near(self, k: int, region: tuple[int, int, int, int], block: list[tuple[int, int]],
             skip: int | None) -> np.ndarray:
        """Indices of layer ``k``'s points in the tiles of ``block`` (but ``skip``) whose stroke reaches
        ``region`` (rows y0:y1, columns x0:x1)."""
        order, starts = self.by_tile[k]
        cols = self.grid.cols
        parts = [order[starts[a * cols + b]:starts[a * cols + b + 1]] for a, b in block if a * cols + b != skip]
        idx = np.concatenate(parts) if parts else np.zeros(0, np.int64)
        y0, y1, x0, x1 = region
        r = self.reach[k]
        p = self.xy[k][idx]
        keep = (p[:, 0] > x0 - r) & (p[:, 0] < x1 + r) & (p[:, 1] > y0 - r) & (p[:, 1] < y1 + r)
        return np.sort(idx[keep])


def plan_tiled(target: Target | PictureTarget, profile: SprayProfile, settings: PlanSettings, tile_px: int,
               client: Any, folder: Path, sweeps: int = 3, tol: float = 1e-3, progress: Progress | None = None,
               retries: int = 2,
               bands_px: tuple[tuple[tuple[float, float], ...], tuple[tuple[float, float], ...]] = ((), ()),
               ) -> tuple[Plan, TiledRecord]:
    """Plan ``target`` by tiles of ``tile_px`` on ``client`` (a ``dask.distributed.Client``), the tile files in
    ``folder`` (made if missing; left for the caller to remove); at most ``sweeps`` sweeps, fewer once the
    objective changes by less than ``tol`` of itself. Every other sweep runs on the grid shifted by half a
    tile, whose tiles hold the last sweep's seams inside them. A :class:`PictureTarget` is made tile by tile
    on the workers; the client then holds the ink mask the lines are cut from (one byte a pixel), never the
    target or a canvas. The last evaluation gives the record's ``quality`` of the whole canvas, and its
    squared error in ``bands_px`` (see :func:`evaluate_tile`). Returns the plan (the lines and dwells of
    every tile, as one :class:`Plan`) and the record."""
    from dask.distributed import as_completed

    started = time.perf_counter()
    validate_settings(settings)
    validate_tiles(tile_px, settings)
    if not (isinstance(sweeps, int) and sweeps >= 1):
        raise InputError(f"--sweeps must be a whole number >= 1, not {sweeps!r}")
    strokes = [profile.stroke_for_diameter(d) for d in settings.strokes_mm]
    ppm = target.px_per_mm
    spacings = [settings.large_spacing_sigma] * (len(strokes) - 1) + [settings.spacing_sigma]
    h, w = target.intensity.shape if isinstance(target, Target) else (target.height, target.width)
    halo = halo_px(strokes, spacings, ppm)
    grids = (TileGrid(h, w, tile_px, halo), TileGrid(h, w, tile_px, halo, tile_px // 2))
    grid = grids[0]
    if grid.rows * grid.cols > 1 and tile_px < 2 * grid.halo:
        raise InputError(f"--tile-px {tile_px} is narrower than two halos ({2 * grid.halo} px: the "
                         f"{max(s.diameter_mm for s in strokes):g} mm stroke's reach and line spacing at "
                         f"{ppm:g} px/mm on each side); give at least {2 * grid.halo}")
    used = grids if sweeps > 1 and grid.rows * grid.cols > 1 else grids[:1]
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    for old in folder.glob("*.npy"):
        old.unlink()
    if isinstance(target, Target):
        for gi, g in enumerate(used):
            for i, j in g.indices():
                y0, y1, x0, x1 = g.ext(i, j)
                _save(folder / _name("target", gi, i, j), target.intensity[y0:y1, x0:x1].astype(np.float32))
        mask = region_mask(target.intensity, settings.tolerance, None)
        ink = float(target.intensity.sum(dtype=np.float64))
    else:
        if progress:
            progress("the target's tiles", 0.0)
        mask, ink = _target_tiles(client, target, used, folder, settings.tolerance, retries)
    paths, _ = lsq_lines(mask, strokes, settings, ppm)
    del mask
    lsq = lsq_settings(settings)
    # timed by segments (the lsq lines are open): the variables are the segments, owned by their first point's tile
    by_segments = settings.speed_timing == "segments"
    segs: list[Segments] | None = [segment_variables(tp.xy, tp.offsets) for tp in paths] if by_segments else None
    ramp = settings.speed_accel_mm_s2
    jerk = settings.speed_jerk_mm_s3
    common = TileCommon(used, str(folder), tuple(strokes), ppm, settings.vmax_mm_s * ppm, lsq,
                        (profile.min_on_s, profile.min_off_s),
                        math.inf if ramp is None else ramp * ppm, math.inf if jerk is None else jerk * ppm,
                        tuple(settings.speed_window_sigma * st.sigma_mm * ppm for st in strokes))
    warm_common = replace(common, lsq=replace(lsq, warm_fraction=WARM_FRACTION))
    shared = client.scatter(common, broadcast=True)
    shared_warm = client.scatter(warm_common, broadcast=True)
    xy = [tp.xy for tp in paths]
    ds_all = [sg.length for sg in segs] if segs is not None else [tp.step_lengths() for tp in paths]
    reach = [st.radius_mm * ppm + 2.0 for st in strokes]
    binned = [_Points(xy, g, reach) for g in used]
    if segs is not None:
        csc = [sg.columns.tocsc() for sg in segs]
        members = [{(i, j): [_pieces(o[sg.start], sg.offsets, i * g.cols + j) for o, sg in zip(b.owner, segs)]
                    for i, j in g.indices()} for g, b in zip(used, binned)]
    else:
        members = [{(i, j): [_pieces(o, tp.offsets, i * g.cols + j) for o, tp in zip(b.owner, paths)]
                    for i, j in g.indices()} for g, b in zip(used, binned)]
    # the variables (points' dwells, or segments' times) and their spray masks; ``point_dwell`` the points'
    dwells = [np.zeros(len(d)) for d in ds_all]
    ons = [np.zeros(len(d), bool) for d in ds_all]

    def point_dwell() -> list[np.ndarray]:
        if segs is None:
            return dwells
        return [sg.columns @ np.where(on, d, 0.0) for sg, d, on in zip(segs, dwells, ons)]
    free: list[np.ndarray] | None = None
    record = TiledRecord(grid, folder=str(folder), ink=ink)
    record.client = cluster_figures(client)
    total_tasks = sum(len(used[(k - 1) % len(used)].indices()) for k in range(1, sweeps + 1))
    done = 0
    last_objective = None
    for sweep in range(1, sweeps + 1):
        t_sweep = time.perf_counter()
        gi = (sweep - 1) % len(used)
        g, b = used[gi], binned[gi]
        for colour in range(4):
            futures = {}
            at_points = point_dwell()
            for i, j in [ij for ij in g.indices() if g.colour(*ij) == colour]:
                own = members[gi][(i, j)]
                fixed = [b.near(k, g.ext(i, j), g.neighbours(i, j), i * g.cols + j) for k in range(len(paths))]
                warm = None if free is None else np.concatenate([free[k][ix] for k, (ix, _) in enumerate(own)])
                if segs is None:
                    job = TileJob(gi, (i, j), tuple(xy[k][ix] for k, (ix, _) in enumerate(own)),
                                  tuple(ds_all[k][ix] for k, (ix, _) in enumerate(own)), tuple(off for _, off in own),
                                  warm, tuple(xy[k][f] for k, f in enumerate(fixed)),
                                  tuple(dwells[k][f].astype(np.float32) for k, f in enumerate(fixed)))
                else:
                    tile = i * g.cols + j
                    mine = [order[starts[tile]:starts[tile + 1]] for order, starts in b.by_tile]
                    job = _segment_job(gi, (i, j), own, mine, xy, ds_all, csc, dwells, ons, at_points, fixed, warm)
                fut = submit(client, solve_tile, job, shared if warm is None else shared_warm, retries=retries,
                             pure=False, key=f"tile-{sweep}-{i}-{j}-{time.time_ns()}")
                futures[fut] = (i, j)
            for fut in as_completed(list(futures)):
                i, j = futures[fut]
                try:
                    out = fut.result()
                except Exception as e:  # a tile that failed after its retries: one line naming it
                    for other in futures:
                        other.cancel()
                    y0, y1, x0, x1 = g.core(i, j)
                    reason = str(e).splitlines()[0] if str(e) else ""
                    raise ResourceError(f"tile ({i}, {j}) (rows {y0}-{y1}, columns {x0}-{x1} px) failed after "
                                        f"{retries} retries: {type(e).__name__}{': ' + reason if reason else ''}"
                                        ) from None
                at = 0
                for k, (ix, _) in enumerate(members[gi][(i, j)]):
                    dwells[k][ix] = out["dwell"][k]
                    ons[k][ix] = out["on"][k]
                    if out["free"] is not None:
                        if free is None:
                            free = [np.zeros(len(d), np.float32) for d in ds_all]
                        free[k][ix] = out["free"][at:at + len(ix)]
                    at += len(ix)
                record.tasks.append({"sweep": sweep, "grid": gi, "tile": [i, j], "colour": colour,
                                     "seconds": round(out["seconds"], 3), "points": out["points"],
                                     "peak_rss_bytes": out["peak_rss_bytes"]})
                done += 1
                if progress:
                    progress(f"sweep {sweep}/{sweeps}: tile {done - sum(1 for t in record.tasks if t['sweep'] < sweep)}"
                             f"/{len(g.indices())}", done / total_tasks)
        figures = _evaluate(client, shared, grid, binned[0], xy, point_dwell())
        paint = float(sum(d.sum() for d in point_dwell()))
        objective = figures["misfit"] + lsq.time_weight * paint
        n_else = figures["n"] - figures["n_seam"]
        record.sweeps.append({
            "sweep": sweep, "grid_shift_px": g.offset, "objective": objective, "paint_time_s": paint,
            "rmse": math.sqrt(figures["sq"] / figures["n"]),
            "rmse_seams": math.sqrt(figures["sq_seam"] / figures["n_seam"]) if figures["n_seam"] else 0.0,
            "rmse_elsewhere": math.sqrt((figures["sq"] - figures["sq_seam"]) / n_else) if n_else else 0.0,
            "overpaint_fraction": figures["over"] / figures["n"], "wall_s": time.perf_counter() - t_sweep})
        if last_objective is not None and abs(last_objective - objective) <= tol * abs(objective):
            record.stop = f"objective changed by {abs(last_objective - objective) / abs(objective):.2e} < {tol:g}"
            break
        last_objective = objective
    if not record.stop:
        record.stop = f"{len(record.sweeps)} sweeps"
    if progress:
        progress("the canvas's figures", 1.0)
    figures = _evaluate(client, shared, grid, binned[0], xy, point_dwell(), full=True, bands_px=bands_px)
    record.quality = _quality(figures)
    record.bands = {"sq": figures["sq_band"], "n": figures["n_band"]}
    record.speed_timing = "segments" if segs is not None else "points"
    if segs is not None:
        layers = segment_layers(strokes, paths, spacings, segs, dwells, ons, (), settings, ppm)
    else:
        layers = speed_layers(strokes, paths, spacings, dwells, ons, (), settings, ppm)
    record.wall_s = time.perf_counter() - started
    plan = Plan(w, h, ppm, tuple(layers), settings, profile.name, None)
    return plan, record


def _segment_job(gi: int, index: tuple[int, int], own: list, own_points: list[np.ndarray], xy: list[np.ndarray],
                 lengths: list[np.ndarray], csc: list[Any], times: list[np.ndarray], ons: list[np.ndarray],
                 at_points: list[np.ndarray], near: list[np.ndarray], warm: np.ndarray | None) -> TileJob:
    """A tile's job timed by segments: per layer the points its segments ``own`` touch, its segments' lengths
    and local offsets, the map between them, and the paint of every other segment held fixed: on the other
    tiles' points around the tile (``near``) and on the tile's own points (``own_points``), each point's
    paint less what the tile's segments lay there."""
    uv, ds, offs, cols, fixed_uv, fixed_dwell = [], [], [], [], [], []
    for k, (ix, off) in enumerate(own):
        c = csc[k][:, ix]
        pts = np.unique(c.indices).astype(np.int64)
        local = c[pts, :].tocsr()
        held = np.union1d(near[k], own_points[k]).astype(np.int64)
        other = at_points[k][held].astype(np.float64)
        mine = local @ np.where(ons[k][ix], times[k][ix], 0.0)
        at = np.searchsorted(held, pts)
        inside = (at < len(held)) & (held[np.minimum(at, len(held) - 1)] == pts)
        other[at[inside]] -= mine[inside]
        keep = other > 1e-12
        uv.append(xy[k][pts])
        ds.append(lengths[k][ix])
        offs.append(off)
        cols.append(local)
        fixed_uv.append(xy[k][held[keep]])
        fixed_dwell.append(other[keep].astype(np.float32))
    return TileJob(gi, index, tuple(uv), tuple(ds), tuple(offs), warm, tuple(fixed_uv), tuple(fixed_dwell),
                   tuple(cols))


WARM_FRACTION = 0.34   # a tile's later sweeps: its free solve from its last one, for this fraction of its
                       # iterations (as the weight search's warm start, paintcam.plan.schedule)


def _target_tiles(client: Any, target: PictureTarget, grids: tuple[TileGrid, ...], folder: Path, tolerance: float,
                  retries: int) -> tuple[np.ndarray, float]:
    """Every grid's target tiles, made on the workers from the picture (scattered once); returns the ink
    mask (uint8, the canvas frame) and the ink."""
    gray = client.scatter(target.gray, broadcast=True)
    shape = (target.height, target.width)
    futures = [submit(client, make_target_tile, gray, shape, grids, gi, ij, str(folder), tolerance, pure=False,
                      retries=retries) for gi, g in enumerate(grids) for ij in g.indices()]
    mask = np.zeros(shape, np.uint8)
    ink = 0.0
    g = grids[0]
    for f in futures:
        out = f.result()
        if "mask" not in out:
            continue
        y0, y1, x0, x1 = g.core(*out["index"])
        n = (y1 - y0) * (x1 - x0)
        mask[y0:y1, x0:x1] = np.unpackbits(out["mask"], count=n).reshape(y1 - y0, x1 - x0)
        ink += out["ink"]
    return mask, ink


def _quality(f: dict[str, float]) -> dict[str, float | None]:
    """:func:`paintcam.plan.canvas.quality`'s figures (as its ``as_dict``) from the tiles' sums."""
    mse = f["sq"] / f["n"]
    return {"rmse": math.sqrt(mse), "psnr_db": None if mse == 0 else 10.0 * math.log10(1.0 / mse),
            "ssim": f["ssim_sum"] / f["ssim_n"] if f.get("ssim_n") else None,
            "overpaint_fraction": f["over"] / f["n"], "mean_positive_excess": f["excess"] / f["n"],
            "gop": f["excess"]}


def _evaluate(client: Any, shared: Any, grid: TileGrid, binned: _Points, xy: list[np.ndarray],
              dwells: list[np.ndarray], full: bool = False,
              bands_px: tuple[tuple[tuple[float, float], ...], tuple[tuple[float, float], ...]] = ((), ()),
              ) -> dict[str, float]:
    futures = []
    for i, j in grid.indices():
        region = grid.ext(i, j) if full else grid.core(i, j)
        near = [binned.near(k, region, grid.neighbours(i, j), None) for k in range(len(xy))]
        futures.append(submit(client, evaluate_tile, (i, j), tuple(xy[k][f] for k, f in enumerate(near)),
                              tuple(dwells[k][f].astype(np.float32) for k, f in enumerate(near)), shared,
                              full, bands_px, pure=False, retries=2))
    total: dict[str, float] = {}
    for f in futures:
        for k, v in f.result().items():
            total[k] = total.get(k, 0.0) + v
    return total


def predicted_wall_s(tasks: list[dict[str, Any]], workers: int) -> float:
    """The wall time the tile solves' times (``TiledRecord.tasks``) predict on ``workers`` workers: per sweep
    and colour, the tiles longest first, each to the worker free soonest (the colours run one after
    another). ``workers`` 0: as many workers as tiles, the critical path of the colour order."""
    import heapq

    total = 0.0
    for key in sorted({(t["sweep"], t["colour"]) for t in tasks}):
        times = sorted((t["seconds"] for t in tasks if (t["sweep"], t["colour"]) == key), reverse=True)
        if workers <= 0:
            total += times[0]
            continue
        free = [0.0] * min(workers, len(times))
        for t in times:
            heapq.heappush(free, heapq.heappop(free) + t)
        total += max(free)
    return total


def tile_canvas(folder: Path, grid: TileGrid, step: int = 1, kind: str = "canvas") -> np.ndarray:
    """The canvas (clamped at 1) or, with ``kind`` "target", the target, assembled from the first grid's
    tile files at every ``step``-th pixel: a reduced picture of a wall too large for one array at full
    size."""
    out = np.zeros((math.ceil(grid.height / step), math.ceil(grid.width / step)), np.float32)
    for i, j in grid.indices():
        y0, y1, x0, x1 = grid.core(i, j)
        f0, _, g0, _ = grid.ext(i, j) if kind == "target" else (y0, y1, x0, x1)
        c = np.load(Path(folder) / _name(kind, 0, i, j), mmap_mode="r")
        ys = np.arange(math.ceil(y0 / step) * step, y1, step)
        xs = np.arange(math.ceil(x0 / step) * step, x1, step)
        out[np.ix_(ys // step, xs // step)] = c[np.ix_(ys - f0, xs - g0)]
    return np.minimum(out, 1.0) if kind == "canvas" else out
