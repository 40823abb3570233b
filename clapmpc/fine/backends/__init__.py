"""IK backends behind one interface; :func:`make_backend` builds one by name.

Heavy dependencies (mink, placo) are imported only when their backend is built.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

from clapmpc.fine.backends.base import IKBackend, IKConfig, IKResult, IKTarget
from clapmpc.fine.obstacles import Obstacle
from clapmpc.registry import Registry
from clapmpc.robot.model import RobotModel

BACKENDS = Registry(
    "IK backend",
    {
        "pinocchio": "clapmpc.fine.backends.pinocchio_qp:PinocchioQPBackend",
        "mink": "clapmpc.fine.backends.mink_backend:MinkBackend",
        "placo": "clapmpc.fine.backends.placo_backend:PlacoBackend",
    },
)


def make_backend(
    name: str,
    robot: RobotModel,
    obstacles: Sequence[Obstacle] = (),
    config: IKConfig | None = None,
    solver: str = "daqp",
) -> IKBackend:
    """Build the backend ``name`` (one of :data:`BACKENDS`)."""
    factory: Callable[..., IKBackend] = BACKENDS.load(name)
    return factory(robot, obstacles, config or IKConfig(), solver)


__all__ = ["BACKENDS", "IKBackend", "IKConfig", "IKResult", "IKTarget", "make_backend"]
