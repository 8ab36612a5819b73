"""``--strokes-mm auto`` at 800 mm with one plan at a time or several at once: wall time, plans, choice.

    python benchmarks/search_workers.py PICTURE WORKERS [--bounded]

Without ``--bounded``: the fixed candidates over 9-81 mm (3, 5 and 7 layers at 1, 1.25 and 1.6 x the time
weight, and the raster): ten independent plans, run WORKERS at a time. With ``--bounded``: every schedule's lsq
weights searched within the paper case's bounds (benchmarks/paper_case.py: RMSE <= 1.12 x, over-paint <= 1.2 x,
SSIM drop <= 0.03 against the raster), the raster first, then one schedule's search a worker. Both with
``--lsq-iterations 100``, as benchmarks/paper_case.py runs its 81/27/9 search (its ``auto`` runs take the
default 50, at about half the time a plan). A worker is a forked process with OpenCV on
its share of the cores (``paintcam.base.pool_worker``); WORKERS 1 plans in this process on every core.

Prints one JSON line, with every candidate's paint time so that runs with other WORKERS can be checked to
choose alike. Run it alone on the machine: planning is memory-bound.
"""

from __future__ import annotations

import json
import sys
import time

import cv2
import numpy as np

from paintcam.plan import PlanSettings, load_profile, make_target
from paintcam.plan.schedule import AutoSettings, choose_schedule


def main() -> None:
    args = [a for a in sys.argv[1:] if not a.startswith("--")]
    if len(args) != 2:
        sys.exit(__doc__.strip().splitlines()[2].strip())
    picture, workers = args[0], int(args[1])
    bounded = "--bounded" in sys.argv
    gray = cv2.imread(picture, cv2.IMREAD_GRAYSCALE)
    if gray is None:
        sys.exit(f"{picture}: not a picture OpenCV reads")
    target = make_target(gray.astype(np.float64) / 255.0, 800.0, 1.0)
    settings = PlanSettings(lsq_iterations=100)
    if bounded:
        auto = AutoSettings(range_mm=(9.0, 81.0), quality=1.12, overpaint=1.2, ssim_drop=0.03, search=True,
                            workers=workers)
    else:
        auto = AutoSettings(range_mm=(9.0, 81.0), workers=workers)
    t0 = time.perf_counter()
    choice = choose_schedule(target, load_profile("paper-2015"), settings, auto)
    wall = time.perf_counter() - t0
    c, r = choice.chosen, choice.raster
    print(json.dumps({"picture": picture, "bounded": bounded, "workers": workers, "wall_s": round(wall, 1),
                      "plans": len(choice.candidates) + 1, "met": choice.met,
                      "strokes_mm": list(c.strokes_mm), "paint_time_s": round(c.paint_time_s),
                      "rmse_x": round(c.rmse / r.rmse, 4), "time_weight": c.time_weight,
                      "candidates_paint_time_s": [round(k.paint_time_s, 1) for k in choice.candidates]}))


if __name__ == "__main__":
    main()
