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
   reference. One plan at a time by default, on OpenCV's threads: planning is memory-bound. ``workers=2``
   runs two spawned worker processes, each with OpenCV on its share of the cores
   (:func:`~paintcam.base.pool_worker`), for machines with the memory bandwidth to gain from it. On the
   2-core development machine it does not (``benchmarks/search_workers.py``, 10 plans at 800 mm): cameraman
   770 s on one worker of 2 threads against 968 s on two of 1 thread, coins 579 s against 756 s, with the
   same candidates and choice.
   (Before the workers' threads were set, two forked workers ran four threads on the two cores, and each
   plan 2.5 times slower than alone.)
3. The choice is the fastest candidate whose RMSE is at most ``quality`` times the raster's (and, with
   ``overpaint``, whose over-paint fraction is at most that many times the raster's; with ``ssim_drop``,
   whose SSIM is at most that much below the raster's). If none is, the one closest to the bounds (the
   least largest ratio to them), with a message saying so.

**Weight search** (``search=True``; the command line turns it on with ``--max-overpaint`` or
``--max-ssim-drop``, or with ``--quality`` on fixed strokes): instead of fixed multiples, each schedule's time weight and over-paint
weight are searched for the fastest plan within the bounds (:func:`search_weights`). One pair of weights
does not suit every picture: on a smooth one (chelsea) the default price of paint time leaves RMSE on the
table and its over-paint is speckle that a heavier over-paint weight removes; on a textured one (the
astronaut) the same weights are about right (docs/benchmarks.md). The raster is planned first (it sets
the bounds); then, with ``workers`` above 1, one schedule's search a worker, so that its warm starts stay in
that worker: the same plans and choice as one at a time.

The candidates' paint time against RMSE is the front that ``plots.front_figure`` draws.
"""

from __future__ import annotations

import math
import os
from collections.abc import Callable
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass, replace
from multiprocessing import get_context

import numpy as np

from ..base import InputError, pool_worker
from .canvas import quality as measure
from .planner import Plan, PlanSettings, Warm, free_dwell, plan, reference_raster, simulate
from .spray import SprayProfile
from .target import Target, _available_bytes, estimate_memory_bytes

__all__ = ["AutoSettings", "Candidate", "Choice", "candidate_schedules", "choose_schedule", "pick", "validate_auto"]

Progress = Callable[[str, float], None]


# The weight search's warm start: each plan of a schedule after its first starts its free solve from the last
# one's (the same paths, other weights) and runs a third of its iterations. Measured on the bounded 81/27/9
# search at 800 mm (RMSE <= 1.12 x, over-paint <= 1.2 x, SSIM drop <= 0.03; --lsq-iterations 100), cold
# against warm: cameraman 252 -> 233 s (8 -> 10 plans), 0.149 -> 0.145 of the raster's paint time; astronaut
# 384 -> 280 s (12 plans), 0.161 -> 0.162; coins 120 -> 86 s (5 plans), 0.187 -> 0.185; all within the bounds.
WARM_FRACTION = 0.34


@dataclass(frozen=True)
class AutoSettings:
    """What ``--strokes-mm auto`` searches. Diameters in mm; ``quality``: allowed RMSE over the raster's."""

    range_mm: tuple[float, float] = (9.0, 81.0)   # smallest and largest diameter
    counts: tuple[int, ...] = (3, 5, 7)           # layer counts tried
    time_weights: tuple[float, ...] = (1.0, 1.25, 1.6)  # lsq: multiples of --time-weight tried per count
    quality: float = 1.10
    workers: int | None = 1                       # plans (or, with search, schedules) at once; None: one
                                                  # per core (see the module's note on cores)
    overpaint: float | None = None                # largest over-paint fraction allowed, x the raster's
    search: bool = False                          # search the lsq weights per schedule (search_weights)
    schedules: tuple[tuple[float, ...], ...] | None = None  # None: geometric over range_mm, one per count
    max_plans: int = 12                           # weight search: plans per schedule at most
    ssim_drop: float | None = None                # largest SSIM drop allowed below the raster's
    warm_fraction: float = WARM_FRACTION          # weight search: a schedule's plans after its first start from
                                                  # the last one's free solve, for this fraction of its iterations


