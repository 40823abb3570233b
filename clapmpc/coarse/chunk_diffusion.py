"""What the models that denoise chunks of TCP states share: schedulers, normalization, DDIM sampling.

A chunk is (B, H, 5): dx, dy, dz [m], dyaw [rad] from the TCP now and the gripper width [m]. It is
normalized per dimension (``scale``, ``offset``: the width to [−1, 1]) and clipped to ±``clip``.
Training uses diffusers' ``DDPMScheduler`` (squared-cosine betas, ε-prediction), sampling its
``DDIMScheduler`` with deterministic steps on a :class:`~clapmpc.coarse.refiner_layers.TemporalUNet`.
Used by the diffusion refiner (:mod:`clapmpc.coarse.refiner_diffusion`) and the flat policy
(:mod:`clapmpc.coarse.flat_policy`).
"""

from __future__ import annotations

from typing import Any

import torch
from diffusers import DDIMScheduler, DDPMScheduler
from torch.nn import functional as F

from clapmpc.coarse.refiner_layers import TemporalUNet

ACTIONS = 5  # a chunk's dimensions: dx, dy, dz, dyaw, width


def chunk_schedulers(train_timesteps: int, clip: float, inference_steps: int) -> tuple[Any, Any]:
    """The DDPM scheduler of training and the DDIM one of sampling (``inference_steps`` set)."""
    common = {"num_train_timesteps": train_timesteps, "beta_schedule": "squaredcos_cap_v2",
              "clip_sample": True, "clip_sample_range": clip, "prediction_type": "epsilon"}  # fmt: skip
    ddim: Any = DDIMScheduler(**common, set_alpha_to_one=True)
    ddim.set_timesteps(inference_steps)
    return DDPMScheduler(**common), ddim


def chunk_scale(position_scale: float, yaw_scale: float, width_scale: float) -> tuple[torch.Tensor, torch.Tensor]:
    """(5,) scale and offset of the normalization: position [m], yaw [rad], width [m] to about [−1, 1]."""
    scale = torch.tensor((position_scale,) * 3 + (yaw_scale, width_scale / 2))
    return scale, torch.tensor([0.0, 0.0, 0.0, 0.0, width_scale / 2])


@torch.no_grad()
def sample_chunk(
    unet: TemporalUNet, ddim: Any, cond: torch.Tensor, actions: int, horizon: int, generator: torch.Generator | None
) -> torch.Tensor:
    """(B, H, actions) normalized chunks sampled with DDIM from Gaussian noise under ``cond`` (B, C)."""
    x = torch.randn((cond.shape[0], actions, horizon), generator=generator)
    steps = ddim.timesteps
    films = unet.modulations(cond, steps)
    for i, t in enumerate(steps):
        eps = unet.denoise(x, [(scale[i], shift[i]) for scale, shift in films])
        x = ddim.step(eps, t, x, eta=0.0).prev_sample
    return torch.nan_to_num(x).transpose(1, 2)


class ChunkDenoiser:
    """Normalization, DDIM sampling and the denoising loss of a module that denoises chunks.

    The module holds ``config`` (``clip``, ``horizon``, ``train_timesteps``), the ``scale`` and
    ``offset`` buffers, ``unet``, ``ddpm`` and ``ddim``.
    """

    config: Any
    scale: torch.Tensor
    offset: torch.Tensor
    unet: TemporalUNet
    ddpm: Any
    ddim: Any
    training: bool

    def normalize(self, chunk: torch.Tensor) -> torch.Tensor:
        """(B, H, 5) physical chunk → normalized, clipped to ±clip."""
        return ((chunk - self.offset) / self.scale).clamp(-self.config.clip, self.config.clip)

    def denormalize(self, x: torch.Tensor) -> torch.Tensor:
        """(B, H, 5) normalized chunk → physical (dx, dy, dz [m], dyaw [rad], width [m])."""
        return x.clamp(-self.config.clip, self.config.clip) * self.scale + self.offset

    @torch.no_grad()
    def sample(self, cond: torch.Tensor, generator: torch.Generator | None = None) -> torch.Tensor:
        """(B, H, 5) physical chunks sampled with DDIM from Gaussian noise under ``cond`` (B, hidden)."""
        return self.denormalize(sample_chunk(self.unet, self.ddim, cond, ACTIONS, self.config.horizon, generator))

    def denoising_loss(self, chunk: torch.Tensor, cond: torch.Tensor) -> tuple[torch.Tensor, dict[str, float]]:
        """ε-MSE at random DDPM steps; out of training also sampled chunks scored against ``chunk`` [cm]."""
        x0 = self.normalize(chunk.float()).transpose(1, 2)
        noise = torch.randn_like(x0)
        t = torch.randint(0, self.config.train_timesteps, (x0.shape[0],))
        loss = F.mse_loss(self.unet(self.ddpm.add_noise(x0, noise, t), t, cond), noise)
        metrics = {"noise_mse": loss.item()}
        if not self.training:
            with torch.no_grad():
                sampled = self.sample(cond, torch.Generator().manual_seed(0))
            err = (sampled[..., :3] - chunk[..., :3].float()).norm(dim=-1)
            metrics |= {"chunk_err_cm": 100.0 * err.mean().item(), "final_err_cm": 100.0 * err[:, -1].mean().item()}
        return loss, metrics
