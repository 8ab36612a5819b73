"""Offset rings and raster lines: inside the region, at the spacing asked for, resampled at <= 1 px."""

from __future__ import annotations

import itertools

import cv2
import numpy as np
import pytest

from paintcam.plan.paths import Toolpath, min_fill, pocket_paths, raster_paths, region_mask


def rect_mask(h=80, w=120, c0=10, c1=109, r0=15, r1=64):
    m = np.zeros((h, w), np.uint8)
    m[r0:r1 + 1, c0:c1 + 1] = 1
    return m, (c0 - 0.5, c1 + 0.5, r0 - 0.5, r1 + 0.5)


@pytest.mark.parametrize("spacing", [3.0, 6.0, 10.5])
def test_rings_inside_rectangle_at_the_spacing(spacing):
    mask, (x0, x1, y0, y1) = rect_mask()
    tp = pocket_paths(mask, spacing, 1.0, link=False)
    assert tp.n_paths >= 2 and tp.closed.all()
    x, y = tp.xy[:, 0], tp.xy[:, 1]
    edge = np.minimum.reduce([x - x0, x1 - x, y - y0, y1 - y])  # distance to the region's edge
    assert edge.min() > 0  # strictly inside
    # every point sits on ring k at inset s/2 + k s (within 0.05 px)
    k = np.round((edge - spacing / 2) / spacing)
    assert np.abs(edge - (spacing / 2 + k * spacing)).max() < 0.05
    # every ring that fits is there: inset levels 0..K with K the deepest that fits inside half the height
    deepest = int(np.floor(((y1 - y0) / 2 - spacing / 2) / spacing - 1e-9))
    assert set(k.astype(int)) == set(range(deepest + 1))


def test_rings_are_resampled_at_most_one_pixel():
    mask = np.zeros((100, 100), np.uint8)
    cv2.circle(mask, (50, 50), 40, 1, -1)
    tp = pocket_paths(mask, 4.0, 1.0)
    for p in range(tp.n_paths):
        pts = tp.path(p)
        if len(pts) < 2:
            continue
        walk = np.vstack([pts, pts[:1]]) if tp.closed[p] else pts
        steps = np.hypot(*np.diff(walk, axis=0).T)
        assert steps.max() <= 1.0 + 1e-9
    np.testing.assert_allclose(tp.step_lengths().sum(), tp.path_lengths().sum())


def test_nested_order_goes_outside_in_and_starts_near_the_last_point():
    mask = np.zeros((100, 100), np.uint8)
    cv2.circle(mask, (50, 50), 40, 1, -1)
    tp = pocket_paths(mask, 5.0, 1.0, link=False)
    radii = [np.hypot(*(tp.path(p) - 49.5 - 0.5).T).mean() for p in range(tp.n_paths)]
    assert all(a > b for a, b in itertools.pairwise(radii))
    # each ring starts at its point nearest to where the previous one ended (short travel)
    for p in range(1, tp.n_paths):
        start, end = tp.path(p)[0], tp.path(p - 1)[0]
        d = np.hypot(*(tp.path(p) - end).T)
        assert np.hypot(*(start - end)) <= d.min() + 1e-9
    # travel between consecutive rings is about one spacing
    assert tp.travel_length() < 1.5 * 5.0 * tp.n_paths


def test_linked_rings_keep_every_ring_and_link_inside_the_region():
    mask = np.zeros((120, 160), np.uint8)
    cv2.circle(mask, (60, 60), 50, 1, -1)
    cv2.circle(mask, (60, 60), 15, 0, -1)
    cv2.rectangle(mask, (125, 10), (150, 100), 1, -1)
    rings = pocket_paths(mask, 4.0, 1.0, link=False)
    linked = pocket_paths(mask, 4.0, 1.0)
    assert rings.n_paths == 11
    assert linked.n_paths == 2  # one spray-on path per region: the annulus (outer and hole rings), the bar
    assert linked.travel_length() < rings.travel_length() - 30
    # every ring point is still sprayed, and the links add at most the link lengths
    extra = linked.step_lengths().sum() - rings.step_lengths().sum()
    assert 0 <= extra <= 2 * 4.0 * rings.n_paths
    ij = np.round(linked.xy).astype(int)
    assert mask[ij[:, 1], ij[:, 0]].all()
    for p in range(linked.n_paths):
        pts = linked.path(p)
        walk = np.vstack([pts, pts[:1]]) if linked.closed[p] else pts
        assert np.hypot(*np.diff(walk, axis=0).T).max() <= 1.0 + 1e-9


