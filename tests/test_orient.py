"""Orientation conversions: known values and round trips for quaternion, KUKA ABC and UR rotation vector."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from paintcam.post import orient

angles = st.floats(-179.0, 179.0)


def test_spray_down_points_the_tool_z_into_the_wall():
    r = orient.spray_down()
    assert np.allclose(r[:, 2], [0.0, 0.0, -1.0])
    assert np.allclose(r[:, 0], [1.0, 0.0, 0.0])
    # the values the emitters write for it
    assert np.allclose(orient.quaternion(r), [0.0, 1.0, 0.0, 0.0], atol=1e-12)
    assert np.allclose(np.abs(orient.rotvec(r)), [math.pi, 0.0, 0.0], atol=1e-12)
    a, b, c = orient.abc_deg(r)
    assert abs(a) < 1e-9 and abs(b) < 1e-9 and abs(abs(c) - 180.0) < 1e-9


def test_known_values():
    r = orient.from_rpy_deg(0.0, 0.0, 90.0)
    assert np.allclose(r @ [1, 0, 0], [0, 1, 0])
    s = math.sqrt(0.5)
    assert np.allclose(orient.quaternion(r), [s, 0.0, 0.0, s])
    assert np.allclose(orient.rotvec(r), [0.0, 0.0, math.pi / 2])
    assert np.allclose(orient.abc_deg(r), [90.0, 0.0, 0.0])
    # KUKA: A about Z first, then B about the new Y, then C about the new X
    r = orient.from_abc_deg(90.0, 0.0, 90.0)
    assert np.allclose(r, orient.from_rpy_deg(0, 0, 90) @ orient.from_rpy_deg(90, 0, 0))


@settings(max_examples=200, deadline=None)
@given(angles, st.floats(-89.0, 89.0), angles)
def test_round_trips(roll, pitch, yaw):
    r = orient.from_rpy_deg(roll, pitch, yaw)
    assert np.allclose(orient.from_rpy_deg(*orient.rpy_deg(r)), r, atol=1e-9)
    assert np.allclose(orient.rpy_deg(r), (roll, pitch, yaw), atol=1e-7)
    assert np.allclose(orient.from_abc_deg(*orient.abc_deg(r)), r, atol=1e-9)
    q = orient.quaternion(r)
    assert abs(np.linalg.norm(q) - 1.0) < 1e-12 and q[0] >= 0.0
    assert np.allclose(orient.from_quaternion(q), r, atol=1e-9)
    v = orient.rotvec(r)
    assert np.linalg.norm(v) <= math.pi + 1e-12
    assert np.allclose(orient.from_rotvec(v), r, atol=1e-9)


@pytest.mark.parametrize("spin", [0.0, 45.0, 180.0, -90.0])
def test_round_trip_near_half_turns(spin):
    # half turns are where naive quaternion and rotation-vector formulas lose precision
    r = orient.spray_down(spin)
    assert np.allclose(orient.from_quaternion(orient.quaternion(r)), r, atol=1e-12)
    assert np.allclose(orient.from_rotvec(orient.rotvec(r)), r, atol=1e-12)
    assert np.allclose(orient.from_abc_deg(*orient.abc_deg(r)), r, atol=1e-9)
