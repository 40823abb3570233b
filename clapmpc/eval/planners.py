"""The registry of planners the episode loop can run, and how each is built for an episode.

A planner class is either *privileged* (``privileged = True``: the oracle, built from each
episode's environment, the only one that may read the simulator) or loaded once from a
checkpoint folder with ``cls.load(directory, robot)`` and reset per episode. A new planner is
one module and one line in :data:`PLANNERS`.
"""

from __future__ import annotations

from typing import Any

from clapmpc.errors import ClapmpcError
from clapmpc.policy.planner import CoarsePlanner, PlannerFactory
from clapmpc.registry import Registry
from clapmpc.robot.model import RobotModel

PLANNERS = Registry(
    "planner",
    {
        "oracle": "clapmpc.sim.oracle:OraclePlanner",
        "learned": "clapmpc.policy.learned:LearnedPlanner",
        "tokens": "clapmpc.policy.learned:TokenPlanner",
    },
)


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


_worker: dict[str, Any] = {}


def init_worker(robot: str, planner: str, checkpoint: str = "") -> None:
    """Load the robot and the planner once per worker (the parallel seam's ``init``); see :func:`worker`."""
    import torch

    torch.set_num_threads(1)  # one episode per worker: threads would only fight each other
    model = RobotModel.from_name(robot)
    _worker.update(robot=model, planner_name=planner, planner=planner_factory(planner, checkpoint, model))


def worker() -> dict[str, Any]:
    """What :func:`init_worker` loaded in this process: ``robot``, ``planner`` (a factory), ``planner_name``."""
    return _worker
