"""``--strokes-mm auto``: the candidate schedules, the choice against the raster, and the front picture."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from paintcam.base.errors import InputError
from paintcam.cli import main
from paintcam.plan.planner import PlanSettings
from paintcam.plan.schedule import AutoSettings, Candidate, candidate_schedules, choose_schedule, pick, validate_auto
from paintcam.plan.spray import load_profile
from paintcam.plan.target import make_target

PROFILE = load_profile("paper-2015")


def blob_picture(h=120, w=160):
    """Gray picture (row 0 = top): a dark disk, a mid-gray bar and a light background."""
    import cv2

    g = np.full((h, w), 0.9, np.float32)
    cv2.circle(g, (55, 60), 35, 0.25, -1)
    cv2.rectangle(g, (110, 15), (145, 105), 0.55, -1)
    return cv2.GaussianBlur(g, (0, 0), 1.5)


def test_candidates_are_geometric_between_the_range_ends():
    assert candidate_schedules((9.0, 81.0), (3,)) == [(81.0, 27.0, 9.0)]
    for s in candidate_schedules((9.0, 81.0), (2, 4, 5, 6, 7)):
        assert s[0] == 81.0 and s[-1] == 9.0
        ratios = [b / a for a, b in zip(s, s[1:])]
        assert all(r < 1 for r in ratios)
        assert max(ratios) - min(ratios) < 0.02  # geometric, up to the 0.1 mm rounding
        assert math.prod(ratios) == pytest.approx(9 / 81)


@pytest.fixture(scope="module")
def choice():
    target = make_target(blob_picture(), 160.0, 1.0)
    settings = PlanSettings(vmax_mm_s=500.0)
    return target, choose_schedule(target, PROFILE, settings, AutoSettings(range_mm=(8.0, 32.0), counts=(2, 3, 4),
                                                                           quality=1.25, workers=2))


def test_a_higher_time_weight_paints_faster(choice):
    _, c = choice
    for n in (2, 3, 4):
        times = [k.paint_time_s for k in c.candidates if len(k.strokes_mm) == n]
        assert times == sorted(times, reverse=True) and times[-1] < 0.97 * times[0]


def test_choice_is_the_fastest_schedule_within_the_rmse_bound(choice):
    _, c = choice
    assert len(c.candidates) == 9 and c.met  # 3 layer counts x 3 time weights
    bound = c.quality * c.raster.rmse
    within = [k for k in c.candidates if k.rmse <= bound]
    assert c.chosen.rmse <= bound
    assert c.chosen.paint_time_s == min(k.paint_time_s for k in within)
    assert c.plan.paint_time_s == pytest.approx(c.chosen.paint_time_s)
    assert c.chosen.paint_time_s < 0.5 * c.raster.paint_time_s  # layered beats the raster by far


def test_parallel_and_serial_search_agree(choice):
    target, c = choice
    serial = choose_schedule(target, PROFILE, PlanSettings(vmax_mm_s=500.0),
                             AutoSettings(range_mm=(8.0, 32.0), counts=(2, 3, 4), quality=1.25, workers=1))
    assert [k.paint_time_s for k in serial.candidates] == [k.paint_time_s for k in c.candidates]
    assert serial.raster.rmse == c.raster.rmse


def test_unreachable_quality_keeps_the_closest_and_says_so(tmp_path):
    c = [Candidate((81.0, 27.0, 9.0), 100.0, 0.060, 0.8, 0.01), Candidate((81.0, 9.0), 50.0, 0.070, 0.8, 0.01),
         Candidate((81.0, 40.0, 20.0, 9.0), 80.0, 0.064, 0.8, 0.01)]
    assert pick(c, 0.065) == (2, True)   # fastest of the two within the bound
    assert pick(c, 0.080) == (1, True)
    assert pick(c, 0.050) == (0, False)  # none within: the lowest RMSE


@pytest.mark.parametrize("auto, words", [
    (AutoSettings(range_mm=(9.0, 9.0)), "two increasing"),
    (AutoSettings(range_mm=(9.0, float("nan"))), "two increasing"),
    (AutoSettings(quality=0.9), "at least 1"),
    (AutoSettings(range_mm=(1.0, 81.0)), "outside spray profile"),
    (AutoSettings(workers=0), "whole number >= 1"),
    (AutoSettings(workers=1.5), "whole number >= 1"),
])
def test_bad_auto_settings_are_refused_with_the_reason(auto, words):
    with pytest.raises(InputError, match=words):
        validate_auto(auto, PROFILE)


def test_cli_auto_writes_the_front_and_the_schedule(tmp_path, capsys):
    import cv2

    g = (blob_picture() * 255).astype(np.uint8)
    pic = tmp_path / "blob.png"
    cv2.imwrite(str(pic), g)
    out = tmp_path / "job"
    assert main(["plan", str(pic), "-o", str(out), "--strokes-mm", "auto", "--stroke-range-mm", "8,24",
                 "--quality", "1.3", "-q"]) == 0
    report = json.loads((out / "report.json").read_text())
    s = report["schedule"]
    assert len(s["candidates"]) == 9 and s["chosen"] in [c["strokes_mm"] for c in s["candidates"]]
    assert sorted({c["time_weight"] for c in s["candidates"]}) == pytest.approx([0.1, 0.125, 0.16])
    assert [la["diameter_mm"] for la in report["layers"]] == pytest.approx(s["chosen"])
    assert report["raster_baseline"]["paint_time_ratio"] < 1
    assert (out / "front.png").stat().st_size > 1000 and "front.png" in report["files"]


# --- the weight search (--max-overpaint, --quality on fixed strokes) ---

def _model(calls):
    """A stand-in planner: paint time falls with the time weight and rises with the over-paint weight; RMSE
    rises with both; over-paint rises with the time weight and falls with the over-paint weight."""
    from paintcam.plan.schedule import Candidate

    def run(s):
        calls.append((s.time_weight, s.over_weight))
        tw, ow = s.time_weight, s.over_weight
        c = Candidate(tuple(s.strokes_mm), 1000.0 / (1 + 10 * tw) * (1 + ow / 1000), 0.05 * (1 + tw) * (1 + ow / 2000),
                      0.9, 0.02 * (1 + 5 * tw) * 80 / ow, tw, ow)
        return object(), c
    return run


def test_weight_search_raises_the_overpaint_weight_while_overpaint_binds_and_stays_feasible():
    from paintcam.plan.schedule import search_weights, violation

    calls = []
    base = PlanSettings(time_weight=0.1, over_weight=80.0)
    rmse_bound, over_bound = 0.05 * 1.2 * 1.08, 0.02 * 1.5   # at ow 80 over-paint binds first (tw 0.1)
    best, tried, _ = search_weights(_model(calls), base, rmse_bound, over_bound, max_plans=20)
    assert best is not None and violation(best[1], rmse_bound, over_bound) is None
    feasible = [c for c in tried if violation(c, rmse_bound, over_bound) is None]
    assert best[1].paint_time_s == min(c.paint_time_s for c in feasible)
    assert max(ow for _, ow in calls) > 80.0                 # it went to a heavier over-paint weight
    # and there it is faster than the best the default over-paint weight allowed
    at80 = [c for c in feasible if c.over_weight == 80.0]
    assert at80 and best[1].paint_time_s < 0.95 * min(c.paint_time_s for c in at80)
    assert len(calls) == len(set(calls)) == len(tried)       # no plan made twice


def test_weight_search_stops_at_the_rmse_bound_and_keeps_to_its_budget():
    from paintcam.plan.schedule import excess, search_weights

    calls = []
    # no over-paint bound: only the time weight moves, and the over-paint weight stays the default
    best, tried, _ = search_weights(_model(calls), PlanSettings(time_weight=0.1), 0.05 * 1.3, None, max_plans=20)
    assert {ow for _, ow in calls} == {80.0}
    assert best[1].rmse <= 0.05 * 1.3 and best[1].time_weight > 0.1   # went up from 0.1
    # the bracket is narrowed towards the bound (here at time weight 0.25), not just halved: within 2 %
    # of it after the bracketing (0.16 feasible, 0.256 not) and two steps; halving gave 0.228
    assert 0.245 <= best[1].time_weight <= 0.25
    calls.clear()
    best, tried, closest = search_weights(_model(calls), PlanSettings(time_weight=0.1), 0.05 * 1.0001, 1e-9,
                                          max_plans=4)
    assert len(calls) == 4                                   # nothing feasible: stops at the budget
    # ... and hands back the plan closest to the bounds, as planned (not its weights, to be planned again)
    assert best is None and closest is not None
    assert closest[1] == min(tried, key=lambda c: excess(c, 0.05 * 1.0001, 1e-9))


def test_pick_with_an_overpaint_bound_takes_the_fastest_feasible_else_the_least_excess():
    c = [Candidate((81.0, 9.0), 100.0, 0.060, 0.8, 0.010), Candidate((81.0, 9.0), 50.0, 0.060, 0.8, 0.030),
         Candidate((81.0, 9.0), 80.0, 0.064, 0.8, 0.012)]
    assert pick(c, 0.065, 0.02) == (2, True)    # the fastest, 1, over-paints too much
    assert pick(c, 0.065, None) == (1, True)
    assert pick(c, 0.059, 0.011) == (0, False)  # none: the least max(RMSE / bound, over-paint / bound)


def _ssim_model(calls):
    """The stand-in planner of _model, with an SSIM that falls with the time weight: 0.95 - 0.2 tw."""
    from paintcam.plan.schedule import Candidate

    base = _model(calls)

    def run(s):
        p, c = base(s)
        return p, Candidate(c.strokes_mm, c.paint_time_s, c.rmse, 0.95 - 0.2 * s.time_weight,
                            c.overpaint_fraction, c.time_weight, c.over_weight)
    return run


def test_weight_search_keeps_to_the_ssim_floor_and_narrows_towards_it():
    from paintcam.plan.schedule import search_weights, violation

    calls = []
    # RMSE alone would allow time weight 0.25 (see above); SSIM >= 0.91 allows 0.2
    best, tried, _ = search_weights(_ssim_model(calls), PlanSettings(time_weight=0.1), 0.05 * 1.3, None,
                                 max_plans=20, ssim_floor=0.91)
    assert best[1].ssim >= 0.91 and violation(best[1], 0.05 * 1.3, None, 0.91) is None
    # interpolated towards the floor (not the RMSE bound, at 0.25): within 3 % of its time weight (0.2)
    # after the bracketing (0.16 feasible, 0.256 not) and two steps (0.191, 0.199)
    assert 0.194 <= best[1].time_weight <= 0.2
    assert len(tried) == 5
    assert violation(Candidate((9.0,), 1.0, 0.01, 0.90, 0.0), 1.0, None, 0.91) == "ssim"
    assert violation(Candidate((9.0,), 1.0, 0.01, 0.90, 0.0), 1.0, None, None) is None


def test_pick_with_an_ssim_floor_takes_the_fastest_feasible_else_the_least_excess():
    c = [Candidate((81.0, 9.0), 100.0, 0.060, 0.90, 0.010), Candidate((81.0, 9.0), 50.0, 0.060, 0.80, 0.010),
         Candidate((81.0, 9.0), 80.0, 0.064, 0.88, 0.010)]
    assert pick(c, 0.065, None, 0.85) == (2, True)     # the fastest, 1, is under the floor
    assert pick(c, 0.065, None, None) == (1, True)
    # none within: the least max(RMSE / bound, (1 - SSIM) / (1 - floor)): 0 has 1.0 / 0.909, 2 has 1.0 / 1.09
    assert pick(c, 0.060, None, 0.91) == (0, False)


def test_cli_quality_on_fixed_strokes_searches_the_weights(tmp_path):
    import cv2

    pic = tmp_path / "blob.png"
    cv2.imwrite(str(pic), (blob_picture() * 255).astype(np.uint8))
    out = tmp_path / "job"
    assert main(["plan", str(pic), "-o", str(out), "--strokes-mm", "32,16,8", "--quality", "1.15",
                 "--max-overpaint", "2", "--max-ssim-drop", "0.05", "-q", "--no-motion"]) == 0
    report = json.loads((out / "report.json").read_text())
    s = report["schedule"]
    raster = s["raster"]
    assert s["met"] and s["rmse_bound"] == pytest.approx(1.15 * raster["rmse"])
    assert s["ssim_bound"] == pytest.approx(raster["ssim"] - 0.05)
    assert report["quality"]["rmse"] <= s["rmse_bound"] * (1 + 1e-9)
    assert report["quality"]["overpaint_fraction"] <= s["overpaint_bound"] + 1e-12
    assert report["quality"]["ssim"] >= s["ssim_bound"] - 1e-12
    assert len({(c["time_weight"], c["over_weight"]) for c in s["candidates"]}) == len(s["candidates"]) >= 3
    feasible = [c for c in s["candidates"] if c["rmse"] <= s["rmse_bound"] and
                c["overpaint_fraction"] <= s["overpaint_bound"] and c["ssim"] >= s["ssim_bound"]]
    assert report["paint_time_s"] == pytest.approx(min(c["paint_time_s"] for c in feasible))
    assert all(c["strokes_mm"] == [32.0, 16.0, 8.0] for c in s["candidates"])
    assert "front.png" in report["files"]


@pytest.mark.parametrize("args, words", [
    (["--max-overpaint", "-1"], "--max-overpaint must be a positive"),
    (["--max-ssim-drop", "nan"], "--max-ssim-drop must be an SSIM difference"),
    (["--max-ssim-drop", "0.03", "--strategy", "raster", "--strokes-mm", "8"], "searches a layered plan's weights"),
    (["--lsq-iterations", "0"], "--lsq-iterations must be a whole number from 1"),
    (["--quality", "1.1", "--strategy", "raster", "--strokes-mm", "8"], "searches a layered plan's weights"),
    (["--quality", "1.1", "--solver", "paper"], "search the lsq solver's weights"),
    (["--over-weight", "nan"], "--over-weight must be a positive finite number"),
])
def test_cli_bad_search_options_say_what_to_fix(tmp_path, capsys, args, words):
    import cv2

    pic = tmp_path / "blob.png"
    cv2.imwrite(str(pic), (blob_picture() * 255).astype(np.uint8))
    out = tmp_path / "job"
    assert main(["plan", str(pic), "-o", str(out), "--strokes-mm", "32,16,8", "-q", "--no-motion", *args]) != 0
    err = capsys.readouterr().err
    assert words in err and "Traceback" not in err and len(err.strip().splitlines()) <= 3
    assert not out.exists()


def test_lsq_iterations_set_the_solver_budget_and_leave_the_raster_reference_alone():
    from paintcam.plan.planner import plan, reference_raster

    target = make_target(blob_picture(), 160.0, 1.0)
    records = {}
    for n in (2, 20):
        p = plan(target, PROFILE, PlanSettings(strokes_mm=(32.0, 16.0, 8.0), vmax_mm_s=500.0, lsq_iterations=n))
        records[n] = p.layers[0].solver_records[0]
    # three layers: 3 n free iterations, half as many with the floor (unless f stops falling first)
    assert records[2].iterations == [6, 3]
    assert 30 < records[20].iterations[0] <= 60 and records[20].iterations[1] <= 30
    assert records[20].objective[-1] < records[2].objective[-1]       # more iterations: closer to the optimum
    ref = reference_raster(PlanSettings(lsq_iterations=200))
    assert ref.lsq_iterations == PlanSettings.lsq_iterations and ref.strategy == "raster"


def _opencv_threads() -> int:
    import cv2

    return cv2.getNumThreads()


def test_pool_workers_run_opencv_on_their_share_of_the_cores():
    # Left alone, each worker runs OpenCV on every core: two of them on 2 cores ran four threads. pool_worker
    # sets each worker's share (in a spawned worker: in a forked one, after the parent's pool has started, it
    # would wait for ever).
    import os
    from concurrent.futures import ProcessPoolExecutor
    from multiprocessing import get_context

    from paintcam.base import core_share, pool_worker

    import cv2

    cores = os.cpu_count() or 1
    assert core_share(1) == cores and core_share(2) == max(1, cores // 2) and core_share(4 * cores) == 1
    cv2.GaussianBlur(np.random.default_rng(0).random((1000, 1000), np.float32), (0, 0), 5.0)  # the parent's pool
    with ProcessPoolExecutor(2, mp_context=get_context("spawn"), initializer=pool_worker,
                             initargs=(os.getpid(), 2)) as pool:
        assert [f.result() for f in [pool.submit(_opencv_threads) for _ in range(4)]] == [core_share(2)] * 4


def test_the_bounded_search_over_schedules_on_two_workers_agrees_with_one():
    # One schedule's weight search a worker (warm starts stay in it): the same plans, the same choice.
    target = make_target(blob_picture(), 160.0, 1.0)
    settings = PlanSettings(vmax_mm_s=500.0, lsq_iterations=40)
    runs = [choose_schedule(target, PROFILE, settings,
                            AutoSettings(range_mm=(8.0, 32.0), schedules=((32.0, 8.0), (32.0, 16.0, 8.0)),
                                         quality=1.25, overpaint=1.5, search=True, max_plans=4, workers=w))
            for w in (1, 2)]
    (serial, parallel) = runs
    assert len(serial.candidates) >= 4
    assert [(k.strokes_mm, k.time_weight, k.over_weight, k.paint_time_s) for k in parallel.candidates] == \
        [(k.strokes_mm, k.time_weight, k.over_weight, k.paint_time_s) for k in serial.candidates]
    assert parallel.chosen == serial.chosen and parallel.met == serial.met
    assert parallel.plan.paint_time_s == pytest.approx(serial.plan.paint_time_s, rel=1e-12)


def test_a_search_that_meets_no_bound_delivers_the_closest_plan_as_it_measured_it():
    # A plan depends on where its solve started (the search warm-starts each plan from the last), so the
    # closest candidate's weights planned again differ from it (cameraman, 800 mm: 7.6 % over-painted in the
    # search, 21.8 % planned again). The plan delivered is the one that was measured.
    from paintcam.plan import quality, simulate

    target = make_target(blob_picture(), 160.0, 1.0)
    settings = PlanSettings(vmax_mm_s=500.0, lsq_iterations=40, speed_accel_mm_s2=5000.0)
    choice = choose_schedule(target, PROFILE, settings,
                             AutoSettings(range_mm=(8.0, 32.0), schedules=((32.0, 8.0),), quality=1.0, overpaint=0.01,
                                          search=True, max_plans=4))
    assert not choice.met and len(choice.candidates) == 4
    q = quality(simulate(choice.plan)[-1], target.intensity)
    print(f"\nclosest: {choice.chosen.label}, RMSE {choice.chosen.rmse:.5f}, delivered {q.rmse:.5f}")
    assert q.rmse == pytest.approx(choice.chosen.rmse, rel=1e-9)
    assert q.overpaint_fraction == choice.chosen.overpaint_fraction
    assert choice.plan.paint_time_s == pytest.approx(choice.chosen.paint_time_s, rel=1e-12)
    assert choice.chosen == min(choice.candidates, key=lambda c: (max(c.rmse / (1.0 * choice.raster.rmse),
                                                                     c.overpaint_fraction / choice.overpaint_bound)))
