"""Tiled against monolithic: one picture planned by tiles on a local Dask cluster and in one piece.

    python benchmarks/tiles.py PICTURE WIDTH_MM TILE_PX [--ppm 1] [--sweeps 3] [--workers 2] [--strokes 81,27,9]
                               [--no-mono] [--crop W:H] [--timing segments|points] [--accel 5000] [--motion]

Prints one JSON line per plan and a Markdown table: wall time, peak memory (the client; each worker's from
its tiles), RMSE against the target (whole canvas, in the seams: within a halo of a border two tiles share,
and elsewhere), paint time, and the tiled canvas against the monolithic one in the seams and elsewhere; then
the objective and RMSE after each sweep, and the tiles' solve times. The tiled plan runs first, so the peak
memory printed for it is the client's alone. Run it alone on the machine. ``--timing`` and ``--accel``
(mm/s^2; 0: no ramps) are speed mode's timing and ramps, by default what a job on the default gantry plans;
``--motion`` also runs each plan through the default gantry's motion (its loop) and prints how far the
executed canvas is from the plan and the machine's time over the paint time.
"""

from __future__ import annotations

import argparse
import json
import platform
import resource
import shutil
import subprocess
import time
from pathlib import Path

import cv2
import numpy as np

from paintcam.base import open_cluster
from paintcam.plan import PlanSettings, load_profile, make_target, plan, plan_tiled, quality, simulate


def seam_mask(shape, tile: int, halo: int) -> np.ndarray:
    h, w = shape
    yy, xx = np.arange(h)[:, None], np.arange(w)[None, :]
    near = np.zeros(shape, bool)
    for b in range(tile, h, tile):
        near |= np.abs(yy - b + 0.5) < halo
    for b in range(tile, w, tile):
        near |= np.abs(xx - b + 0.5) < halo
    return near


def rmse(a: np.ndarray, b: np.ndarray, m: np.ndarray | None = None) -> float:
    d = a.astype(np.float64) - b
    return float(np.sqrt(np.mean(d[m] ** 2 if m is not None else d ** 2)))


def peak_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024


