"""CLAP-style language-aligned keypoint head: three canonical views + step text → per-view heatmaps.

    views (B, 3, 7, S, S) + step text ─► GroundedViews (clapmpc.coarse.grounding): shared ViewEncoder,
        multi-view self-attention (pooled ×2) ─► visual tokens ─► (InfoNCE with the sentence)
        ─► FiLM(sentence) ─► BiCrossAttention(words ↔ tokens) ─► ViewDecoder ─► heatmap logits (B, 3, S, S)
    features at the keypoint (3 views) + sentence ─► MLP ─► yaw bin, width, gripper closed

The loss is KL(target heatmap ‖ softmax over each view's pixels) + an InfoNCE alignment between the
step sentence and the pre-language visual features at the target keypoint, across the batch, + the
auxiliary grasp heads. Lifting heatmaps to 3D and zooming belongs to the caller (the model knows
no geometry); :class:`KeypointPrediction` carries the heatmaps and their argmax pixels for that.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any, ClassVar

import torch
import torch.nn.functional as F
from torch import nn

from clapmpc.coarse.checks import check_classes, check_views, require_keys
from clapmpc.coarse.config import VIEWS, GroundingConfig, check_nonnegative, check_positive_int, check_positive_real
from clapmpc.coarse.contract import Progress, TrainDefaults, TrainingData
from clapmpc.coarse.grounding import Grounded, GroundedViews
from clapmpc.coarse.layers import argmax_pixels, sample_at
from clapmpc.coarse.losses import heatmap_kl, info_nce, masked_cross_entropy, masked_mean, normalized_entropy
from clapmpc.coarse.text import TextConfig
from clapmpc.errors import DatasetError
from clapmpc.schema import batch as K

if TYPE_CHECKING:
    from clapmpc.coarse.train import TrainSettings


@dataclass(frozen=True)
class KeypointConfig(GroundingConfig):
    """Configuration of :class:`KeypointModel` (the view and trunk fields: :class:`GroundingConfig`).

    Attributes:
        yaw_bins: grasp-yaw classes over [0, π).
        max_width: gripper width [m] that the width head's sigmoid spans.
        embed_dim: size of the InfoNCE embedding space.
        temperature: InfoNCE temperature.
        heatmap_weight, align_weight, yaw_weight, width_weight, gripper_weight: loss weights.
    """

    yaw_bins: int = 12
    max_width: float = 0.08
    embed_dim: int = 64
    temperature: float = 0.1
    heatmap_weight: float = 1.0
    align_weight: float = 0.2
    yaw_weight: float = 0.2
    width_weight: float = 1.0
    gripper_weight: float = 0.2

    def __post_init__(self) -> None:
        super().__post_init__()
        owner = type(self).__name__
        check_positive_int(owner, yaw_bins=self.yaw_bins, embed_dim=self.embed_dim)
        check_positive_real(owner, max_width=self.max_width, temperature=self.temperature)
        check_nonnegative(
            owner,
            heatmap_weight=self.heatmap_weight,
            align_weight=self.align_weight,
            yaw_weight=self.yaw_weight,
            width_weight=self.width_weight,
            gripper_weight=self.gripper_weight,
        )


@dataclass
class KeypointPrediction:
    """What :meth:`KeypointModel.predict` returns.

    Attributes:
        heatmaps: (B, 3, S, S) softmax probabilities, each view sums to 1.
        pixels: (B, 3, 2) float (row, col) [px] of each view's heatmap maximum.
        yaw: (B,) grasp yaw [rad] in [0, π), the centre of the most likely bin.
        width: (B,) gripper width [m].
        gripper_closed: (B,) probability that the gripper is closed after the step.
        view_confidence: (B, 3) 1 − normalized entropy of each view's heatmap.
        confidence: (B,) mean of ``view_confidence``.
    """

    heatmaps: torch.Tensor
    pixels: torch.Tensor
    yaw: torch.Tensor
    width: torch.Tensor
    gripper_closed: torch.Tensor
    view_confidence: torch.Tensor
    confidence: torch.Tensor


class KeypointModel(nn.Module):
    """Language-aligned per-view keypoint heatmaps with grasp yaw, width and gripper heads (CLAP)."""

    name: ClassVar[str] = "keypoint"
    config_class: ClassVar[type[KeypointConfig]] = KeypointConfig
    input_keys: ClassVar[tuple[str, ...]] = (K.VIEWS, K.VALID, K.TEXT)
    target_keys: ClassVar[tuple[str, ...]] = (K.HEATMAPS, K.YAW_BIN, K.WIDTH, K.GRIPPER_CLOSED)
    train_defaults: ClassVar[TrainDefaults] = TrainDefaults(steps=1500, lr=1e-3, batch_size=16)

    def __init__(self, config: KeypointConfig | None = None):
        super().__init__()
        self.config = config = config or KeypointConfig()
        d = config.dim
        self.trunk = GroundedViews(config, VIEWS, 1)
        self.align_visual = nn.Linear(d, config.embed_dim)
        self.align_text = nn.Linear(d, config.embed_dim)
        self.aux = nn.Sequential(
            nn.Linear(VIEWS * (config.stem + d) + d, 2 * d), nn.GELU(), nn.Linear(2 * d, config.yaw_bins + 2)
        )

    @classmethod
    def training_data(
        cls, files: list[Path], out: Path, settings: TrainSettings, progress: Progress | None = None
    ) -> TrainingData:
        """A model of ``settings.image_size`` on the key frames of ``files``, fed their step texts."""
        from clapmpc.coarse.dataset import KeyframeTraining

        frames = KeyframeTraining.build(cls.name, files, out, settings, progress)
        text = TextConfig(kind=settings.text_encoder)
        return frames.with_model(cls(KeypointConfig(image_size=settings.image_size, text=text)))

    def _run(self, views: torch.Tensor, valid: torch.Tensor, texts: list[str]) -> Grounded:
        check_views(self.name, views, valid, self.config.image_size)
        return self.trunk(views, valid, texts)

    def _aux(self, out: Grounded, pixels: torch.Tensor) -> torch.Tensor:
        """Aux head logits (B, yaw_bins + 2) from the features at pixels (B, 3, 2)."""
        b = pixels.shape[0]
        flat = pixels.reshape(b * VIEWS, 2)
        s = self.config.image_size
        pooled = torch.cat([sample_at(out.features, flat, s), sample_at(out.fused, flat, s)], dim=-1)
        return self.aux(torch.cat([pooled.reshape(b, -1), out.sentence], dim=-1))

    def _align(self, out: Grounded, pixels: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """InfoNCE embeddings (B, E) of the pre-language visual features at pixels (B, 3, 2) and of the sentence."""
        b = pixels.shape[0]
        point = sample_at(out.visual.flatten(0, 1), pixels.reshape(b * VIEWS, 2), self.config.image_size)
        point = point.reshape(b, VIEWS, -1).mean(1)
        return self.align_visual(point), self.align_text(out.sentence)

    def alignment_embeddings(
        self, views: torch.Tensor, valid: torch.Tensor, texts: list[str], pixels: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """The two sides of the alignment loss: keypoint features and step sentences, each (B, E).

        Args:
            views: (B, 3, 7, S, S) canonical views.
            valid: (B, 3, S, S) bool.
            texts: B step instructions.
            pixels: (B, 3, 2) (row, col) [px] of the keypoint in each view.
        """
        return self._align(self._run(views, valid, list(texts)), pixels.to(torch.float32))

    def forward(self, batch: dict[str, Any]) -> tuple[torch.Tensor, dict[str, float]]:
        """Training loss and metrics of one batch (keys in :mod:`clapmpc.schema.batch`)."""
        require_keys(batch, self.input_keys + self.target_keys, self.name)
        cfg = self.config
        texts = list(batch[K.TEXT])
        out = self._run(batch[K.VIEWS], batch[K.VALID], texts)
        logits = out.maps.reshape(batch[K.VALID].shape)
        target = batch[K.HEATMAPS].to(logits.dtype)
        if target.shape != logits.shape:
            raise DatasetError(
                f"{self.name}: heatmaps {tuple(target.shape)} do not match the views {tuple(logits.shape)}"
            )
        pixels = batch.get(K.TARGET_PIXELS)
        pixels = argmax_pixels(target) if pixels is None else pixels.to(torch.float32)

        heat = heatmap_kl(logits, target)
        align = info_nce(*self._align(out, pixels), texts, cfg.temperature)

        aux = self._aux(out, pixels)
        yaw_bin = batch[K.YAW_BIN].long()
        check_classes(self.name, K.YAW_BIN, yaw_bin, cfg.yaw_bins)
        yaw_loss, yaw_acc = masked_cross_entropy(aux[:, : cfg.yaw_bins], yaw_bin)
        width = batch[K.WIDTH].to(aux.dtype)
        keep_w = torch.isfinite(width)
        width_err = F.smooth_l1_loss(
            torch.sigmoid(aux[:, cfg.yaw_bins]), torch.nan_to_num(width) / cfg.max_width, reduction="none", beta=0.05
        )
        width_loss = masked_mean(width_err, keep_w)
        closed = batch[K.GRIPPER_CLOSED].to(aux.dtype)
        keep_g = torch.isfinite(closed)
        grip_err = F.binary_cross_entropy_with_logits(aux[:, -1], torch.nan_to_num(closed), reduction="none")
        grip_loss = masked_mean(grip_err, keep_g)

        loss = (
            cfg.heatmap_weight * heat
            + cfg.align_weight * align
            + cfg.yaw_weight * yaw_loss
            + cfg.width_weight * width_loss
            + cfg.gripper_weight * grip_loss
        )
        with torch.no_grad():
            pixel_error = (argmax_pixels(logits) - argmax_pixels(target)).norm(dim=-1).mean()
            grip_acc = ((aux[:, -1] > 0).to(closed.dtype) == closed)[keep_g].float().mean()
        metrics = {
            "loss": float(loss.detach()),
            "heatmap_kl": heat.item(),
            "align_nce": align.item(),
            "yaw_ce": yaw_loss.item(),
            "yaw_accuracy": yaw_acc.item(),
            "width_loss": width_loss.item(),
            "gripper_bce": grip_loss.item(),
            "gripper_accuracy": grip_acc.item(),
            "pixel_error": pixel_error.item(),
        }
        return loss, metrics

    @torch.no_grad()
    def predict(self, views: torch.Tensor, valid: torch.Tensor, texts: list[str]) -> KeypointPrediction:
        """Heatmaps, keypoint pixels, yaw, width, gripper and confidence (call ``eval()`` first).

        Args:
            views: (B, 3, 7, S, S) canonical views.
            valid: (B, 3, S, S) bool.
            texts: B step instructions.
        """
        cfg = self.config
        out = self._run(views, valid, list(texts))
        logits = out.maps.reshape(valid.shape)
        probs = torch.softmax(logits.flatten(2), dim=-1).reshape(logits.shape)
        pixels = argmax_pixels(probs)
        aux = self._aux(out, pixels)
        bin_width = math.pi / cfg.yaw_bins
        yaw = (aux[:, : cfg.yaw_bins].argmax(-1).to(probs.dtype) + 0.5) * bin_width
        view_conf = 1.0 - normalized_entropy(probs)
        return KeypointPrediction(
            heatmaps=probs,
            pixels=pixels,
            yaw=yaw,
            width=torch.sigmoid(aux[:, cfg.yaw_bins]) * cfg.max_width,
            gripper_closed=torch.sigmoid(aux[:, -1]),
            view_confidence=view_conf,
            confidence=view_conf.mean(-1),
        )


class ZoomKeypointModel(KeypointModel):
    """The zoom stage (RVT-2's second stage): the same network on views of a small box around the
    first stage's estimate, trained on boxes re-centred on jittered targets."""

    name: ClassVar[str] = "keypoint_zoom"

    @classmethod
    def training_data(
        cls, files: list[Path], out: Path, settings: TrainSettings, progress: Progress | None = None
    ) -> TrainingData:
        """As the first stage, on the zoomed views; the checkpoint keeps the zoom box (``extra["zoom"]``)."""
        from clapmpc.coarse.dataset import ZOOM_SCALE, ZOOM_SPLAT, KeyframeTraining

        frames = KeyframeTraining.build(cls.name, files, out, settings, progress, zoom=True)
        model = cls(KeypointConfig(image_size=settings.image_size, text=TextConfig(kind=settings.text_encoder)))
        return frames.with_model(model, zoom={"scale": ZOOM_SCALE, "splat": ZOOM_SPLAT})
