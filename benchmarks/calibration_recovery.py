"""How well `paintcam calibrate` recovers a known gun from synthetic scans and videos, against the noise.

For each noise level (a factor on every noise of `paintcam.calibrate.synth.Conditions`: sensor noise,
paper texture, droplet graininess, camera noise and the number of non-adhesion spots; 1 = realistic)
and each seed, a campaign is generated and calibrated (no pictures), and the errors against the truth
are taken: sigma and peak rate per scan (the worst of the four distances), the cone slope, the camera's
saturation level, and whether the flow law and the truncation come out right. The table gives the median
and the worst over the seeds.

    python benchmarks/calibration_recovery.py [--seeds 5] [--noise 0.5,1,2,4] [--setting demo]

With ``--grid`` it runs the scan-geometry grid instead (issue 17, `paintcam.calibrate.synth.geometry_grid`:
px/mm 1-8 crossed with burst windows of +-3 to +-8 sigma, and over those gamma 2.2 or linear, constant peak or
constant flow, centred or off-centre bursts, 2- or 3-sigma truncation), at realistic noise, and prints per
campaign and overall the worst sigma and peak-rate errors (over the distances and seeds) and the worst cone
slope error (the stroke width against distance):

    python benchmarks/calibration_recovery.py --grid [--seeds 1]
"""

from __future__ import annotations

import argparse
import platform
import tempfile
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

from paintcam.calibrate import calibrate
from paintcam.calibrate.manifest import load_manifest
from paintcam.calibrate.synth import SETTINGS, geometry_grid, write_campaign


def one(setting, noise: float, seed: int) -> dict[str, float]:
    s = replace(setting, cond=setting.cond.scaled(noise))
    gun = s.gun
    with tempfile.TemporaryDirectory() as tmp:
        cal = calibrate(load_manifest(write_campaign(Path(tmp), s, seed)))
    sig = [abs(r.sigma_mm[0] / gun.sigma_mm(r.entry.distance_mm) - 1) for r in cal.scans]
    peak = [abs(r.peak_rate_per_s[0] / gun.peak_rate_per_s_at(r.entry.distance_mm) - 1) for r in cal.scans]
    ell = [abs(r.ellipticity[0] - gun.ellipticity) for r in cal.scans]
    sat = [abs(v.saturation - gun.saturation) if v.saturation is not None else np.inf for v, _ in cal.videos]
    # the peak rate of strokes wider than 6 mm: narrower, a non-adhesion spot (up to 1.2 mm radius, within
    # 1.5 sigma of the centre) is a large part of the core and the rate scatters more, at any scan geometry
    wide = [p for p, r in zip(peak, cal.scans) if gun.sigma_mm(r.entry.distance_mm) >= 6.0]
    return {"sigma": max(sig), "peak": max(peak), "peak_wide": max(wide, default=0.0),
            "slope": abs(cal.cone.slope / gun.slope - 1),
            "saturation": max(sat) if sat else np.nan, "ellipticity": max(ell),
            "law": float(cal.flow.law == gun.law), "truncation": float(cal.profile.truncation_sigma == gun.truncation_sigma)}


def grid(seeds: int) -> None:
    print(f"# {platform.processor() or platform.machine()}, {platform.python_version()}, scan-geometry grid, "
          f"realistic noise, {seeds} seed(s); errors are the worst over the distances and seeds")
    print("| campaign | distances (mm) | sigma (px) | sigma err | peak rate err | cone slope err | flow law right | "
          "truncation right | s |")
    print("| --- | --- | --- | --- | --- | --- | --- | --- | --- |")
    worst: dict[str, tuple[float, str]] = {}
    for setting in geometry_grid():
        started = time.perf_counter()
        rows = [one(setting, 1.0, seed) for seed in range(seeds)]
        secs = time.perf_counter() - started
        err = {key: max(r[key] for r in rows) for key in ("sigma", "peak", "peak_wide", "slope")}
        for key, v in err.items():
            if v >= worst.get(key, (-1.0, ""))[0]:
                worst[key] = (v, setting.name)
        ppm, ds = setting.px_per_mm[0], setting.distances_mm
        px = f"{setting.gun.sigma_mm(ds[0]) * ppm:.0f}-{setting.gun.sigma_mm(ds[-1]) * ppm:.0f}"
        law = sum(r["law"] for r in rows)
        trunc = sum(r["truncation"] for r in rows)
        print(f"| {setting.name} | {', '.join(f'{d:g}' for d in ds)} | {px} | {100 * err['sigma']:.2f} % | "
              f"{100 * err['peak']:.2f} % | {100 * err['slope']:.2f} % | {law:.0f}/{seeds} | {trunc:.0f}/{seeds} | "
              f"{secs:.1f} |", flush=True)
    print()
    for key, label in (("sigma", "sigma"), ("peak", "peak rate"), ("peak_wide", "peak rate (sigma >= 6 mm)"),
                       ("slope", "cone slope")):
        v, name = worst[key]
        print(f"worst {label} error: {100 * v:.2f} % ({name})")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seeds", type=int, default=None, help="seeds per row (default 5; 1 with --grid)")
    ap.add_argument("--noise", default="0.5,1,2,4")
    ap.add_argument("--setting", choices=sorted(SETTINGS), default="demo")
    ap.add_argument("--grid", action="store_true", help="the scan-geometry grid instead of the noise table")
    args = ap.parse_args()
    if args.grid:
        grid(args.seeds or 1)
        return
    args.seeds = args.seeds or 5
    setting = SETTINGS[args.setting]
    print(f"# {platform.processor() or platform.machine()}, {platform.python_version()}, setting '{args.setting}', "
          f"{args.seeds} seeds")
    print("| noise | sigma err (median / worst) | peak rate err | cone slope err | saturation err | "
          "ellipticity err | flow law right | truncation right | s per campaign |")
    print("| --- | --- | --- | --- | --- | --- | --- | --- | --- |")
    for noise in (float(v) for v in args.noise.split(",")):
        started = time.perf_counter()
        rows = [one(setting, noise, seed) for seed in range(args.seeds)]
        secs = (time.perf_counter() - started) / args.seeds

        def pct(key: str, rows: list[dict[str, float]] = rows) -> str:
            v = np.array([r[key] for r in rows])
            return f"{100 * np.median(v):.2f} / {100 * v.max():.2f} %"

        def ab(key: str, rows: list[dict[str, float]] = rows) -> str:
            v = np.array([r[key] for r in rows])
            return f"{np.median(v):.3f} / {v.max():.3f}"

        law = sum(r["law"] for r in rows)
        trunc = sum(r["truncation"] for r in rows)
        print(f"| {noise:g} | {pct('sigma')} | {pct('peak')} | {pct('slope')} | {ab('saturation')} | "
              f"{ab('ellipticity')} | {law:.0f}/{len(rows)} | {trunc:.0f}/{len(rows)} | {secs:.1f} |", flush=True)


if __name__ == "__main__":
    main()
