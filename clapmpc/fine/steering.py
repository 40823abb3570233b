"""Steering by the refiner: when the fine stage asks it, and how its answer moves the waypoints.

The refiner is asked about the waypoint tracked when its label is one the intent refines
(:func:`~clapmpc.fine.refiner.refined_labels`), at the refiner's own rate (``rate_hz`` [Hz]) from
the segment's start, for at most ``FineConfig.refine_for`` [s], and no more once a refined waypoint
lies within ``refine_until`` [m] of the TCP (committed). The last pose it returns moves that
waypoint and the later ones by one rigid :func:`~clapmpc.fine.refiner.correction` (at most
``max_refinement`` [m], else :class:`~clapmpc.errors.TargetError`); a chunk of several poses also
steers the reference's way there: pose k is its target from k spacings [s] after the call, the
waypoint after the last. :attr:`Steering.key_shift` says how far the key pose has moved (so what
the fingers may touch can be chosen around where it now is).
"""

from __future__ import annotations

import time
from dataclasses import replace

import numpy as np

from clapmpc.errors import TargetError
from clapmpc.fine.alignment import Waypoint
from clapmpc.fine.interface import FineConfig
from clapmpc.fine.refiner import LocalObservation, Refinement, Refiner, RefinerInput, correction, refined_labels
from clapmpc.intent import Intent
from clapmpc.robot.model import RobotModel


class Steering:
    """The refiner's hold on the waypoints of one fine stage (see the module docstring)."""

    def __init__(self, robot: RobotModel, refiner: Refiner, config: FineConfig):
        self.robot = robot
        self.refiner = refiner
        self.config = config
        self.refiner_ms: list[float] = []  # the wall time of every refiner call [ms]
        self.expanded: list[Waypoint] = []  # the waypoints before any refinement
        self.refined: tuple[str, ...] = ()  # the labels of the waypoints the refiner is asked about
        self.chunk: tuple[np.ndarray, float, float, int] | None = None  # (poses, spacing, start, index tracked)
        self.committed = False  # the segment's refined waypoint came within refine_until: no more calls
        self.unfiltered = False  # the segment's last refinement is tracked without the collision rows
        self.key_shift = np.zeros(3)  # how far the refinements have moved the intent's key waypoint [m]
        self.ask_at = 0.0  # elapsed time of the next call [s]
        self.stop_at = 0.0  # elapsed time after which the segment's last target holds [s]

    def clear(self) -> None:
        """Forget the intent's waypoints and the calls' timings (the stage restarts)."""
        self.expanded = []
        self.refined = ()
        self.refiner_ms.clear()

    def begin(self, intent: Intent, waypoints: list[Waypoint]) -> None:
        """A new intent expanded into ``waypoints``: remember them unrefined, and what the refiner is asked about."""
        self.expanded = list(waypoints)
        self.refined = refined_labels(intent) if self.refiner.rate_hz > 0 else ()
        self.key_shift = np.zeros(3)
        self.refiner.reset()

    def start_segment(self, elapsed: float) -> None:
        """A new waypoint is tracked from ``elapsed`` [s]: the first call comes at once, no chunk yet."""
        self.ask_at = elapsed
        self.stop_at = elapsed + self.config.refine_for
        self.committed = False
        self.unfiltered = False
        self.chunk = None

    def due(self, label: str, elapsed: float) -> bool:
        """Is the refiner to be asked about the waypoint ``label`` at ``elapsed`` [s]?"""
        if label not in self.refined or self.committed:
            return False
        return self.ask_at <= elapsed < self.stop_at

    def refine(
        self,
        intent: Intent,
        waypoints: list[Waypoint],
        index: int,
        state: tuple[np.ndarray, np.ndarray, float],
        local: LocalObservation | None,
        elapsed: float,
    ) -> Refinement | None:
        """Ask the refiner about ``waypoints[index]``; move it and the later ones (in place) where it says.

        ``state``: the arm's (joints [rad], velocities [rad/s], gripper width [m]). Returns the
        validated refinement, or None when the refiner had nothing to say.

        Raises:
            TargetError: the refinement is malformed or moves the waypoint more than ``max_refinement``.
        """
        q, dq, width = state
        base = self.expanded[index]
        key = self.expanded[min(self._key_index(), len(self.expanded) - 1)]
        T_tcp = self.robot.tcp_pose(q, width)
        inp = RefinerInput(intent, base.label, base.T_world_tcp, key.T_world_tcp, T_tcp, q, dq, width, local, elapsed)
        t0 = time.perf_counter()
        ref = self.refiner.refine(inp)
        self.refiner_ms.append((time.perf_counter() - t0) * 1e3)
        self.ask_at = elapsed + 1.0 / self.refiner.rate_hz
        if ref is None:
            return None
        ref.validate()
        C = correction(base.T_world_tcp, ref.poses[-1])
        shift = float(np.linalg.norm(C[:3, :3] @ base.T_world_tcp[:3, 3] + C[:3, 3] - base.T_world_tcp[:3, 3]))
        if shift > self.config.max_refinement:
            raise TargetError(
                f"refiner {self.refiner.name!r} moved the {base.label} waypoint by {shift:.3f} m; "
                f"at most {self.config.max_refinement} m is allowed (FineConfig.max_refinement)"
            )
        for j in range(index, len(waypoints)):
            waypoints[j] = replace(self.expanded[j], T_world_tcp=C @ self.expanded[j].T_world_tcp)
        k = self._key_index()
        if index <= k < len(waypoints):
            self.key_shift = waypoints[k].T_world_tcp[:3, 3] - self.expanded[k].T_world_tcp[:3, 3]
        self.unfiltered = not ref.collision
        width_ref = float(ref.gripper[-1])
        if np.isfinite(width_ref) and waypoints[index].gripper_width is not None:
            g = self.robot.spec.gripper
            closed, open_width = (g.closed_width, g.open_width) if g is not None else (0.0, 0.0)
            width_ref = float(np.clip(width_ref, closed, open_width))
            waypoints[index] = replace(waypoints[index], gripper_width=width_ref)
        target = waypoints[index].T_world_tcp
        self.committed = float(np.linalg.norm(T_tcp[:3, 3] - target[:3, 3])) < self.config.refine_until
        multi = len(ref.poses) > 1
        self.chunk = (np.asarray(ref.poses, dtype=float), float(ref.spacing), elapsed, -1) if multi else None
        return ref

    def chunk_target(self, elapsed: float, T_world_waypoint: np.ndarray) -> np.ndarray | None:
        """The reference's new target along the chunk at ``elapsed`` [s], or None when it stays.

        Pose k from k spacings after the call; then the waypoint, ``T_world_waypoint``.
        """
        if self.chunk is None:
            return None
        poses, spacing, start, tracked = self.chunk
        k = min(len(poses) - 1, int((elapsed - start) / spacing))
        if k == tracked:
            return None
        self.chunk = (poses, spacing, start, k)
        return poses[k] if k < len(poses) - 1 else T_world_waypoint

    def retarget_chunk(self) -> bool:
        """Have the chunk re-target a restarted reference at the next :meth:`chunk_target`; False without one."""
        if self.chunk is None:
            return False
        poses, spacing, start, _ = self.chunk
        self.chunk = (poses, spacing, start, -1)
        return True

    def _key_index(self) -> int:
        """Index of the intent's key waypoint (the last refined label) among the expanded waypoints."""
        labels = [w.label for w in self.expanded]
        return labels.index(self.refined[-1]) if self.refined and self.refined[-1] in labels else 0
