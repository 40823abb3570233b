"""Libra-VLA-style parallel coarse-action head: views + instruction + proprio → H × A macro tokens.

    views (B, 3, 7, S, S) ─► shared ViewEncoder ─► tokens pooled to (B, 3·p², D) + view embedding
    words (B, T, D), proprio MLP (B, 1, D) ──────────┐
    H·A learned queries (+ sentence) ─► transformer decoder (bidirectional self-attention among
        queries, cross-attention to [visual; words; proprio]) × L ─► logits (B, H, A, N)

All H·A tokens are decoded in one pass (no autoregression). The loss is cross-entropy against the
N-bin token ids (``-1`` entries are ignored, e.g. steps past the end of an episode).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any, ClassVar

import torch
import torch.nn.functional as F
from torch import nn

from clapmpc.coarse.checks import check_classes, check_views, require_keys
from clapmpc.coarse.config import VIEWS, ViewHeadConfig, check_positive_int
from clapmpc.coarse.contract import Progress, TrainDefaults, TrainingData
from clapmpc.coarse.grounding import TextInputs
from clapmpc.coarse.layers import ViewEncoder
from clapmpc.coarse.losses import masked_cross_entropy
from clapmpc.errors import ConfigError
from clapmpc.schema import batch as K

if TYPE_CHECKING:
    from clapmpc.coarse.train import TrainSettings


@dataclass(frozen=True)
class MacroTokenConfig(ViewHeadConfig):
    """Configuration of :class:`MacroTokenModel` (the view fields: :class:`ViewHeadConfig`).

    Attributes:
        pooled_side: each view's tokens are average-pooled to pooled_side² memory tokens.
        decoder_layers: transformer decoder layers.
        horizon: H, token steps predicted per call.
        action_dims: A, action dimensions per step (the TCP displacement dx, dy, dz and the gripper, as
            :mod:`clapmpc.data.labels` derives them by default).
        bins: N, uniform bins per action dimension.
        proprio_dim: P, size of the (normalized) proprio vector.
    """

    pooled_side: int = 4
    decoder_layers: int = 2
    horizon: int = 8
    action_dims: int = 4
    bins: int = 16
    proprio_dim: int = 8

    def __post_init__(self) -> None:
        super().__post_init__()
        owner = type(self).__name__
        check_positive_int(
            owner,
            pooled_side=self.pooled_side,
            decoder_layers=self.decoder_layers,
            horizon=self.horizon,
            action_dims=self.action_dims,
            bins=self.bins,
            proprio_dim=self.proprio_dim,
        )
        if self.bins < 2:
            raise ConfigError(f"{owner}.bins: expected at least 2 bins, got {self.bins}")
        if self.pooled_side > self.image_size // 8:
            raise ConfigError(
                f"{owner}.pooled_side: {self.pooled_side} exceeds the token grid side {self.image_size // 8}"
            )


@dataclass
class TokenPrediction:
    """What :meth:`MacroTokenModel.predict` returns.

    Attributes:
        tokens: (B, H, A) long, the most likely bin of every step and dimension.
        probs: (B, H, A) float, its probability.
        distribution: (B, H, A, N) float, the full softmax.
        confidence: (B,) mean of ``probs``.
    """

    tokens: torch.Tensor
    probs: torch.Tensor
    distribution: torch.Tensor
    confidence: torch.Tensor


class MacroTokenModel(nn.Module):
    """Discrete macro-direction tokens decoded in parallel from learned queries (Libra-VLA's planner)."""

    name: ClassVar[str] = "tokens"
    config_class: ClassVar[type[MacroTokenConfig]] = MacroTokenConfig
    input_keys: ClassVar[tuple[str, ...]] = (K.VIEWS, K.VALID, K.TEXT, K.PROPRIO)
    target_keys: ClassVar[tuple[str, ...]] = (K.TOKENS,)
    train_defaults: ClassVar[TrainDefaults] = TrainDefaults(steps=600, lr=1e-3, batch_size=16)

    def __init__(self, config: MacroTokenConfig | None = None):
        super().__init__()
        self.config = config = config or MacroTokenConfig()
        d = config.dim
        self.text = TextInputs(config.text, d)
        self.encoder = ViewEncoder(d, config.stem)
        self.view_embed = nn.Parameter(torch.randn(VIEWS, d) * 0.02)
        # memory segments: 0 visual, 1 words, 2 proprio
        self.segment_embed = nn.Parameter(torch.randn(3, d) * 0.02)
        self.proprio = nn.Sequential(nn.Linear(config.proprio_dim, d), nn.GELU(), nn.Linear(d, d))
        self.step_query = nn.Parameter(torch.randn(config.horizon, d) * 0.02)
        self.dim_query = nn.Parameter(torch.randn(config.action_dims, d) * 0.02)
        layer = nn.TransformerDecoderLayer(d, config.heads, 2 * d, dropout=0.0, batch_first=True, norm_first=True)
        self.decoder = nn.TransformerDecoder(layer, config.decoder_layers)
        self.norm = nn.LayerNorm(d)
        self.head = nn.Linear(d, config.bins)

    @classmethod
    def training_data(
        cls, files: list[Path], out: Path, settings: TrainSettings, progress: Progress | None = None
    ) -> TrainingData:
        """A model for the token codec fitted on ``files``, fed their instructions and TCP proprioception.

        The checkpoint keeps the codec and the chunk length (``extra["codec"]``, ``extra["chunk"]``).
        """
        from clapmpc.coarse.dataset import KeyframeTraining, TokenSettings
        from clapmpc.coarse.proprio import PROPRIO_DIM

        tokens = TokenSettings()
        frames = KeyframeTraining.build(cls.name, files, out, settings, progress, text="instruction", tokens=tokens)
        codec = frames.data.codec
        assert codec is not None  # fitted whenever token settings are given
        config = MacroTokenConfig(
            image_size=settings.image_size,
            horizon=tokens.horizon,
            action_dims=codec.dims,
            bins=tokens.bins,
            proprio_dim=PROPRIO_DIM,
        )
        return frames.with_model(cls(config), codec=codec.to_dict(), chunk=tokens.chunk)

    def _logits(
        self, views: torch.Tensor, valid: torch.Tensor, texts: list[str], proprio: torch.Tensor
    ) -> torch.Tensor:
        cfg = self.config
        check_views(self.name, views, valid, cfg.image_size)
        b, v, c, s, _ = views.shape
        if proprio.shape != (b, cfg.proprio_dim):
            raise ConfigError(f"{self.name}: expected proprio ({b}, {cfg.proprio_dim}), got {tuple(proprio.shape)}")
        words, word_mask, sentence = self.text(texts)
        words = words + self.segment_embed[1]
        feats = self.encoder(views.reshape(b * v, c, s, s), valid.reshape(b * v, s, s))
        pooled = F.adaptive_avg_pool2d(feats.tokens, cfg.pooled_side)  # (B·3, D, p, p)
        d = pooled.shape[1]
        visual = pooled.reshape(b, v, d, -1).transpose(2, 3) + self.view_embed[None, :, None, :]
        visual = visual.reshape(b, -1, d) + self.segment_embed[0]
        state = self.proprio(proprio.to(visual.dtype)).unsqueeze(1) + self.segment_embed[2]
        memory = torch.cat([visual, words, state], dim=1)
        pad = torch.zeros(b, memory.shape[1], dtype=torch.bool, device=memory.device)
        pad[:, visual.shape[1] : visual.shape[1] + words.shape[1]] = ~word_mask
        queries = (self.step_query[:, None, :] + self.dim_query[None, :, :]).reshape(1, -1, d)
        queries = queries + sentence[:, None, :]
        out = self.decoder(queries, memory, memory_key_padding_mask=pad)
        return self.head(self.norm(out)).reshape(b, cfg.horizon, cfg.action_dims, cfg.bins)

    def forward(self, batch: dict[str, Any]) -> tuple[torch.Tensor, dict[str, float]]:
        """Training loss and metrics of one batch (keys in :mod:`clapmpc.schema.batch`)."""
        require_keys(batch, self.input_keys + self.target_keys, self.name)
        logits = self._logits(batch[K.VIEWS], batch[K.VALID], list(batch[K.TEXT]), batch[K.PROPRIO])
        target = batch[K.TOKENS].long()
        cfg = self.config
        if target.shape != logits.shape[:3]:
            raise ConfigError(
                f"{self.name}: expected tokens (B, {cfg.horizon}, {cfg.action_dims}), got {tuple(target.shape)}"
            )
        check_classes(self.name, K.TOKENS, target, cfg.bins)
        loss, acc = masked_cross_entropy(logits.reshape(-1, cfg.bins), target.reshape(-1))
        with torch.no_grad():
            keep = target >= 0
            near = ((logits.argmax(-1) - target).abs() <= 1)[keep].float().mean()
        return loss, {"loss": float(loss.detach()), "token_accuracy": acc.item(), "token_within_one": near.item()}

    @torch.no_grad()
    def predict(
        self, views: torch.Tensor, valid: torch.Tensor, texts: list[str], proprio: torch.Tensor
    ) -> TokenPrediction:
        """Most likely tokens and their probabilities (call ``eval()`` first).

        Args:
            views: (B, 3, 7, S, S) canonical views.
            valid: (B, 3, S, S) bool.
            texts: B task instructions.
            proprio: (B, P) normalized proprioception.
        """
        dist = torch.softmax(self._logits(views, valid, list(texts), proprio), dim=-1)
        probs, tokens = dist.max(-1)
        return TokenPrediction(tokens=tokens, probs=probs, distribution=dist, confidence=probs.mean((1, 2)))
