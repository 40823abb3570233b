"""The registry of refiners the fine stage can run, and how one is built for a worker.

* ``qp``: none; the QP tracks the primitive's waypoints (:class:`clapmpc.fine.refiner.QPRefiner`);
* ``residual``: a learned, bounded correction of the key pose at 10 Hz on the approach;
* ``diffusion``: a diffusion model's chunk of TCP poses + gripper on the approach;
* ``diffusion_unfiltered``: the same chunk tracked without the hand's collision rows (an ablation
  that shows what the QP filter buys).

A refiner is a class with ``name``, ``rate_hz``, ``needs_local``, ``reset()`` and ``refine(inp)``
(:class:`clapmpc.fine.refiner.Refiner`); a learned one also has ``load(directory, robot)``, the
folder written by ``clapmpc train refiner``. A new refiner is one module and one line here.
"""

from __future__ import annotations

from typing import Any

from clapmpc.errors import ClapmpcError
from clapmpc.fine.refiner import Refiner
from clapmpc.registry import Registry
from clapmpc.robot.model import RobotModel

REFINERS = Registry(
    "refiner",
    {
        "qp": "clapmpc.fine.refiner:QPRefiner",
        "residual": "clapmpc.policy.learned_refiners:ResidualRefiner",
        "diffusion": "clapmpc.policy.learned_refiners:DiffusionRefiner",
        "diffusion_unfiltered": "clapmpc.policy.learned_refiners:UnfilteredDiffusionRefiner",
    },
)


def check_refiner(name: str, checkpoint: str) -> type:
    """The class registered as ``name``, given a checkpoint folder if it loads one.

    Raises:
        UnknownNameError: ``name`` is not registered.
        ClapmpcError: a learned refiner was given no checkpoint.
    """
    cls: type = REFINERS.load(name)
    if hasattr(cls, "load") and not checkpoint:
        raise ClapmpcError(
            f"--refiner {name} needs --refiner-checkpoint DIR (a folder written by `clapmpc train refiner`)"
        )
    return cls


def load_refiner(name: str, checkpoint: str, robot: RobotModel) -> Refiner:
    """The refiner ``name`` ready to run (a learned one loaded from ``checkpoint``).

    Raises:
        UnknownNameError: ``name`` is not registered.
        ClapmpcError: a learned refiner was given no checkpoint.
        CheckpointError: the checkpoint is missing, corrupt or does not fit.
    """
    cls: Any = check_refiner(name, checkpoint)
    refiner: Refiner = cls.load(checkpoint, robot) if hasattr(cls, "load") else cls()
    return refiner
