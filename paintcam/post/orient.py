"""Orientation conversions, written once: rotation matrix <-> roll-pitch-yaw, unit quaternion (ABB),
KUKA A, B, C and the UR rotation vector. Angles in degrees, except the rotation vector (radians, as URScript
wants it). Every function takes or returns a 3 x 3 rotation matrix ``R`` (columns: the rotated frame's axes
in the reference frame).

- ``rpy_deg``: roll about X, then pitch about Y, then yaw about Z, all about fixed axes: ``R = Rz Ry Rx``
  (the URDF and Pinocchio convention; the cell files use it).
- KUKA ``A, B, C``: rotations about Z, then the new Y, then the new X: ``R = Rz(A) Ry(B) Rx(C)``, the same
  matrix as rpy with (roll, pitch, yaw) = (C, B, A).
- ABB quaternion ``[q1, q2, q3, q4]`` = ``[w, x, y, z]``, normalised, with ``q1 >= 0``.
- UR rotation vector ``[rx, ry, rz]``: axis times angle (rad), angle in [0, pi].
"""

from __future__ import annotations

import math

import numpy as np

__all__ = ["abc_deg", "from_abc_deg", "from_quaternion", "from_rotvec", "from_rpy_deg", "quaternion", "rotvec",
           "rpy_deg", "spray_down"]


def _rx(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def _ry(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def _rz(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def from_rpy_deg(roll: float, pitch: float, yaw: float) -> np.ndarray:
    return _rz(math.radians(yaw)) @ _ry(math.radians(pitch)) @ _rx(math.radians(roll))


def rpy_deg(r: np.ndarray) -> tuple[float, float, float]:
    """(roll, pitch, yaw) in degrees with pitch in [-90, 90]; at pitch = +-90 the roll is 0."""
    r = np.asarray(r, dtype=float)
    pitch = math.asin(max(-1.0, min(1.0, -r[2, 0])))
    if abs(r[2, 0]) < 1.0 - 1e-12:
        roll = math.atan2(r[2, 1], r[2, 2])
        yaw = math.atan2(r[1, 0], r[0, 0])
    else:  # gimbal lock: only roll - yaw (or roll + yaw) is defined
        roll = 0.0
        yaw = math.atan2(-r[0, 1], r[1, 1])
    return math.degrees(roll), math.degrees(pitch), math.degrees(yaw)


def abc_deg(r: np.ndarray) -> tuple[float, float, float]:
    """KUKA (A, B, C) in degrees."""
    roll, pitch, yaw = rpy_deg(r)
    return yaw, pitch, roll


def from_abc_deg(a: float, b: float, c: float) -> np.ndarray:
    return from_rpy_deg(c, b, a)


def quaternion(r: np.ndarray) -> tuple[float, float, float, float]:
    """ABB's [q1, q2, q3, q4] = [w, x, y, z], unit length, q1 >= 0 (Shepperd's method: stable for any R)."""
    m = np.asarray(r, dtype=float)
    tr = m[0, 0] + m[1, 1] + m[2, 2]
    if tr > 0.0:
        s = 2.0 * math.sqrt(1.0 + tr)
        q = (0.25 * s, (m[2, 1] - m[1, 2]) / s, (m[0, 2] - m[2, 0]) / s, (m[1, 0] - m[0, 1]) / s)
    elif m[0, 0] >= m[1, 1] and m[0, 0] >= m[2, 2]:
        s = 2.0 * math.sqrt(1.0 + m[0, 0] - m[1, 1] - m[2, 2])
        q = ((m[2, 1] - m[1, 2]) / s, 0.25 * s, (m[0, 1] + m[1, 0]) / s, (m[0, 2] + m[2, 0]) / s)
    elif m[1, 1] >= m[2, 2]:
        s = 2.0 * math.sqrt(1.0 + m[1, 1] - m[0, 0] - m[2, 2])
        q = ((m[0, 2] - m[2, 0]) / s, (m[0, 1] + m[1, 0]) / s, 0.25 * s, (m[1, 2] + m[2, 1]) / s)
    else:
        s = 2.0 * math.sqrt(1.0 + m[2, 2] - m[0, 0] - m[1, 1])
        q = ((m[1, 0] - m[0, 1]) / s, (m[0, 2] + m[2, 0]) / s, (m[1, 2] + m[2, 1]) / s, 0.25 * s)
    v = np.array(q)
    v /= np.linalg.norm(v)
    if v[0] < 0.0:
        v = -v
    return float(v[0]), float(v[1]), float(v[2]), float(v[3])


def from_quaternion(q: tuple[float, float, float, float]) -> np.ndarray:
    w, x, y, z = np.asarray(q, dtype=float) / np.linalg.norm(q)
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
        [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
        [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
    ])


def rotvec(r: np.ndarray) -> tuple[float, float, float]:
    """UR's rotation vector (rad): the unit axis times the angle, angle in [0, pi]."""
    w, x, y, z = quaternion(r)
    n = math.sqrt(x * x + y * y + z * z)
    if n < 1e-15:
        return 0.0, 0.0, 0.0
    angle = 2.0 * math.atan2(n, w)
    return x / n * angle, y / n * angle, z / n * angle


def from_rotvec(v: tuple[float, float, float]) -> np.ndarray:
    v = np.asarray(v, dtype=float)
    angle = float(np.linalg.norm(v))
    if angle < 1e-15:
        return np.eye(3)
    k = v / angle
    kx = np.array([[0.0, -k[2], k[1]], [k[2], 0.0, -k[0]], [-k[1], k[0], 0.0]])
    return np.eye(3) + math.sin(angle) * kx + (1.0 - math.cos(angle)) * (kx @ kx)


def spray_down(spin_deg: float = 0.0) -> np.ndarray:
    """The tool's orientation in the canvas frame while painting: tool +Z (the spray) along the canvas's -Z
    (into the wall), tool +X along the canvas's +X turned by ``spin_deg`` about the spray axis."""
    return _rz(math.radians(spin_deg)) @ _rx(math.pi)
