"""The valve's shortest spray-on and spray-off (the spray profile's [valve]) in the lsq planner."""

from __future__ import annotations

from dataclasses import replace

import cv2
import numpy as np
import pytest

from paintcam.plan.lsq import valve_rule
from paintcam.plan.planner import PlanSettings, plan
from paintcam.plan.spray import ProfileError, load_profile
from paintcam.plan.target import make_target


def test_valve_rule_by_hand():
    # one path of 10 points, 1 px apart, crossed at 100 px/s when off: a 1-point gap takes 10 ms, a 3-point one 30 ms
    on = np.array([1, 1, 0, 1, 1, 1, 0, 0, 0, 1], bool)
    t = np.full(10, 0.01)
    floor = np.full(10, 0.001)
    ds = np.ones(10)
    offsets = np.array([0, 10])
    out, bridged, removed = valve_rule(on, t, floor, ds, offsets, 0.025, 0.015, 100.0)
    # the 10 ms gap is sprayed through (the valve cannot close and open in it), the 30 ms one is not;
    # then the last piece (one point, 10 ms on) is shorter than the valve opens for: off
    assert out.tolist() == [1, 1, 1, 1, 1, 1, 0, 0, 0, 0]
    assert bridged == 1 and removed == 1
    # no valve limits: nothing changes
    same, b0, r0 = valve_rule(on, t, floor, ds, offsets, 0.0, 0.0, 100.0)
    assert same.tolist() == on.tolist() and b0 == r0 == 0
    # a whole path shorter than the on-time goes
    short, _, r = valve_rule(np.ones(3, bool), np.full(3, 0.005), np.full(3, 0.001), np.ones(3), np.array([0, 3]),
                             0.02, 0.0, 100.0)
    assert not short.any() and r == 3


def _speckles(h=90, w=120, seed=3):
    """Fine detail: small dark dots and thin lines, where the optimiser switches the spray often."""
    rng = np.random.default_rng(seed)
    g = np.full((h, w), 0.92, np.float32)
    for _ in range(60):
        cv2.circle(g, (int(rng.integers(5, w - 5)), int(rng.integers(5, h - 5))), int(rng.integers(1, 3)), 0.3, -1)
    for k in range(0, w, 14):
        cv2.line(g, (k, 10), (k + 6, h - 10), 0.5, 1)
    return g


@pytest.mark.parametrize("picture", ["speckles", "smooth"])
def test_planned_paths_respect_the_valve(picture):
    g = _speckles() if picture == "speckles" else cv2.GaussianBlur(_speckles(seed=5), (0, 0), 6.0)
    target = make_target(g, 120.0, 1.0)
    settings = PlanSettings(strokes_mm=(16.0, 6.0), vmax_mm_s=400.0)
    free = plan(target, replace(load_profile("paper-2015"), min_on_s=0.0, min_off_s=0.0), settings)
    valve = replace(load_profile("paper-2015"), min_on_s=0.03, min_off_s=0.03)
    held = plan(target, valve, settings)
    for layer in held.layers:
        tp = layer.paths
        for p in range(tp.n_paths):
            a, b = tp.offsets[p], tp.offsets[p + 1]
            # every spray-on piece lasts the valve's on-time
            assert layer.dwell_s[a:b].sum() >= 0.03 - 1e-9
        # every gap between two pieces on one line takes at least the off-time at the speed limit
        starts, ends = tp.xy[tp.offsets[1:-1]], tp.xy[tp.offsets[1:-1] - 1]
        same_line = np.abs(starts[:, 1] - ends[:, 1]) < 1e-6
        gaps = np.linalg.norm(starts - ends, axis=1)[same_line]
        assert np.all(gaps / settings.vmax_mm_s >= 0.03 - 1e-9) or not len(gaps)
    switches = lambda p: sum(layer.paths.n_paths for layer in p.layers)  # noqa: E731
    assert switches(held) <= switches(free)
    if picture == "speckles":
        assert switches(held) < 0.8 * switches(free)


def test_valve_keys_in_the_spray_profile(tmp_path):
    base = (load_profile("paper-2015"))
    assert base.min_on_s == 0.03 and base.min_off_s == 0.03
    text = (tmp_path / "p.toml")
    src = open(__import__("paintcam").__file__.replace("__init__.py", "../calibration/paper-2015.toml")).read()
    for bad, what in (("min_on_s = -1", "min_on_s"), ("min_off_s = nan", "min_off_s"), ("min_on_s = 'x'", "min_on_s")):
        text.write_text(src.replace("min_on_s = 0.03", bad) if "min_on" in bad else src.replace("min_off_s = 0.03", bad))
        with pytest.raises(ProfileError, match=f"valve.{what}"):
            load_profile(text)
