"""Networks of the learned refiners: the shared encoder of their inputs and the diffusion model's 1-D U-Net.

- :class:`RefinerNetConfig`: the encoder's fields, shared by both refiners' configs.
- :class:`LocalEncoder`: local map (a small CNN over the map with two coordinate channels, so a
  cell's place is kept) + intent vector (an MLP) + step sentence (the project's text encoder) →
  one condition vector.
- :class:`TemporalUNet`: a 1-D temporal U-Net over a chunk of H states (two levels, residual
  convolution blocks, FiLM from the condition and the diffusion step), Chi et al.'s design, small;
  a sampler computes every step's FiLM at once (:meth:`TemporalUNet.modulations`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import torch
import torch.nn.functional as F
from torch import nn

from clapmpc.coarse.config import ModelConfig, check_positive_int
from clapmpc.coarse.refiner_inputs import INTENT_DIM, MAP_CHANNELS, MAP_SIZE
from clapmpc.coarse.text import TextConfig, build_text_encoder
from clapmpc.errors import ConfigError, DatasetError
from clapmpc.schema import batch as K


def _small_text() -> TextConfig:
    return TextConfig(dim=32, layers=1, heads=2, buckets=1024, max_tokens=16)


@dataclass(frozen=True)
class RefinerNetConfig(ModelConfig):
    """Fields of the refiners' input encoder.

    Attributes:
        map_size, map_channels, intent_dim: the inputs' sizes (:mod:`clapmpc.coarse.refiner_inputs`).
        conv: channels of the map CNN's layers (each after the first halves the side).
        hidden: width of the condition vector.
        text: the step-text encoder.
    """

    map_size: int = MAP_SIZE
    map_channels: int = MAP_CHANNELS
    intent_dim: int = INTENT_DIM
    conv: tuple[int, ...] = (16, 32, 64, 64)
    hidden: int = 128
    text: TextConfig = field(default_factory=_small_text)

    def __post_init__(self) -> None:
        owner = type(self).__name__
        check_positive_int(owner, map_size=self.map_size, map_channels=self.map_channels, hidden=self.hidden)
        check_positive_int(owner, intent_dim=self.intent_dim)
        if not self.conv or any(not isinstance(c, int) or c < 1 or c % 4 for c in self.conv):
            raise ConfigError(f"{owner}.conv: expected positive multiples of 4 (group norm), got {self.conv!r}")
        if self.map_size % 2 ** (len(self.conv) - 1):
            raise ConfigError(f"{owner}.map_size: {self.map_size} is not divisible by 2^{len(self.conv) - 1}")
        if not isinstance(self.text, TextConfig):
            raise ConfigError(f"{owner}.text: expected a TextConfig, got {type(self.text).__name__}")


def check_inputs(model: str, config: RefinerNetConfig, batch: dict[str, Any]) -> None:
    """Raise :class:`DatasetError` unless the batch has a local map, intent vectors and texts of the config's sizes."""
    missing = [k for k in (K.LOCAL_MAP, K.INTENT, K.TEXT) if k not in batch]
    if missing:
        raise DatasetError(f"batch for model {model!r} lacks keys {missing}; it has {sorted(batch)}")
    m, v = batch[K.LOCAL_MAP], batch[K.INTENT]
    b = m.shape[0] if m.dim() else 0
    s, c = config.map_size, config.map_channels
    if m.shape != (b, c, s, s) or v.shape != (b, config.intent_dim) or len(batch[K.TEXT]) != b:
        raise DatasetError(
            f"{model}: expected local_map (B, {c}, {s}, {s}), intent (B, {config.intent_dim}) and B texts, "
            f"got {tuple(m.shape)}, {tuple(v.shape)} and {len(batch[K.TEXT])}"
        )


class LocalEncoder(nn.Module):
    """Local map, intent vector and step sentence → a condition vector (B, hidden)."""

    coords: torch.Tensor

    def __init__(self, config: RefinerNetConfig):
        super().__init__()
        s = config.map_size
        layers: list[nn.Module] = []
        cin = config.map_channels + 2
        for k, c in enumerate(config.conv):
            layers += [nn.Conv2d(cin, c, 3, 1 if k == 0 else 2, 1), nn.GroupNorm(4, c), nn.GELU()]
            cin = c
        self.conv = nn.Sequential(*layers)
        side = s // 2 ** (len(config.conv) - 1)
        self.map_proj = nn.Linear(cin * side * side, config.hidden)
        self.text = build_text_encoder(config.text)
        self.text_proj = nn.Linear(config.text.dim, config.hidden)
        h = config.hidden
        self.intent = nn.Sequential(nn.Linear(config.intent_dim, h), nn.GELU(), nn.Linear(h, h))
        self.fuse = nn.Sequential(nn.GELU(), nn.Linear(3 * h, h), nn.GELU())
        axis = torch.linspace(-1.0, 1.0, s)
        coords = torch.stack(torch.meshgrid(axis, axis, indexing="ij"))[None]
        self.register_buffer("coords", coords, persistent=False)

    def sentence(self, texts: list[str]) -> torch.Tensor:
        """(B, text dim) the step sentences' embeddings (computed once per text at run time)."""
        return self.text(list(texts)).sentence

    def forward(self, local_map: torch.Tensor, intent: torch.Tensor, sentence: torch.Tensor) -> torch.Tensor:
        x = torch.cat([local_map, self.coords.expand(local_map.shape[0], -1, -1, -1)], dim=1)
        m = self.map_proj(self.conv(x).flatten(1))
        return self.fuse(torch.cat([m, self.intent(intent), self.text_proj(sentence)], dim=-1))


