"""Writes samples/closed-loop/: synthetic photos of the README's touch-up example, for the README and the tests.

    python benchmarks/make_loop_samples.py

The job: ``paintcam plan samples/cameraman.png -o job --width-mm 240 --strokes-mm 27,9`` (made here in a
temporary folder). Its wall is painted by a gun 15 % weaker than its calibration (``Gun(0.85)``) and
photographed by the synthetic camera (:class:`paintcam.measure.Camera` at 1600 x 1200 px: 15 degrees of
yaw, a k1 = -0.05 lens, vignetting, uneven light, noise, JPEG at quality 90), with the markers and the step
wedge in place; the bare wall too, from the same place. Every figure measured from them is modelled.
"""

from __future__ import annotations

import dataclasses
import tempfile
from pathlib import Path

import cv2

from paintcam.base import data_dir
from paintcam.cli import main
from paintcam.job import job_layout, read_plan
from paintcam.measure import Camera, Gun, paint_wall, paint_with, photograph

OUT = Path(__file__).resolve().parent.parent / "samples" / "closed-loop"
CAMERA = Camera(width_px=1600, height_px=1200, jpeg_quality=0, seed=7)   # JPEG once, when written
GUN = Gun(0.85)


def main_() -> None:
    with tempfile.TemporaryDirectory() as tmp:
        job = Path(tmp) / "job"
        assert main(["plan", str(data_dir("samples") / "cameraman.png"), "-o", str(job), "--width-mm", "240",
                     "--strokes-mm", "27,9", "--no-motion", "-q"]) == 0
        plan = read_plan(job / "plan.npz")
        layout = job_layout(job)
        wall = paint_wall(layout, paint_with(plan, GUN), plan.px_per_mm, plan.layers[-1].stroke, GUN)
        shot = photograph(wall, layout, dataclasses.replace(CAMERA))
    OUT.mkdir(parents=True, exist_ok=True)
    for name, img in (("wall-weak-gun.jpg", shot.photo), ("bare-wall.jpg", shot.bare_photo)):
        cv2.imwrite(str(OUT / name), img, [cv2.IMWRITE_JPEG_QUALITY, 90])
        print(f"{OUT / name}: {(OUT / name).stat().st_size / 1e3:.0f} kB")


if __name__ == "__main__":
    main_()
