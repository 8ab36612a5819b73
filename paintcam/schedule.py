"""``--strokes-mm auto``: choose the layer schedule (how many strokes, which diameters) for a picture.

Paint time is set by the ink that only the finest stroke can lay (a stroke's ink rate grows with its area),
so more intermediate diameters move ink into faster strokes; each extra layer also adds a little over- and
under-paint. The trade-off depends on the picture, so this module plans it rather than guessing:

1. Candidates: for every layer count in ``counts``, diameters in geometric progression from the largest to
   the smallest of the allowed range (3 layers over 9-81 mm is the paper's 81/27/9); with the lsq solver,
   each at ``time_weights`` times ``--time-weight`` (the price of paint time sets how much quality a
   schedule trades for speed, so the front is over both).
2. Every candidate is planned in full, on the real grid (no preview grid: at half resolution the paint
   time came out 27 % low and the ranking changed), with the raster at the smallest stroke as the quality
   reference. One plan at a time by default: planning is memory-bound, and on the 2-core development
   machine two plans at once each ran 2.5 times slower than alone (chelsea, 800 mm: auto in 77 s serial
   against 85 s with two workers). ``workers=2`` runs two worker processes, for machines with the memory
   bandwidth to gain from it.
3. The choice is the fastest candidate whose RMSE is at most ``quality`` times the raster's. If none is,
   the one with the lowest RMSE, with a message saying so.

The candidates' paint time against RMSE is the front that ``plots.front_figure`` draws.
"""

from __future__ import annotations

import math
import os
from collections.abc import Callable
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass, replace
from multiprocessing import get_context

from .canvas import quality as measure
from .errors import InputError
from .planner import Plan, PlanSettings, plan, reference_raster, simulate
from .spray import SprayProfile
from .target import Target, _available_bytes, estimate_memory_bytes

__all__ = ["AutoSettings", "Candidate", "Choice", "candidate_schedules", "choose_schedule", "pick", "validate_auto"]

Progress = Callable[[str, float], None]


@dataclass(frozen=True)
class AutoSettings:
    """What ``--strokes-mm auto`` searches. Diameters in mm; ``quality``: allowed RMSE over the raster's."""

    range_mm: tuple[float, float] = (9.0, 81.0)   # smallest and largest diameter
    counts: tuple[int, ...] = (3, 5, 7)           # layer counts tried
    time_weights: tuple[float, ...] = (1.0, 1.25, 1.6)  # lsq: multiples of --time-weight tried per count
    quality: float = 1.10
    workers: int = 1                              # plans at once (see the module's note on cores)


@dataclass(frozen=True)
class Candidate:
    strokes_mm: tuple[float, ...]
    paint_time_s: float
    rmse: float
    ssim: float
    overpaint_fraction: float
    time_weight: float = 0.0

    @property
    def label(self) -> str:
        return "/".join(f"{d:g}" for d in self.strokes_mm) + (f" @{self.time_weight:g}" if self.time_weight else "")

    def as_dict(self) -> dict:
        return {"strokes_mm": list(self.strokes_mm), "time_weight": self.time_weight,
                "paint_time_s": self.paint_time_s, "rmse": self.rmse, "ssim": self.ssim,
                "overpaint_fraction": self.overpaint_fraction}


@dataclass(frozen=True)
class Choice:
    """The chosen plan, every candidate (the front), the raster reference and why the choice was made."""

    plan: Plan
    chosen: Candidate
    candidates: tuple[Candidate, ...]
    raster: Candidate
    raster_plan: Plan
    quality: float
    met: bool

    def as_dict(self) -> dict:
        return {"quality": self.quality, "rmse_bound": self.quality * self.raster.rmse, "met": self.met,
                "chosen": list(self.chosen.strokes_mm), "chosen_time_weight": self.chosen.time_weight,
                "raster": self.raster.as_dict(),
                "candidates": [c.as_dict() for c in self.candidates]}


