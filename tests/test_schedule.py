"""``--strokes-mm auto``: the candidate schedules, the choice against the raster, and the front picture."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from paintcam.cli import main
from paintcam.errors import InputError
from paintcam.planner import PlanSettings
from paintcam.schedule import AutoSettings, Candidate, candidate_schedules, choose_schedule, pick, validate_auto
from paintcam.spray import load_profile
from paintcam.target import make_target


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
