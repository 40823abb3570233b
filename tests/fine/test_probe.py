"""The fine stage's probe: built when asked, it answers as a collision model kept up to date would."""

from __future__ import annotations

import numpy as np
import pytest

from clapmpc.errors import ClapmpcError
from clapmpc.fine.collision import CollisionModel
from clapmpc.fine.obstacles import Obstacle
from clapmpc.fine.probe import Probe
from clapmpc.robot.model import RobotModel

BLOCK = Obstacle.box("block", (0.04, 0.04, 0.04), (0.5, 0.0, 0.1))
WALL = Obstacle.box("wall", (0.3, 0.02, 0.3), (0.45, 0.2, 0.15))
HELD = Obstacle.box("held", (0.03, 0.03, 0.03), (0.0, 0.0, 0.02))


def _moved(T: tuple[float, float, float]) -> np.ndarray:
    M = np.eye(4)
    M[:3, 3] = T
    return M


def _told(target: Probe | CollisionModel) -> None:
    """The same story for both: a world, a move, a grasp, an allowed contact, a new world, another move."""
    target.set_obstacles([BLOCK, WALL])
    target.move_obstacle("block", _moved((0.45, 0.05, 0.12)))
    target.attach(HELD)
    target.allow_contacts(("block",))
    target.set_obstacles([BLOCK, WALL, Obstacle.box("post", (0.02, 0.02, 0.4), (0.35, -0.15, 0.2))])
    target.move_obstacle("wall", _moved((0.5, 0.25, 0.1)))


def test_a_probe_built_late_answers_as_one_kept_up_to_date(panda: RobotModel) -> None:
    probe, eager = Probe(panda), CollisionModel(panda)
    _told(probe)
    _told(eager)
    assert probe._model is None  # nothing built until asked
    rng = np.random.default_rng(3)
    for _ in range(20):
        q = panda.full_q(panda.random_configuration(rng), 0.02)
        assert np.array_equal(probe.distances(q), eager.distances(q))
    assert probe.model.pair_names == eager.pair_names
    probe.move_obstacle("post", _moved((0.3, -0.1, 0.2)))  # built: told straight away
    eager.move_obstacle("post", _moved((0.3, -0.1, 0.2)))
    q = panda.full_q(panda.home, 0.04)
    assert np.array_equal(probe.distances(q), eager.distances(q))


def test_a_moved_obstacle_stays_moved_when_the_pairs_are_rebuilt(panda: RobotModel) -> None:
    model = CollisionModel(panda, [BLOCK])
    model.move_obstacle("block", _moved((0.3, 0.3, 0.3)))
    moved = model.distances(panda.full_q(panda.home))
    model.attach(HELD)  # rebuilds every pair
    model.attach(None)
    assert np.array_equal(model.distances(panda.full_q(panda.home)), moved)


def test_a_probe_refuses_unknown_and_twice_named_obstacles(panda: RobotModel) -> None:
    probe = Probe(panda, [BLOCK])
    with pytest.raises(ClapmpcError, match="unknown obstacle 'nope'"):
        probe.move_obstacle("nope", np.eye(4))
    with pytest.raises(ClapmpcError, match="two obstacles are named 'block'"):
        probe.set_obstacles([BLOCK, BLOCK])


def test_the_fingers_open_only_as_far_as_a_wall_beside_them_leaves_room(panda: RobotModel) -> None:
    """Opened at once beside a bin's wall, a finger swung into it (a place's release)."""
    wall = Obstacle.box("wall", (0.12, 0.01, 0.05), (0.307, 0.05, 0.495))  # beside the right finger at home
    probe = Probe(panda, [wall], self_collision=False)
    open_width = panda.spec.gripper.open_width if panda.spec.gripper is not None else 0.0
    width = probe.room_to_open(panda.home, 0.0, open_width)
    assert 0.01 < width < open_width
    near = probe.distances(panda.full_q(panda.home, width)).min()
    assert 0.0 <= near < 0.01  # as wide as there is room, to a few millimetres
    assert probe.distances(panda.full_q(panda.home, open_width)).min() < 0.0  # wide open, it would be in the wall
    assert probe.room_to_open(panda.home, 0.0, open_width, allowed=("wall",)) == open_width  # the wall may be touched
    assert Probe(panda, [], self_collision=False).room_to_open(panda.home, 0.0, open_width) == open_width
    assert probe.room_to_open(panda.home, 0.06, 0.02) == 0.02  # closing is never held back
