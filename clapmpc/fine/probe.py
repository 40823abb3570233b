"""The fine stage's collision model for the questions it asks now and then, built when first asked.

Is anything watched near the arm (at a stall)? Which other grasp yaws are free (at a retry)? How
far may the fingers open (at a place's release, beside a wall)? The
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

OPEN_STEPS = 5  # halvings of the opening searched for the room the fingers have: 8 cm / 32 = 2.5 mm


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

    def room_to_open(self, q_arm: np.ndarray, width: float, wanted: float, allowed: Iterable[str] = ()) -> float:
        """How wide the fingers at arm joints ``q_arm``, ``width`` apart now, may open towards ``wanted`` [m].

        The widest width up to ``wanted`` at which the watched pairs of the gripper's links (``allowed``
        contacts aside) stay at least 0 apart, or as far as the nearest is now if it is already
        closer: opened at once beside a wall, a finger would swing into it. Closing, or opening
        where there is room, gives ``wanted``; found to ``OPEN_STEPS`` halvings.
        """
        if not wanted > width:
            return wanted
        self.allow_contacts(allowed)
        links = set(self.model.gripper_links())
        fingers = np.array([a in links for a, _ in self.model.pair_names], dtype=bool)
        if not fingers.any():
            return wanted

        def nearest(w: float) -> float:
            return float(self.distances(self.robot.full_q(q_arm, w))[fingers].min())

        at_wanted = nearest(wanted)
        if at_wanted >= 0.0:
            return wanted
        floor = min(0.0, nearest(width))
        if at_wanted >= floor:
            return wanted
        lo, hi = width, wanted
        for _ in range(OPEN_STEPS):
            mid = 0.5 * (lo + hi)
            lo, hi = (mid, hi) if nearest(mid) >= floor else (lo, mid)
        return lo
