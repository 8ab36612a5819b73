"""Issue 5 figures: a 4 m wide wall split into UR10 stations, against the same wall painted in one piece.

    python benchmarks/stations.py [--picture samples/coffee.png] [--px-per-mm 0.5] [--out DIR]

The picture is cropped to the wall's 4000 x 1200 mm aspect, planned in one piece (lsq, 81/27/9 mm) and as
stations at most 1600 mm wide (the UR10 of samples/cells/ur10.toml covers 1.6 m x 1.2 m from one station),
overlapping by 400 mm with smoothstep blends. Prints the RMSE against the target in the seam bands and
elsewhere for both, and the stitched-against-one-piece difference in the seams; writes wall_target.png,
wall_one_piece.png, wall_stations.png and wall_seam_error.png to DIR.
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import numpy as np

from paintcam.base.files import write_png
from paintcam.job import plots
from paintcam.plan.planner import PlanSettings, plan, simulate
from paintcam.plan.spray import load_profile
from paintcam.plan.stations import plan_stations, stitch
from paintcam.plan.target import load_gray, make_target

ROOT = Path(__file__).resolve().parent.parent


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--picture", type=Path, default=ROOT / "samples" / "coffee.png")
    ap.add_argument("--px-per-mm", type=float, default=0.5)
    ap.add_argument("--reach-mm", type=float, default=1600.0)
    ap.add_argument("--overlap-mm", type=float, default=400.0)
    ap.add_argument("--out", type=Path, default=None)
    args = ap.parse_args()
    out = args.out or Path(tempfile.mkdtemp(prefix="paintcam-stations-"))
    out.mkdir(parents=True, exist_ok=True)
    gray = load_gray(args.picture)
    h, w = gray.shape
    rows = int(round(w * 1200 / 4000))
    top = (h - rows) // 2
    target = make_target(gray[top:top + rows], 4000.0, args.px_per_mm)
    profile = load_profile("paper-2015")
    settings = PlanSettings()
    t0 = time.perf_counter()
    one = plan(target, profile, settings)
    whole = simulate(one)[-1]
    t_whole = time.perf_counter() - t0
    t0 = time.perf_counter()
    stations = plan_stations(target, profile, settings, args.reach_mm, args.overlap_mm)
    wall = stitch(stations, target.intensity.shape, args.px_per_mm)
    t_st = time.perf_counter() - t0
    ppm = args.px_per_mm
    x = (np.arange(target.intensity.shape[1]) + 0.5) / ppm
    seam = np.zeros(len(x), bool)
    for a, b in zip(stations[1:], stations[:-1]):
        seam |= (x >= a.x0_mm) & (x < b.x1_mm)
    t = target.intensity

    def rmse(c: np.ndarray, m: np.ndarray) -> float:
        return float(np.sqrt(np.mean((c[:, m] - t[:, m]) ** 2)))

    print(f"# wall {target.width_mm:.0f} x {target.height_mm:.0f} mm at {ppm:g} px/mm, {len(stations)} stations: "
          + ", ".join(f"{s.x0_mm:.0f}-{s.x1_mm:.0f} mm ({s.plan.paint_time_s:,.0f} s paint)" for s in stations))
    print("| wall | paint time (s) | RMSE in seams | RMSE elsewhere | RMSE all | compute (s) |")
    print("| --- | --- | --- | --- | --- | --- |")
    print(f"| one piece | {one.paint_time_s:,.0f} | {rmse(whole, seam):.4f} | {rmse(whole, ~seam):.4f} | {rmse(whole, seam | ~seam):.4f} | "
          f"{t_whole:.1f} |")
    print(f"| {len(stations)} stations | {sum(s.plan.paint_time_s for s in stations):,.0f} | {rmse(wall, seam):.4f} | "
          f"{rmse(wall, ~seam):.4f} | {rmse(wall, seam | ~seam):.4f} | {t_st:.1f} |")
    diff = wall - whole
    print(f"# stations minus one piece: RMSE {np.sqrt(np.mean(diff[:, seam] ** 2)):.4f} in the seams, "
          f"{np.sqrt(np.mean(diff[:, ~seam] ** 2)):.4f} elsewhere; mean {diff[:, seam].mean():+.4f} in the seams")
    write_png(out / "wall_target.png", plots.to_gray8(t))
    write_png(out / "wall_one_piece.png", plots.to_gray8(whole))
    write_png(out / "wall_stations.png", plots.to_gray8(wall))
    err = np.clip(0.5 + 4.0 * diff, 0.0, 1.0)
    write_png(out / "wall_seam_error.png", plots.to_gray8(err))
    print(f"# output: {out}")


if __name__ == "__main__":
    main()