def executed(p) -> dict:
    """The default gantry's motion of plan ``p`` (its loop): executed against planned, and time over paint."""
    from paintcam.motion import MotionSettings, execute

    f = execute(p, MotionSettings()).figures
    return {"rmse_vs_plan": round(f["rmse_vs_plan"], 5), "over_paint_time": round(f["time_s"] / p.paint_time_s, 4)}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("picture")
    ap.add_argument("width_mm", type=float)
    ap.add_argument("tile_px", type=int)
    ap.add_argument("--ppm", type=float, default=1.0)
    ap.add_argument("--sweeps", type=int, default=3)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--strokes", default="81,27,9")
    ap.add_argument("--no-mono", action="store_true")
    ap.add_argument("--crop", default=None, help="crop the picture to this aspect ratio first, W:H, centred")
    ap.add_argument("--timing", default="segments", choices=("segments", "points"))
    ap.add_argument("--accel", type=float, default=5000.0)
    ap.add_argument("--motion", action="store_true")
    args = ap.parse_args()
    gray = cv2.imread(args.picture, cv2.IMREAD_GRAYSCALE)
    if gray is None:
        raise SystemExit(f"{args.picture}: not a picture OpenCV reads")
    if args.crop:
        cw, ch = (float(v) for v in args.crop.split(":"))
        h, w = gray.shape
        if w / h > cw / ch:
            nw = int(round(h * cw / ch))
            gray = gray[:, (w - nw) // 2:(w - nw) // 2 + nw]
        else:
            nh = int(round(w * ch / cw))
            gray = gray[(h - nh) // 2:(h - nh) // 2 + nh]
    target = make_target(gray.astype(np.float64) / 255.0, args.width_mm, args.ppm)
    profile = load_profile("paper-2015")
    settings = PlanSettings(strokes_mm=tuple(float(v) for v in args.strokes.split(",")), speed_timing=args.timing,
                            speed_accel_mm_s2=args.accel if args.accel > 0 else None)
    commit = subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True).stdout.strip()
    h, w = target.intensity.shape
    print(f"# tiles: {Path(args.picture).name} {w} x {h} px ({args.width_mm:g} mm at {args.ppm:g} px/mm), "
          f"tiles of {args.tile_px} px, {args.workers} workers, {platform.machine()}, commit {commit}, timed by "
          f"{args.timing}, ramps {args.accel:g} mm/s^2", flush=True)
    t0 = time.perf_counter()
    with open_cluster(workers=args.workers) as client:
        t_up = time.perf_counter() - t0
        work = Path(f"/tmp/paintcam-bench-tiles-{int(time.time())}")
        t1 = time.perf_counter()
        try:
            tiled, record = plan_tiled(target, profile, settings, args.tile_px, client, work, sweeps=args.sweeps,
                                       tol=0.0)
        finally:
            shutil.rmtree(work, ignore_errors=True)
        t_tiled = time.perf_counter() - t1
    client_mb = peak_mb()
    c_tiled = simulate(tiled)[-1]
    grid = record.grid
    seams = seam_mask(target.intensity.shape, grid.tile, grid.halo)
    q_t = quality(c_tiled, target.intensity)
    worker_mb = record.peak_worker_bytes / 2 ** 20
    row_t = {"plan": "tiled", "wall_s": round(t_tiled, 1), "cluster_start_s": round(t_up, 1),
             "client_peak_mb": round(client_mb), "worker_peak_mb": round(worker_mb),
             "rmse": round(q_t.rmse, 5), "rmse_seams": round(rmse(c_tiled, target.intensity, seams), 5),
             "rmse_elsewhere": round(rmse(c_tiled, target.intensity, ~seams), 5),
             "paint_s": round(tiled.paint_time_s), "overpaint": round(q_t.overpaint_fraction, 4),
             "grid": [grid.rows, grid.cols], "halo_px": grid.halo, "seam_share": round(float(seams.mean()), 3)}
    print(json.dumps(row_t), flush=True)
    row_m = None
    if not args.no_mono:
        t2 = time.perf_counter()
        mono = plan(target, profile, settings)
        t_mono = time.perf_counter() - t2
        c_mono = simulate(mono)[-1]
        q_m = quality(c_mono, target.intensity)
        row_m = {"plan": "monolithic", "wall_s": round(t_mono, 1), "peak_mb": round(peak_mb()),
                 "rmse": round(q_m.rmse, 5), "rmse_seams": round(rmse(c_mono, target.intensity, seams), 5),
                 "rmse_elsewhere": round(rmse(c_mono, target.intensity, ~seams), 5),
                 "paint_s": round(mono.paint_time_s), "overpaint": round(q_m.overpaint_fraction, 4),
                 "tiled_vs_mono_seams": round(rmse(c_tiled, c_mono, seams), 5),
                 "tiled_vs_mono_elsewhere": round(rmse(c_tiled, c_mono, ~seams), 5),
                 "rmse_ratio": round(q_t.rmse / q_m.rmse, 4), "paint_ratio": round(tiled.paint_time_s /
                                                                                   mono.paint_time_s, 4)}
        print(json.dumps(row_m), flush=True)
    print("\n| plan | wall | peak memory | RMSE vs target (seams / elsewhere) | paint time | over-painted |")
    print("| --- | --- | --- | --- | --- | --- |")
    print(f"| tiled ({grid.rows} x {grid.cols} tiles of {grid.tile} px, halo {grid.halo} px, {args.sweeps} sweeps, "
          f"{args.workers} workers) | {t_tiled:,.1f} s | client {client_mb:,.0f} MB, worker {worker_mb:,.0f} MB | "
          f"{q_t.rmse:.4f} ({row_t['rmse_seams']:.4f} / {row_t['rmse_elsewhere']:.4f}) | {tiled.paint_time_s:,.0f} s | "
          f"{100 * q_t.overpaint_fraction:.2f} % |")
    if row_m:
        print(f"| monolithic | {row_m['wall_s']:,.1f} s | {row_m['peak_mb']:,} MB | {row_m['rmse']:.4f} "
              f"({row_m['rmse_seams']:.4f} / {row_m['rmse_elsewhere']:.4f}) | {row_m['paint_s']:,} s | "
              f"{100 * row_m['overpaint']:.2f} % |")
        print(f"\ntiled / monolithic: RMSE {row_m['rmse_ratio']:.4f} x, paint time {row_m['paint_ratio']:.4f} x; "
              f"tiled canvas against the monolithic one: seams {row_m['tiled_vs_mono_seams']:.4f}, elsewhere "
              f"{row_m['tiled_vs_mono_elsewhere']:.4f} ({100 * row_t['seam_share']:.0f} % of the pixels are seams)")
    print("\n| sweep | objective | RMSE (seams / elsewhere) | paint time | over-painted | wall |")
    print("| --- | --- | --- | --- | --- | --- |")
    for s in record.sweeps:
        print(f"| {s['sweep']} | {s['objective']:,.1f} | {s['rmse']:.4f} ({s['rmse_seams']:.4f} / "
              f"{s['rmse_elsewhere']:.4f}) | {s['paint_time_s']:,.0f} s | {100 * s['overpaint_fraction']:.2f} % | "
              f"{s['wall_s']:.1f} s |")
    for k in sorted({t["sweep"] for t in record.tasks}):
        v = [t["seconds"] for t in record.tasks if t["sweep"] == k]
        print(f"sweep {k}: {len(v)} tile solves, total {sum(v):.1f} s, mean {np.mean(v):.2f} s, max {max(v):.2f} s")
    from paintcam.plan.tiles import predicted_wall_s

    solve_s = sum(s["wall_s"] for s in record.sweeps)
    print(f"\nscale-out, from these tile solves' times (the sweeps' wall here: {solve_s:.1f} s): " + ", ".join(
        f"{n} worker(s) {predicted_wall_s(record.tasks, n):,.1f} s" for n in (1, 2, 4, 16, 64))
        + f"; critical path of the colour order {predicted_wall_s(record.tasks, 0):,.1f} s")
    print(json.dumps({"tasks": record.tasks}))
    if args.motion:
        print(json.dumps({"executed_tiled": executed(tiled), "executed_monolithic": executed(mono) if row_m else None}))


if __name__ == "__main__":
    main()

