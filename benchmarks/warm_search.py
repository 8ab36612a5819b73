"""The bounded 81/27/9 weight search at 800 mm on one picture, cold or warm-started: wall time, plans, choice.

    python benchmarks/warm_search.py PICTURE [WARM_FRACTION]

WARM_FRACTION 1 is cold (every plan from the speed floor, all its iterations); the default is
``paintcam.plan.schedule.WARM_FRACTION``. The bounds are the paper case's (benchmarks/paper_case.py: RMSE <=
1.12 x, over-paint <= 1.2 x, SSIM drop <= 0.03 against the raster; --lsq-iterations 100). Prints one JSON
line. Run it alone on the machine: planning is memory-bound.
"""

from __future__ import annotations

import json
import sys
import time

import cv2
import numpy as np

from paintcam.plan import PlanSettings, load_profile, make_target
from paintcam.plan.schedule import WARM_FRACTION, AutoSettings, choose_schedule


def main() -> None:
    picture = sys.argv[1]
    fraction = float(sys.argv[2]) if len(sys.argv) > 2 else WARM_FRACTION
    gray = cv2.imread(picture, cv2.IMREAD_GRAYSCALE)
    if gray is None:
        sys.exit(f"{picture}: not a picture OpenCV reads")
    target = make_target(gray.astype(np.float64) / 255.0, 800.0, 1.0)
    settings = PlanSettings(strokes_mm=(81.0, 27.0, 9.0), lsq_iterations=100)
    auto = AutoSettings(range_mm=(9.0, 81.0), quality=1.12, overpaint=1.2, ssim_drop=0.03, search=True,
                        schedules=((81.0, 27.0, 9.0),), warm_fraction=fraction)
    t0 = time.perf_counter()
    choice = choose_schedule(target, load_profile("paper-2015"), settings, auto)
    wall = time.perf_counter() - t0
    c, r = choice.chosen, choice.raster
    print(json.dumps({"picture": picture, "warm_fraction": fraction, "wall_s": round(wall, 1),
                      "plans": len(choice.candidates), "met": choice.met,
                      "paint_time_of_raster": round(c.paint_time_s / r.paint_time_s, 4),
                      "paint_time_s": round(c.paint_time_s), "rmse_x": round(c.rmse / r.rmse, 4),
                      "overpaint_x": round(c.overpaint_fraction / r.overpaint_fraction, 3),
                      "ssim_drop": round(r.ssim - c.ssim, 4), "time_weight": c.time_weight,
                      "over_weight": c.over_weight}))


if __name__ == "__main__":
    main()
