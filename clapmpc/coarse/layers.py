"""Building blocks shared by the coarse heads.

- :class:`ModelConfig`: ``to_dict``/``from_dict`` for the heads' frozen config dataclasses;
  :class:`ViewHeadConfig` and :class:`GroundingConfig` hold the fields the heads share.
- :class:`FiLM`: feature-wise affine modulation from the sentence vector (LGGD).
- :class:`BiCrossAttention`: visual tokens attend to word tokens and words to visual tokens (LGGD's
  DCVLF bottleneck, CLAP's word → pixel selection).
- :class:`XYZEmbedding`: 3D position embedding of the canonical views' world coordinates (CLAP).
- :class:`ViewEncoder` / :class:`ViewDecoder`: a small patch-merging conv encoder to tokens (side S/8)
  with a skip at S/4, and a language-modulated upsampling decoder back to S.
- :class:`GlobalContext`: multi-view self-attention at a pooled resolution (RVT-style view fusion).
- :class:`TextInputs` and :class:`GroundedViews`: the text features and the language-grounding trunk
  the keypoint and mask heads share.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field, fields
from typing import Any, Self

import torch
import torch.nn.functional as F
from torch import nn

from clapmpc.coarse.colour import colour_maps
from clapmpc.coarse.text import TextConfig, build_text_encoder
from clapmpc.errors import ConfigError, DatasetError
from clapmpc.geometry.views import NUM_CHANNELS, Workspace, position_embedding
from clapmpc.geometry.views import VIEWS as VIEW_NAMES

VIEWS = len(VIEW_NAMES)
"""Canonical views per sample (top, front, left)."""
CHANNELS = NUM_CHANNELS
"""Channels of a canonical view pixel: rgb, depth, xyz."""
PATCH = 8
"""Side [px] of one visual token of :class:`ViewEncoder` (a 4×4 stem, then a 2×2 merge)."""
UNIT_BOX = Workspace((-1.0, -1.0, -1.0), (1.0, 1.0, 1.0))
"""The box of the views' normalized xyz channels."""


class ModelConfig:
    """Mixin of the heads' frozen config dataclasses: JSON-safe ``to_dict`` and a checked ``from_dict``.

    Fields named ``text`` hold a :class:`TextConfig`; tuples round-trip through lists.
    """

    def to_dict(self) -> dict[str, Any]:
        """Plain dict of the fields (JSON-safe; ``text`` as a nested dict)."""
        return asdict(self)  # type: ignore[call-overload, no-any-return]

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
    for name, value in values.items():
        if not isinstance(value, int | float) or isinstance(value, bool) or not math.isfinite(value) or value < 0:
            raise ConfigError(f"{owner}.{name}: expected a finite number ≥ 0, got {value!r}")


def require_keys(batch: dict[str, Any], keys: tuple[str, ...], model: str) -> None:
    """Raise :class:`DatasetError` naming the keys ``model`` needs that ``batch`` lacks."""
    missing = [k for k in keys if k not in batch]
    if missing:
        raise DatasetError(f"batch for model {model!r} lacks keys {missing}; it has {sorted(batch)}")


def check_classes(model: str, key: str, target: torch.Tensor, classes: int) -> None:
    """Raise :class:`DatasetError` unless every class id lies in [0, classes) or is IGNORE_INDEX (-1)."""
    bad = (target != -1) & ((target < 0) | (target >= classes))
    if bool(bad.any()):
        raise DatasetError(
            f"batch for model {model!r}: {key} holds {target[bad][0].item()}; expected ids in [0, {classes}) "
            "or -1 (ignored); do the labels and the model config use the same number of classes?"
        )


def check_views(model: str, views: torch.Tensor, valid: torch.Tensor, size: int) -> None:
    """Raise :class:`ConfigError` unless views is (B, 3, 7, S, S) and valid (B, 3, S, S) with S = ``size``."""
    b = views.shape[0] if views.dim() else 0
    if views.shape != (b, VIEWS, CHANNELS, size, size) or valid.shape != (b, VIEWS, size, size):
        raise ConfigError(
            f"{model}: expected views (B, 3, 7, {size}, {size}) and valid (B, 3, {size}, {size}) "
            f"(the config's image_size is {size}), got {tuple(views.shape)} and {tuple(valid.shape)}"
        )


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