@dataclass(frozen=True)
class Candidate:
    strokes_mm: tuple[float, ...]
    paint_time_s: float
    rmse: float
    ssim: float
    overpaint_fraction: float
    time_weight: float = 0.0
    over_weight: float = 0.0

    @property
    def label(self) -> str:
        weights = f" @{self.time_weight:g}" if self.time_weight else ""
        if self.over_weight:
            weights += f", over {self.over_weight:g}"
        return "/".join(f"{d:g}" for d in self.strokes_mm) + weights

    def as_dict(self) -> dict:
        return {"strokes_mm": list(self.strokes_mm), "time_weight": self.time_weight,
                "over_weight": self.over_weight, "paint_time_s": self.paint_time_s, "rmse": self.rmse,
                "ssim": self.ssim, "overpaint_fraction": self.overpaint_fraction}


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
    overpaint: float | None = None
    ssim_drop: float | None = None

    @property
    def overpaint_bound(self) -> float | None:
        return None if self.overpaint is None else self.overpaint * self.raster.overpaint_fraction

    @property
    def ssim_floor(self) -> float | None:
        return None if self.ssim_drop is None else self.raster.ssim - self.ssim_drop

    def as_dict(self) -> dict:
        return {"quality": self.quality, "rmse_bound": self.quality * self.raster.rmse, "met": self.met,
                "overpaint": self.overpaint, "overpaint_bound": self.overpaint_bound,
                "ssim_drop": self.ssim_drop, "ssim_bound": self.ssim_floor,
                "chosen": list(self.chosen.strokes_mm), "chosen_time_weight": self.chosen.time_weight,
                "chosen_over_weight": self.chosen.over_weight, "raster": self.raster.as_dict(),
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
    if a.overpaint is not None and not (math.isfinite(a.overpaint) and a.overpaint > 0):
        raise InputError(f"--max-overpaint must be a positive multiple of the raster's over-paint fraction, "
                         f"not {a.overpaint!r}")
    if a.ssim_drop is not None and not (math.isfinite(a.ssim_drop) and 0 <= a.ssim_drop < 1):
        raise InputError(f"--max-ssim-drop must be an SSIM difference from 0 to below 1 (such as 0.03), "
                         f"not {a.ssim_drop!r}")
    if a.workers is not None and not (isinstance(a.workers, int) and a.workers >= 1):
        raise InputError(f"auto workers must be a whole number >= 1 (plans at once) or None (one per core), "
                         f"not {a.workers!r}")
    if a.max_plans < 1:
        raise InputError(f"the weight search needs at least 1 plan per schedule, not {a.max_plans}")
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


def _plan_one(target: Target, profile: SprayProfile, settings: PlanSettings,
              warm: Warm | None = None) -> tuple[Plan, Candidate]:
    p = plan(target, profile, settings, warm=warm)
    canvases = simulate(p)
    final = canvases[-1] if canvases else target.intensity * 0
    q = measure(final, target.intensity)
    lsq = settings.solver == "lsq" and settings.strategy == "layered"
    c = Candidate(tuple(settings.strokes_mm), p.paint_time_s, q.rmse, q.ssim, q.overpaint_fraction,
                  settings.time_weight if lsq else 0.0, settings.over_weight if lsq else 0.0)
    return p, c


OVER_STEP = (1.1, 2 ** 0.5)    # weight search: least and most factor on the over-paint weight per step
OVER_CAP = 4.0                 # weight search: over-paint weight at most this times --over-weight
TIME_UP, TIME_DOWN = 1.6, 2.5  # weight search: factors on the time weight while bracketing
MIN_TIME_WEIGHT = 1e-3
MAX_LEVELS = 6                 # weight search: over-paint weights tried per schedule at most


def violation(c: Candidate, rmse_bound: float, over_bound: float | None,
              ssim_floor: float | None = None) -> str | None:
    """The first bound ``c`` breaks ('rmse', 'ssim' or 'over-paint'), or None."""
    if c.rmse > rmse_bound:
        return "rmse"
    if ssim_floor is not None and c.ssim < ssim_floor:
        return "ssim"
    if over_bound is not None and c.overpaint_fraction > over_bound:
        return "over-paint"
    return None


def _inside(lo: float, hi: float, c_lo: Candidate, c_hi: Candidate, broken: str, rmse_bound: float,
            ssim_floor: float | None = None) -> float:
    """A time weight in the bracket (``lo`` feasible, ``hi`` breaking ``broken``).

    When ``hi`` breaks the RMSE bound or the SSIM floor, RMSE and SSIM are interpolated linearly in log
    time weight between the ends (they move smoothly with it), aiming 90 % of the way from ``lo``'s value
    to the first bound reached (a plan just inside is worth more than one just outside), kept within 15-85 %
    of the bracket. The over-paint fraction is a count of pixels crossing a gray level, too noisy to
    interpolate (astronaut, 81/27/9: 1.21 x the raster's at time weight 0.123, 1.16 x at 0.127), so that
    bracket is halved in log scale.
    """
    if broken == "over-paint":
        return math.sqrt(lo * hi)
    # (value at lo, value at hi, bound), signed so that the value grows with the time weight
    measures = [(c_lo.rmse, c_hi.rmse, rmse_bound)]
    if ssim_floor is not None:
        measures.append((-c_lo.ssim, -c_hi.ssim, -ssim_floor))
    fracs = [0.9 * (bound - v_lo) / (v_hi - v_lo) for v_lo, v_hi, bound in measures if v_hi > v_lo]
    if not fracs:
        return math.sqrt(lo * hi)
    return lo * (hi / lo) ** min(0.85, max(0.15, min(fracs)))


def search_weights(run: Callable[[PlanSettings], tuple[Plan, Candidate]], base: PlanSettings, rmse_bound: float,
                   over_bound: float | None, max_plans: int = 12, ssim_floor: float | None = None
                   ) -> tuple[tuple[Plan, Candidate] | None, list[Candidate], tuple[Plan, Candidate] | None]:
    """The fastest plan of ``base``'s schedule within the bounds, over the lsq time and over-paint weights.

    Paint time falls as the time weight rises, while RMSE and over-paint rise and SSIM falls; a heavier
    over-paint weight lowers the over-paint and raises the RMSE and the time. A plan below ``ssim_floor``
    is treated like one over the RMSE bound. Starting from ``base``'s weights, at one
    over-paint weight at a time (at most :data:`MAX_LEVELS`):

    - a plan over the over-paint bound raises the over-paint weight, by the factor the over-paint is over
      its bound (x 1.05, within :data:`OVER_STEP`; the over-paint fraction falls about in inverse proportion
      to the weight), up to :data:`OVER_CAP` times ``base.over_weight``, where it is treated as below;
    - a plan over the RMSE bound (or under the SSIM floor) lowers the time weight (by :data:`TIME_DOWN`, at most 3 times) until a
      plan is feasible or over-paint alone fails;
    - a feasible plan raises the time weight (by :data:`TIME_UP`, at most 4 times) until one is not;
    - after the first bracket, both steps are the last bracket's width instead;
    - every plan after the schedule's first starts from the last one's free solve (``run`` does that:
      :data:`WARM_FRACTION`);
    - a bracket (feasible, infeasible) is narrowed twice: where the RMSE reaches 90 % of the way to its
      bound, interpolated in log time weight, if the infeasible end breaks the RMSE bound (likewise the
      SSIM), else halved in
      log scale (:func:`_inside`). If the over-paint bound stopped the
      time weight, the search goes on from the bracket's infeasible end at an over-paint weight raised as
      above; otherwise it ends (a heavier over-paint weight only costs RMSE).

    At most ``max_plans`` plans. ``run`` plans one setting. Returns the fastest feasible plan and its
    candidate (None if there is none), every candidate, in the order planned, and the plan closest to the
    bounds (:func:`excess`) with its candidate: a plan depends on where its solve started (the warm starts),
    so planning the closest candidate's weights again would not give its figures (cameraman, time weight
    0.0064, over-paint weight 320: 8,809 s and 7.6 % over-painted warm, 10,380 s and 21.8 % cold).
    """
    tried: dict[tuple[float, float], Candidate] = {}
    best: tuple[Plan, Candidate] | None = None
    closest: tuple[Plan, Candidate] | None = None
    cap = base.over_weight * OVER_CAP

    def key(tw: float, ow: float) -> tuple[float, float]:
        return round(tw, 6), round(ow, 3)

    def at(tw: float, ow: float) -> str | None:
        """'ok', the violated bound, or None when the budget is spent."""
        nonlocal best, closest
        if key(tw, ow) not in tried:
            if len(tried) >= max_plans:
                return None
            p, c = run(replace(base, time_weight=tw, over_weight=ow))
            tried[key(tw, ow)] = c
            if closest is None or (excess(c, rmse_bound, over_bound, ssim_floor)
                                   < excess(closest[1], rmse_bound, over_bound, ssim_floor)):
                closest = (p, c)
            if violation(c, rmse_bound, over_bound, ssim_floor) is None and (best is None or c.paint_time_s < best[1].paint_time_s):
                best = (p, c)
        return violation(tried[key(tw, ow)], rmse_bound, over_bound, ssim_floor) or "ok"

    def heavier(tw: float, ow: float) -> float:
        excess = tried[key(tw, ow)].overpaint_fraction / max(over_bound or 0.0, 1e-12)
        return min(cap, ow * min(OVER_STEP[1], max(OVER_STEP[0], 1.05 * excess)))

    tw, ow, up, down = base.time_weight, base.over_weight, TIME_UP, TIME_DOWN
    for _ in range(MAX_LEVELS):
        last = ow >= cap * (1 - 1e-9)
        v = at(tw, ow)
        if v is None:
            break
        if v == "over-paint" and not last:
            ow = heavier(tw, ow)
            continue
        lo = hi = stop = None
        if v == "ok":
            lo = tw
            for _ in range(4):
                v = at(lo * up, ow)
                if v is None:
                    break
                if v != "ok":
                    hi, stop = lo * up, v
                    break
                lo *= up
        else:
            hi, stop = tw, v
            for _ in range(3):
                t = hi / down
                if t < MIN_TIME_WEIGHT:
                    break
                v = at(t, ow)
                if v is None or v == "ok":
                    lo = t if v == "ok" else None
                    break
                hi, stop = t, v
                if v == "over-paint" and not last:
                    break
        if lo is not None and hi is not None:
            for _ in range(2):
                mid = _inside(lo, hi, tried[key(lo, ow)], tried[key(hi, ow)], stop, rmse_bound, ssim_floor)
                v = at(mid, ow)
                if v is None:
                    break
                if v == "ok":
                    lo = mid
                else:
                    hi, stop = mid, v
        if stop != "over-paint" or last or hi is None:
            break
        if lo is not None:  # the next bracket is about as wide as this one
            up = down = max(hi / lo, 1.05)
        tw, ow = hi, heavier(hi, ow)
    return best, list(tried.values()), closest


def choose_schedule(target: Target, profile: SprayProfile, settings: PlanSettings, auto: AutoSettings,
                    progress: Progress | None = None) -> Choice:
    """Plan every candidate schedule and the raster; return the fastest candidate within the quality bound."""
    validate_auto(auto, profile)
    schedules = list(auto.schedules) if auto.schedules else candidate_schedules(auto.range_mm, auto.counts)
    if auto.search:
        return _search_schedules(target, profile, settings, auto, schedules, progress)
    jobs = [reference_raster(settings, auto.range_mm[0])]
    weights = [settings.time_weight * m for m in auto.time_weights] if settings.solver == "lsq" else [settings.time_weight]
    jobs += [replace(settings, strategy="layered", strokes_mm=s, time_weight=w) for s in schedules for w in weights]
    results: dict[int, tuple[Plan, Candidate]] = {}
    workers = _pool_size(auto.workers, len(jobs), target)
    if progress:
        progress(f"planning {len(jobs) - 1} schedules and the raster", 0.0)
    if workers == 1:
        for i, job in enumerate(jobs):
            results[i] = _plan_one(target, profile, job)
            if progress:
                progress(f"{len(results)}/{len(jobs)} planned", len(results) / len(jobs))
    else:
        with ProcessPoolExecutor(workers, mp_context=get_context("spawn"), initializer=pool_worker,
                                 initargs=(os.getpid(), workers)) as pool:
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


def _pool_size(asked: int | None, jobs: int, target: Target) -> int:
    """Plans at once: ``asked`` (None: one per core), at most the jobs and the cores, and as many whole plans as
    the memory available holds (each worker holds one, and the parent keeps the results)."""
    cores = os.cpu_count() or 1
    workers = max(1, min(cores if asked is None else asked, cores, jobs))
    per_plan = estimate_memory_bytes(*target.intensity.shape)
    while workers > 1 and (workers + 1) * per_plan > 0.9 * _available_bytes():
        workers -= 1
    return workers


def _search_schedule(target: Target, profile: SprayProfile, settings: PlanSettings, auto: AutoSettings,
                     strokes: tuple[float, ...], bounds: tuple[float, float | None, float | None],
                     note: Callable[[PlanSettings], None] | None = None
                     ) -> tuple[tuple[Plan, Candidate] | None, list[Candidate], tuple[Plan, Candidate] | None]:
    """:func:`search_weights` on one schedule within ``bounds`` (RMSE bound, over-paint bound, SSIM floor);
    each plan after the first starts from the last one's free solve. ``note`` hears of each plan first."""
    last: list[np.ndarray] = []

    def run(job: PlanSettings) -> tuple[Plan, Candidate]:
        if note is not None:
            note(job)
        warm = Warm(last[-1], auto.warm_fraction) if last and auto.warm_fraction < 1.0 else None
        out = _plan_one(target, profile, job, warm)
        dwell = free_dwell(out[0])
        if dwell is not None:
            last[:] = [dwell]
        return out

    rmse_bound, over_bound, ssim_floor = bounds
    return search_weights(run, replace(settings, strokes_mm=tuple(strokes)), rmse_bound, over_bound,
                          auto.max_plans, ssim_floor)


def _search_schedules(target: Target, profile: SprayProfile, settings: PlanSettings, auto: AutoSettings,
                      schedules: list[tuple[float, ...]], progress: Progress | None) -> Choice:
    """The weight search (:func:`search_weights`) on every schedule; the fastest feasible plan of all."""
    if settings.solver != "lsq" or settings.strategy != "layered":
        raise InputError("--max-overpaint and --quality on fixed strokes search the lsq solver's weights: "
                         "use --solver lsq --strategy layered")
    total = 1 + len(schedules) * auto.max_plans
    done = [0]

    def note(job: PlanSettings) -> None:
        if progress:
            progress(f"plan {done[0] + 1} ({'/'.join(f'{d:g}' for d in job.strokes_mm)} mm, time weight "
                     f"{job.time_weight:.3g}, over-paint weight {job.over_weight:g})", done[0] / total)
        done[0] += 1

    note(reference := reference_raster(settings, min(min(s) for s in schedules)))
    raster_plan, raster = _plan_one(target, profile, reference)
    bounds = (auto.quality * raster.rmse,
              None if auto.overpaint is None else auto.overpaint * raster.overpaint_fraction,
              None if auto.ssim_drop is None else raster.ssim - auto.ssim_drop)
    rmse_bound, over_bound, ssim_floor = bounds
    workers = _pool_size(auto.workers, len(schedules), target)
    searches: list[tuple[tuple[Plan, Candidate] | None, list[Candidate], tuple[Plan, Candidate] | None]] = []
    if workers == 1:
        for strokes in schedules:
            searches.append(_search_schedule(target, profile, settings, auto, strokes, bounds, note))
    else:  # one schedule's search a worker (its warm starts stay in that worker), in the schedules' order
        if progress:
            progress(f"searching {len(schedules)} schedules, {workers} at once", done[0] / total)
        with ProcessPoolExecutor(workers, mp_context=get_context("spawn"), initializer=pool_worker,
                                 initargs=(os.getpid(), workers)) as pool:
            futures = [pool.submit(_search_schedule, target, profile, settings, auto, s, bounds) for s in schedules]
            for k, future in enumerate(futures):
                searches.append(future.result())
                if progress:
                    progress(f"{k + 1}/{len(schedules)} schedules searched", (k + 1) / len(schedules))
    found = [best for best, _, _ in searches if best is not None]
    candidates = [c for _, tried, _ in searches for c in tried]
    if found:
        best, met = min(found, key=lambda pc: pc[1].paint_time_s), True
    else:  # none within the bounds: the closest plan of all, as it was planned
        best = min((near for _, _, near in searches if near is not None),
                   key=lambda pc: excess(pc[1], rmse_bound, over_bound, ssim_floor))
        met = False
    return Choice(best[0], best[1], tuple(candidates), raster, raster_plan, auto.quality, met, auto.overpaint,
                  auto.ssim_drop)


def pick(candidates: list[Candidate], rmse_bound: float, over_bound: float | None = None,
         ssim_floor: float | None = None) -> tuple[int, bool]:
    """Index of the fastest candidate within the bounds, and True; else the closest one, and False.

    Closest: the lowest RMSE with the RMSE bound alone; else the least of the largest ratio to a bound:
    ``rmse / rmse_bound``, ``over-paint / over_bound`` and ``(1 - ssim) / (1 - ssim_floor)``.
    """
    within = [k for k, c in enumerate(candidates) if violation(c, rmse_bound, over_bound, ssim_floor) is None]
    if within:
        return min(within, key=lambda k: candidates[k].paint_time_s), True
    return min(range(len(candidates)), key=lambda k: excess(candidates[k], rmse_bound, over_bound, ssim_floor)), False


def excess(c: Candidate, rmse_bound: float, over_bound: float | None = None,
           ssim_floor: float | None = None) -> float:
    """How far ``c`` is from the bounds: the largest of ``rmse / rmse_bound``, ``over-paint / over_bound`` and
    ``(1 - ssim) / (1 - ssim_floor)`` (at most 1 within them)."""
    e = c.rmse / rmse_bound
    if over_bound is not None:
        e = max(e, c.overpaint_fraction / max(over_bound, 1e-12))
    if ssim_floor is not None:
        e = max(e, (1.0 - c.ssim) / max(1.0 - ssim_floor, 1e-12))
    return e