def validate_auto(a: AutoSettings, profile: SprayProfile) -> None:
    lo, hi = a.range_mm
    if not (math.isfinite(lo) and math.isfinite(hi) and 0 < lo < hi):
        raise InputError(f"--stroke-range-mm must be two increasing positive diameters such as 9,81, "
                         f"not {lo:g},{hi:g}")
    if not (math.isfinite(a.quality) and a.quality >= 1.0):
        raise InputError(f"--quality must be at least 1 (the raster's RMSE), not {a.quality!r}")
    if not a.counts or min(a.counts) < 2:
        raise InputError("auto schedules need at least 2 layers each")
    if not a.time_weights or not all(math.isfinite(m) and m >= 0 for m in a.time_weights):
        raise InputError("auto time weights must be finite multiples >= 0 of --time-weight")
    plo, phi = profile.diameter_range_mm
    if lo < plo * (1 - 1e-9) or hi > phi * (1 + 1e-9):
        raise InputError(f"--stroke-range-mm {lo:g},{hi:g} is outside spray profile '{profile.name}''s range "
                         f"{plo:.4g}-{phi:.4g} mm")


def candidate_schedules(range_mm: tuple[float, float], counts: tuple[int, ...]) -> list[tuple[float, ...]]:
    """Geometric diameter sequences, largest first, one per layer count (rounded to 0.1 mm)."""
    lo, hi = range_mm
    out = []
    for n in counts:
        ratio = (lo / hi) ** (1.0 / (n - 1))
        strokes = tuple(round(hi * ratio ** k, 1) for k in range(n - 1)) + (lo,)
        if len(set(strokes)) == n:
            out.append(strokes)
    return out


def _plan_one(target: Target, profile: SprayProfile, settings: PlanSettings) -> tuple[Plan, Candidate]:
    p = plan(target, profile, settings)
    canvases = simulate(p)
    final = canvases[-1] if canvases else target.intensity * 0
    q = measure(final, target.intensity)
    weight = settings.time_weight if settings.solver == "lsq" and settings.strategy == "layered" else 0.0
    c = Candidate(tuple(settings.strokes_mm), p.paint_time_s, q.rmse, q.ssim, q.overpaint_fraction, weight)
    return p, c


def choose_schedule(target: Target, profile: SprayProfile, settings: PlanSettings, auto: AutoSettings,
                    progress: Progress | None = None) -> Choice:
    """Plan every candidate schedule and the raster; return the fastest candidate within the quality bound."""
    validate_auto(auto, profile)
    schedules = candidate_schedules(auto.range_mm, auto.counts)
    jobs = [reference_raster(settings, auto.range_mm[0])]
    weights = [settings.time_weight * m for m in auto.time_weights] if settings.solver == "lsq" else [settings.time_weight]
    jobs += [replace(settings, strategy="layered", strokes_mm=s, time_weight=w) for s in schedules for w in weights]
    results: dict[int, tuple[Plan, Candidate]] = {}
    workers = max(1, min(auto.workers, os.cpu_count() or 1, len(jobs)))
    per_plan = estimate_memory_bytes(*target.intensity.shape)
    while workers > 1 and (workers + 1) * per_plan > 0.9 * _available_bytes():
        workers -= 1  # every worker holds a whole plan, and the parent keeps the results
    if progress:
        progress(f"planning {len(jobs) - 1} schedules and the raster", 0.0)
    if workers == 1:
        for i, job in enumerate(jobs):
            results[i] = _plan_one(target, profile, job)
            if progress:
                progress(f"{len(results)}/{len(jobs)} planned", len(results) / len(jobs))
    else:
        with ProcessPoolExecutor(workers, mp_context=get_context("fork")) as pool:
            futures = {pool.submit(_plan_one, target, profile, job): i for i, job in enumerate(jobs)}
            for future in as_completed(futures):
                results[futures[future]] = future.result()
                if progress:
                    progress(f"{len(results)}/{len(jobs)} planned", len(results) / len(jobs))
    raster_plan, raster = results[0]
    candidates = [results[i] for i in range(1, len(jobs))]
    k, met = pick([c for _, c in candidates], auto.quality * raster.rmse)
    best = candidates[k]
    return Choice(best[0], best[1], tuple(c for _, c in candidates), raster, raster_plan, auto.quality, met)


def pick(candidates: list[Candidate], rmse_bound: float) -> tuple[int, bool]:
    """Index of the fastest candidate with RMSE within the bound, and True; else the lowest RMSE, and False."""
    within = [k for k, c in enumerate(candidates) if c.rmse <= rmse_bound]
    if within:
        return min(within, key=lambda k: candidates[k].paint_time_s), True
    return min(range(len(candidates)), key=lambda k: candidates[k].rmse), False
