"""Issue 5 figures: the paper case executed with realistic limits (default gantry, UR10), and UR10 reach.

    python benchmarks/motion_case.py [--picture samples/cameraman.png] [--loop-iterations 8] [--out DIR]

1. Plans the paper case once (800 mm wide, 81/27/9 mm, lsq defaults; `paintcam plan --no-motion`), then
   for each cell times it open loop and with the loop closed: execution time against the same plan with
   instant speed changes, executed-versus-planned RMSE, executed-versus-target RMSE against the plan's own,
   the sampled maxima, compute time.
2. The UR10 of samples/cells/ur10.toml on a 1.6 m x 1.2 m wall from one station: the reach map at each
   layer's standoff (reach_<standoff>.png in DIR) and the cell checks of the executed motion.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import sys
import tempfile
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

from paintcam.base.files import write_figure
from paintcam.job.planfile import read_plan
from paintcam.motion.cell import check_motion, default_gantry, load_cell, reach_figure, reach_map
from paintcam.motion.execution import execute
from paintcam.motion.trajectory import MotionSettings
from paintcam.plan.canvas import quality
from paintcam.plan.planner import simulate
from paintcam.plan.target import load_gray, make_target

ROOT = Path(__file__).resolve().parent.parent


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--picture", type=Path, default=ROOT / "samples" / "cameraman.png")
    ap.add_argument("--loop-iterations", type=int, default=8)
    ap.add_argument("--out", type=Path, default=None)
    args = ap.parse_args()
    out = args.out or Path(tempfile.mkdtemp(prefix="paintcam-motion-"))
    out.mkdir(parents=True, exist_ok=True)
    print(f"# machine: {platform.machine()}, {os.cpu_count()} cores, Python {platform.python_version()}")
    job = out / "plan"
    t0 = time.perf_counter()
    subprocess.run([sys.executable, "-m", "paintcam", "plan", str(args.picture), "-o", str(job), "--width-mm", "800",
                    "--no-motion", "-q"], check=True)
    print(f"# plan: {time.perf_counter() - t0:.1f} s wall")
    plan = read_plan(job / "plan.npz")
    target = make_target(load_gray(args.picture), 800.0, 1.0).intensity
    planned_q = quality(simulate(plan)[-1], target)
    print(f"# plan: paint time {plan.paint_time_s:,.0f} s, RMSE vs target {planned_q.rmse:.4f}, "
          f"{sum(len(la.paths) for la in plan.layers):,} points, {sum(la.paths.n_paths for la in plan.layers):,} paths")
    print("| cell | loop | execution (s) | instant (s) | cost | RMSE vs plan | RMSE vs target (plan's) | "
          "max speed (mm/s) | max accel (mm/s²) | max jerk (mm/s³) | max centripetal (mm/s²) | compute (s) |")
    print("| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |")
    cells = [default_gantry(), load_cell(ROOT / "samples" / "cells" / "ur10.toml")]
    results = {}
    for cell in cells:
        for iters in (0, args.loop_iterations):
            ms = MotionSettings(limits=cell.limits, loop_iterations=iters)
            ex = execute(plan, ms, loop=iters > 0)
            f = ex.figures
            q = quality(ex.canvas, target)
            results[(cell.name, iters)] = ex
            print(f"| {cell.name} | {iters} | {f['time_s']:,.0f} | {f['instant_time_s']:,.0f} | "
                  f"{f['time_s'] / f['instant_time_s']:.2f} x | {f['rmse_vs_plan']:.4f} | {q.rmse:.4f} "
                  f"({planned_q.rmse:.4f}) | {f['max_speed_mm_s']:,.0f} | {f['max_accel_mm_s2']:,.0f} | "
                  f"{f['max_jerk_mm_s3']:,.0f} | {f['max_centripetal_mm_s2']:,.0f} | {f['compute_s']:.1f} |", flush=True)
            if iters:
                print(f"|  | loop RMSE | {' → '.join(f'{e:.4f}' for e in f['loop_rmse'])} | | | | | | | | | |")
    # reach of the UR10 on a 1.6 m x 1.2 m wall from one station
    ur10 = cells[1]
    print("\n| UR10, 1.6 m x 1.2 m wall, one station | standoff (mm) | grid | reachable | singular | joint limit | unreachable | compute (s) |")
    print("| --- | --- | --- | --- | --- | --- | --- | --- |")
    for z in sorted({la.stroke.standoff_mm for la in plan.layers}):
        t0 = time.perf_counter()
        xs, ys, grid = reach_map(ur10, 1600.0, 1200.0, z, step_mm=20.0)
        share = np.bincount(grid.ravel(), minlength=4) / grid.size
        write_figure(out / f"reach_{z:g}.png", reach_figure(xs, ys, grid, z, ur10.name))
        print(f"| | {z:g} | {len(xs)} x {len(ys)} (20 mm) | {100 * share[0]:.1f} % | {100 * share[1]:.1f} % | "
              f"{100 * share[2]:.1f} % | {100 * share[3]:.1f} % | {time.perf_counter() - t0:.1f} |", flush=True)
    # the 800 mm paper canvas, centred on the UR10's 1.6 m x 1.2 m wall, checked along the executed motion
    ex = results[(ur10.name, args.loop_iterations)]
    shifted = replace(ur10, base_xyz_mm=(ur10.base_xyz_mm[0] - 400.0, ur10.base_xyz_mm[1] - 200.0, ur10.base_xyz_mm[2]))
    t0 = time.perf_counter()
    rep = check_motion(shifted, ex.motion)
    print(f"\n# UR10 checks along the executed paper-case motion (canvas centred on the wall): "
          f"{rep['checked_points']:,} points, reachable fraction {rep['reachable_fraction']:.4f}, "
          f"counts {json.dumps(rep['counts'])}, {time.perf_counter() - t0:.1f} s")
    print(f"# output: {out}")


if __name__ == "__main__":
    main()
