"""The flat baseline: canonical views + instruction + proprioception → a chunk of TCP states, no intent.

    views (B, 3, 7, S, S) ─► ViewEncoder ─► pooled tokens ─┐
    instruction ─► text encoder (sentence) ────────────────┼─► condition (B, hidden)
    TCP proprio (B, P) ─► MLP ─────────────────────────────┘
    noisy chunk (H × [dx, dy, dz, dyaw, width]) + step ─► TemporalUNet (FiLM by condition and step) ─► noise

It is the diffusion refiner's denoiser (:class:`~clapmpc.coarse.refiner_layers.TemporalUNet`, the
same normalization and schedulers) conditioned on what the whole coarse stage reads instead of an
intent: the policy of the papers' "flat" baselines, one network from pixels and words to motion.
A chunk is H future TCP states ``spacing`` seconds apart relative to the TCP now; the planner
(:mod:`clapmpc.policy.flat`) turns it into H short reaches that the QP fine stage tracks.

It is registered in :data:`FLAT_MODELS` (checkpoints: ``flat.json`` + ``flat.safetensors``) and
trains through the project's one loop (:func:`clapmpc.coarse.train.train_model`).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any, ClassVar

import torch
import torch.nn.functional as F
from torch import nn

from clapmpc.coarse.checks import check_views, require_keys
from clapmpc.coarse.chunk_diffusion import ACTIONS, ChunkDenoiser, chunk_scale, chunk_schedulers
from clapmpc.coarse.config import VIEWS, ViewHeadConfig, check_positive_int, check_positive_real
from clapmpc.coarse.contract import Progress, TrainDefaults, TrainingData
from clapmpc.coarse.grounding import TextInputs
from clapmpc.coarse.layers import ViewEncoder
from clapmpc.coarse.proprio import PROPRIO_DIM
from clapmpc.coarse.refiner_layers import TemporalUNet
from clapmpc.coarse.text import TextConfig
from clapmpc.errors import ConfigError, DatasetError
from clapmpc.schema import batch as K

if TYPE_CHECKING:
    from clapmpc.coarse.train import TrainSettings

FLAT_MODELS = {"flat": "clapmpc.coarse.flat_policy:FlatPolicyNet"}
"""The registry :func:`clapmpc.coarse.checkpoint.load_model` reads flat checkpoints with."""


@dataclass(frozen=True)
class FlatConfig(ViewHeadConfig):
    """Configuration of :class:`FlatPolicyNet` (the view fields: :class:`ViewHeadConfig`).

    Attributes:
        horizon: states per chunk H (even: the U-Net halves it).
        spacing: seconds between states [s].
        pooled_side: each view's tokens are average-pooled to pooled_side².
        proprio_dim: P, size of the proprio vector (:func:`~clapmpc.coarse.proprio.tcp_proprio`).
        hidden: width of the condition vector.
        unet: channels of the U-Net's two levels (multiples of 8).
        time_dim: width of the diffusion step's embedding.
        train_timesteps, inference_steps: DDPM steps of training, DDIM steps of sampling.
        position_scale, yaw_scale, width_scale: the chunk's normalization [m], [rad], [m].
        clip: normalized chunks are clipped to ±clip.
    """

    horizon: int = 8
    spacing: float = 0.2
    pooled_side: int = 2
    proprio_dim: int = PROPRIO_DIM
    hidden: int = 128
    unet: tuple[int, int] = (32, 64)
    time_dim: int = 32
    train_timesteps: int = 100
    inference_steps: int = 10
    position_scale: float = 0.3
    yaw_scale: float = 0.8
    width_scale: float = 0.08
    clip: float = 1.5

    def __post_init__(self) -> None:
        super().__post_init__()
        owner = type(self).__name__
        check_positive_int(owner, horizon=self.horizon, pooled_side=self.pooled_side, proprio_dim=self.proprio_dim,
                           hidden=self.hidden, time_dim=self.time_dim, train_timesteps=self.train_timesteps,
                           inference_steps=self.inference_steps)  # fmt: skip
        check_positive_real(owner, spacing=self.spacing, position_scale=self.position_scale, yaw_scale=self.yaw_scale,
                            width_scale=self.width_scale, clip=self.clip)  # fmt: skip
        if self.horizon % 2:
            raise ConfigError(f"{owner}.horizon: {self.horizon} is odd (the U-Net halves it)")
        if self.inference_steps > self.train_timesteps:
            raise ConfigError(f"{owner}.inference_steps: {self.inference_steps} > train_timesteps")
        if len(self.unet) != 2 or any(not isinstance(c, int) or c < 8 or c % 8 for c in self.unet):
            raise ConfigError(f"{owner}.unet: expected two multiples of 8, got {self.unet!r}")
        if self.pooled_side > self.image_size // 8:
            raise ConfigError(f"{owner}.pooled_side: {self.pooled_side} exceeds the token grid {self.image_size // 8}")


class FlatPolicyNet(ChunkDenoiser, nn.Module):
    """A chunk of H TCP states denoised under the canonical views, the instruction and the proprioception."""

    name: ClassVar[str] = "flat"
    config_class: ClassVar[type[FlatConfig]] = FlatConfig
    train_defaults: ClassVar[TrainDefaults] = TrainDefaults(steps=2000, lr=1e-3, batch_size=32)
    scale: torch.Tensor
    offset: torch.Tensor
    ddpm: Any
    ddim: Any

    def __init__(self, config: FlatConfig | None = None):
        super().__init__()
        self.config = cfg = config or FlatConfig()
        d = cfg.dim
        self.text = TextInputs(cfg.text, d)
        self.encoder = ViewEncoder(d, cfg.stem)
        self.view_embed = nn.Parameter(torch.randn(VIEWS, d, 1, 1) * 0.02)
        self.visual = nn.Linear(VIEWS * cfg.pooled_side**2 * d, cfg.hidden)
        self.sentence = nn.Linear(d, cfg.hidden)
        self.proprio = nn.Sequential(
            nn.Linear(cfg.proprio_dim, cfg.hidden), nn.GELU(), nn.Linear(cfg.hidden, cfg.hidden)
        )
        self.fuse = nn.Sequential(nn.GELU(), nn.Linear(3 * cfg.hidden, cfg.hidden), nn.GELU())
        self.unet = TemporalUNet(ACTIONS, cfg.unet, cfg.hidden, cfg.time_dim)
        self.ddpm, self.ddim = chunk_schedulers(cfg.train_timesteps, cfg.clip, cfg.inference_steps)
        scale, offset = chunk_scale(cfg.position_scale, cfg.yaw_scale, cfg.width_scale)
        self.register_buffer("scale", scale, persistent=False)
        self.register_buffer("offset", offset, persistent=False)

    @classmethod
    def training_data(
        cls, files: list[Path], out: Path, settings: TrainSettings, progress: Progress | None = None
    ) -> TrainingData:
        """Rows of every dense sample of the demonstrations (:mod:`clapmpc.coarse.flat_data`), split by demo."""
        from clapmpc.coarse.flat_data import flat_rows

        config = FlatConfig(image_size=settings.image_size, text=TextConfig(kind=settings.text_encoder))
        rows = flat_rows(files, config.image_size, config.horizon, config.spacing, progress=progress)
        train, val = rows.split(settings.val_fraction, settings.seed)
        if not train:
            raise DatasetError(f"{', '.join(map(str, files))}: no rows to train the flat policy on")
        return TrainingData(cls(config), train, val, rows.batch, {"rows": len(rows), "demos": int(rows.demo.max()) + 1})

    def condition(
        self, views: torch.Tensor, valid: torch.Tensor, texts: list[str], proprio: torch.Tensor
    ) -> torch.Tensor:
        """(B, hidden) the denoiser's condition from the views, the instructions and the proprioception."""
        cfg = self.config
        check_views(self.name, views, valid, cfg.image_size)
        b, v, c, s, _ = views.shape
        if proprio.shape != (b, cfg.proprio_dim):
            raise ConfigError(f"{self.name}: expected proprio ({b}, {cfg.proprio_dim}), got {tuple(proprio.shape)}")
        feats = self.encoder(views.reshape(b * v, c, s, s), valid.reshape(b * v, s, s))
        pooled = F.adaptive_avg_pool2d(feats.tokens, cfg.pooled_side).reshape(b, v, -1, cfg.pooled_side,
                                                                              cfg.pooled_side)  # fmt: skip
        visual = self.visual((pooled + self.view_embed).flatten(1))
        _, _, sentence = self.text(list(texts))
        state = self.proprio(proprio.float())
        return self.fuse(torch.cat([visual, self.sentence(sentence), state], dim=-1))

    def forward(self, batch: dict[str, Any]) -> tuple[torch.Tensor, dict[str, float]]:
        """Training loss (ε-MSE at random DDPM steps); validation also samples chunks and scores them [cm]."""
        require_keys(batch, (K.VIEWS, K.VALID, K.TEXT, K.PROPRIO, K.CHUNK), self.name)
        chunk = batch[K.CHUNK].float()
        h = self.config.horizon
        if chunk.shape[1:] != (h, ACTIONS):
            raise DatasetError(
                f"{self.name}: expected {K.CHUNK!r} of shape (B, {h}, {ACTIONS}), got {tuple(chunk.shape)}"
            )
        cond = self.condition(batch[K.VIEWS], batch[K.VALID], list(batch[K.TEXT]), batch[K.PROPRIO])
        return self.denoising_loss(chunk, cond)

    @torch.no_grad()
    def predict(
        self,
        views: torch.Tensor,
        valid: torch.Tensor,
        texts: list[str],
        proprio: torch.Tensor,
        generator: torch.Generator | None = None,
    ) -> torch.Tensor:
        """(B, H, 5) sampled chunks (call ``eval()`` first)."""
        return self.sample(self.condition(views, valid, list(texts), proprio), generator)
