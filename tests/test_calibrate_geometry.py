"""paintcam calibrate over scan geometries (issue 17): px/mm, the burst's share of its scan, gamma or linear,
constant peak or constant flow, off-centre bursts. The full grid is ``benchmarks/calibration_recovery.py --grid``;
here a subset that holds its hardest cases (bursts in +-3 sigma windows, which biased sigma 5-7 % low before
the paper white was fitted to the paper alone) and the issue's own geometry."""

from __future__ import annotations

import math
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from scipy import ndimage

from paintcam.calibrate import calibrate
from paintcam.calibrate.fit import local_median
from paintcam.calibrate.manifest import ScanEntry, Tone, load_manifest
from paintcam.calibrate.scan import analyse_scan
from paintcam.calibrate.synth import SETTINGS, geometry_grid, render_scan, scan_layout, write_campaign

GRID = {s.name: s for s in geometry_grid()}
SUBSET = [
    "ppm1-ext3-g2.2-peak-mid-t2",     # 1 px/mm, +-3 sigma, centred: sigma 6.1 % low before
    "ppm2-ext3-g1-peak-off-t2",       # linear scanner, off-centre bursts in +-3 sigma: 6.3 % low before
    "ppm4-ext3-g2.2-flow-mid-t3",     # a 3-sigma burst painting to the edge of its +-3 sigma window
    "ppm4-ext4.5-g1-flow-mid-t2",     # the issue's: constant flow, 4 px/mm, linear, +-4.5 sigma
    "ppm8-ext4.5-g2.2-flow-off-t2",   # 8 px/mm, off-centre
]
# Bounds, against `calibration_recovery.py --grid --seeds 3` (after: sigma 1.93 %, peak 5.1 %, slope 3.2 % at worst).
# Sigma: the bar, 2 %. Peak rate: 2.5 % for strokes of sigma >= 6 mm (worst over the grid 1.3 %; 4.8 % before
# the fix) and 6 % below (worst 5.1 %, all at 40 mm, sigma 4.8 mm, where a non-adhesion spot of up to 1.2 mm
# radius near the centre is a large part of the stroke, at any scan geometry: the demo's own test allows 5 %).
# Slope: 3.5 %, the demo's 3 % plus room for the 8 px/mm campaigns' short span of distances (40-70 mm).
SIGMA_REL, PEAK_REL_WIDE, PEAK_REL_NARROW, WIDE_MM, SLOPE_REL = 0.02, 0.025, 0.06, 6.0, 0.035


def test_the_grid_covers_the_geometries():
    names = [n.split("-") for n in GRID]
    assert {n[0] for n in names} == {"ppm1", "ppm2", "ppm4", "ppm8"}
    assert {n[1] for n in names} == {"ext3", "ext4.5", "ext6", "ext8"}
    for k, levels in ((2, {"g1", "g2.2"}), (3, {"peak", "flow"}), (4, {"mid", "off"}), (5, {"t2", "t3"})):
        for ppm in ("ppm1", "ppm8"):  # each two-way choice both ways at every px/mm
            assert {n[k] for n in names if n[0] == ppm} == levels
    assert set(SUBSET) <= set(GRID)


@pytest.mark.parametrize("name", SUBSET)
def test_known_gun_recovered_at_this_geometry(name, tmp_path):
    setting = GRID[name]
    gun = setting.gun
    cal = calibrate(load_manifest(write_campaign(tmp_path, setting, seed=2)))
    for scan in cal.scans:
        d = scan.entry.distance_mm
        assert len(scan.bursts) == setting.bursts
        assert scan.sigma_mm[0] == pytest.approx(gun.sigma_mm(d), rel=SIGMA_REL)
        peak_rel = PEAK_REL_WIDE if gun.sigma_mm(d) >= WIDE_MM else PEAK_REL_NARROW
        assert scan.peak_rate_per_s[0] == pytest.approx(gun.peak_rate_per_s_at(d), rel=peak_rel)
    assert cal.cone.slope == pytest.approx(gun.slope, rel=SLOPE_REL)
    assert cal.flow.law == gun.law
    assert cal.profile.truncation_sigma == gun.truncation_sigma


def _sheet(setting, d: float, ppm: float, seed: int = 0) -> tuple[np.ndarray, ScanEntry]:
    shape, centres = scan_layout(setting, d, ppm)
    t = setting.duration_s(d)
    gray = render_scan(setting.gun, d, t, ppm, shape, centres, setting.cond, np.random.default_rng(seed))
    return gray / 255.0, ScanEntry("sheet.png", Path("sheet.png"), d, t, ppm, Tone(setting.cond.gamma), None)


def test_the_paper_white_leaves_out_the_bursts_tails():
    # the cause: a quadratic fitted to whatever lay within 3 residual sigmas of it took in the bursts' tails,
    # and on a sheet the bursts fill it sagged under them; the paper then read 1.8 % of full intensity below
    # zero on +-3 sigma sheets, and sigma 6 % low
    setting = GRID["ppm1-ext3-g2.2-peak-mid-t2"]
    gray, entry = _sheet(setting, 80.0, 2.0)
    result = analyse_scan(gray, entry)
    for b in result.bursts:
        assert abs(b.fit.background) < 0.002
        assert b.fit.sigma == pytest.approx(setting.gun.sigma_mm(80.0), rel=SIGMA_REL)
    assert not [w for w in result.warnings if "bare paper" in w]


def test_a_sheet_without_bare_paper_warns():
    # 3-sigma bursts in +-2.2 sigma windows: the paint covers the whole sheet, no white to fit but the first
    setting = replace(SETTINGS["demo"], gun=replace(SETTINGS["demo"].gun, truncation_sigma=3.0), extent_sigma=2.2)
    gray, entry = _sheet(setting, 80.0, 1.0)
    result = analyse_scan(gray, entry)
    assert [w for w in result.warnings if "hardly any bare paper around the bursts" in w]


@pytest.mark.parametrize("size", [7, 25, 49])
def test_local_median_is_the_median_filter(size):
    rng = np.random.default_rng(1)
    a = 0.01 * rng.standard_normal((90, 130))
    a[30:60, 40:90] += 0.4
    step = (a.max() - a.min()) / 4095
    assert np.abs(local_median(a, size) - ndimage.median_filter(a, size=size, mode="nearest")).max() <= \
        0.5 * step + 1e-12
    assert math.isclose(float(local_median(np.full((20, 20), 0.3), size).max()), 0.3)
