"""A colour-name prior: the hue a text names, compared with every view pixel's hue.

The trainable text encoder learns words only from the training instructions, so it cannot know
what an unseen colour word ("yellow", "purple") looks like — CLAP gets that knowledge from a
pretrained vision-language model. This module supplies it as a small, explicit lexicon: the
standard CSS/X11 sRGB values of common colour names (not the simulator's palette). The hue of
the first colour word of a text is compared with each pixel's hue (saturated, lit pixels only);
the resulting map is one more input channel of the grounded view encoder, so a model trained on
red, green and blue can find the orange block it is asked for.
"""

from __future__ import annotations

import math

import torch

from clapmpc.coarse.text import tokenize

# CSS Color Module Level 4 named colours (sRGB, 0–255), the chromatic ones people name objects by.
LEXICON: dict[str, tuple[int, int, int]] = {
    "red": (255, 0, 0), "green": (0, 128, 0), "blue": (0, 0, 255), "yellow": (255, 255, 0),
    "orange": (255, 165, 0), "purple": (128, 0, 128), "cyan": (0, 255, 255), "magenta": (255, 0, 255),
    "pink": (255, 192, 203), "brown": (165, 42, 42), "lime": (0, 255, 0), "teal": (0, 128, 128),
    "navy": (0, 0, 128), "maroon": (128, 0, 0), "olive": (128, 128, 0), "violet": (238, 130, 238),
    "indigo": (75, 0, 130), "turquoise": (64, 224, 208), "gold": (255, 215, 0), "crimson": (220, 20, 60),
    "coral": (255, 127, 80), "salmon": (250, 128, 114), "lavender": (230, 230, 250), "beige": (245, 245, 220),
    "aqua": (0, 255, 255), "fuchsia": (255, 0, 255), "scarlet": (255, 36, 0), "amber": (255, 191, 0),
}  # fmt: skip
HUE_SIGMA = math.radians(15.0)  # width of the hue match
MIN_SATURATION = 0.4  # pixels greyer than this (the table, the robot) match no colour
MIN_VALUE = 0.12  # nor do pixels this dark
NAMED_MIN_SATURATION = 0.2  # a colour name paler than this (white, lavender, beige) names no hue; pink (0.25) does


def _hue_saturation_value(rgb: torch.Tensor, dim: int) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """HSV of RGB in [0, 1] along ``dim``: hue [rad], saturation, value."""
    r, g, b = rgb.unbind(dim)
    mx, _ = rgb.max(dim)
    mn, _ = rgb.min(dim)
    hue = torch.atan2(math.sqrt(3.0) * (g - b), 2 * r - g - b)  # the hexagon hue, as an angle
    sat = (mx - mn) / mx.clamp(min=1e-6)
    return hue, sat, mx


def colour_of(text: str) -> tuple[float, float, float] | None:
    """The sRGB [0, 1] of the first colour word of ``text`` with a hue, or None."""
    for word in tokenize(text):
        if word in LEXICON:
            return tuple(c / 255.0 for c in LEXICON[word])  # type: ignore[return-value]
    return None


def colour_maps(rgb: torch.Tensor, texts: list[str]) -> torch.Tensor:
    """How well each pixel's hue matches the colour its text names.

    Args:
        rgb: (B, V, 3, S, S) view colours in [0, 1].
        texts: B texts.

    Returns:
        (B, V, S, S) in [0, 1]; all zeros for a text that names no colour.
    """
    b = rgb.shape[0]
    target = torch.zeros(b, 3, dtype=rgb.dtype, device=rgb.device)
    named = torch.zeros(b, dtype=rgb.dtype, device=rgb.device)
    for i, text in enumerate(texts):
        c = colour_of(text)
        if c is not None:
            target[i] = torch.tensor(c, dtype=rgb.dtype)
            named[i] = 1.0
    th, ts, _ = _hue_saturation_value(target, 1)
    ph, ps, pv = _hue_saturation_value(rgb, 2)
    delta = torch.remainder(ph - th[:, None, None, None] + math.pi, 2 * math.pi) - math.pi
    match = torch.exp(-0.5 * (delta / HUE_SIGMA) ** 2)
    lit = ((ps > MIN_SATURATION) & (pv > MIN_VALUE)).to(rgb.dtype)
    return match * lit * (named * (ts > NAMED_MIN_SATURATION).to(rgb.dtype))[:, None, None, None]
