"""Spray profiles: the paper preset, standoff <-> diameter, flow laws, and bad profiles."""

from __future__ import annotations

import math

import pytest

from paintcam.base.errors import ProfileError
from paintcam.base.resources import data_dir
from paintcam.plan.spray import known_profiles, load_profile, stroke_kernel


def test_paper_preset():
    p = load_profile("paper-2015")
    assert "paper-2015" in known_profiles()
    for d in (81.0, 27.0, 9.0):
        s = p.stroke_for_diameter(d)
        assert s.truncation_sigma == 2.0 and s.peak_rate_per_s == 0.3
        assert s.diameter_mm == pytest.approx(d)
        assert s.sigma_mm == pytest.approx(d / 4)
        back = p.stroke_at(s.standoff_mm)  # standoff -> stroke is the inverse
        assert back.sigma_mm == pytest.approx(s.sigma_mm)
    assert p.stroke_for_diameter(81).standoff_mm > p.stroke_for_diameter(9).standoff_mm  # farther is wider


def test_outside_the_calibrated_range_is_refused():
    p = load_profile("paper-2015")
    _lo, hi = p.diameter_range_mm
    with pytest.raises(ProfileError, match="outside"):
        p.stroke_for_diameter(hi * 1.5)
    with pytest.raises(ProfileError, match="outside"):
        p.stroke_at(p.standoff_max_mm + 1)


def test_constant_flow_law_keeps_the_ink_rate(tmp_path):
    text = (data_dir("calibration") / "paper-2015.toml").read_text()
    f = tmp_path / "flow.toml"
    f.write_text(text.replace('law = "constant_peak"', 'law = "constant_flow"'))
    p = load_profile(f)
    a, b = p.stroke_for_diameter(81), p.stroke_for_diameter(9)
    assert a.ink_rate == pytest.approx(b.ink_rate, rel=1e-9)
    assert b.peak_rate_per_s == pytest.approx(a.peak_rate_per_s * 81, rel=1e-9)


def test_kernel_integral_is_the_ink_rate():
    s = load_profile("paper-2015").stroke_for_diameter(40)
    for ppm in (1.0, 2.0):
        k = stroke_kernel(s, ppm)
        assert k.sum() / ppm**2 == pytest.approx(s.ink_rate, rel=0.01)
    assert s.ink_rate == pytest.approx(0.3 * 2 * math.pi * 10.0**2 * (1 - math.exp(-2)))


@pytest.mark.parametrize("edit, message", [
    (lambda t: t.replace("slope = 0.1", "slope = -0.1"), "slope must be positive"),
    (lambda t: t.replace("slope = 0.1", 'slope = "x"'), "'cone.slope' must be a float"),
    (lambda t: t + "\nbogus = 1\n", "unknown key"),
    (lambda t: t.replace("truncation_sigma = 2.0\n", ""), "missing key 'truncation_sigma'"),
    (lambda t: t.replace('law = "constant_peak"', 'law = "magic"'), "rate.law must be one of"),
    (lambda t: t + "[[[", "not valid TOML"),
])
def test_bad_profiles_name_the_problem(tmp_path, edit, message):
    text = (data_dir("calibration") / "paper-2015.toml").read_text()
    f = tmp_path / "bad.toml"
    f.write_text(edit(text))
    with pytest.raises(ProfileError, match=message):
        load_profile(f)


def test_unknown_profile_lists_the_known_ones():
    with pytest.raises(ProfileError, match="known: .*paper-2015"):
        load_profile("no-such-gun")
