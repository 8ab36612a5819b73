"""The paper's experiment (Seriani et al. 2015) on the bundled pictures: layered plan against the raster.

800 mm wide canvas at 1 px/mm, strokes 81/27/9 mm, the paper-2015 spray, 1000 mm/s. Each run is the real
command (`paintcam plan ... -q`) in a subprocess; wall time and peak RSS are that process's.

    python benchmarks/paper_case.py [--pictures samples/cameraman.png ...] [--out DIR]

Per picture: the raster at 9 mm (lsq, the reference: time weight 0, the best picture a raster gives), the
same raster at the default time weight (for comparison), layered 81/27/9 with the paper's solver and with
lsq, and --strokes-mm auto over 9-81 mm (with every schedule it planned: the paint-time/RMSE front); then
81/27/9 and auto with the lsq weights searched for the fastest plan within the issue's quality bars
(--quality 1.12 --max-overpaint 1.2 --max-ssim-drop 0.03; every plan the search made is a front row; the
81/27/9 search with --lsq-iterations 100, twice the default solver budget). Ratios and the figures
in brackets are against the reference raster of the same picture; front-5 is the fastest seven-layer plan
within 1.05 x the raster's RMSE (the front where it matches the raster within 5 %). --runs picks strategies.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
from paintcam.plan.spray import load_profile

LARGEST = load_profile("paper-2015").stroke_for_diameter(81.0)
PICTURES = [ROOT / "samples" / n for n in ("cameraman.png", "astronaut.png", "coffee.png", "chelsea.png")]


# the quality bars as the requirement of the weight search: RMSE <= 1.12 x and over-paint <= 1.2 x the
# raster's, SSIM >= the raster's - 0.03
BOUNDS = ["--quality", "1.12", "--max-overpaint", "1.2", "--max-ssim-drop", "0.03"]
# the 81/27/9 search spends twice the default solver iterations per plan (3 layers: 300 + 150): on the astronaut
# at time weight 0.123, over-paint weight 113, 150 + 75 gave 0.172 of the raster's time at RMSE 1.115 x and
# over-paint 1.18 x, 300 + 150 0.166 at 1.093 x and 1.14 x (the 800^2 plan 14 s -> 29 s)
SEARCH_ITERATIONS = ["--lsq-iterations", "100"]
# the seven-layer schedule of --strokes-mm auto over 9-81 mm (schedule.candidate_schedules)
SEVEN = "81,56.2,38.9,27,18.7,13,9"


def run_plan(picture: Path, out: Path, strategy: str, solver: str, extra: list[str]) -> dict:
    if strategy == "auto":
        strokes = ["--strokes-mm", "auto", "--stroke-range-mm", "9,81"]
    elif strategy == "auto-search":  # every schedule's lsq weights searched within BOUNDS
        strokes = ["--strokes-mm", "auto", "--stroke-range-mm", "9,81", *BOUNDS]
    elif strategy == "layered-search":  # 81/27/9 with the lsq weights searched within BOUNDS
        strokes = ["--strokes-mm", "81,27,9", *BOUNDS, *SEARCH_ITERATIONS]
    elif strategy == "front-5":  # the front at the raster's RMSE within 5 %: seven layers, RMSE <= 1.05 x only
        strokes = ["--strokes-mm", SEVEN, "--quality", "1.05"]
    elif strategy == "raster":  # the reference, the best picture a raster gives (paintcam.plan.reference_raster)
        strokes = ["--strokes-mm", "9", "--strategy", "raster", "--time-weight", "0"]
    elif strategy == "raster-priced":  # the raster with the default price on paint time, for comparison
        strokes = ["--strokes-mm", "9", "--strategy", "raster"]
    else:
        strokes = ["--strokes-mm", "81,27,9", "--strategy", strategy]
    cmd = [sys.executable, "-m", "paintcam", "plan", str(picture), "-o", str(out), "--width-mm", "800",
           *strokes, "--vmax-mm-s", "1000", "--spray", "paper-2015", "--solver", solver, "-q", "--no-motion", *extra]
    before = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss
    t0 = time.perf_counter()
    subprocess.run(cmd, check=True)
    wall = time.perf_counter() - t0
    rss = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss
    report = json.loads((out / "report.json").read_text())
    report["wall_s"] = wall
    # ru_maxrss of children is the largest child so far: exact for the first, a lower bound after
    report["peak_rss_mb_child"] = max(rss, before) / 1024.0
    return report


RUNS = [("lsq", "raster"), ("lsq", "raster-priced"), ("paper", "layered"), ("lsq", "layered"), ("lsq", "auto"),
        ("lsq", "layered-search"), ("lsq", "auto-search"), ("lsq", "front-5")]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--pictures", nargs="*", type=Path, default=PICTURES)
    ap.add_argument("--out", type=Path, default=None, help="keep the job folders here")
    ap.add_argument("--extra", default="", help="more options for paintcam plan, e.g. '--max-passes 1'")
    ap.add_argument("--runs", default=",".join(r for _, r in RUNS),
                    help="which strategies, comma-separated ('layered' is both solvers'; the raster, every row's "
                         "reference, always runs)")
    args = ap.parse_args()
    wanted = {"raster", *args.runs.split(",")}
    unknown = wanted - {r for _, r in RUNS}
    if unknown:
        ap.error(f"--runs: unknown {', '.join(sorted(unknown))}")
    out_root = args.out or Path(tempfile.mkdtemp(prefix="paintcam-bench-"))
    print(f"# machine: {platform.machine()}, {os.cpu_count()} cores, Python {platform.python_version()}")
    print("| picture | strategy | solver | strokes (mm) | paint time (s) | ratio | RMSE (x raster) | SSIM (- raster) | "
          "over-paint (x raster) | mean pos. excess | floor (s) | wall (s) | peak RSS (MB) |")
    print("| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |")
    for picture in args.pictures:
        raster = None
        for solver, strategy in [r for r in RUNS if r[1] in wanted]:
            out = out_root / f"{picture.stem}-{strategy}-{solver}"
            r = run_plan(picture, out, strategy, solver, args.extra.split())
            raster = raster or r  # the first run, the lsq raster, is every row's reference
            q, rq = r["quality"], raster["quality"]
            floor = r["ink"] / LARGEST.ink_rate  # hard floor: all the ink at the 81 mm stroke's rate
            ratio = r["paint_time_s"] / raster["paint_time_s"]
            strokes = "/".join(f"{la['diameter_mm']:g}" for la in r["layers"])
            print(f"| {picture.name} | {strategy} | {solver} | {strokes} | {r['paint_time_s']:,.0f} | {ratio:.3f} | "
                  f"{q['rmse']:.4f} ({q['rmse'] / rq['rmse']:.3f}) | {q['ssim']:.3f} ({q['ssim'] - rq['ssim']:+.3f}) | "
                  f"{100 * q['overpaint_fraction']:.2f} % ({q['overpaint_fraction'] / max(rq['overpaint_fraction'], 1e-12):.2f}) | "
                  f"{q['mean_positive_excess']:.5f} | {floor:,.0f} | {r['wall_s']:.1f} | {r['peak_rss_mb']:.0f} |",
                  flush=True)
            if strategy.startswith("auto") or strategy in ("layered-search", "front-5"):
                sr = r["schedule"]["raster"]
                if abs(sr["rmse"] - rq["rmse"]) > 1e-9 * rq["rmse"]:
                    print(f"# note: the search's own raster differs: RMSE {sr['rmse']:.6f} against {rq['rmse']:.6f}")
                for c in r["schedule"]["candidates"]:
                    weights = f" @{c['time_weight']:.3g}" + (f", {c['over_weight']:.0f}" if c.get("over_weight") else "")
                    print(f"|  | front | lsq | {'/'.join(f'{d:g}' for d in c['strokes_mm'])}{weights} | "
                          f"{c['paint_time_s']:,.0f} | {c['paint_time_s'] / raster['paint_time_s']:.3f} | "
                          f"{c['rmse']:.4f} ({c['rmse'] / rq['rmse']:.3f}) | {c['ssim']:.3f} | "
                          f"{100 * c['overpaint_fraction']:.2f} % "
                          f"({c['overpaint_fraction'] / max(rq['overpaint_fraction'], 1e-12):.2f}) | | | | |", flush=True)
    print(f"# job folders: {out_root}")


if __name__ == "__main__":
    main()