def check_positive_real(owner: str, **values: Any) -> None:
    """Raise :class:`ConfigError` unless every value is a finite real > 0."""
    for name, value in values.items():
        if not isinstance(value, int | float) or isinstance(value, bool) or not math.isfinite(value) or value <= 0:
            raise ConfigError(f"{owner}.{name}: expected a finite number > 0, got {value!r}")


class FiLM(nn.Module):
    """``x · (1 + γ(c)) + β(c)``, with γ and β linear in a condition vector c (starts as identity).

    Works on channel-first maps (N, C, H, W) and on token sequences (N, L, C).
    """

    def __init__(self, cond_dim: int, channels: int):
        super().__init__()
        self.proj = nn.Linear(cond_dim, 2 * channels)
        nn.init.zeros_(self.proj.weight)
        nn.init.zeros_(self.proj.bias)

    def forward(self, x: torch.Tensor, cond: torch.Tensor) -> torch.Tensor:
        """Modulate x (N, C, H, W) or (N, L, C) by cond (N, cond_dim)."""
        gamma, beta = self.proj(cond).chunk(2, dim=-1)
        if x.dim() == 4:
            return x * (1 + gamma[:, :, None, None]) + beta[:, :, None, None]
        return x * (1 + gamma[:, None, :]) + beta[:, None, :]


def _ffn(dim: int, mult: int = 2) -> nn.Sequential:
    return nn.Sequential(nn.LayerNorm(dim), nn.Linear(dim, mult * dim), nn.GELU(), nn.Linear(mult * dim, dim))


