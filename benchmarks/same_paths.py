"""The two dwell solvers on the same paths at the same paint time (issue 3's side-by-side target).

For each picture, the paper's solver plans (a) the raster at 9 mm and (b) the layered 81/27/9 plan. Then, on
exactly the same path points and the same iteration target, the lsq solver is run with its over-paint weight
bisected until its paint time matches the paper solver's within 0.1 % (and, where no over-paint weight brings it
down to the paper's time, a price on paint time bisected too):

- raster: the whole picture, one layer of lines;
- layered: each layer in turn, given the paper plan's canvas before that layer (its ITI) and all that
  layer's points (both of the paper's passes, solved jointly by lsq).

Prints, per case, paint time, RMSE, SSIM and over-paint fraction of the canvas after that layer, for both.

    python benchmarks/same_paths.py [--pictures samples/cameraman.png ...]
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np

from paintcam.plan.canvas import mm_to_px, quality
from paintcam.plan.lsq import LsqSettings, solve_lsq
from paintcam.plan.planner import PlanSettings, plan, simulate
from paintcam.plan.spray import load_profile, stroke_kernel
from paintcam.plan.target import load_gray, make_target
from paintcam.plan.timing import DepositOperator

ROOT = Path(__file__).resolve().parent.parent
PROFILE = load_profile("paper-2015")
VMAX = 1000.0


def lsq_at_time(iti, uv, ds, stroke, before, target, time_s: float):
    """lsq dwells on ``uv`` whose paint time is at most ``time_s`` and within 0.1 % of it: bisection on the
    over-paint weight (time weight 0); if no over-paint weight up to 1e5 comes down to ``time_s``, a price
    on paint time at that weight, bisected too. The closest at or below ``time_s`` if 18 steps of each do
    not get within 0.1 %. Returns the paint time, the weights and the quality."""
    kernel = stroke_kernel(stroke, 1.0)

    def solve(over: float, price: float):
        (dwell,), (on,), _ = solve_lsq(iti, [uv], [ds], [stroke], 1.0, VMAX,
                                       LsqSettings(over_weight=over, time_weight=price))
        return float(dwell.sum()), dwell, on

    def bisect(lo: float, hi: float, at, faster_up: bool):
        best = fastest = None
        for _ in range(18):
            w = float(np.sqrt(lo * hi))
            t, dwell, on = at(w)
            if t <= time_s and (best is None or t > best[0]):
                best = (t, w, dwell, on)  # the closest at or below the paper's time
            if fastest is None or t < fastest[0]:
                fastest = (t, w, dwell, on)
            if 0.999 * time_s <= t <= time_s:
                break
            lo, hi = (w, hi) if (t > time_s) == faster_up else (lo, w)
        return best, fastest

    # a heavier over-paint weight lays less paint
    best, fastest = bisect(1.0, 1e5, lambda w: solve(w, 0.0), True)
    over, price = (best or fastest)[1], 0.0
    if best is None:  # even 1e5 paints longer: put a price on paint time at the fastest over-paint weight
        best, fastest = bisect(1e-6, 1e3, lambda p: solve(over, p), True)
        price = (best or fastest)[1]
    t, _, dwell, on = best if best is not None else fastest
    canvas = np.minimum(before + DepositOperator(uv[on], kernel, iti.shape).apply(dwell[on]), 1.0)
    return t, (over, price), quality(canvas, target)


def row(picture: str, case: str, solver: str, t: float, q, note: str = "") -> None:
    print(f"| {picture} | {case} | {solver} | {t:,.0f} | {q.rmse:.4f} | {q.ssim:.3f} | "
          f"{100 * q.overpaint_fraction:.2f} % | {note} |", flush=True)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--pictures", nargs="*", type=Path,
                    default=[ROOT / "samples" / "cameraman.png", ROOT / "samples" / "astronaut.png"])
    args = ap.parse_args()
    print("| picture | case | solver | paint time (s) | RMSE | SSIM | over-paint | lsq weights (over-paint, time) |")
    print("| --- | --- | --- | --- | --- | --- | --- | --- |")
    for pic in args.pictures:
        t0 = time.perf_counter()
        target = make_target(load_gray(pic), 800.0, 1.0)
        T = target.intensity
        for strategy in ("raster", "layered"):
            paper = plan(target, PROFILE, PlanSettings(solver="paper", strategy=strategy, vmax_mm_s=VMAX))
            canvases = simulate(paper)
            before = np.zeros_like(T)
            for k, layer in enumerate(paper.layers):
                case = "raster 9 mm" if strategy == "raster" else f"layer {k + 1} ({layer.stroke.diameter_mm:g} mm)"
                iti = np.maximum(T - before, 0.0)
                uv = mm_to_px(layer.paths.xy, 1.0)
                ds = layer.paths.step_lengths()
                row(pic.name, case, "paper", layer.paint_time_s, quality(canvases[k], T))
                t, (w, price), q = lsq_at_time(iti, uv, ds, layer.stroke, before, T, layer.paint_time_s)
                note = f"{w:.0f}" + (f", time weight {price:.3g}" if price else "")
                row(pic.name, case, "lsq", t, q, note + ("" if t <= layer.paint_time_s else
                                                         " (slower: no weights reached the paper's time)"))
                before = canvases[k]
        print(f"# {pic.name}: {time.perf_counter() - t0:.0f} s", flush=True)


if __name__ == "__main__":
    main()