def test_holes_and_islands_are_all_ringed_and_inside():
    mask = np.zeros((120, 160), np.uint8)
    cv2.circle(mask, (60, 60), 50, 1, -1)
    cv2.circle(mask, (60, 60), 20, 0, -1)   # a hole
    cv2.circle(mask, (60, 60), 8, 1, -1)    # an island in the hole
    cv2.rectangle(mask, (125, 10), (150, 100), 1, -1)
    tp = pocket_paths(mask, 4.0, 1.0)
    dist = cv2.distanceTransform(mask, cv2.DIST_L2, 5) - 0.5  # ~ distance to the region's edge
    ij = np.round(tp.xy).astype(int)
    assert mask[ij[:, 1], ij[:, 0]].all()
    assert dist[ij[:, 1], ij[:, 0]].min() > 0.9  # the first ring lies half a spacing (2 px) inside
    labels = cv2.connectedComponents(mask)[1]
    assert set(np.unique(labels[ij[:, 1], ij[:, 0]])) == {1, 2, 3}  # all three regions painted


def test_empty_mask_gives_no_paths():
    assert len(pocket_paths(np.zeros((20, 20), np.uint8), 3.0, 1.0)) == 0
    assert len(raster_paths(np.zeros((20, 20), np.uint8), 3.0, 1.0)) == 0


def test_raster_is_serpentine_and_covers_the_mask():
    mask = np.zeros((60, 90), np.uint8)
    cv2.circle(mask, (45, 30), 25, 1, -1)
    s = 4.0
    tp = raster_paths(mask, s, 1.0)
    assert not tp.closed.any()
    directions = [np.sign(tp.path(p)[-1, 0] - tp.path(p)[0, 0]) for p in range(tp.n_paths)]
    ys = [tp.path(p)[0, 1] for p in range(tp.n_paths)]
    assert all(a != b for a, b, y0, y1 in zip(directions, directions[1:], ys, ys[1:]) if y0 != y1 and a and b)
    for j, i in zip(*np.nonzero(mask)):  # every pixel to paint lies within half a spacing of a line over it
        near = np.abs(tp.xy[:, 1] - j) <= s / 2 + 1e-9
        assert np.any(near & (np.abs(tp.xy[:, 0] - i) <= 0.5 + 1e-9))


def test_region_rule_threshold_and_opening():
    iti = np.zeros((60, 60), np.float32)
    iti[10:50, 10:50] = 0.5
    iti[5, 5:55] = 0.9        # a 1-px line: smaller than the stroke, opened away
    iti[30, 30] = 0.01        # below the threshold
    mask = region_mask(iti, 0.02, 9.0)
    assert mask[30, 30] == 0 and mask[5, 30] == 0 and mask[12, 12] == 1 and mask[40, 40] == 1
    assert region_mask(iti, 0.6, 9.0).sum() == 0
    # the least fill: ink rate / (spacing * speed)
    assert min_fill(10.0, 2.0, 100.0) == pytest.approx(0.05)


def test_toolpath_step_lengths_of_open_and_closed_paths():
    tp = Toolpath.from_paths([np.array([[0, 0], [1, 0], [3, 0]], float), np.array([[0, 0], [2, 0], [2, 2]], float)],
                             [False, True])
    np.testing.assert_allclose(tp.step_lengths(), [0.5, 1.5, 1.0, 1.0 + np.sqrt(2), 2.0, 1.0 + np.sqrt(2)])
    np.testing.assert_allclose(tp.path_lengths(), [3.0, 4 + 2 * np.sqrt(2)])


def test_keep_splits_paths_and_carries_values():
    tp = Toolpath.from_paths([np.arange(12.0).reshape(6, 2), np.arange(10.0).reshape(5, 2)], [True, False])
    on = np.array([1, 1, 0, 1, 1, 1, 1, 0, 1, 1, 0], bool)
    kept, order = tp.keep(on)
    # the ring opens right after its dropped point: 3, 4, 5, 0, 1; the open path splits into 6 | 8, 9
    assert [list(kept.offsets)] == [[0, 5, 6, 8]] and not kept.closed.any()
    np.testing.assert_array_equal(order, [3, 4, 5, 0, 1, 6, 8, 9])
    np.testing.assert_array_equal(kept.xy, tp.xy[order])
    whole, same = tp.keep(np.ones(11, bool))
    np.testing.assert_array_equal(same, np.arange(11))
    np.testing.assert_array_equal(whole.closed, tp.closed)
