"""Rigid transforms as 4×4 numpy arrays; rotations as 3×3 matrices.

Conventions: ``T_a_b`` maps coordinates in frame ``b`` to frame ``a``; RPY angles are URDF's
fixed-axis roll, pitch, yaw (R = Rz(yaw) · Ry(pitch) · Rx(roll)); quaternions are (w, x, y, z)
as in MuJoCo. Lengths in metres, angles in radians.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
from numpy.typing import NDArray

Array = NDArray[np.float64]

TCP_DOWN: Array = np.array([[1.0, 0.0, 0.0], [0.0, -1.0, 0.0], [0.0, 0.0, -1.0]])
"""The top-down tool rotation: TCP z pointing down, the fingers closing along world y."""

UNIT_CUBE: Array = np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)], dtype=float)
"""The 8 corners of the cube [-1, 1]³ (a box's corners are ``center + half * UNIT_CUBE``)."""


def rz(angle: float) -> Array:
    """Rotation by ``angle`` [rad] about z."""
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def rpy_to_matrix(rpy: Sequence[float]) -> Array:
    """Rotation matrix from URDF roll-pitch-yaw [rad]."""
    r, p, y = (float(a) for a in rpy)
    cr, sr, cp, sp, cy, sy = np.cos(r), np.sin(r), np.cos(p), np.sin(p), np.cos(y), np.sin(y)
    return np.array(
        [
            [cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
            [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
            [-sp, cp * sr, cp * cr],
        ]
    )


def matrix_to_rpy(R: Array) -> Array:
    """URDF roll-pitch-yaw [rad] of a rotation matrix (inverse of :func:`rpy_to_matrix`)."""
    pitch = np.arctan2(-R[2, 0], np.hypot(R[0, 0], R[1, 0]))
    if np.isclose(np.cos(pitch), 0.0, atol=1e-9):  # gimbal lock: put everything in yaw
        return np.array([0.0, pitch, np.arctan2(-R[0, 1], R[1, 1])])
    return np.array([np.arctan2(R[2, 1], R[2, 2]), pitch, np.arctan2(R[1, 0], R[0, 0])])


def make_transform(xyz: Sequence[float] = (0.0, 0.0, 0.0), rpy: Sequence[float] = (0.0, 0.0, 0.0)) -> Array:
    """Homogeneous transform from a translation [m] and URDF RPY [rad]."""
    T = np.eye(4)
    T[:3, :3] = rpy_to_matrix(rpy)
    T[:3, 3] = np.asarray(xyz, dtype=float)
    return T


def matrix_to_quat(R: Array) -> Array:
    """Unit quaternion (w, x, y, z) of a rotation matrix, with w ≥ 0."""
    m = np.asarray(R, dtype=float)
    tr = m[0, 0] + m[1, 1] + m[2, 2]
    if tr > 0:
        s = 2.0 * np.sqrt(tr + 1.0)
        q = np.array([0.25 * s, (m[2, 1] - m[1, 2]) / s, (m[0, 2] - m[2, 0]) / s, (m[1, 0] - m[0, 1]) / s])
    elif m[0, 0] > m[1, 1] and m[0, 0] > m[2, 2]:
        s = 2.0 * np.sqrt(1.0 + m[0, 0] - m[1, 1] - m[2, 2])
        q = np.array([(m[2, 1] - m[1, 2]) / s, 0.25 * s, (m[0, 1] + m[1, 0]) / s, (m[0, 2] + m[2, 0]) / s])
    elif m[1, 1] > m[2, 2]:
        s = 2.0 * np.sqrt(1.0 + m[1, 1] - m[0, 0] - m[2, 2])
        q = np.array([(m[0, 2] - m[2, 0]) / s, (m[0, 1] + m[1, 0]) / s, 0.25 * s, (m[1, 2] + m[2, 1]) / s])
    else:
        s = 2.0 * np.sqrt(1.0 + m[2, 2] - m[0, 0] - m[1, 1])
        q = np.array([(m[1, 0] - m[0, 1]) / s, (m[0, 2] + m[2, 0]) / s, (m[1, 2] + m[2, 1]) / s, 0.25 * s])
    q /= np.linalg.norm(q)
    return q if q[0] >= 0 else -q


def rotation_angle(R: Array) -> float:
    """Angle [rad] of a rotation matrix, robust near 0 and π (scalar math: the fine stage asks every tick)."""
    (r00, r01, r02), (r10, r11, r12), (r20, r21, r22) = R.tolist()
    c = min(1.0, max(-1.0, (r00 + r11 + r22 - 1.0) / 2.0))
    s = math.sqrt((r21 - r12) ** 2 + (r02 - r20) ** 2 + (r10 - r01) ** 2) / 2.0
    return math.atan2(s, c)


def pose_error(T_a: Array, T_b: Array) -> tuple[float, float]:
    """Position [m] and rotation [rad] distance between two poses."""
    return position_error(T_a, T_b), rotation_angle(T_a[:3, :3].T @ T_b[:3, :3])


def position_error(T_a: Array, T_b: Array) -> float:
    """Position distance [m] between two poses (:func:`pose_error`'s first half, for a caller that may not
    need the rotation's)."""
    x, y, z = (T_a[:3, 3] - T_b[:3, 3]).tolist()
    return math.sqrt(x * x + y * y + z * z)


TOOL_ALONG_Z = 0.7  # |R[2, 2]| below this: the tool does not point along z, and a yaw means nothing


def yaw_correction(key: Array, refined: Array) -> Array:
    """The rigid correction ``C`` (a translation and a turn about the world z) with ``C · key ≈ refined``.

    Only yaw is corrected: the tool stays as ``key`` points it (down for a top grasp); when either
    pose's tool does not point along z, only the translation is.
    """
    key, refined = np.asarray(key, dtype=float), np.asarray(refined, dtype=float)
    dyaw = 0.0
    if abs(key[2, 2]) >= TOOL_ALONG_Z and abs(refined[2, 2]) >= TOOL_ALONG_Z:
        d = math.atan2(refined[1, 0], refined[0, 0]) - math.atan2(key[1, 0], key[0, 0])
        dyaw = (d + math.pi) % (2 * math.pi) - math.pi
    C = np.eye(4)
    C[:3, :3] = rz(dyaw)
    C[:3, 3] = refined[:3, 3] - C[:3, :3] @ key[:3, 3]
    return C
