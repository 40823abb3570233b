"""The refiner seam: what sits between the intent and the IK backend inside the fine stage.

    intent ──expand──► waypoints ──Refiner (on approach segments, at its rate)──► refined targets
        ──ruckig──► reference ──QP (limits + collision rows)──► q̇

A refiner reads the current intent, the measured robot state and a *local observation* (what a
robot has near the target: the wrist camera's RGB-D and the fused cloud around the target) and
returns a :class:`Refinement`: a short chunk of TCP poses (and gripper widths) that the QP tracks
next. The QP with its limits and collision rows is always the last step before the actuators:
a refiner never commands joints.

* ``qp`` (:class:`QPRefiner`): no refinement; the primitive's waypoints as they are.
* ``residual`` and ``diffusion``: learned (:mod:`clapmpc.policy.refiners`).

A refiner is asked only on the *approach segments* of the contact primitives (the motion onto
the intent's target: the grasp, the place, the press, the start of a push, the grasp of a handle
and the leg before each), and on the short reaches of token mode (intents that carry macro
tokens), every ``1 / rate_hz`` seconds while one is tracked.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Protocol, runtime_checkable

import numpy as np

from clapmpc.errors import TargetError
from clapmpc.geometry.se3 import Array
from clapmpc.geometry.se3 import yaw_correction as correction  # noqa: F401  (the seam's name for it)
from clapmpc.intent import Intent, Primitive
from clapmpc.observation import Camera

APPROACH_LABELS = {
    Primitive.GRASP: ("pre-grasp", "grasp"),
    Primitive.PLACE: ("above", "place"),
    Primitive.PRESS: ("above", "press"),
    Primitive.PUSH: ("above", "behind"),
    Primitive.PULL: ("pre-grasp", "grasp handle"),
}
"""Per primitive, the waypoints whose segments are refined; the last of each is the key pose (at the target)."""


@dataclass(frozen=True)
class LocalObservation:
    """What the robot has near the intent's target at a refiner call.

    Attributes:
        points: (N, 3) world points of the fused cloud (fixed cameras at the last planning tick,
            plus the wrist camera's now) inside the region around the target [m]; may be empty.
        colors: (N, 3) uint8 colours of ``points``.
        center: (3,) the region's centre (the intent's target) [m].
        wrist: the wrist camera's RGB-D now, when the robot has one and it was rendered.
    """

    points: np.ndarray
    colors: np.ndarray
    center: np.ndarray
    wrist: Camera | None = None


@dataclass(frozen=True)
class RefinerInput:
    """Everything a refiner may read at one call (nothing from a simulator).

    Attributes:
        intent: the intent being tracked (its target pose is the coarse stage's).
        waypoint: the label of the waypoint being tracked (one of :data:`APPROACH_LABELS`).
        waypoint_pose: (4, 4) that waypoint's pose as expanded from the intent (before refinement).
        key_pose: (4, 4) the primitive's key pose (at the target) as expanded from the intent.
        T_world_tcp: (4, 4) the TCP pose at the measured joints.
        q, dq: measured arm joints [rad] and velocities [rad/s].
        gripper: measured gripper width [m].
        local: the local observation (None when the refiner asked for none).
        time: seconds since the intent started.
    """

    intent: Intent
    waypoint: str
    waypoint_pose: Array
    key_pose: Array
    T_world_tcp: Array
    q: np.ndarray
    dq: np.ndarray
    gripper: float
    local: LocalObservation | None
    time: float = 0.0


@dataclass(frozen=True)
class Refinement:
    """What the QP tracks next: TCP poses in order, the last being the refined pose of the waypoint tracked.

    The fine stage moves that waypoint and every later one of the intent by the rigid correction
    (:func:`correction`) from the waypoint's expanded pose to ``poses[-1]``, so a residual that
    shifts the key pose shifts the approach leg before it and the lift after it too.

    Attributes:
        poses: (H, 4, 4) world TCP poses, H ≥ 1; with H = 1 a corrected waypoint pose (a residual).
        gripper: (H,) widths [m] (NaN: keep the primitive's); the last is the width the waypoint
            closes or opens to once reached.
        spacing: seconds between consecutive poses of the chunk (0 when H = 1).
        collision: track with the collision rows (False only for the unfiltered ablation).
    """

    poses: np.ndarray
    gripper: np.ndarray = field(default_factory=lambda: np.full(1, np.nan))
    spacing: float = 0.0
    collision: bool = True

    def validate(self) -> None:
        """Raise :class:`TargetError` unless the chunk is well-formed and finite."""
        P = np.asarray(self.poses, dtype=float)
        if P.ndim != 3 or P.shape[1:] != (4, 4) or len(P) < 1:
            raise TargetError(f"a refinement's poses must be (H, 4, 4) with H ≥ 1, got shape {P.shape}")
        if not np.all(np.isfinite(P)):
            raise TargetError("a refinement's poses must be finite")
        R = P[:, :3, :3]
        if not np.allclose(np.einsum("hji,hjk->hik", R, R), np.eye(3), atol=1e-5):
            raise TargetError("a refinement's rotations must be orthonormal")
        g = np.asarray(self.gripper, dtype=float)
        if g.shape != (len(P),):
            raise TargetError(f"a refinement's gripper must have {len(P)} entries, got shape {g.shape}")
        if np.any(np.isinf(g)):
            raise TargetError("a refinement's gripper widths must be finite or NaN (keep)")
        if len(P) > 1 and not (np.isfinite(self.spacing) and self.spacing > 0):
            raise TargetError(f"a chunk of {len(P)} poses needs a positive spacing, got {self.spacing}")


@runtime_checkable
class Refiner(Protocol):
    """Refines the approach segments of an intent (see the module docstring).

    Attributes:
        name: the registered name.
        rate_hz: calls per second while an approach segment is tracked (0: never called).
        needs_local: the calls need a :class:`LocalObservation` (so the robot renders its
            wrist camera and keeps the planning tick's cloud).
    """

    name: str
    rate_hz: float
    needs_local: bool

    def reset(self) -> None:
        """Forget everything about the previous intent (a new intent starts)."""
        ...

    def refine(self, inp: RefinerInput) -> Refinement | None:
        """What to track next (None: the primitive's waypoints as they are)."""
        ...


class QPRefiner:
    """No refinement: the QP tracks the primitive's waypoints from the coarse intent."""

    name = "qp"
    rate_hz = 0.0
    needs_local = False

    def __repr__(self) -> str:
        return "QPRefiner()"

    def reset(self) -> None:
        pass

    def refine(self, inp: RefinerInput) -> Refinement | None:
        return None


def refined_labels(intent: Intent) -> tuple[str, ...]:
    """Labels of the waypoints of ``intent`` a refiner is asked about (none for a joint move)."""
    if intent.q_target is not None:
        return ()
    if intent.primitive is Primitive.REACH and intent.tokens:  # a token-mode step (Libra-VLA's System 1 refines it)
        return ("reach",)
    return APPROACH_LABELS.get(intent.primitive, ())
