"""What :class:`~clapmpc.policy.runtime.CoarseToFinePolicy` lets a user set at runtime: where the
robot stands, where its tool point is, what it avoids, and the clock the observations keep; the
refresh of a perceived world from the wrist camera between planning ticks; and what the fingers
may touch once a refiner has moved the intent's key pose (chosen around where it now is)."""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import replace
from typing import Any

import numpy as np

from clapmpc.errors import ConfigError, ObservationError
from clapmpc.fine.obstacles import Obstacle
from clapmpc.fine.stage import FineStage, Status
from clapmpc.intent import Intent
from clapmpc.observation import Observation
from clapmpc.world.perceived import PerceivedWorld

MAX_TICKS = 500  # [ticks] the most one act() advances the fine stage (1 s at 2 ms): a longer pause is not replayed
REGION_FOLLOW = 0.005  # [m] a refined key pose this far from where the contacts were chosen has them chosen again


class RuntimeSetup:
    """The mounting, obstacle and clock half of the coarse-to-fine runtime (see the module docstring)."""

    # set by CoarseToFinePolicy
    robot: Any
    config: Any
    refiner: Any
    fine: FineStage
    world: PerceivedWorld | None
    dt: float
    instruction: str
    _obstacles: dict[str, Obstacle]
    _clock: float | None
    current: Intent | None
    _ticks: int
    _wrist_next: float
    _asked: Intent | None  # the current intent as it came, before its contacts were chosen
    _region_shift: np.ndarray  # the key pose's shift [m] the contacts were chosen for
    _calls_seen: int = 0  # refiner calls seen when the contacts were last looked at

    def _with_contacts(self, intent: Intent) -> Intent:
        raise NotImplementedError  # CoarseToFinePolicy's

    def reset(self, instruction: str, q: np.ndarray | None = None, gripper: float | None = None) -> None: ...

    @property
    def plans_next(self) -> bool:
        raise NotImplementedError  # CoarseToFinePolicy's

    def remount(self, T_world_base: np.ndarray | None = None, T_flange_tcp: np.ndarray | None = None) -> None:
        """The robot stands at ``T_world_base`` and/or its TCP is at ``T_flange_tcp`` in the spec's TCP frame
        (4×4, None: unchanged): the fine stage is rebuilt for it, keeping its obstacles and refiner. Then reset."""
        self.robot = self.robot.mounted(T_world_base, T_flange_tcp)
        obstacles = list(self._obstacles.values())
        self.fine = FineStage(self.robot, obstacles, self.config.fine, dt=self.dt, refiner=self.refiner)
        if self.world is not None:
            self.world = PerceivedWorld(self.robot, self.world.cell, self.world.config)
        self.reset(self.instruction)

    @property
    def obstacles(self) -> dict[str, Obstacle]:
        """The obstacles the fine stage avoids, by name (a copy: change them with the methods below)."""
        return dict(self._obstacles)

    def add_obstacle(self, obstacle: Obstacle) -> None:
        """Avoid one more obstacle (replacing one of the same name)."""
        self.set_obstacles([*(o for n, o in self._obstacles.items() if n != obstacle.name), obstacle])

    def remove_obstacle(self, name: str) -> None:
        if name not in self._obstacles:
            raise ConfigError(f"no obstacle {name!r}; known: {sorted(self._obstacles)}")
        self.set_obstacles([o for n, o in self._obstacles.items() if n != name])

    def set_obstacles(self, obstacles: Sequence[Obstacle]) -> None:
        self.fine.set_obstacles(obstacles)
        self._obstacles = {o.name: o for o in obstacles}

    def move_obstacle(self, name: str, T_world_obstacle: np.ndarray) -> None:
        self.fine.move_obstacle(name, T_world_obstacle)
        if name in self._obstacles:
            self._obstacles[name] = replace(self._obstacles[name], T_world_obstacle=np.asarray(T_world_obstacle))

    def _ticks_due(self, now: float | None) -> int:
        """Control ticks that ``now`` [s] asks for since the last call (1 without a clock; at most MAX_TICKS)."""
        if now is None:
            return 1
        if not math.isfinite(now) or (self._clock is not None and now < self._clock - self.dt / 2):
            raise ObservationError(f"Observation.time must be finite and never go back, got {now} after {self._clock}")
        if self._clock is None:
            self._clock = now - self.dt
        ticks = int(np.clip(round((now - self._clock) / self.dt), 1, MAX_TICKS))
        self._clock += ticks * self.dt if ticks < MAX_TICKS else now - self._clock
        return ticks

    # -- the wrist camera between planning ticks ----------------------------------------------
    def _wrist_world_due(self) -> bool:
        every = float(self.config.wrist_every)
        return bool(
            every > 0
            and self.world is not None
            and self.current is not None
            and not self.plans_next
            and self._ticks * self.dt >= self._wrist_next
        )

    def _refresh_from_wrist(self, obs: Observation) -> None:
        """Refresh the world from the wrist camera; the fine stage goes on with the current intent in the new one."""
        assert self.world is not None and self.current is not None and obs.wrist is not None
        self._wrist_next = self._ticks * self.dt + float(self.config.wrist_every)
        world = self.world.update_wrist(obs.wrist, obs.q, obs.gripper, self._region_intent(self.current))
        if world is not None:
            self._go_on_with(*world)

    def _go_on_with(self, obstacles: Sequence[Obstacle] | None, allowed: tuple[str, ...]) -> None:
        """The fine stage goes on with the current intent, touching ``allowed`` among ``obstacles`` (None: the same)."""
        if self.current is None or self.fine.intent is None:
            return
        self.current = replace(self.current, allowed_contacts=allowed)
        self.fine.intent = replace(self.fine.intent, allowed_contacts=allowed)  # the target's pieces, renamed
        self.fine.set_obstacles(list(self._obstacles.values()) if obstacles is None else obstacles)

    # -- the contacts follow a refined key pose -------------------------------------------------
    def _chosen_contacts(self, intent: Intent) -> Intent:
        """The intent about to start, with its contacts (kept as it came, for a refined target to move)."""
        self._asked, self._region_shift, self._calls_seen = intent, np.zeros(3), len(self.fine.refiner_ms)
        return self._with_contacts(intent)

    def _region_intent(self, intent: Intent) -> Intent:
        """``intent`` moved by the refiner's shift of its key pose (the intent whose region the contacts are for)."""
        if not self._region_shift.any():
            return intent
        T = np.array(intent.T_world_tcp, dtype=float)
        T[:3, 3] += self._region_shift
        return replace(intent, T_world_tcp=T)

    def _follow_refined_target(self) -> None:
        """A refiner moved the key pose more than REGION_FOLLOW: choose what the fingers may touch around it again.

        The region the fingers may touch (:func:`clapmpc.world.perceived.target_region`) is centred
        on the coarse target when the intent starts; a grasp or a place the refiner moved by a few
        centimetres would otherwise close on, or set down beside, the edge of that region.
        """
        calls = len(self.fine.refiner_ms)
        if calls == self._calls_seen:  # the key pose moves only at a refiner call
            return
        self._calls_seen = calls
        if self._asked is None or self.fine.status is not Status.TRACKING:  # (an intent that did not start)
            return
        shift = self.fine.steering.key_shift
        if float(np.linalg.norm(shift - self._region_shift)) < REGION_FOLLOW:
            return
        self._region_shift = shift.copy()
        moved = self._region_intent(self._asked)
        if self.world is not None:
            self._go_on_with(*self.world.obstacles(moved))
        elif not self._asked.allowed_contacts:  # contacts chosen by geometry (named ones stay)
            self._go_on_with(None, self._with_contacts(moved).allowed_contacts)
