"""The closed loop on synthetic photos: a gun that is off its calibration, painted open-loop, photographed,
measured, and touched up (or re-planned from layer 2).

    python benchmarks/closed_loop.py [PICTURE [WIDTH_MM [STROKES_MM]]]   (default: the sample at 800 mm, 81,27,9)

For each gun (15 % weak; 10 % strong; as calibrated; each with a sigma change and a frame offset) it prints:
- the plan, the open loop and the closed loop: RMSE against the target, over-painted pixels, paint time;
- the registration error against the photo generator's exact geometry (mean and max, mm, over the picture);
- the photometry: RMSE of the measured intensity against the simulated wall, and per wedge step;
- the fitted dose and sigma factors against the truth (from the canvas, and from the wedge alone).

Weak and calibrated guns: one photo after the whole job, a touch-up with the last two strokes (as
``paintcam touchup`` does by default; one case with the finest alone) on what is missing.
The strong gun: a photo after layer 1, layers 2 on re-planned on the measured wall (over-paint cannot be
undone, so a strong gun must be caught early). The touch-up and the re-plan use the profile corrected by the
fitted factors; the real gun paints them. Every figure is modelled: the gun (:mod:`paintcam.measure.synth`'s
real gun), the wall and the camera (its photo generator) stand in for hardware.
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

import numpy as np

from paintcam.base import data_dir, read_image
from paintcam.measure import (Camera, Gun, corrected_profile, default_layout, fit_gun, measure_photo, paint_wall,
                              paint_with, photograph, project)
from paintcam.plan import PlanSettings, load_gray, load_profile, make_target, missing, plan, quality, simulate

import functools, os
CAMERA = functools.partial(Camera, k1=float(os.environ.get("K1", -0.05)))
# the cases: the dose alone off; then the same with the pattern's width and place off too. The number:
# how many of the job's last strokes touch up (the strong gun re-plans every layer after the first)
GUNS = {
    "weak": (Gun(0.85), 2),
    "weak, the finest stroke alone": (Gun(0.85), 1),
    "strong": (Gun(1.10), 0),
    "calibrated": (Gun(1.0), 2),
    "weak, wider, offset": (Gun(0.85, 1.08, (1.5, -1.0)), 2),
    "strong, narrower, offset": (Gun(1.10, 0.92, (-1.0, 2.0)), 0),
}
ONLY = os.environ.get("ONLY")   # a subset of the cases, separated by ";"


def registration_error(measured, shot, layout) -> tuple[float, float]:
    """Mean and max distance (mm) between where the registration and the generator put canvas points."""
    xs = np.linspace(0, layout.width_mm, 41)
    ys = np.linspace(0, layout.height_mm, 41)
    pts = np.stack(np.meshgrid(xs, ys), -1).reshape(-1, 2)
    reg = measured.registration
    fitted = reg.to_photo(pts)
    true = project(shot, pts)
    scale = measured.photometry.as_dict().get("photo_px_per_mm") or _scale(shot, pts)
    d = np.linalg.norm(fitted - true, axis=1) / scale
    return float(d.mean()), float(d.max())


def _scale(shot, pts: np.ndarray) -> np.ndarray:
    """Local photo px per mm at each point (finite differences of the exact projection)."""
    a, b = project(shot, pts), project(shot, pts + np.array([1.0, 0.0]))
    c = project(shot, pts + np.array([0.0, 1.0]))
    u, v = b - a, c - a
    return np.sqrt(np.abs(u[:, 0] * v[:, 1] - u[:, 1] * v[:, 0]))


def one_gun(name: str, gun: Gun, touch_layers: int, target, profile, settings, base_plan, seed: int) -> dict:
    shape = base_plan.shape
    planned = simulate(base_plan)
    q_plan = quality(planned[-1], target.intensity)
    n = len(base_plan.layers)
    after = 1 if name.startswith("strong") else n
    real = paint_with(base_plan, gun, layers=after)
    open_loop = paint_with(base_plan, gun)
    q_open = quality(open_loop, target.intensity)
    finest = base_plan.layers[-1].stroke
    layout = default_layout(target.width_mm, target.height_mm, finest.diameter_mm, finest.peak_rate_per_s)
    t0 = time.perf_counter()
    shot = photograph(paint_wall(layout, real, target.px_per_mm, finest, gun), layout, CAMERA(seed=seed))
    t_photo = time.perf_counter() - t0
    t0 = time.perf_counter()
    measured = measure_photo(shot.photo, layout, shape, target.px_per_mm, finest, source=f"synthetic {name}")
    t_measure = time.perf_counter() - t0
    seen = np.isfinite(measured.intensity)
    phot_rmse = float(np.sqrt(np.mean((measured.intensity[seen] - real[seen]) ** 2)))
    t0 = time.perf_counter()
    fit = fit_gun(base_plan, measured.intensity, layers=after)
    t_fit = time.perf_counter() - t0
    fixed = corrected_profile(profile, fit.dose_factor, fit.sigma_factor)
    strokes = settings.strokes_mm[1:] if name.startswith("strong") else settings.strokes_mm[-touch_layers:]
    t0 = time.perf_counter()
    touch = plan(missing(target, np.nan_to_num(measured.intensity)), fixed,
                 PlanSettings(**{**settings.__dict__, "strokes_mm": strokes}))
    t_plan = time.perf_counter() - t0
    # the fitted offset is a frame or TCP error: the user corrects it on the robot before the touch-up
    fixed_gun = Gun(gun.dose_factor, gun.sigma_factor, (gun.offset_mm[0] - fit.offset_mm[0], gun.offset_mm[1] - fit.offset_mm[1]))
    final = paint_with(touch, fixed_gun, start=real, calibrated=profile)
    q_final = quality(final, target.intensity)
    wedge = measured.photometry.wedge
    try:
        reg_mean, reg_max = registration_error(measured, shot, layout)
    except AttributeError:
        reg_mean = reg_max = float("nan")
    return {"gun": gun, "plan": q_plan, "open": q_open, "final": q_final, "after_layer": after,
            "paint_plan_s": base_plan.paint_time_s, "paint_touch_s": touch.paint_time_s,
            "open_paint_s": base_plan.paint_time_s if not name.startswith("strong") else None,
            "strong_replan_s": touch.paint_time_s if name.startswith("strong") else None,
            "reg_mean": reg_mean, "reg_max": reg_max, "marker_mean": measured.registration.mean_mm,
            "marker_max": measured.registration.max_mm, "phot_rmse": phot_rmse, "wedge": wedge, "fit": fit,
            "times": (t_photo, t_measure, t_fit, t_plan)}


def main() -> None:
    args = sys.argv[1:]
    picture = Path(args[0]) if args else data_dir("samples") / "cameraman.png"
    width = float(args[1]) if len(args) > 1 else 800.0
    strokes = tuple(float(v) for v in args[2].split(",")) if len(args) > 2 else (81.0, 27.0, 9.0)
    gray = load_gray(read_image(picture))
    target = make_target(gray, width, 1.0)
    profile = load_profile("paper-2015")
    settings = PlanSettings(strokes_mm=strokes)
    t0 = time.perf_counter()
    base_plan = plan(target, profile, settings)
    print(f"{picture.name} at {width:g} mm, strokes {'/'.join(f'{d:g}' for d in strokes)} mm: plan "
          f"{base_plan.paint_time_s:,.0f} s paint ({time.perf_counter() - t0:.0f} s compute)")
    for seed, (name, (gun, touch_layers)) in enumerate(GUNS.items()):
        if ONLY and name not in ONLY.split(";"):
            continue
        r = one_gun(name, gun, touch_layers, target, profile, settings, base_plan, seed)
        fit, w = r["fit"], r["wedge"]
        extra = r["paint_touch_s"]
        how = ("re-plan of layers 2+" if name.startswith("strong") else
               f"touch-up, {'/'.join(f'{d:g}' for d in settings.strokes_mm[-touch_layers:])} mm")
        print(f"\n== {name} gun: dose x {gun.dose_factor:g}, sigma x {gun.sigma_factor:g}, offset {gun.offset_mm} mm; "
              f"photo after layer {r['after_layer']}; {how}")
        print(f"  {'':12s} {'RMSE':>8s} {'x plan':>7s} {'over-paint':>10s}")
        for label, q in (("plan", r["plan"]), ("open loop", r["open"]), ("closed loop", r["final"])):
            print(f"  {label:12s} {q.rmse:8.4f} {q.rmse / r['plan'].rmse:7.3f} {100 * q.overpaint_fraction:9.2f} %")
        if name.startswith("strong"):
            layer1 = base_plan.layers[0].paint_time_s
            print(f"  paint time: layer 1 {layer1:,.0f} s + re-planned layers {extra:,.0f} s = {layer1 + extra:,.0f} s "
                  f"(the plan: {r['paint_plan_s']:,.0f} s)")
        else:
            print(f"  paint time: the job {r['paint_plan_s']:,.0f} s + touch-up {extra:,.0f} s "
                  f"(+{100 * extra / r['paint_plan_s']:.1f} %)")
        print(f"  registration vs truth: mean {r['reg_mean']:.3f} mm, max {r['reg_max']:.3f} mm over the picture "
              f"(marker residuals: mean {r['marker_mean']:.3f}, max {r['marker_max']:.3f} mm)")
        print(f"  photometry: RMSE {r['phot_rmse']:.4f} against the simulated wall; wedge steps measured/expected "
              + ", ".join(f"{m:.3f}/{e:.3f}" for m, e in zip(w.measured, w.expected)))
        print(f"  gun fitted from the canvas: dose x {fit.dose_factor:.4f} ({100 * (fit.dose_factor / gun.dose_factor - 1):+.1f} %), "
              f"sigma x {fit.sigma_factor:.4f} ({100 * (fit.sigma_factor / gun.sigma_factor - 1):+.1f} %), offset "
              f"({fit.offset_mm[0]:.2f}, {fit.offset_mm[1]:.2f}) mm")
        print(f"  gun from the wedge alone: dose x {w.dose_factor:.4f} ({100 * (w.dose_factor / gun.dose_factor - 1):+.1f} %), "
              f"sigma x {w.sigma_factor:.4f} ({100 * (w.sigma_factor / gun.sigma_factor - 1):+.1f} %)")
        tp, tm, tf, tl = r["times"]
        print(f"  compute: photo {tp:.1f} s, measure {tm:.1f} s, gun fit {tf:.1f} s, plan {tl:.0f} s")


if __name__ == "__main__":
    main()
