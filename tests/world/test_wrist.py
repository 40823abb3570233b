"""The wrist camera's refresh of the perceived world: what it adds and what it clears."""

from __future__ import annotations

import numpy as np

from clapmpc.intent import Intent, Primitive
from clapmpc.observation import Camera, Observation
from clapmpc.robot.model import RobotModel
from clapmpc.world.perceived import PerceivedWorld
from clapmpc.world.wrist import seen_through

SIZE = 64
F = 40.0  # [px] focal length


def _looking_down(x: float, y: float, height: float, depth: np.ndarray) -> Camera:
    """A camera at (x, y, height) looking straight down (OpenCV: z forward = world −z)."""
    T = np.eye(4)
    T[:3, :3] = np.diag([1.0, -1.0, -1.0])
    T[:3, 3] = (x, y, height)
    K = np.array([[F, 0.0, SIZE / 2], [0.0, F, SIZE / 2], [0.0, 0.0, 1.0]])
    rgb = np.zeros((*depth.shape, 3), dtype=np.uint8)
    return Camera(rgb, depth.astype(np.float32), np.full(depth.shape, -1, dtype=np.int32), K, T)


def _far_home(robot: RobotModel) -> np.ndarray:
    return robot.home  # the arm stands far from the test points (x 0.7 m)


def test_a_cube_is_seen_through_only_when_every_pixel_it_covers_lies_beyond_it() -> None:
    center = np.array([[0.7, 0.0, 0.1]])
    far = np.full((SIZE, SIZE), 0.5)  # the table, 0.5 m below the camera: beyond the cube (0.4 m away)
    assert seen_through(center, _looking_down(0.7, 0.0, 0.5, far), 0.01, 0.45).all()
    thin = far.copy()
    thin[SIZE // 2, SIZE // 2 + 1] = 0.39  # one pixel of something thin just in front of the cube
    assert not seen_through(center, _looking_down(0.7, 0.0, 0.5, thin), 0.01, 0.45).any()
    unknown = far.copy()
    unknown[SIZE // 2 - 1, SIZE // 2] = 0.0  # no return: not evidence of free space
    assert not seen_through(center, _looking_down(0.7, 0.0, 0.5, unknown), 0.01, 0.45).any()
    assert not seen_through(center, _looking_down(0.7, 0.0, 0.5, far), 0.01, 0.3).any()  # beyond clear_range


def test_the_wrist_adds_what_it_sees_and_clears_what_it_sees_through(panda: RobotModel) -> None:
    world = PerceivedWorld(panda)
    world.update(Observation(panda.home, np.zeros(7), 0.08, ""))  # no fixed cameras: fixtures only
    depth = np.full((SIZE, SIZE), 0.5)
    depth[24:40, 24:40] = 0.45  # the top of a box, 5 cm high and 18 cm wide, under the camera
    out = world.update_wrist(_looking_down(0.7, 0.0, 0.5, depth), _far_home(panda), 0.08, None)
    assert out is not None
    box = [o.world_box() for o in out[0] if o.name.startswith("perceived/")]
    lo, hi = np.min([b[0] for b in box], axis=0), np.max([b[1] for b in box], axis=0)
    assert np.allclose(lo[:2], [0.61, -0.09], atol=0.02) and np.allclose(hi[:2], [0.79, 0.09], atol=0.02)
    assert 0.04 <= hi[2] <= 0.07
    assert len(world.wrist_ms) == 1
    # the box is gone: the camera now sees the table through where it was
    table = _looking_down(0.7, 0.0, 0.5, np.full((SIZE, SIZE), 0.5))
    out = world.update_wrist(table, _far_home(panda), 0.08, None)
    assert out is not None and not [o for o in out[0] if o.name.startswith("perceived/")]
    assert world.update_wrist(table, _far_home(panda), 0.08, None) is None  # nothing new: no rebuild


def test_the_target_seen_by_the_wrist_may_be_touched(panda: RobotModel) -> None:
    world = PerceivedWorld(panda)
    world.update(Observation(panda.home, np.zeros(7), 0.08, ""))
    depth = np.full((SIZE, SIZE), 0.5)
    depth[28:36, 28:36] = 0.46
    T = np.eye(4)
    T[:3, 3] = (0.7, 0.0, 0.03)
    grasp = Intent(Primitive.GRASP, T)
    out = world.update_wrist(_looking_down(0.7, 0.0, 0.5, depth), _far_home(panda), 0.08, grasp)
    assert out is not None and out[1] and all(name.startswith("perceived/target") for name in out[1])


def test_what_the_wrist_sees_right_under_the_fingers_is_left_to_the_target_region(panda: RobotModel) -> None:
    world = PerceivedWorld(panda)
    world.update(Observation(panda.home, np.zeros(7), 0.08, ""))
    tcp = panda.tcp_pose(panda.home, 0.08)[:3, 3]
    depth = np.full((SIZE, SIZE), tcp[2] + 0.003)  # the table under a camera just above the TCP
    depth[28:36, 28:36] = 0.05  # something 5 cm under the TCP: near the fingers
    camera = _looking_down(tcp[0], tcp[1], tcp[2] + 0.003, depth)
    assert world.update_wrist(camera, panda.home, 0.08, None) is None
    depth[28:36, 28:36] = 0.15  # 15 cm under it: seen
    camera = _looking_down(tcp[0], tcp[1], tcp[2] + 0.003, depth)
    assert world.update_wrist(camera, panda.home, 0.08, None) is not None
