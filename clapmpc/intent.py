"""Intents: what the coarse stage asks of the fine stage, in the world frame.

An :class:`Intent` is robot-agnostic (a TCP pose, a gripper width, an approach direction), so
a planner trained on one robot can drive another. Units: metres, radians, seconds.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Iterator
from dataclasses import dataclass, field
from enum import StrEnum

import numpy as np

from clapmpc.errors import TargetError
from clapmpc.geometry.se3 import Array


class Primitive(StrEnum):
    """Motion primitives the fine stage expands into waypoints."""

    REACH = "reach"
    GRASP = "grasp"
    PLACE = "place"
    PUSH = "push"
    PULL = "pull"
    RELEASE = "release"
    PRESS = "press"


@dataclass(frozen=True)
class Intent:
    """One key-frame target for the fine stage.

    Attributes:
        primitive: what to do at the target.
        T_world_tcp: target TCP pose (4×4, world frame).
        gripper_width: width to close to (grasp) or open to (place, release) [m]; None keeps it.
        approach: unit approach direction in the world (default: straight down, −z).
        distance: travel of push/pull [m]; ``direction`` gives its unit direction.
        step_text: the step instruction this intent realizes ("grasp the red block").
        allowed_contacts: object names the fingers may touch (the object being grasped).
        timeout: seconds after which the fine stage reports ``blocked`` if not reached.
        confidence: the planner's confidence in [0, 1].
        tokens: macro tokens (Libra-VLA), if the planner produced any.
    """

    primitive: Primitive
    T_world_tcp: Array
    gripper_width: float | None = None
    approach: tuple[float, float, float] = (0.0, 0.0, -1.0)
    direction: tuple[float, float, float] = (0.0, 0.0, 0.0)
    distance: float = 0.0
    step_text: str = ""
    allowed_contacts: tuple[str, ...] = ()
    timeout: float = 10.0
    confidence: float = 1.0
    roi: tuple[tuple[float, float, float], tuple[float, float, float]] | None = None
    tokens: tuple[int, ...] = ()
    q_target: tuple[float, ...] | None = None  # REACH in joint space instead (a retract) [rad]
    metadata: dict[str, object] = field(default_factory=dict, compare=False)

    def validate(self) -> None:
        """Raise :class:`TargetError` unless every number is finite and well-formed."""
        T = np.asarray(self.T_world_tcp, dtype=float)
        if T.shape != (4, 4) or not np.all(np.isfinite(T)):
            raise TargetError(f"{self.primitive.value}: target pose must be a finite 4×4 matrix, got {T.tolist()}")
        R = T[:3, :3]
        if not np.allclose(R.T @ R, np.eye(3), atol=1e-6) or np.linalg.det(R) < 0:
            raise TargetError(f"{self.primitive.value}: target rotation is not orthonormal")
        if not np.allclose(T[3], [0.0, 0.0, 0.0, 1.0]):
            raise TargetError(f"{self.primitive.value}: the last row of the target pose must be [0, 0, 0, 1]")
        for name in ("approach", "direction"):
            v = np.asarray(getattr(self, name), dtype=float)
            if not np.all(np.isfinite(v)):
                raise TargetError(f"{self.primitive.value}: {name} must be finite, got {v.tolist()}")
        if np.linalg.norm(self.approach) < 1e-9:
            raise TargetError(f"{self.primitive.value}: the approach direction must be non-zero")
        if self.q_target is not None and not np.all(np.isfinite(self.q_target)):
            raise TargetError(f"{self.primitive.value}: joint target must be finite, got {list(self.q_target)}")
        if not self.timeout > 0:
            raise TargetError(f"{self.primitive.value}: timeout must be positive, got {self.timeout}")
        if not np.isfinite(self.distance):
            raise TargetError(f"{self.primitive.value}: distance must be finite, got {self.distance}")
        if self.gripper_width is not None and not np.isfinite(self.gripper_width):
            raise TargetError(f"{self.primitive.value}: gripper width must be finite or None, got {self.gripper_width}")
        if not np.isfinite(self.confidence):
            raise TargetError(f"{self.primitive.value}: confidence must be finite, got {self.confidence}")
        if self.roi is not None and not np.all(np.isfinite(np.asarray(self.roi, dtype=float))):
            raise TargetError(f"{self.primitive.value}: region of interest must be finite, got {self.roi}")
        if self.primitive in (Primitive.PUSH, Primitive.PULL) and np.linalg.norm(self.direction) < 1e-9:
            raise TargetError(f"{self.primitive.value}: needs a non-zero direction")


class IntentBuffer:
    """A FIFO of intents (Libra-VLA's intent buffer): the planner pushes, the fine stage pops."""

    def __init__(self, capacity: int = 16):
        self._queue: deque[Intent] = deque(maxlen=capacity)

    def push(self, intent: Intent) -> None:
        intent.validate()
        self._queue.append(intent)

    def pop(self) -> Intent | None:
        return self._queue.popleft() if self._queue else None

    def peek(self) -> Intent | None:
        return self._queue[0] if self._queue else None

    def clear(self) -> None:
        self._queue.clear()

    def __len__(self) -> int:
        return len(self._queue)

    def __iter__(self) -> Iterator[Intent]:
        return iter(self._queue)

    def __repr__(self) -> str:
        return f"IntentBuffer({[i.primitive.value for i in self._queue]})"
