"""The paint time needed to come within 5 % of the raster's RMSE: a sweep of --time-weight (issue 3).

For each picture (800 mm, the paper-2015 spray, 1000 mm/s): the reference raster at 9 mm (time weight 0),
then one schedule planned at several time weights. Prints paint time and RMSE against the raster, and the
paint-time ratio at 1.05 x the raster's RMSE (interpolated in log time between the two plans around it).

    python benchmarks/front.py [--strokes 81,46.8,27,15.6,9] [--weights 0.01,0.02,0.05,0.1] [--pictures ...]
"""

from __future__ import annotations

import argparse
import json
import math
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
PICTURES = [ROOT / "samples" / n for n in ("cameraman.png", "astronaut.png", "coffee.png", "chelsea.png")]


def plan(picture: Path, out: Path, *options: str) -> dict:
    cmd = [sys.executable, "-m", "paintcam", "plan", str(picture), "-o", str(out), "--width-mm", "800",
           "--vmax-mm-s", "1000", "--spray", "paper-2015", "-q", "--no-motion", *options]
    subprocess.run(cmd, check=True)
    return json.loads((out / "report.json").read_text())


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--pictures", nargs="*", type=Path, default=PICTURES)
    ap.add_argument("--strokes", default="81,46.8,27,15.6,9")
    ap.add_argument("--weights", default="0.01,0.02,0.05,0.1")
    ap.add_argument("--within", type=float, default=1.05, help="RMSE multiple of the raster's to reach")
    args = ap.parse_args()
    root = Path(tempfile.mkdtemp(prefix="paintcam-front-"))
    weights = [float(w) for w in args.weights.split(",")]
    print(f"| picture | strokes (mm) | time weight | paint time (s) | ratio | RMSE (x raster) | over-paint (x raster) |")
    print("| --- | --- | --- | --- | --- | --- | --- |")
    for picture in args.pictures:
        ref = plan(picture, root / f"{picture.stem}-raster", "--strategy", "raster", "--strokes-mm", "9",
                   "--time-weight", "0")
        rq = ref["quality"]
        points = []
        for w in weights:
            r = plan(picture, root / f"{picture.stem}-{w:g}", "--strokes-mm", args.strokes, "--time-weight", f"{w:g}")
            q = r["quality"]
            ratio, e = r["paint_time_s"] / ref["paint_time_s"], q["rmse"] / rq["rmse"]
            points.append((ratio, e))
            print(f"| {picture.name} | {args.strokes.replace(',', '/')} | {w:g} | {r['paint_time_s']:,.0f} | "
                  f"{ratio:.3f} | {q['rmse']:.4f} ({e:.3f}) | {100 * q['overpaint_fraction']:.2f} % "
                  f"({q['overpaint_fraction'] / max(rq['overpaint_fraction'], 1e-12):.2f}) |", flush=True)
        points.sort()
        at = None
        for (t0, e0), (t1, e1) in zip(points, points[1:]):
            if (e0 - args.within) * (e1 - args.within) <= 0 and e0 != e1:
                f = (args.within - e0) / (e1 - e0)
                at = math.exp(math.log(t0) + f * (math.log(t1) - math.log(t0)))
        text = f"{at:.3f}" if at else "not bracketed by the weights tried"
        print(f"| {picture.name} | | | | **{text}** at {args.within:g} x the raster's RMSE | | |", flush=True)


if __name__ == "__main__":
    main()
