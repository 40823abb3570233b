"""IK backends behind one interface; :func:`make_backend` builds one by name.

Heavy dependencies (mink, placo) are imported only when their backend is built.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from importlib import import_module

from clapmpc.errors import UnknownNameError
from clapmpc.fine.backends.base import IKBackend, IKConfig, IKResult, IKTarget
from clapmpc.fine.obstacles import Obstacle
from clapmpc.robot.model import RobotModel

BACKENDS: dict[str, str] = {
    "pinocchio": "clapmpc.fine.backends.pinocchio_qp:PinocchioQPBackend",
    "mink": "clapmpc.fine.backends.mink_backend:MinkBackend",
    "placo": "clapmpc.fine.backends.placo_backend:PlacoBackend",
}


def make_backend(
    name: str,
    robot: RobotModel,
    obstacles: Sequence[Obstacle] = (),
    config: IKConfig | None = None,
    solver: str = "daqp",
) -> IKBackend:
    """Build the backend ``name`` (one of :data:`BACKENDS`)."""
    if name not in BACKENDS:
        raise UnknownNameError("IK backend", name, BACKENDS)
    module, _, cls = BACKENDS[name].partition(":")
    factory: Callable[..., IKBackend] = getattr(import_module(module), cls)
    return factory(robot, obstacles, config or IKConfig(), solver)


__all__ = ["BACKENDS", "IKBackend", "IKConfig", "IKResult", "IKTarget", "make_backend"]
