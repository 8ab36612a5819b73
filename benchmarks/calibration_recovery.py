"""How well `paintcam calibrate` recovers a known gun from synthetic scans and videos, against the noise.

For each noise level (a factor on every noise of `paintcam.calibrate.synth.Conditions`: sensor noise,
paper texture, droplet graininess, camera noise and the number of non-adhesion spots; 1 = realistic)
and each seed, a campaign is generated and calibrated (no pictures), and the errors against the truth
are taken: sigma and peak rate per scan (the worst of the four distances), the cone slope, the camera's
saturation level, and whether the flow law and the truncation come out right. The table gives the median
and the worst over the seeds.

    python benchmarks/calibration_recovery.py [--seeds 5] [--noise 0.5,1,2,4] [--setting demo]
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
from paintcam.calibrate.synth import SETTINGS, write_campaign


def one(setting, noise: float, seed: int) -> dict[str, float]:
    s = replace(setting, cond=setting.cond.scaled(noise))
    gun = s.gun
    with tempfile.TemporaryDirectory() as tmp:
        cal = calibrate(load_manifest(write_campaign(Path(tmp), s, seed)))
    sig = [abs(r.sigma_mm[0] / gun.sigma_mm(r.entry.distance_mm) - 1) for r in cal.scans]
    peak = [abs(r.peak_rate_per_s[0] / gun.peak_rate_per_s_at(r.entry.distance_mm) - 1) for r in cal.scans]
    ell = [abs(r.ellipticity[0] - gun.ellipticity) for r in cal.scans]
    sat = [abs(v.saturation - gun.saturation) if v.saturation is not None else np.inf for v, _ in cal.videos]
    return {"sigma": max(sig), "peak": max(peak), "slope": abs(cal.cone.slope / gun.slope - 1),
            "saturation": max(sat) if sat else np.nan, "ellipticity": max(ell),
            "law": float(cal.flow.law == gun.law), "truncation": float(cal.profile.truncation_sigma == gun.truncation_sigma)}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seeds", type=int, default=5)
    ap.add_argument("--noise", default="0.5,1,2,4")
    ap.add_argument("--setting", choices=sorted(SETTINGS), default="demo")
    args = ap.parse_args()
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
