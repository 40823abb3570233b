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

from clapmpc.coarse.refiner_layers import TemporalUNet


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
