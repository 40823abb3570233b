"""Registry of the learned coarse models: name → ``"module:Class"``, imported only when asked for.

Every registered class follows one contract: ``name: ClassVar[str]``, ``__init__(config)`` with a
frozen config dataclass that has ``to_dict``/``from_dict`` (found as ``config_class`` or from the
``config`` annotation of ``__init__``), ``forward(batch) -> (loss, metrics)`` and ``predict(...)``.
A trainable class also has ``train_defaults`` and a ``training_data`` hook (:mod:`clapmpc.coarse.contract`).
"""

from __future__ import annotations

import typing

from torch import nn

from clapmpc.errors import ConfigError, UnknownNameError
from clapmpc.registry import Registry, import_target

MODELS = Registry(
    "coarse model",
    {
        "planner": "clapmpc.coarse.step_planner:StepPlanner",
        "keypoint": "clapmpc.coarse.keypoint:KeypointModel",
        "keypoint_zoom": "clapmpc.coarse.keypoint:ZoomKeypointModel",
        "mask": "clapmpc.coarse.mask_grasp:MaskGraspModel",
        "tokens": "clapmpc.coarse.macro_tokens:MacroTokenModel",
        "residual": "clapmpc.coarse.refiner_residual:ResidualRefinerNet",
        "diffusion": "clapmpc.coarse.refiner_diffusion:DiffusionRefinerNet",
    },
)


def model_class(name: str, registry: typing.Mapping[str, str] | None = None) -> type[nn.Module]:
    """The model class registered under ``name`` (its module is imported now).

    Args:
        name: a key of ``registry``.
        registry: name → ``"module:Class"``; :data:`MODELS` by default.

    Raises:
        UnknownNameError: ``name`` is not registered (the message lists the registered names).
        ClapmpcError: the registered class cannot be imported.
        ConfigError: the registered object is not a model, or has another name.
    """
    registry = MODELS if registry is None else registry
    if name not in registry:
        raise UnknownNameError("coarse model", name, registry)
    cls = import_target(registry[name])
    if not (isinstance(cls, type) and issubclass(cls, nn.Module)):
        raise ConfigError(f"coarse model {name!r}: {registry[name]} is not a torch.nn.Module subclass")
    if getattr(cls, "name", None) != name:
        raise ConfigError(f"coarse model {name!r}: {registry[name]} has name {getattr(cls, 'name', None)!r}")
    return cls


def config_class(cls: type[nn.Module]) -> type:
    """The config dataclass of a model class: ``cls.config_class``, else the ``config`` annotation of ``__init__``.

    Raises:
        ConfigError: neither is present, or the class lacks ``from_dict``.
    """
    config_cls = getattr(cls, "config_class", None)
    if config_cls is None:
        try:
            hints = typing.get_type_hints(cls.__init__)
        except Exception as e:  # unresolvable annotations
            raise ConfigError(f"{cls.__name__}: cannot read the config annotation of __init__ ({e})") from None
        hint = hints.get("config")
        candidates = [a for a in typing.get_args(hint) if a is not type(None)] if typing.get_args(hint) else [hint]
        config_cls = candidates[0] if len(candidates) == 1 else None
    if not isinstance(config_cls, type) or not hasattr(config_cls, "from_dict"):
        raise ConfigError(f"{cls.__name__}: no config class with from_dict (set config_class or annotate config)")
    return config_cls
