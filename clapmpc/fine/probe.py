"""The fine stage's collision model for the questions it asks now and then, built when first asked.

Is anything watched near the arm (at a stall)? Which other grasp yaws are free (at a retry)? The
answers need the robot's and the world's geometry as the fine stage sees it, but a perceived
world changes at every planning tick and wrist refresh, and each rebuild of the pairs costs
milliseconds: the probe keeps what it was told (obstacles and their moves, the held object, the
allowed contacts) and builds its :class:`~clapmpc.fine.collision.CollisionModel` only when a
question comes, the same model an eager rebuild would have given.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from dataclasses import replace

import numpy as np

from clapmpc.errors import ClapmpcError
from clapmpc.fine.collision import CollisionModel
from clapmpc.fine.obstacles import Obstacle
from clapmpc.robot.model import RobotModel


class Probe:
    """A :class:`CollisionModel` of ``robot`` among ``obstacles``, built on first use (:attr:`model`)."""

    def __init__(self, robot: RobotModel, obstacles: Sequence[Obstacle] = (), self_collision: bool = True):
        self.robot = robot
        self.self_collision = self_collision
        self.obstacles: dict[str, Obstacle] = {}
        self._held: Obstacle | None = None
        self._allowed: tuple[str, ...] = ()
        self._model: CollisionModel | None = None
        self.set_obstacles(obstacles)

    def set_obstacles(self, obstacles: Iterable[Obstacle]) -> None:
        self.obstacles = {}
        for o in obstacles:
            if o.name in self.obstacles:
                raise ClapmpcError(f"two obstacles are named {o.name!r}")
            self.obstacles[o.name] = o
        self._model = None

    def move_obstacle(self, name: str, T_world_obstacle: np.ndarray) -> None:
        if name not in self.obstacles:
            raise ClapmpcError(f"unknown obstacle {name!r}; known: {', '.join(sorted(self.obstacles))}")
        T = np.array(T_world_obstacle, dtype=float)
        self.obstacles[name] = replace(self.obstacles[name], T_world_obstacle=T)
        if self._model is not None:
            self._model.move_obstacle(name, T)

    def attach(self, held: Obstacle | None) -> None:
        self._held = held
        if self._model is not None:
            self._model.attach(held)

    def allow_contacts(self, obstacles: Iterable[str] = ()) -> None:
        """Let the gripper's links (and a held object) touch ``obstacles``."""
        self._allowed = tuple(obstacles)
        if self._model is not None:
            self._model.allow_contacts(self._allowed)

    @property
    def model(self) -> CollisionModel:
        """The collision model of what the probe was told (built now if it changed since)."""
        if self._model is None:
            model = CollisionModel(self.robot, list(self.obstacles.values()), self_collision=self.self_collision)
            if self._held is not None:
                model.attach(self._held)  # rebuilds the pairs with it: rare (asked while holding)
            model.allow_contacts(self._allowed)
            self._model = model
        return self._model

    def distances(self, q: np.ndarray) -> np.ndarray:
        """Distances of every enabled pair at full configuration ``q`` [m] (:meth:`CollisionModel.distances`)."""
        return self.model.distances(q)
