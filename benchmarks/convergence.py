"""How far the lsq solver is from converged: paint time and quality against the iteration budget.

For one picture of the paper case (800 mm wide at 1 px/mm, paper-2015, 1000 mm/s, default weights), plans
each schedule at each line spacing of the larger strokes and each free-solve budget (the floored re-solve
gets half), and prints paint time, RMSE and over-paint against the reference raster (lsq at 9 mm, time
weight 0), with the solver's compute time.

    python benchmarks/convergence.py [--picture samples/astronaut.png] [--iterations 150,300]
        [--schedules 81/27/9,81/56.2/38.9/27/18.7/13/9] [--spacings 0.75]
"""

from __future__ import annotations

import argparse
import time
from dataclasses import replace
from pathlib import Path

from paintcam.plan import planner
from paintcam.plan.canvas import quality
from paintcam.plan.lsq import LsqSettings
from paintcam.plan.spray import load_profile
from paintcam.plan.target import load_gray, make_target

ROOT = Path(__file__).resolve().parent.parent


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--picture", type=Path, default=ROOT / "samples" / "astronaut.png")
    ap.add_argument("--iterations", default="150,300", help="free-solve iterations, comma-separated")
    ap.add_argument("--schedules", default="81/27/9,81/56.2/38.9/27/18.7/13/9", help="stroke diameters (mm)")
    ap.add_argument("--spacings", default="0.75", help="line spacing of the larger strokes, in their sigmas")
    args = ap.parse_args()
    target = make_target(load_gray(args.picture), 800.0, 1.0)
    profile = load_profile("paper-2015")
    base = planner.PlanSettings()
    raster = planner.plan(target, profile, planner.reference_raster(base))
    rq = quality(planner.simulate(raster)[-1], target.intensity)
    print(f"# {args.picture.name}: reference raster {raster.paint_time_s:,.0f} s, RMSE {rq.rmse:.4f}, "
          f"over-paint {100 * rq.overpaint_fraction:.2f} %")
    print("| schedule | lines | free + floored iterations | paint time (x raster) | RMSE (x raster) | "
          "over-paint (x raster) | solve (s) |")
    print("| --- | --- | --- | --- | --- | --- | --- |")
    original = planner.LsqSettings
    for sched in args.schedules.split(","):
        strokes = tuple(float(d) for d in sched.split("/"))
        for spacing in (float(s) for s in args.spacings.split(",")):
            for n in (int(i) for i in args.iterations.split(",")):
                # the budget is fixed, whatever the layer count (iterations_per_layer 0)
                planner.LsqSettings = lambda **k: replace(original(**k), max_iterations=n,  # noqa: E731
                                                          iterations_per_layer=0)
                settings = replace(base, strokes_mm=strokes, large_spacing_sigma=spacing)
                t0 = time.perf_counter()
                p = planner.plan(target, profile, settings)
                wall = time.perf_counter() - t0
                planner.LsqSettings = original
                q = quality(planner.simulate(p)[-1], target.intensity)
                print(f"| {sched} | {spacing:g} σ | {n} + {max(1, n // 2)} | {p.paint_time_s / raster.paint_time_s:.3f} | "
                      f"{q.rmse / rq.rmse:.3f} | {q.overpaint_fraction / rq.overpaint_fraction:.2f} | {wall:.0f} |",
                      flush=True)


if __name__ == "__main__":
    main()
