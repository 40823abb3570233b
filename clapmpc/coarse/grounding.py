"""The language-grounding trunk the keypoint and mask heads share.

- :class:`TextInputs`: the text encoder with linear maps of its features to the head's width.
- :class:`GroundedViews` (returns :class:`Grounded`): views + text → language-grounded maps.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import nn

from clapmpc.coarse.colour import colour_maps
from clapmpc.coarse.config import GroundingConfig
from clapmpc.coarse.layers import BiCrossAttention, FiLM, GlobalContext, ViewDecoder, ViewEncoder, pool_words
from clapmpc.coarse.text import TextConfig, build_text_encoder


class TextInputs(nn.Module):
    """The text encoder and linear maps of its word and sentence features to the head's width D."""

    def __init__(self, config: TextConfig, dim: int):
        super().__init__()
        self.encoder = build_text_encoder(config)
        self.words = nn.Linear(config.dim, dim)
        self.sentence = nn.Linear(config.dim, dim)

    def forward(self, texts: list[str]) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """B texts → words (B, T, D), word mask (B, T) bool, sentence (B, D)."""
        f = self.encoder(texts)
        return self.words(f.words), f.mask, self.sentence(f.sentence)


@dataclass
class Grounded:
    """What :class:`GroundedViews` returns, for B samples of V views (N = B·V images).

    Attributes:
        maps: (N, out, S, S) decoder output maps.
        features: (N, stem, S/4, S/4) decoder features.
        fused: (N, D, S/8, S/8) tokens after reading the text.
        visual: (B, V, D, S/8, S/8) tokens before any language (multi-view context only).
        sentence: (B, D) the projected sentence embedding.
        cond: (B, D) the sentence plus the pooled words after they read the views.
    """

    maps: torch.Tensor
    features: torch.Tensor
    fused: torch.Tensor
    visual: torch.Tensor
    sentence: torch.Tensor
    cond: torch.Tensor


class GroundedViews(nn.Module):
    """The trunk of the keypoint and mask heads: views + text → language-grounded maps at S.

    views ─► ViewEncoder ─► tokens + view embedding ─► GlobalContext ─► visual
          ─► FiLM(sentence) ─► BiCrossAttention(words ↔ tokens) × L ─► fused
          ─► ViewDecoder (skip FiLM'd by cond = sentence + pooled words) ─► maps
    """

    def __init__(self, config: GroundingConfig, views: int, out: int):
        super().__init__()
        d = config.dim
        self.size = config.image_size
        self.text = TextInputs(config.text, d)
        self.colour_prior = config.colour_prior
        self.encoder = ViewEncoder(d, config.stem, extra=int(config.colour_prior))
        self.view_embed = nn.Parameter(torch.randn(views, d) * 0.02)
        self.context = GlobalContext(d, config.heads, config.context_layers, config.context_pool)
        self.film = FiLM(d, d)
        self.cross = nn.ModuleList(BiCrossAttention(d, config.heads) for _ in range(config.cross_layers))
        self.decoder = ViewDecoder(d, config.stem, d, out)

    def forward(self, views: torch.Tensor, valid: torch.Tensor, texts: list[str]) -> Grounded:
        """views (B, V, 7, S, S), valid (B, V, S, S), B texts."""
        b, v, c, s, _ = views.shape
        words, mask, sentence = self.text(texts)
        extra = None
        if self.colour_prior:  # the hue the text names, matched per pixel (clapmpc.coarse.colour)
            extra = (colour_maps(views[:, :, 0:3], texts) * valid.to(views.dtype)).reshape(b * v, 1, s, s)
        feats = self.encoder(views.reshape(b * v, c, s, s), valid.reshape(b * v, s, s), extra)
        d, h, w = feats.tokens.shape[1:]
        visual = self.context(feats.tokens.reshape(b, v, d, h, w) + self.view_embed[None, :, :, None, None])
        x = self.film(visual.reshape(b, v, d, h * w).transpose(2, 3).reshape(b, v * h * w, d), sentence)
        for block in self.cross:
            x, words = block(x, words, mask)
        fused = x.reshape(b, v, h, w, d).permute(0, 1, 4, 2, 3).reshape(b * v, d, h, w)
        cond = sentence + pool_words(words, mask)  # the words as they read the views (DCVLF fusion)
        features, maps = self.decoder(fused, feats, cond.repeat_interleave(v, dim=0))
        return Grounded(maps, features, fused, visual, sentence, cond)
