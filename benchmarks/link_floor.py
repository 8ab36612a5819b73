"""The spray-off links of a job against their floor: each link's time in the motion, against the shortest
jerk-limited move over its length from the speed the paint leaves its path at to the speed the next path
starts at (zero acceleration at both ends, as the motion's knots are; the machine's x/y limits).

    python benchmarks/link_floor.py JOB [ACCEL_MM_S2 JERK_MM_S3 VMAX_MM_S]

JOB is a job folder of a speed-mode plan timed by segments (plan.npz, motion.npz); the limits default to
the default gantry's (5000 mm/s^2, 250,000 mm/s^3, 1000 mm/s). One line per layer: links, their time, their
floor, the mean speeds at their ends, and their lengths.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

from paintcam.motion.trajectory import change_distance, change_time


def floor_s(length: float, v1: float, v2: float, a: float, j: float, vmax: float) -> float:
    """The shortest time over ``length`` from ``v1`` to ``v2`` (both at zero acceleration), through one peak."""
    def dist(vp: float) -> float:
        return change_distance(v1, vp, a, j) + change_distance(vp, v2, a, j)

    lo, hi = max(v1, v2), vmax
    if dist(lo) > length:          # no room to speed up: the change alone (at the faster end's speed at most)
        return length / max(v1, v2, 1e-9)
    if dist(hi) <= length:
        return change_time(hi - v1, a, j) + change_time(hi - v2, a, j) + (length - dist(hi)) / hi
    for _ in range(50):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if dist(mid) < length else (lo, mid)
    return change_time(lo - v1, a, j) + change_time(lo - v2, a, j) + (length - dist(lo)) / lo


def speed_at(phase: np.ndarray, s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Time and speed at arc lengths ``s`` of a layer's constant-jerk phases (t0, dur, s0, v0, a0, j)."""
    t0, dur, s0, v0, a0, jj = phase.T
    i = np.clip(np.searchsorted(s0, s, side="right") - 1, 0, len(s0) - 1)
    lo, hi = np.zeros_like(s), dur[i].copy()
    for _ in range(50):
        mid = 0.5 * (lo + hi)
        x = s0[i] + v0[i] * mid + a0[i] * mid ** 2 / 2 + jj[i] * mid ** 3 / 6
        lo, hi = np.where(x < s, mid, lo), np.where(x < s, hi, mid)
    t = 0.5 * (lo + hi)
    return t0[i] + t, v0[i] + a0[i] * t + jj[i] * t * t / 2


def main() -> None:
    if len(sys.argv) not in (2, 5):
        sys.exit(__doc__.strip().splitlines()[4].strip())
    job = Path(sys.argv[1])
    a, j, vmax = (float(x) for x in sys.argv[2:5]) if len(sys.argv) == 5 else (5000.0, 250_000.0, 1000.0)
    m, p = np.load(job / "motion.npz"), np.load(job / "plan.npz")
    k = 1
    print("| layer | links | their time | their floor | mean speed at their ends | length, median / total |")
    print("| --- | --- | --- | --- | --- | --- |")
    while f"layer{k}_xy_mm" in p.files:
        xy, off = p[f"layer{k}_xy_mm"], p[f"layer{k}_offsets"]
        rs, rxyz = m[f"layer{k}_route_s_mm"], m[f"layer{k}_route_xyz_mm"]
        head = len(rxyz) - len(xy) - 1                    # travel and approach vertices before the points
        if head < 1 or not np.allclose(rxyz[head:head + len(xy), :2], xy):
            sys.exit(f"{job}: layer {k}'s route is not its points in order (rings, or a plan timed by points?)")
        end_s, start_s = rs[head + off[1:-1] - 1], rs[head + off[1:-1]]
        t_end, v_end = speed_at(m[f"layer{k}_phase"], end_s)
        t_start, v_start = speed_at(m[f"layer{k}_phase"], start_s)
        length = start_s - end_s
        floors = [floor_s(L, v1, v2, a, j, vmax) for L, v1, v2 in zip(length, v_end, v_start)]
        print(f"| {k} | {len(length):,} | {np.sum(t_start - t_end):,.1f} s | {np.sum(floors):,.1f} s "
              f"| {np.mean(v_end):.0f} / {np.mean(v_start):.0f} mm/s | {np.median(length):.1f} / "
              f"{np.sum(length) / 1000:,.1f} m |")
        k += 1


if __name__ == "__main__":
    main()
