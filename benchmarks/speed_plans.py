"""Speed mode before and after "plans the machine can run": the same picture planned by points with no
acceleration limit (before) and by segments within the cell's acceleration (after, the default), each run
through the motion stage on its cell; one table row each.

    python benchmarks/speed_plans.py PICTURE WIDTH_MM [--cell CELL.toml] [--time-weight W] [--keep DIR] [--jerk J]

Each plan is ``paintcam plan PICTURE --width-mm WIDTH_MM [--cell CELL]`` into a job folder (DIR/before and
DIR/after with ``--keep``, else a temporary one); the figures are its report.json's. Run it alone on the
machine: the plan and the motion's loop are timed.

With ``--jerk J`` (mm/s^3) the two rows are instead the ramps within the acceleration alone
(``--ramp-jerk-mm-s3 0``) and with the jerk ``J`` too (docs/benchmarks.md, "The jerk, when the motion misses
the plan").
"""

from __future__ import annotations

import json
import subprocess
import sys
import tempfile
from pathlib import Path

RUNS = (("before (points, no ramps)", ["--speed-timing", "points", "--ramp-accel-mm-s2", "0"]),
        ("after (segments, ramps)", []))


def jerk_runs(jerk: str) -> tuple:
    return (("acceleration only", ["--ramp-jerk-mm-s3", "0"]), (f"with the jerk ({jerk} mm/s^3)", ["--ramp-jerk-mm-s3", jerk]))


def _option(name: str) -> str | None:
    if name in sys.argv:
        i = sys.argv.index(name)
        if i + 1 < len(sys.argv):
            return sys.argv[i + 1]
        sys.exit(f"{name}: give a value")
    return None


def row(label: str, r: dict) -> str:
    e, q = r["execution"], r["quality"]
    x = e["quality_vs_target"]
    bt = e["breakdown"]["total"]
    switches = sum(la["spray_switches"] for la in r["layers"])
    return (f"| {label} | {r['paint_time_s']:,.0f} s | {e['time_s']:,.0f} s | {e['time_s'] / r['paint_time_s']:.3f} x "
            f"| {bt['spray_on_s']:,.0f} / {bt['link_s']:,.0f} / {bt['dynamics_s']:,.0f} s | {switches:,} "
            f"| {q['rmse']:.4f} / {x['rmse']:.4f} | {x['ssim']:.4f} | {100 * q['overpaint_fraction']:.1f} / "
            f"{100 * x['overpaint_fraction']:.1f} % | {e['rmse_vs_plan']:.4f} | {r['plan_compute_s']:.0f} s |")


def main() -> None:
    args = [a for i, a in enumerate(sys.argv[1:], 1)
            if not a.startswith("--") and sys.argv[i - 1] not in ("--cell", "--time-weight", "--keep", "--jerk")]
    if len(args) != 2:
        sys.exit(__doc__.strip().splitlines()[4].strip())
    picture, width = args
    extra = []
    for name in ("--cell", "--time-weight"):
        value = _option(name)
        if value is not None:
            extra += [name, value]
    keep = _option("--keep")
    jerk = _option("--jerk")
    runs = RUNS if jerk is None else jerk_runs(jerk)
    base = Path(keep) if keep else Path(tempfile.mkdtemp(prefix="speed_plans_"))
    print("| plan | paint time | executed | over paint | spray on / links / dynamics | valve switches "
          "| RMSE vs target, plan / executed | executed SSIM | over-painted, plan / executed | executed vs plan "
          "| plan compute |")
    print("| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |")
    for (label, options), name in zip(runs, ("before", "after")):
        out = base / name
        cmd = ["paintcam", "plan", picture, "--width-mm", width, *extra, *options, "-o", str(out), "-q"]
        done = subprocess.run(cmd, capture_output=True, text=True)
        if done.returncode != 0:
            sys.exit(f"{' '.join(cmd)}: {done.stderr.strip() or done.stdout.strip()}")
        print(row(label, json.loads((out / "report.json").read_text())), flush=True)


if __name__ == "__main__":
    main()
