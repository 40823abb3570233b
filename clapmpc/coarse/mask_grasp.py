"""LGGD-style mask-then-grasp head: the top canonical view + instruction → object mask and grasp maps.

    top view (B, 7, S, S) + instruction ─► GroundedViews (clapmpc.coarse.grounding): ViewEncoder,
        self-attention, FiLM(sentence), BiCrossAttention(words ↔ pixels), ViewDecoder (FiLM'd skip)
        ─► coarse maps (B, 5, S, S): mask logit, quality, cos 2θ, sin 2θ, width (pre-activation)
    features at S/4 + coarse maps (4×4 cells → S/4) ─► conv block, FiLM ─► residual ─► refined maps

Both stages are supervised (deep supervision): weighted BCE-with-logits for the mask and Smooth L1
on the activated grasp maps (quality sigmoid, cos/sin tanh, width sigmoid) where ``grasp_weight``
is positive (the referred object's pixels). Angles use the double-angle encoding, so a grasp and
its yaw + π are the same target.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any, ClassVar

import torch
import torch.nn.functional as F
from torch import nn

from clapmpc.coarse.checks import check_views, require_keys
from clapmpc.coarse.config import GroundingConfig, check_nonnegative, check_positive_real, check_probability
from clapmpc.coarse.contract import Progress, TrainDefaults, TrainingData
from clapmpc.coarse.grounding import GroundedViews
from clapmpc.coarse.layers import ConvBlock, FiLM, SubPixel, argmax_pixels
from clapmpc.coarse.text import TextConfig
from clapmpc.schema import batch as K

if TYPE_CHECKING:
    from clapmpc.coarse.train import TrainSettings

MAPS = 5  # mask, quality, cos 2θ, sin 2θ, width
UPSAMPLE = 4  # S/4 features → S maps


@dataclass(frozen=True)
class MaskGraspConfig(GroundingConfig):
    """Configuration of :class:`MaskGraspModel` (the view and trunk fields: :class:`GroundingConfig`).

    Attributes:
        max_width: gripper width [m] that a normalized width of 1 stands for.
        mask_pos_weight: BCE weight of the object's pixels; None: negatives / positives of the batch
            (clipped to [1, 100]).
        mask_threshold: mask probability above which :meth:`MaskGraspModel.predict` looks for grasps.
        coarse_weight: weight of the coarse stage's loss (the refined stage has weight 1).
        grasp_weight: weight of the grasp-map loss relative to the mask loss.
    """

    max_width: float = 0.08
    mask_pos_weight: float | None = None
    mask_threshold: float = 0.5
    coarse_weight: float = 0.5
    grasp_weight: float = 1.0

    def __post_init__(self) -> None:
        super().__post_init__()
        owner = type(self).__name__
        check_positive_real(owner, max_width=self.max_width)
        check_nonnegative(owner, coarse_weight=self.coarse_weight, grasp_weight=self.grasp_weight)
        if self.mask_pos_weight is not None:
            check_nonnegative(owner, mask_pos_weight=self.mask_pos_weight)
        check_probability(owner, open_low=True, open_high=True, mask_threshold=self.mask_threshold)


@dataclass
class MaskGraspPrediction:
    """What :meth:`MaskGraspModel.predict` returns (refined stage).

    Attributes:
        mask: (B, S, S) probability that a pixel belongs to the referred object.
        grasp: (B, 4, S, S) quality [0, 1], cos 2θ, sin 2θ [-1, 1], normalized width [0, 1].
        pixel: (B, 2) float (row, col) [px] of the best grasp inside the mask.
        yaw: (B,) its yaw θ [rad] in [0, π) (θ and θ + π are the same grasp).
        width: (B,) its gripper width [m].
        quality: (B,) its quality.
        confidence: (B,) its mask probability.
    """

    mask: torch.Tensor
    grasp: torch.Tensor
    pixel: torch.Tensor
    yaw: torch.Tensor
    width: torch.Tensor
    quality: torch.Tensor
    confidence: torch.Tensor


def activate(maps: torch.Tensor) -> torch.Tensor:
    """Pre-activation maps (B, 5, S, S) → mask probability, quality, cos, sin, width (B, 5, S, S)."""
    return torch.cat([torch.sigmoid(maps[:, :2]), torch.tanh(maps[:, 2:4]), torch.sigmoid(maps[:, 4:])], dim=1)


class MaskGraspModel(nn.Module):
    """Language-conditioned object mask and dense planar grasp maps with residual refinement (LGGD)."""

    name: ClassVar[str] = "mask"
    config_class: ClassVar[type[MaskGraspConfig]] = MaskGraspConfig
    input_keys: ClassVar[tuple[str, ...]] = (K.VIEWS, K.VALID, K.TEXT)
    target_keys: ClassVar[tuple[str, ...]] = (K.MASK, K.GRASP, K.GRASP_WEIGHT)
    train_defaults: ClassVar[TrainDefaults] = TrainDefaults(steps=800, lr=1e-3, batch_size=16)

    def __init__(self, config: MaskGraspConfig | None = None):
        super().__init__()
        self.config = config = config or MaskGraspConfig()
        c = config.stem
        self.trunk = GroundedViews(config, 1, MAPS)
        self.refine_in = nn.Conv2d(MAPS, c, UPSAMPLE, UPSAMPLE)  # the coarse maps' 4×4 cells → S/4
        self.refine_block = ConvBlock(c)
        self.refine_film = FiLM(config.dim, c)
        self.refine_out = SubPixel(c, MAPS, UPSAMPLE)
        nn.init.zeros_(self.refine_out.proj.weight)  # starts at zero: refined = coarse
        nn.init.zeros_(self.refine_out.proj.bias)

    @classmethod
    def training_data(
        cls, files: list[Path], out: Path, settings: TrainSettings, progress: Progress | None = None
    ) -> TrainingData:
        """A model of ``settings.image_size`` on the key frames of ``files`` whose referred entity the top view sees."""
        from clapmpc.coarse.dataset import KeyframeTraining, seen_from_top

        frames = KeyframeTraining.build(cls.name, files, out, settings, progress, keep=seen_from_top)
        text = TextConfig(kind=settings.text_encoder)
        return frames.with_model(cls(MaskGraspConfig(image_size=settings.image_size, text=text)))

    def _run(self, views: torch.Tensor, valid: torch.Tensor, texts: list[str]) -> tuple[torch.Tensor, torch.Tensor]:
        """Coarse and refined pre-activation maps, each (B, 5, S, S)."""
        check_views(self.name, views, valid, self.config.image_size)
        out = self.trunk(views[:, :1], valid[:, :1], texts)  # the top view
        coarse = out.maps
        hidden = self.refine_film(self.refine_block(out.features + self.refine_in(activate(coarse))), out.cond)
        return coarse, coarse + self.refine_out(hidden)

    def _stage_loss(
        self,
        maps: torch.Tensor,
        mask: torch.Tensor,
        pos_weight: torch.Tensor,
        grasp: torch.Tensor,
        weight: torch.Tensor,
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """(total, mask BCE, grasp Smooth L1) of one stage's pre-activation maps."""
        bce = F.binary_cross_entropy_with_logits(maps[:, 0], mask, pos_weight=pos_weight)
        act = activate(maps)[:, 1:]
        err = F.smooth_l1_loss(act, grasp, reduction="none", beta=0.1).mean(1)  # (B, S, S)
        grasp_loss = (err * weight).sum() / weight.sum().clamp(min=1e-6)
        return bce + self.config.grasp_weight * grasp_loss, bce, grasp_loss

    def forward(self, batch: dict[str, Any]) -> tuple[torch.Tensor, dict[str, float]]:
        """Training loss (both stages) and metrics of one batch (keys in :mod:`clapmpc.schema.batch`)."""
        require_keys(batch, self.input_keys + self.target_keys, self.name)
        coarse, refined = self._run(batch[K.VIEWS], batch[K.VALID], list(batch[K.TEXT]))
        mask = batch[K.MASK].to(coarse.dtype)
        grasp = batch[K.GRASP].to(coarse.dtype)
        weight = batch[K.GRASP_WEIGHT].to(coarse.dtype)
        if self.config.mask_pos_weight is None:  # balance the object's few pixels against the rest
            pos_weight = ((mask.numel() - mask.sum()) / mask.sum().clamp(min=1.0)).clamp(1.0, 100.0)
        else:
            pos_weight = torch.tensor(self.config.mask_pos_weight, dtype=mask.dtype, device=mask.device)
        c_total, c_bce, c_grasp = self._stage_loss(coarse, mask, pos_weight, grasp, weight)
        r_total, r_bce, r_grasp = self._stage_loss(refined, mask, pos_weight, grasp, weight)
        loss = self.config.coarse_weight * c_total + r_total
        with torch.no_grad():
            pred = refined[:, 0] > 0
            truth = mask > 0.5
            inter = (pred & truth).flatten(1).sum(-1).float()
            union = (pred | truth).flatten(1).sum(-1).float()
            iou = torch.where(union > 0, inter / union.clamp(min=1), torch.ones_like(union)).mean()
        metrics = {
            "loss": float(loss.detach()),
            "coarse_mask_bce": c_bce.item(),
            "coarse_grasp_l1": c_grasp.item(),
            "mask_bce": r_bce.item(),
            "grasp_l1": r_grasp.item(),
            "mask_iou": iou.item(),
        }
        return loss, metrics

    @torch.no_grad()
    def predict(self, views: torch.Tensor, valid: torch.Tensor, texts: list[str]) -> MaskGraspPrediction:
        """Mask, grasp maps and the best grasp inside the mask (call ``eval()`` first).

        Args:
            views: (B, 3, 7, S, S) canonical views (only the top view, index 0, is used).
            valid: (B, 3, S, S) bool.
            texts: B instructions naming the object.
        """
        _, refined = self._run(views, valid, list(texts))
        act = activate(refined)
        prob, quality = act[:, 0], act[:, 1]
        inside = prob >= self.config.mask_threshold
        # Best quality inside the mask; where nothing passes the threshold, quality × mask probability.
        score = torch.where(inside.flatten(1).any(-1)[:, None, None], quality * inside, quality * prob)
        pixel = argmax_pixels(score)
        r, c = pixel[:, 0].long(), pixel[:, 1].long()
        at = act[torch.arange(act.shape[0]), :, r, c]  # (B, 5)
        yaw = torch.remainder(0.5 * torch.atan2(at[:, 3], at[:, 2]), math.pi)
        return MaskGraspPrediction(
            mask=prob,
            grasp=act[:, 1:],
            pixel=pixel,
            yaw=yaw,
            width=at[:, 4] * self.config.max_width,
            quality=at[:, 1],
            confidence=at[:, 0],
        )
