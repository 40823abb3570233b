"""The diffusion refiner's network (Libra-VLA's System 1): a conditional denoiser of short TCP chunks.

    local map, intent vector, step sentence ─► LocalEncoder ─► condition
    noisy chunk (H × [dx, dy, dz, dyaw, width]) + step ─► TemporalUNet (FiLM by condition and step) ─► noise

A chunk is H future TCP states ``spacing`` seconds apart: the position [m] and yaw [rad] relative
to the TCP now (world frame) and the gripper width [m], normalized by ``position_scale``,
``yaw_scale`` and ``width_scale`` (the width to [−1, 1]) and clipped to ±``clip``. Training uses
diffusers' ``DDPMScheduler`` (``train_timesteps``, squared-cosine betas, ε-prediction); sampling its
``DDIMScheduler`` with ``inference_steps`` deterministic steps, the predicted clean chunk clipped at
every step, so the output is bounded and finite.

With ``curriculum`` (Libra's dynamic curriculum) the conditioning target is the demonstrated key
pose for the first ``curriculum_start`` of training, then a predicted one (the coarse stage's or a
bootstrapped one, :mod:`clapmpc.coarse.refiner_data`) with a probability rising linearly to
``curriculum_max`` at ``curriculum_full`` of ``curriculum_steps``; the steps seen are a buffer of
the model, so a resumed run follows the same schedule.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any, ClassVar

import torch
from torch import nn

from clapmpc.coarse.chunk_diffusion import ACTIONS, ChunkDenoiser, chunk_scale, chunk_schedulers
from clapmpc.coarse.config import check_positive_int, check_positive_real, check_probability
from clapmpc.coarse.contract import Progress, TrainDefaults, TrainingData
from clapmpc.coarse.refiner_layers import LocalEncoder, RefinerNetConfig, TemporalUNet, check_inputs
from clapmpc.errors import ConfigError, DatasetError
from clapmpc.schema import batch as K

if TYPE_CHECKING:
    from clapmpc.coarse.train import TrainSettings


@dataclass(frozen=True)
class DiffusionConfig(RefinerNetConfig):
    """Configuration of :class:`DiffusionRefinerNet` (the encoder's fields: :class:`RefinerNetConfig`).

    Attributes:
        horizon: states per chunk H (even).
        spacing: seconds between states [s].
        unet: channels of the U-Net's two levels.
        time_dim: width of the diffusion step's embedding.
        train_timesteps: DDPM steps of training.
        inference_steps: DDIM steps of sampling (≤ 10 keeps a chunk well under 50 ms on one core).
        position_scale, yaw_scale, width_scale: the chunk's normalization [m], [rad], [m].
        clip: normalized chunks are clipped to ±clip.
        curriculum, curriculum_max, curriculum_start, curriculum_full, curriculum_steps: see the module.
    """

    horizon: int = 8
    spacing: float = 0.1
    unet: tuple[int, int] = (64, 128)
    time_dim: int = 64
    train_timesteps: int = 100
    inference_steps: int = 10
    position_scale: float = 0.25
    yaw_scale: float = 0.8
    width_scale: float = 0.08
    clip: float = 1.5
    curriculum: bool = False
    curriculum_max: float = 0.5
    curriculum_start: float = 0.2
    curriculum_full: float = 0.8
    curriculum_steps: int = 1

    def __post_init__(self) -> None:
        super().__post_init__()
        owner = type(self).__name__
        check_positive_int(owner, horizon=self.horizon, time_dim=self.time_dim, train_timesteps=self.train_timesteps,
                           inference_steps=self.inference_steps, curriculum_steps=self.curriculum_steps)  # fmt: skip
        check_positive_real(owner, spacing=self.spacing, position_scale=self.position_scale, yaw_scale=self.yaw_scale,
                            width_scale=self.width_scale, clip=self.clip)  # fmt: skip
        check_probability(owner, curriculum_max=self.curriculum_max, curriculum_start=self.curriculum_start,
                          curriculum_full=self.curriculum_full)  # fmt: skip
        if self.horizon % 2:
            raise ConfigError(f"{owner}.horizon: {self.horizon} is odd (the U-Net halves it)")
        if self.inference_steps > self.train_timesteps:
            raise ConfigError(f"{owner}.inference_steps: {self.inference_steps} > train_timesteps")
        if len(self.unet) != 2 or any(not isinstance(c, int) or c < 8 or c % 8 for c in self.unet):
            raise ConfigError(f"{owner}.unet: expected two multiples of 8, got {self.unet!r}")


def _schedulers(cfg: DiffusionConfig) -> tuple[Any, Any]:
    return chunk_schedulers(cfg.train_timesteps, cfg.clip, cfg.inference_steps)


class DiffusionRefinerNet(ChunkDenoiser, nn.Module):
    """A chunk of H TCP states, denoised from noise under the local map, intent and step text."""

    name: ClassVar[str] = "diffusion"
    config_class: ClassVar[type[DiffusionConfig]] = DiffusionConfig
    train_defaults: ClassVar[TrainDefaults] = TrainDefaults(steps=3000, lr=1e-3, batch_size=64)
    steps_seen: torch.Tensor
    scale: torch.Tensor
    offset: torch.Tensor
    ddpm: Any
    ddim: Any

    def __init__(self, config: DiffusionConfig | None = None):
        super().__init__()
        self.config = config = config or DiffusionConfig()
        self.encoder = LocalEncoder(config)
        self.unet = TemporalUNet(ACTIONS, config.unet, config.hidden, config.time_dim)
        self.ddpm, self.ddim = _schedulers(config)
        self.register_buffer("steps_seen", torch.zeros((), dtype=torch.int64))
        scale, offset = chunk_scale(config.position_scale, config.yaw_scale, config.width_scale)
        self.register_buffer("scale", scale, persistent=False)
        self.register_buffer("offset", offset, persistent=False)

    @classmethod
    def training_data(
        cls, files: list[Path], out: Path, settings: TrainSettings, progress: Progress | None = None
    ) -> TrainingData:
        """Rows conditioned on demonstrated targets, with predicted ones mixed in by the curriculum."""
        from clapmpc.coarse.refiner_data import GT, refiner_rows

        cfg = DiffusionConfig()
        samples, options = refiner_rows(cls.name, files, out, settings.seed, settings.val_fraction, progress,
                                        cfg.horizon, cfg.spacing)  # fmt: skip
        model = cls(DiffusionConfig(curriculum=options.curriculum, curriculum_max=options.curriculum_max,
                                    curriculum_steps=max(1, settings.steps or cls.train_defaults.steps)))  # fmt: skip
        train, val = samples.rows(GT, False), samples.rows(GT, True)
        if not train:
            raise DatasetError(f"{', '.join(map(str, files))}: no rows to train the diffusion refiner on")

        def batch(rows: Sequence[int]) -> dict[str, Any]:
            if model.training:
                return samples.batch(samples.predicted(rows, model.predicted_fraction()))
            return samples.batch(samples.predicted(rows, 1.0, random=False))  # validated on test-time targets

        extra = {"options": options.to_dict(), "rows": len(samples), "demos": len(samples.demos)}
        return TrainingData(model, train, val, batch, extra)

    def predicted_fraction(self) -> float:
        """The probability that a training row is conditioned on a predicted target now (see the module)."""
        cfg = self.config
        if not cfg.curriculum:
            return 0.0
        done = int(self.steps_seen) / cfg.curriculum_steps
        ramp = (done - cfg.curriculum_start) / max(1e-9, cfg.curriculum_full - cfg.curriculum_start)
        return cfg.curriculum_max * min(1.0, max(0.0, ramp))

    def condition(self, local_map: torch.Tensor, intent: torch.Tensor, sentence: torch.Tensor) -> torch.Tensor:
        """(B, hidden) the condition of the denoiser."""
        return self.encoder(local_map.float(), intent.float(), sentence)

    def forward(self, batch: dict[str, Any]) -> tuple[torch.Tensor, dict[str, float]]:
        """Training loss (ε-MSE at random DDPM steps) and metrics; validation also samples and scores chunks."""
        check_inputs(self.name, self.config, batch)
        chunk = batch.get(K.CHUNK)
        h = self.config.horizon
        if chunk is None or chunk.shape[1:] != (h, ACTIONS):
            got = None if chunk is None else tuple(chunk.shape)
            raise DatasetError(f"{self.name}: expected {K.CHUNK!r} of shape (B, {h}, {ACTIONS}), got {got}")
        cond = self.condition(batch[K.LOCAL_MAP], batch[K.INTENT], self.encoder.sentence(batch[K.TEXT]))
        loss, metrics = self.denoising_loss(chunk, cond)
        if self.training:
            self.steps_seen += 1
            metrics["predicted_fraction"] = self.predicted_fraction()
        return loss, metrics

    @torch.no_grad()
    def predict(
        self, local_map: torch.Tensor, intent: torch.Tensor, texts: list[str], generator: torch.Generator | None = None
    ) -> torch.Tensor:
        """(B, H, 5) sampled chunks for a batch (call ``eval()`` first)."""
        return self.sample(self.condition(local_map, intent, self.encoder.sentence(list(texts))), generator)
