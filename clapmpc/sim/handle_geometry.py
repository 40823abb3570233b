"""Poses on drawer and door handles: the hand facing a bar, the skews to try, and a door's chords.

A drawer's handle is pulled along the drawer's slide, a door's along chords of its arc about the
hinge (the fine stage pulls in straight lines); the hand may face a handle up to ``MAX_SKEW`` off
square, which the oracle uses to find a posture the arm can reach it from.
"""

from __future__ import annotations

import mujoco
import numpy as np

from clapmpc.geometry.se3 import rz

FORWARD = np.array([[0.0, 0.0, 1.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])  # TCP z along +x, fingers vertical
MAX_SKEW = 0.6  # [rad] the most the hand faces a handle off square
DOOR_CHORD = 0.35  # [rad] a door is swung open in equal chords of at most this angle, re-grasping in between
DOOR_OVERSHOOT = 0.03  # [rad] each chord aims this far past the goal angle (the door lags the hand)
MIN_DOOR_CHORD = 0.1  # [rad] a door this close to its goal angle is left as it is


def drawer_grasp(handle: np.ndarray, skew: float) -> np.ndarray:
    """TCP pose on a horizontal bar handle, approaching along +x turned ``skew`` [rad] about the vertical."""
    T = np.eye(4)
    T[:3, :3] = rz(skew) @ FORWARD  # fingers stay vertical: they pinch the bar whatever the yaw
    T[:3, 3] = handle
    return T


def door_grasp(handle: np.ndarray, yaw: float) -> np.ndarray:
    """TCP pose on a vertical bar handle, approaching horizontally at ``yaw`` [rad], fingers closing across it."""
    approach = rz(yaw)[:, 0]
    fingers = np.cross([0.0, 0.0, 1.0], approach)  # horizontal
    T = np.eye(4)
    T[:3, :3] = np.column_stack([np.cross(fingers, approach), fingers, approach])
    T[:3, 3] = handle
    return T


def shifted(T: np.ndarray, offset: np.ndarray) -> np.ndarray:
    """A copy of the pose ``T`` translated by ``offset`` (world frame) [m]."""
    out = T.copy()
    out[:3, 3] = T[:3, 3] + offset
    return out


def rotation(axis: np.ndarray, angle: float) -> np.ndarray:
    """Rotation by ``angle`` [rad] about the unit ``axis`` (Rodrigues)."""
    k = np.asarray(axis, dtype=float) / np.linalg.norm(axis)
    K = np.array([[0.0, -k[2], k[1]], [k[2], 0.0, -k[0]], [-k[1], k[0], 0.0]])
    return np.eye(3) + np.sin(angle) * K + (1.0 - np.cos(angle)) * K @ K


def skews_to_try(base: np.ndarray, target: np.ndarray, square: float) -> list[float]:
    """Skews [rad] off the ``square`` yaw to face a handle at ``target`` with, in the order to try them.

    The first faces out from the robot's ``base`` (clipped to ``MAX_SKEW``); then five skews across
    ±``MAX_SKEW``, nearest that one first.
    """
    outward = float(np.arctan2(target[1] - base[1], target[0] - base[0]))
    preferred = float(np.clip((outward - square + np.pi) % (2 * np.pi) - np.pi, -MAX_SKEW, MAX_SKEW))
    others = sorted((k * MAX_SKEW / 2 for k in (-2, -1, 0, 1, 2)), key=lambda c: abs(c - preferred))
    return [preferred, *others]


def door_chord(
    model: mujoco.MjModel, data: mujoco.MjData, door: str, handle: np.ndarray, fraction: float
) -> tuple[np.ndarray, float] | None:
    """The next chord of a door's swing to ``fraction`` of its range, or None if it is open enough.

    The rest of the swing is split in equal chords of at most ``DOOR_CHORD`` (no short one at the
    end); the handle at ``handle`` [m] moves along the first one.

    Args:
        model, data: the scene.
        door: the door's body and hinge joint name (``cabinet/<name>/door``).
        handle: the handle's position now [m].
        fraction: the goal opening, a fraction of the hinge's range.

    Returns:
        The handle's displacement along the chord [m] and the yaw [rad] square to the door halfway
        through it.
    """
    m, d = model, data
    j = m.joint(door).id
    lo, hi = m.jnt_range[j]
    angle = float(d.qpos[m.jnt_qposadr[j]])
    rest = lo + fraction * (hi - lo) + DOOR_OVERSHOOT - angle
    if rest < MIN_DOOR_CHORD:  # open enough (the goal has that much margin)
        return None
    swing = rest / np.ceil(rest / DOOR_CHORD)  # equal chords: no short one at the end
    hinge, axis = d.xanchor[j].copy(), d.xaxis[j].copy()
    chord = hinge + rotation(axis, swing) @ (handle - hinge) - handle
    inward = d.xmat[m.body(door).id].reshape(3, 3)[:, 0]  # the door's frame: +x points into the cabinet
    square = rotation(axis, swing / 2) @ inward  # square to the door halfway through the chord
    return chord, float(np.arctan2(square[1], square[0]))
