"""Configs of the coarse models and the checks of their values.

- :class:`ModelConfig`: ``to_dict``/``from_dict`` for the models' frozen config dataclasses.
- :class:`ViewHeadConfig` and :class:`GroundingConfig`: the fields the view heads share.
- ``check_*``: a :class:`~clapmpc.errors.ConfigError` naming ``<Config>.<field>`` and what was expected.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import asdict, dataclass, field, fields
from typing import Any, Self

from clapmpc.coarse.text import TextConfig
from clapmpc.errors import ConfigError
from clapmpc.geometry.projection import NUM_CHANNELS
from clapmpc.geometry.projection import VIEWS as VIEW_NAMES

VIEWS = len(VIEW_NAMES)
"""Canonical views per sample (top, front, left)."""
CHANNELS = NUM_CHANNELS
"""Channels of a canonical view pixel: rgb, depth, xyz."""
PATCH = 8
"""Side [px] of one visual token of :class:`~clapmpc.coarse.layers.ViewEncoder` (a 4×4 stem, then a 2×2 merge)."""


class ModelConfig:
    """Mixin of the models' frozen config dataclasses: JSON-safe ``to_dict`` and a checked ``from_dict``.

    Fields named ``text`` hold a :class:`TextConfig`; tuples round-trip through lists.
    """

    def to_dict(self) -> dict[str, Any]:
        """Plain dict of the fields (JSON-safe; ``text`` as a nested dict, tuples as lists)."""
        d = asdict(self)  # type: ignore[call-overload]
        return {k: list(v) if isinstance(v, tuple) else v for k, v in d.items()}

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> Self:
        """Build from :meth:`to_dict` output.

        Raises:
            ConfigError: not a dict, unknown keys, or an invalid value.
        """
        name = cls.__name__
        if not isinstance(d, dict):
            raise ConfigError(f"{name}: expected a dict, got {type(d).__name__}")
        known = {f.name: f for f in fields(cls)}  # type: ignore[arg-type]
        unknown = sorted(set(d) - set(known))
        if unknown:
            raise ConfigError(f"{name}: unknown keys {unknown}; expected some of {sorted(known)}")
        values = dict(d)
        if isinstance(values.get("text"), dict):
            values["text"] = TextConfig.from_dict(values["text"])
        for key, value in values.items():
            if isinstance(value, list):
                values[key] = tuple(value)
        try:
            return cls(**values)
        except TypeError as e:
            raise ConfigError(f"{name}: {e}") from None


def check_positive_int(owner: str, **values: Any) -> None:
    """Raise :class:`ConfigError` unless every value is an int ≥ 1."""
    for name, value in values.items():
        if not isinstance(value, int) or isinstance(value, bool) or value < 1:
            raise ConfigError(f"{owner}.{name}: expected a positive integer, got {value!r}")


def check_nonnegative(owner: str, **values: Any) -> None:
    """Raise :class:`ConfigError` unless every value is a finite real ≥ 0."""
    _check_real(owner, "a finite number ≥ 0", lambda v: v >= 0, values)


def check_positive_real(owner: str, **values: Any) -> None:
    """Raise :class:`ConfigError` unless every value is a finite real > 0."""
    _check_real(owner, "a finite number > 0", lambda v: v > 0, values)


def check_probability(owner: str, *, open_low: bool = False, open_high: bool = False, **values: Any) -> None:
    """Raise :class:`ConfigError` unless every value is a real in [0, 1], open at either end if asked."""
    lo, hi = "(" if open_low else "[", ")" if open_high else "]"

    def inside(v: float) -> bool:
        return (v > 0 if open_low else v >= 0) and (v < 1 if open_high else v <= 1)

    _check_real(owner, f"a probability in {lo}0, 1{hi}", inside, values)


def _check_real(owner: str, expected: str, ok: Callable[[float], bool], values: dict[str, Any]) -> None:
    for name, value in values.items():
        if not isinstance(value, int | float) or isinstance(value, bool) or not math.isfinite(value) or not ok(value):
            raise ConfigError(f"{owner}.{name}: expected {expected}, got {value!r}")


@dataclass(frozen=True)
class ViewHeadConfig(ModelConfig):
    """Fields every view head shares (subclassed by each head's config).

    Attributes:
        image_size: view side S [px], a multiple of 8.
        dim: token width D.
        stem: channels of the stem features at S/4.
        heads: attention heads (divide ``dim``).
        text: the text encoder.
    """

    image_size: int = 96
    dim: int = 64
    stem: int = 16
    heads: int = 4
    text: TextConfig = field(default_factory=TextConfig)

    def __post_init__(self) -> None:
        owner = type(self).__name__
        check_positive_int(owner, image_size=self.image_size, dim=self.dim, heads=self.heads, stem=self.stem)
        if self.image_size % PATCH:
            raise ConfigError(f"{owner}.image_size: {self.image_size} is not a multiple of the patch size {PATCH}")
        if self.dim % self.heads:
            raise ConfigError(f"{owner}.dim: {self.dim} is not divisible by heads={self.heads}")
        for name in ("dim", "stem"):
            if getattr(self, name) % 4:
                raise ConfigError(f"{owner}.{name}: {getattr(self, name)} is not a multiple of 4 (group norm groups)")
        if not isinstance(self.text, TextConfig):
            raise ConfigError(f"{owner}.text: expected a TextConfig, got {type(self.text).__name__}")


@dataclass(frozen=True)
class GroundingConfig(ViewHeadConfig):
    """A view head with the language-grounding trunk (:class:`GroundedViews`).

    Attributes:
        context_layers: self-attention layers over all views' tokens at the pooled resolution.
        context_pool: tokens are average-pooled by this factor for that attention (1: full resolution).
        cross_layers: bidirectional word ↔ token cross-attention blocks.
        colour_prior: add the colour-name prior's hue match as an input channel
            (:mod:`clapmpc.coarse.colour`).
    """

    context_layers: int = 1
    context_pool: int = 2
    cross_layers: int = 1
    colour_prior: bool = True

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> Self:
        """As :meth:`ModelConfig.from_dict`; a config saved before the colour prior existed had none."""
        if isinstance(d, dict) and "colour_prior" not in d:
            d = {**d, "colour_prior": False}
        return super().from_dict(d)

    def __post_init__(self) -> None:
        super().__post_init__()
        owner = type(self).__name__
        check_positive_int(owner, context_pool=self.context_pool, cross_layers=self.cross_layers)
        if not isinstance(self.context_layers, int) or isinstance(self.context_layers, bool) or self.context_layers < 0:
            raise ConfigError(f"{owner}.context_layers: expected an integer ≥ 0, got {self.context_layers!r}")
