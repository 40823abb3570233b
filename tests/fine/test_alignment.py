"""Pose-alignment primitives: waypoint expansion and the symmetric-gripper yaw choice."""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest

from clapmpc.fine.alignment import ABOVE, LIFT, PRE_GRASP, closest_symmetric, expand
from clapmpc.geometry.se3 import rotation_angle
from clapmpc.intent import Intent, Primitive

OPEN = 0.08


def _down(yaw: float, xyz: tuple[float, float, float] = (0.5, 0.1, 0.2)) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = pin.exp3(np.array([0.0, 0.0, yaw])) @ pin.exp3(np.array([np.pi, 0.0, 0.0]))
    T[:3, 3] = xyz
    return T


def test_grasp_expands_to_pregrasp_grasp_lift() -> None:
    T = _down(0.2)
    approach = (0.0, 0.6, -0.8)
    wps = expand(Intent(Primitive.GRASP, T, gripper_width=0.03, approach=approach), _down(0.1), OPEN)
    assert [w.label for w in wps] == ["pre-grasp", "grasp", "lift"]
    pre, grasp, lift = wps
    np.testing.assert_allclose(pre.T_world_tcp[:3, 3], T[:3, 3] - PRE_GRASP * np.array(approach))
    assert pre.gripper_width == OPEN and not pre.contact
    np.testing.assert_allclose(grasp.T_world_tcp, T)
    assert grasp.gripper_width == 0.03 and grasp.hold > 0 and grasp.contact
    np.testing.assert_allclose(lift.T_world_tcp[:3, 3], T[:3, 3] + [0.0, 0.0, LIFT])
    for w in wps:  # orientation kept along the way
        np.testing.assert_allclose(w.T_world_tcp[:3, :3], T[:3, :3])


def test_grasp_without_width_closes_fully_and_normalizes_approach() -> None:
    T = _down(0.0)
    wps = expand(Intent(Primitive.GRASP, T, approach=(0.0, 0.0, -5.0)), _down(0.0), OPEN)
    assert wps[1].gripper_width == 0.0
    np.testing.assert_allclose(wps[0].T_world_tcp[:3, 3], T[:3, 3] + [0.0, 0.0, PRE_GRASP])


@pytest.mark.parametrize("yaw_target", [0.0, 0.7, -1.2, 2.5])
@pytest.mark.parametrize("yaw_current", [0.0, 1.4, -2.0, 3.0])
def test_closest_symmetric_picks_the_nearer_yaw(yaw_target: float, yaw_current: float) -> None:
    T = _down(yaw_target)
    R_now = _down(yaw_current)[:3, :3]
    chosen = closest_symmetric(T, R_now)
    flipped = T.copy()
    flipped[:3, :3] = T[:3, :3] @ pin.exp3(np.array([0.0, 0.0, np.pi]))
    candidates = [T, flipped]
    angles = [rotation_angle(R_now.T @ c[:3, :3]) for c in candidates]
    best = candidates[int(np.argmin(angles))]
    np.testing.assert_allclose(chosen, best, atol=1e-12)
    # the choice is yaw mod π: within π/2 of the current wrist, same tool axis and position
    assert rotation_angle(R_now.T @ chosen[:3, :3]) <= np.pi / 2 + 1e-9
    np.testing.assert_allclose(chosen[:3, 2], T[:3, 2], atol=1e-12)
    np.testing.assert_allclose(chosen[:3, 3], T[:3, 3])


def test_expand_flips_yaw_for_symmetric_gripper_only() -> None:
    T = _down(np.pi - 0.1)
    here = _down(0.0)
    flipped = expand(Intent(Primitive.REACH, T), here, OPEN, symmetric_gripper=True)[0].T_world_tcp
    assert rotation_angle(here[:3, :3].T @ flipped[:3, :3]) == pytest.approx(0.1, abs=1e-9)
    kept = expand(Intent(Primitive.REACH, T), here, OPEN, symmetric_gripper=False)[0].T_world_tcp
    np.testing.assert_allclose(kept, T)


def test_place_push_release_waypoints() -> None:
    T, here = _down(0.0), _down(0.0, (0.3, 0.0, 0.4))
    place = expand(Intent(Primitive.PLACE, T), here, OPEN)
    assert [w.label for w in place] == ["above", "place", "retreat"] and place[1].gripper_width == OPEN
    push = expand(Intent(Primitive.PUSH, T, direction=(2.0, 0.0, 0.0), distance=0.1), here, OPEN)
    assert [w.label for w in push] == ["above", "behind", "push", "retreat"]
    np.testing.assert_allclose(push[2].T_world_tcp[:3, 3], T[:3, 3] + [0.1, 0.0, 0.0])
    low = _down(0.0, (0.3, 0.0, T[2, 3] - 0.02))  # holding the object below the target: carry it up first
    carried = expand(Intent(Primitive.PLACE, T), low, OPEN)
    assert [w.label for w in carried] == ["carry", "above", "place", "retreat"]
    np.testing.assert_allclose(carried[0].T_world_tcp[:3, 3], [0.3, 0.0, T[2, 3] + ABOVE])
    release = expand(Intent(Primitive.RELEASE, T), here, OPEN)
    np.testing.assert_allclose(release[0].T_world_tcp, here)
    np.testing.assert_allclose(release[1].T_world_tcp[:3, 3], here[:3, 3] + [0.0, 0.0, PRE_GRASP])


def test_closest_symmetric_takes_the_far_yaw_when_only_it_is_reached() -> None:
    T, R_now = _down(0.3), _down(0.0)[:3, :3]
    near = closest_symmetric(T, R_now)
    np.testing.assert_allclose(near, T)

    def only_far(pose: np.ndarray) -> np.ndarray | None:  # a wrist that cannot turn to the near yaw
        return None if np.allclose(pose, near) else np.zeros(6)

    far = closest_symmetric(T, R_now, only_far)
    assert rotation_angle(far[:3, :3].T @ T[:3, :3]) == pytest.approx(np.pi)
    np.testing.assert_allclose(far[:3, 3], T[:3, 3])
    assert np.allclose(closest_symmetric(T, R_now, lambda pose: None), near)  # neither reached: the nearer
    wps = expand(Intent(Primitive.GRASP, T), _down(0.0), OPEN, solve=only_far)
    np.testing.assert_allclose(wps[1].T_world_tcp, far)