def timestep_embedding(t: torch.Tensor, dim: int) -> torch.Tensor:
    """(B, dim) sinusoidal embedding of diffusion steps t (B,)."""
    half = dim // 2
    freqs = torch.exp(-math.log(10_000.0) * torch.arange(half, dtype=torch.float32, device=t.device) / half)
    angles = t.float()[:, None] * freqs[None]
    return torch.cat([angles.sin(), angles.cos()], dim=-1)


class ResBlock1d(nn.Module):
    """conv(3) → GroupNorm → Mish, FiLM (``x · scale + shift``), conv(3) → GroupNorm → Mish, plus a residual path.

    ``film`` maps the condition to the block's (scale − 1, shift); it starts at zero (identity).
    """

    def __init__(self, cin: int, cout: int, cond: int):
        super().__init__()
        self.channels = cout
        self.a = nn.Sequential(nn.Conv1d(cin, cout, 3, padding=1), nn.GroupNorm(8, cout), nn.Mish())
        self.b = nn.Sequential(nn.Conv1d(cout, cout, 3, padding=1), nn.GroupNorm(8, cout), nn.Mish())
        self.film = nn.Linear(cond, 2 * cout)
        nn.init.zeros_(self.film.weight)
        nn.init.zeros_(self.film.bias)
        self.skip = nn.Conv1d(cin, cout, 1) if cin != cout else nn.Identity()

    def modulation(self, film: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """(…, 2C) FiLM output → scale and shift (…, C, 1)."""
        gamma, beta = film.unsqueeze(-1).chunk(2, dim=-2)
        return 1.0 + gamma, beta

    def forward(self, x: torch.Tensor, scale: torch.Tensor, shift: torch.Tensor) -> torch.Tensor:
        return self.b(torch.addcmul(shift, self.a(x), scale)) + self.skip(x)


class TemporalUNet(nn.Module):
    """ε-prediction network over a chunk (B, A, H): two levels (H, H/2) with skip connections, every
    block FiLM-modulated by the condition and the diffusion step.

    Args:
        actions: state dims A per step.
        channels: widths of the two levels.
        cond: width of the condition vector (besides the diffusion step's embedding).
        time_dim: width of the diffusion step's sinusoidal embedding.
    """

    def __init__(self, actions: int, channels: tuple[int, int], cond: int, time_dim: int):
        super().__init__()
        c1, c2 = channels
        self.cond_dim, self.time_dim = cond, time_dim
        self.time = nn.Sequential(nn.Linear(time_dim, cond), nn.Mish(), nn.Linear(cond, cond))
        d = 2 * cond
        self.inp = nn.Conv1d(actions, c1, 3, padding=1)
        self.down1 = ResBlock1d(c1, c1, d)
        self.pool = nn.Conv1d(c1, c1, 3, stride=2, padding=1)
        self.down2 = ResBlock1d(c1, c2, d)
        self.up2 = ResBlock1d(c2, c1, d)
        self.unpool = nn.ConvTranspose1d(c1, c1, 4, stride=2, padding=1)
        self.up1 = ResBlock1d(2 * c1, c1, d)
        self.out = nn.Conv1d(c1, actions, 1)
        self.blocks = (self.down1, self.down2, self.up2, self.up1)

    def modulations(self, cond: torch.Tensor, t: torch.Tensor) -> list[tuple[torch.Tensor, torch.Tensor]]:
        """Each block's FiLM (scale, shift), (T, B, C, 1), for the steps ``t`` (T,) under ``cond`` (B, cond).

        The condition's part is computed once for all steps: a sampler calls this once per chunk.
        """
        time = self.time(timestep_embedding(t, self.time_dim))  # (T, cond)
        out = []
        for block in self.blocks:
            w, b = block.film.weight, block.film.bias
            film = F.linear(cond, w[:, : self.cond_dim], b)[None] + F.linear(time, w[:, self.cond_dim :])[:, None]
            out.append(block.modulation(film))
        return out

    def denoise(self, x: torch.Tensor, films: list[tuple[torch.Tensor, torch.Tensor]]) -> torch.Tensor:
        """The noise in ``x`` (B, A, H) under the blocks' FiLM (scale, shift), each (B, C, 1)."""
        (s1, b1), (s2, b2), (s3, b3), (s4, b4) = films
        h1 = self.down1(self.inp(x), s1, b1)
        h2 = self.down2(self.pool(h1), s2, b2)
        u = self.unpool(self.up2(h2, s3, b3))
        return self.out(self.up1(torch.cat([u, h1], dim=1), s4, b4))

    def forward(self, x: torch.Tensor, t: torch.Tensor, cond: torch.Tensor) -> torch.Tensor:
        """The noise in ``x`` (B, A, H) at steps ``t`` (B,) under condition ``cond`` (B, cond)."""
        time = self.time(timestep_embedding(t, self.time_dim))
        c = torch.cat([cond, time], dim=-1)
        films = [block.modulation(block.film(c)) for block in self.blocks]
        return self.denoise(x, films)
