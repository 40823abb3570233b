"""The registry of planners the episode loop can run, and how each is built for an episode.

A planner class is either *privileged* (``privileged = True``: the oracle, built from each
episode's environment, the only one that may read the simulator) or loaded once from a
checkpoint folder with ``cls.load(directory, robot)`` and reset per episode. A new planner is
one module and one line in :data:`PLANNERS`.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

from clapmpc.errors import ClapmpcError, UnknownNameError, UsageError
from clapmpc.fine.refiner import Refiner
from clapmpc.policy.planner import CoarsePlanner, PlannerFactory
from clapmpc.registry import Registry
from clapmpc.robot.model import RobotModel

if TYPE_CHECKING:
    from clapmpc.eval.episode import EpisodeRecord
    from clapmpc.policy.runtime import PolicyConfig
    from clapmpc.sim.task_spec import TaskFamily

PLANNERS = Registry(
    "planner",
    {
        "oracle": "clapmpc.sim.oracle:OraclePlanner",
        "learned": "clapmpc.policy.learned:LearnedPlanner",
        "tokens": "clapmpc.policy.learned:TokenPlanner",
        "flat": "clapmpc.policy.flat:FlatPlanner",
        "tokens_every": "clapmpc.policy.token_rate:TokenRatePlanner",
    },
)


WORLDS = ("perceived", "privileged", "table")
"""What the fine stage avoids: ``perceived`` (built from the cameras; the default for learned
planners), ``privileged`` (the simulator's exact scene, streamed as it moves; the oracle's
default), ``table`` (the calibrated fixtures only)."""


def check_world(name: str | None) -> None:
    """Raises UnknownNameError unless ``name`` is one of :data:`WORLDS` (or None: the planner's default)."""
    if name is not None and name not in WORLDS:
        raise UnknownNameError("world", name, list(WORLDS))


def world_for(planner: object, world: str | None = None) -> str:
    """The world an episode of ``planner`` (a class or instance) runs with: ``world``, else its default."""
    check_world(world)
    if world is not None:
        return world
    return "privileged" if getattr(planner, "privileged", False) else "perceived"


def check_planner(name: str, checkpoint: str) -> type:
    """The class registered as ``name``, given a checkpoint if it loads one.

    Raises:
        UnknownNameError: ``name`` is not registered.
        ClapmpcError: a planner that loads a checkpoint was given none.
    """
    cls: type = PLANNERS.load(name)
    if not checkpoint and not getattr(cls, "privileged", False):
        raise ClapmpcError(f"--planner {name} needs --checkpoint DIR (a folder written by `clapmpc train coarse`)")
    return cls


def planner_factory(name: str, checkpoint: str, robot: RobotModel) -> PlannerFactory:
    """A function that gives the planner ``name`` for an episode's environment.

    Raises:
        UnknownNameError: ``name`` is not registered.
        ClapmpcError: a planner that loads a checkpoint was given none.
        CheckpointError: the checkpoint is missing, corrupt or does not fit.
    """
    cls: Any = check_planner(name, checkpoint)
    if getattr(cls, "privileged", False):
        return cls  # type: ignore[no-any-return]  # built from each episode's environment
    planner: CoarsePlanner = cls.load(checkpoint, robot)

    def shared(env: object) -> CoarsePlanner:  # one set of weights; the policy resets its memory per episode
        return planner

    return shared


@dataclass
class Worker:
    """What one worker loaded once (:func:`init_worker`): the robot, its planner factory and its refiner."""

    robot: RobotModel
    planner_name: str
    planner: PlannerFactory
    refiner: Refiner | None = None
    world: str | None = None  # None: the planner's default (see world_for)
    ik: str = "pinocchio"  # the fine stage's IK backend (clapmpc.fine.backends.BACKENDS)
    wrist_every: float = 0.0  # [s] a perceived world's refresh from the wrist camera (0: never)

    def episode(self, family: TaskFamily, variation: int, seed: int, **kw: Any) -> EpisodeRecord:
        """One guarded episode (an error inside it is a failed record) with this worker's setup."""
        from clapmpc.eval.episode import run_guarded

        kw.setdefault("refiner", self.refiner)
        kw.setdefault("world", self.world)
        kw.setdefault("config", policy_config(self.ik, self.wrist_every))
        return run_guarded(family, self.robot, variation, seed, self.planner, self.planner_name, **kw)


_worker: Worker | None = None


def policy_config(ik: str, wrist_every: float = 0.0) -> PolicyConfig:
    """The policy's settings with the fine stage on IK backend ``ik`` (its rate left to the planner), and a
    perceived world refreshed from the wrist camera every ``wrist_every`` seconds (0: never).

    Raises:
        UnknownNameError: ``ik`` is not a registered IK backend.
    """
    from clapmpc.fine.backends import BACKENDS
    from clapmpc.fine.stage import FineConfig
    from clapmpc.policy.runtime import PolicyConfig

    if ik not in BACKENDS:
        raise UnknownNameError("IK backend", ik, list(BACKENDS))
    return PolicyConfig(fine=FineConfig(backend=ik), wrist_every=wrist_every)


def init_worker(
    robot: str,
    planner: str,
    checkpoint: str = "",
    refiner: str = "qp",
    refiner_checkpoint: str = "",
    world: str | None = None,
    ik: str = "pinocchio",
    wrist_every: float = 0.0,
) -> None:
    """Load the robot, the planner and the refiner once per worker (the parallel seam's ``init``).

    See :func:`worker`.
    """
    import torch

    from clapmpc.policy.refiners import load_refiner

    global _worker
    torch.set_num_threads(1)  # one episode per worker: threads would only fight each other
    model = RobotModel.from_name(robot)
    learned = load_refiner(refiner, refiner_checkpoint, model)
    check_world(world)
    policy_config(ik, wrist_every)  # an unknown backend fails here, not in every episode
    _worker = Worker(model, planner, planner_factory(planner, checkpoint, model), learned, world, ik, wrist_every)


def worker() -> Worker:
    """What :func:`init_worker` loaded in this process.

    Raises:
        UsageError: :func:`init_worker` has not run here.
    """
    if _worker is None:
        raise UsageError("no worker state: the parallel seam's init (init_worker) has not run in this process")
    return _worker
