"""How `paintcam plan` grows with the canvas: wall time and peak memory at 1 px/mm.

    python benchmarks/scale.py [--sizes 400,800,1600,3200,4000] [--solver lsq] [--picture samples/cameraman.png]
                               [--extra '--no-motion']

Each size is a square canvas of that many mm (the picture resampled), planned with strokes 81/27/9 and the
paper-2015 spray at 1000 mm/s, as a subprocess (`paintcam plan ... -q`). Prints, per size, the wall time,
the peak RSS, both per megapixel, and the growth exponent against the previous size (1.0 is linear in the
pixel count; N log N shows as a little above 1).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import platform
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--sizes", default="400,800,1600,3200,4000")
    ap.add_argument("--solver", default="lsq")
    ap.add_argument("--picture", type=Path, default=ROOT / "samples" / "cameraman.png")
    ap.add_argument("--extra", default="--no-motion",
                    help="more options for paintcam plan (default --no-motion: the planning alone, issue 3's "
                         "bar; give '' to include the motion stage)")
    args = ap.parse_args()
    out_root = Path(tempfile.mkdtemp(prefix="paintcam-scale-"))
    print(f"# machine: {platform.machine()}, {os.cpu_count()} cores; solver {args.solver}; {args.picture.name}")
    print("| canvas (px) | Mpx | wall (s) | s / Mpx | peak RSS (MB) | MB / Mpx | time exponent | memory exponent |")
    print("| --- | --- | --- | --- | --- | --- | --- | --- |")
    previous = None
    for size in (int(s) for s in args.sizes.split(",")):
        out = out_root / f"s{size}"
        cmd = [sys.executable, "-m", "paintcam", "plan", str(args.picture), "-o", str(out), "--width-mm", str(size),
               "--solver", args.solver, "-q", *args.extra.split()]
        t0 = time.perf_counter()
        subprocess.run(cmd, check=True)
        wall = time.perf_counter() - t0
        # sizes grow, so the largest child so far is this one
        rss = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss / 1024.0
        report = json.loads((out / "report.json").read_text())
        mpx = report["canvas"]["width_px"] * report["canvas"]["height_px"] / 1e6
        grow = ("", "")
        if previous:
            pm, pw, pr = previous
            grow = (f"{math.log(wall / pw) / math.log(mpx / pm):.2f}", f"{math.log(rss / pr) / math.log(mpx / pm):.2f}")
        print(f"| {size}x{size} | {mpx:.2f} | {wall:.1f} | {wall / mpx:.1f} | {rss:.0f} | {rss / mpx:.0f} | "
              f"{grow[0]} | {grow[1]} |", flush=True)
        previous = (mpx, wall, rss)
        for f in out.iterdir():  # keep the disk clean: only the numbers matter here
            f.unlink()
        out.rmdir()


if __name__ == "__main__":
    main()