class BiCrossAttention(nn.Module):
    """One bidirectional cross-attention block: pixels ← words and words ← pixels (LGGD's DCVLF).

    Pre-norm residual updates; both directions read the block's inputs. Each side is normalized and
    projected to queries, keys and values once. The words get a feed-forward layer; the visual side
    has none (a convolutional decoder follows, and it is the expensive side on a CPU).
    """

    def __init__(self, dim: int, heads: int):
        super().__init__()
        self.heads = heads
        self.norm_visual = nn.LayerNorm(dim)
        self.norm_words = nn.LayerNorm(dim)
        self.qkv_visual = nn.Linear(dim, 3 * dim)
        self.qkv_words = nn.Linear(dim, 3 * dim)
        self.out_visual = nn.Linear(dim, dim)
        self.out_words = nn.Linear(dim, dim)
        self.ffn_words = _ffn(dim)

    def _split(self, x: torch.Tensor) -> tuple[torch.Tensor, ...]:
        """(N, L, 3·D) → q, k, v, each (N, heads, L, D/heads)."""
        n, length, d3 = x.shape
        parts = x.view(n, length, 3, self.heads, d3 // (3 * self.heads)).unbind(2)
        return tuple(p.transpose(1, 2) for p in parts)

    def forward(
        self, visual: torch.Tensor, words: torch.Tensor, word_mask: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """Update visual (N, L, D) and words (N, T, D); word_mask (N, T) is True for real words."""
        qv, kv, vv = self._split(self.qkv_visual(self.norm_visual(visual)))
        qw, kw, vw = self._split(self.qkv_words(self.norm_words(words)))
        keys = word_mask.clone()
        keys[:, 0] = True  # a text without words still has one key (its zero padding slot)
        dv = F.scaled_dot_product_attention(qv, kw, vw, attn_mask=keys[:, None, None, :])
        dw = F.scaled_dot_product_attention(qw, kv, vv)
        n, t = words.shape[:2]
        visual = visual + self.out_visual(dv.transpose(1, 2).reshape(n, visual.shape[1], -1))
        words = words + self.out_words(dw.transpose(1, 2).reshape(n, t, -1))
        words = words + self.ffn_words(words)
        return visual, words * word_mask.unsqueeze(-1).to(words.dtype)


def pool_words(words: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """Masked mean of word features (N, T, D) over real words (mask (N, T) True) → (N, D)."""
    m = mask.unsqueeze(-1).to(words.dtype)
    return (words * m).sum(1) / m.sum(1).clamp(min=1.0)


class SelfAttention(nn.Module):
    """Pre-norm transformer encoder layers over a token sequence (N, L, D), no dropout."""

    def __init__(self, dim: int, heads: int, layers: int):
        super().__init__()
        self.layers = nn.ModuleList(
            nn.TransformerEncoderLayer(dim, heads, 2 * dim, dropout=0.0, batch_first=True, norm_first=True)
            for _ in range(layers)
        )

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """Tokens (N, L, D) → (N, L, D)."""
        for layer in self.layers:
            x = layer(x)
        return x


class XYZEmbedding(nn.Module):
    """3D position embedding (CLAP): sinusoidal features of normalized xyz, then a 1×1 conv to ``dim``.

    The features are :func:`~clapmpc.geometry.views.position_embedding` over the unit box.
    """

    def __init__(self, dim: int, frequencies: int = 4):
        super().__init__()
        self.frequencies = frequencies
        self.proj = nn.Conv2d(3 * (1 + 2 * frequencies) + 1, dim, 1)

    def forward(self, xyz: torch.Tensor, valid: torch.Tensor) -> torch.Tensor:
        """xyz (N, 3, h, w) in [-1, 1] and valid fraction (N, 1, h, w) → embedding (N, dim, h, w)."""
        feats = position_embedding(xyz, UNIT_BOX, self.frequencies, dim=1) * valid
        return self.proj(torch.cat([feats, valid], dim=1))


def _norm_act(conv: nn.Conv2d, channels: int) -> nn.Sequential:
    return nn.Sequential(conv, nn.GroupNorm(4, channels), nn.ReLU())


class ConvBlock(nn.Module):
    """Residual depthwise-separable block: depthwise 3×3, group norm, pointwise 1×1, ReLU (cheap on a CPU)."""

    def __init__(self, channels: int):
        super().__init__()
        self.body = nn.Sequential(
            nn.Conv2d(channels, channels, 3, 1, 1, groups=channels),
            nn.GroupNorm(4, channels),
            nn.Conv2d(channels, channels, 1),
            nn.ReLU(),
        )

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """(N, C, H, W) → (N, C, H, W)."""
        return x + self.body(x)


@dataclass
class ViewFeatures:
    """What :class:`ViewEncoder` returns.

    Attributes:
        tokens: (N, D, S/8, S/8) patch features with the xyz embedding added.
        skip: (N, stem, S/4, S/4) stem features.
    """

    tokens: torch.Tensor
    skip: torch.Tensor


class ViewEncoder(nn.Module):
    """A canonical view (N, 7, S, S) + valid (N, S, S) → patch tokens at S/8 and a skip at S/4.

    A 4×4 patch stem over the 7 channels and the valid mask, then a 2×2 patch merge; the xyz
    embedding of each token's mean valid world point is added to the tokens.
    """

    def __init__(self, dim: int, stem: int, extra: int = 0):
        super().__init__()
        self.stem = _norm_act(nn.Conv2d(8 + extra, stem, 4, 4), stem)
        self.merge = _norm_act(nn.Conv2d(stem, dim, 2, 2), dim)
        self.xyz = XYZEmbedding(dim)

    def forward(self, view: torch.Tensor, valid: torch.Tensor, extra: torch.Tensor | None = None) -> ViewFeatures:
        """Encode N views (N, 7, S, S) with their valid masks (N, S, S) and ``extra`` channels (N, E, S, S)."""
        v = valid.unsqueeze(1).to(view.dtype)
        skip = self.stem(torch.cat([view, v] if extra is None else [view, v, extra], dim=1))
        vf = F.avg_pool2d(v, PATCH)
        xyz = F.avg_pool2d(view[:, 4:7] * v, PATCH) / vf.clamp(min=1e-3)
        return ViewFeatures(tokens=self.merge(skip) + self.xyz(xyz, vf), skip=skip)


class SubPixel(nn.Module):
    """×r upsampling: each input cell predicts its r×r output pixels with one linear map (channels-last matmul).

    Equal to a transposed r×r convolution with stride r, but several times faster on a CPU.
    """

    def __init__(self, cin: int, cout: int, factor: int):
        super().__init__()
        self.factor = factor
        self.cout = cout
        self.proj = nn.Linear(cin, cout * factor * factor)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """(N, cin, H, W) → (N, cout, r·H, r·W)."""
        n, _, h, w = x.shape
        r = self.factor
        y = self.proj(x.permute(0, 2, 3, 1)).view(n, h, w, self.cout, r, r)
        return y.permute(0, 3, 1, 4, 2, 5).reshape(n, self.cout, h * r, w * r)


class ViewDecoder(nn.Module):
    """Tokens (N, D, S/8) + encoder skip + condition → features at S/4 and ``out`` maps at S.

    Upsamples ×2 (transposed 2×2 conv), adds the FiLM-modulated skip (language-guided upsampling), applies a
    depthwise-separable block, then :class:`SubPixel` ×4 (each S/4 cell predicts its 4×4 pixels)
    gives the full-resolution maps.
    """

    def __init__(self, dim: int, stem: int, cond_dim: int, out: int):
        super().__init__()
        self.up = nn.ConvTranspose2d(dim, stem, 2, 2)
        self.film = FiLM(cond_dim, stem)
        self.block = ConvBlock(stem)
        self.head = SubPixel(stem, out, 4)

    def forward(
        self, tokens: torch.Tensor, feats: ViewFeatures, cond: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """Returns (features (N, stem, S/4, S/4), output maps (N, out, S, S))."""
        f4 = self.block(self.up(tokens) + self.film(feats.skip, cond))
        return f4, self.head(f4)


class GlobalContext(nn.Module):
    """Self-attention across all views at a pooled resolution, added back to every token.

    Tokens (B, V, D, h, w) are average-pooled by ``pool``, run through ``layers`` transformer
    layers as one sequence of V·(h/pool)·(w/pool) tokens, and the change is upsampled (nearest) and
    added: global multi-view context at a 1/pool² share of the cost of full attention.
    """

    def __init__(self, dim: int, heads: int, layers: int, pool: int):
        super().__init__()
        self.pool = pool
        self.attention = SelfAttention(dim, heads, layers)

    def forward(self, tokens: torch.Tensor) -> torch.Tensor:
        """(B, V, D, h, w) → (B, V, D, h, w)."""
        if not len(self.attention.layers):
            return tokens
        b, v, d, h, w = tokens.shape
        x = tokens.reshape(b * v, d, h, w)
        pooled = F.avg_pool2d(x, self.pool, ceil_mode=True) if self.pool > 1 else x
        ph, pw = pooled.shape[-2:]
        seq = pooled.reshape(b, v, d, ph * pw).transpose(2, 3).reshape(b, v * ph * pw, d)
        delta = (self.attention(seq) - seq).reshape(b * v, ph, pw, d).permute(0, 3, 1, 2)
        if self.pool > 1:
            delta = F.interpolate(delta, size=(h, w), mode="nearest")
        return tokens + delta.reshape(b, v, d, h, w)


def sample_at(maps: torch.Tensor, pixels: torch.Tensor, size: int) -> torch.Tensor:
    """Bilinear features of maps (N, C, h, w) at pixels (N, 2) = (row, col) [px] of an S = ``size`` image.

    Pixel (r, c) is the centre of image pixel r, c; the maps may be at a lower resolution.

    Returns:
        (N, C) features.
    """
    xy = (pixels.flip(-1) + 0.5) / size * 2 - 1  # (col, row) → grid x, y in [-1, 1]
    grid = xy.to(maps.dtype)[:, None, None, :]
    return F.grid_sample(maps, grid, mode="bilinear", padding_mode="border", align_corners=False)[:, :, 0, 0]


def argmax_pixels(maps: torch.Tensor) -> torch.Tensor:
    """(…, S, S) maps → (…, 2) float (row, col) of each map's maximum."""
    side = maps.shape[-1]
    flat = maps.flatten(-2).argmax(-1)
    return torch.stack([flat // side, flat % side], dim=-1).to(torch.float32)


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
