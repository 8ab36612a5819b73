"""The paper's experiment (Seriani et al. 2015) on the bundled pictures: layered plan against the raster.

800 mm wide canvas at 1 px/mm, strokes 81/27/9 mm, the paper-2015 spray, 1000 mm/s. Each run is the real
command (`paintcam plan ... -q`) in a subprocess; wall time and peak RSS are that process's.

    python benchmarks/paper_case.py [--pictures samples/cameraman.png ...] [--out DIR]

Prints one row per picture, solver and strategy; the ratio is the paint time over the raster's with the
same solver.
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
from paintcam.spray import load_profile

LARGEST = load_profile("paper-2015").stroke_for_diameter(81.0)
PICTURES = [ROOT / "samples" / n for n in ("cameraman.png", "astronaut.png", "coffee.png", "chelsea.png")]


def run_plan(picture: Path, out: Path, strategy: str, solver: str, extra: list[str]) -> dict:
    cmd = [sys.executable, "-m", "paintcam", "plan", str(picture), "-o", str(out), "--width-mm", "800",
           "--strokes-mm", "81,27,9", "--vmax-mm-s", "1000", "--spray", "paper-2015", "--strategy", strategy,
           "--solver", solver, "-q", *extra]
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


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--pictures", nargs="*", type=Path, default=PICTURES)
    ap.add_argument("--out", type=Path, default=None, help="keep the job folders here")
    ap.add_argument("--extra", default="", help="more options for paintcam plan, e.g. '--max-passes 1'")
    ap.add_argument("--solvers", default="paper,lsq", help="comma-separated solvers to run (raster, then layered)")
    args = ap.parse_args()
    args.runs = [(solver, strategy) for solver in args.solvers.split(",") for strategy in ("raster", "layered")]
    out_root = args.out or Path(tempfile.mkdtemp(prefix="paintcam-bench-"))
    print(f"# machine: {platform.machine()}, {os.cpu_count()} cores, Python {platform.python_version()}")
    print("| picture | strategy | solver | canvas (mm) | paint time (s) | ratio | RMSE | SSIM | over-paint | "
          "mean pos. excess | floor (s) | wall (s) | peak RSS (MB) |")
    print("| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |")
    for picture in args.pictures:
        rows = {}
        for solver, strategy in args.runs:
            out = out_root / f"{picture.stem}-{strategy}-{solver}"
            rows[solver, strategy] = r = run_plan(picture, out, strategy, solver, args.extra.split())
            q = r["quality"]
            floor = r["ink"] / LARGEST.ink_rate  # hard floor: all the ink at the 81 mm stroke's rate
            # the ratio is to the raster planned with the same solver
            ratio = r["paint_time_s"] / rows[solver, "raster"]["paint_time_s"]
            c = r["canvas"]
            print(f"| {picture.name} | {strategy} | {solver} | {c['width_mm']:.0f}x{c['height_mm']:.0f} | "
                  f"{r['paint_time_s']:,.0f} | {ratio:.3f} | {q['rmse']:.4f} | {q['ssim']:.3f} | "
                  f"{100 * q['overpaint_fraction']:.2f} % | {q['mean_positive_excess']:.5f} | {floor:,.0f} | "
                  f"{r['wall_s']:.1f} | {r['peak_rss_mb']:.0f} |", flush=True)
    print(f"# job folders: {out_root}")


if __name__ == "__main__":
    main()
