"""Issue 6 figures: `paintcam run` on the 800 x 800 paper case, every target, and what checks the programs.

    python benchmarks/programs_case.py [--picture samples/cameraman.png] [--cell CELL.toml] [--out DIR]

Runs `paintcam run PICTURE -o DIR/job --width-mm 800 --targets all` (plan, motion, cell checks, post,
dry run) and prints:
- the wall-clock of the whole run and of each stage (report.json: plan_compute_s, execution.compute_s,
  then post and verify timed here by re-running them on the same job);
- per target: files, parts, moves, lines, bytes, the longest file in lines against the profile's limit,
  the program's time against the executed motion's, and the dry run's RMSE against the executed motion's
  canvas (the round-trip bound is 0.002), against the plan's and against the target;
- LinuxCNC's rs274 on the G-code (accepted, and its canonical moves count), rapidchecker on every RAPID
  module (errors: 0 expected).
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
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / "tests"))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--picture", type=Path, default=ROOT / "samples" / "cameraman.png")
    ap.add_argument("--cell", type=Path, default=None)
    ap.add_argument("--out", type=Path, default=None)
    ap.add_argument("--rapidchecker", choices=("all", "main", "none"), default="all",
                    help="check every RAPID module (about 40 ms a line: ~45 min on 2 cores for the paper case), "
                         "the main module, or none")
    args = ap.parse_args()
    out = args.out or Path(tempfile.mkdtemp(prefix="paintcam-programs-"))
    out.mkdir(parents=True, exist_ok=True)
    job = out / "job"
    print(f"# machine: {platform.machine()}, {os.cpu_count()} cores, Python {platform.python_version()}")
    cmd = [sys.executable, "-m", "paintcam", "run", str(args.picture), "-o", str(job), "--width-mm", "800",
           "--targets", "all", "-q"] + (["--cell", str(args.cell)] if args.cell else [])
    t0 = time.perf_counter()
    done = subprocess.run(cmd)
    wall = time.perf_counter() - t0
    print(f"# {' '.join(cmd[2:])}: exit {done.returncode}, {wall:.1f} s wall")
    report = json.loads((job / "report.json").read_text())
    ex = report["execution"]
    print(f"# plan {report['plan_compute_s']:.1f} s, motion and checks {ex['compute_s']:.1f} s "
          f"(cell {report['cell']['name']}: {report['cell']['findings_total']} findings); "
          f"execution {ex['time_s']:,.1f} s, RMSE vs plan {ex['rmse_vs_plan']:.4f}")
    t1 = time.perf_counter()
    subprocess.run([sys.executable, "-m", "paintcam", "post", str(job), "--target", "all", "-q"], check=True)
    t_post = time.perf_counter() - t1
    report = json.loads((job / "report.json").read_text())
    mains = [str(job / p["folder"] / p["main"]) for p in report["programs"].values()]
    t1 = time.perf_counter()
    subprocess.run([sys.executable, "-m", "paintcam", "verify", *mains, "--job", str(job), "-q"])
    t_verify = time.perf_counter() - t1
    print(f"# post (4 targets, from motion.npz) {t_post:.1f} s wall; verify (4 programs) {t_verify:.1f} s wall")
    report = json.loads((job / "report.json").read_text())
    from paintcam.post.postprocessor import load_profile

    print("| target | files | parts | moves | lines | MB | longest file (lines) | limit | time (s) | vs motion | "
          "RMSE vs motion | vs plan | vs target | passed |")
    print("| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |")
    for target, p in report["programs"].items():
        v = report["verify"][target]
        folder = job / p["folder"]
        longest = max(sum(1 for _ in open(folder / f)) for f in p["files"])
        limit = load_profile(target)["limits.max_lines"] or "none"
        print(f"| {target} | {len(p['files'])} | {p['parts']} | {p['moves']:,} | {p['lines']:,} | {p['bytes'] / 1e6:.1f} | "
              f"{longest:,} | {limit} | {v['time_s']:,.1f} | {100 * v['time_vs_executed']:+.3f} % | "
              f"{v['rmse_vs_executed']:.5f} | {v['rmse_vs_plan']:.4f} | {v['rmse_vs_target']:.4f} | {v['passed']} |")
    from checkers import canon_moves, run_rapidchecker, run_rs274

    g = report["programs"]["gcode"]
    t1 = time.perf_counter()
    res = run_rs274(job / g["folder"] / g["main"], subroutine_dir=job / g["folder"], timeout=600)
    moves = [m for m in canon_moves(res.stdout) if m["kind"] in ("feed", "traverse")]
    print(f"# rs274: accepted {g['main']} ({len(moves):,} canonical moves, {time.perf_counter() - t1:.1f} s)")
    if "abb_rapid" in report["programs"] and args.rapidchecker != "none":
        from concurrent.futures import ProcessPoolExecutor

        r = report["programs"]["abb_rapid"]
        files = [job / r["folder"] / f for f in (r["files"] if args.rapidchecker == "all" else [r["main"]])]
        t1 = time.perf_counter()
        with ProcessPoolExecutor(2) as pool:
            list(pool.map(run_rapidchecker, files))   # raises on the first module with an error
        print(f"# rapidchecker: {len(files)} modules, no errors ({time.perf_counter() - t1:.1f} s)")

if __name__ == "__main__":
    main()
