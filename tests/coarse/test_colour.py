"""The colour-name prior matches the hue a text names, and nothing for colourless texts or grey pixels."""

from __future__ import annotations

import torch

from clapmpc.coarse.colour import colour_maps, colour_of


def _image(*colours: tuple[float, float, float]) -> torch.Tensor:
    """(1, 1, 3, 1, N): one pixel per colour."""
    return torch.tensor(colours).T.reshape(1, 1, 3, 1, len(colours))


def test_the_named_hue_wins_even_for_words_never_trained_on() -> None:
    # rendered-looking shades: red, orange, yellow, purple, a grey table, a dark shadow
    img = _image((0.85, 0.12, 0.1), (0.95, 0.5, 0.05), (0.95, 0.85, 0.1), (0.55, 0.2, 0.7), (0.6, 0.55, 0.5),
                 (0.05, 0.02, 0.02))  # fmt: skip
    for k, word in enumerate(("red", "orange", "yellow", "purple")):
        m = colour_maps(img, [f"grasp the {word} cylinder"])[0, 0, 0]
        assert int(m.argmax()) == k and float(m[k]) > 0.5
        assert float(m[4]) == 0.0 and float(m[5]) == 0.0  # grey and dark pixels never match


def test_no_colour_word_no_prior() -> None:
    img = _image((0.85, 0.12, 0.1))
    assert colour_of("pull the bottom drawer handle") is None
    assert float(colour_maps(img, ["pull the bottom drawer handle"]).abs().sum()) == 0.0
    assert colour_of("press the Crimson button") is not None


def test_pale_names_keep_their_hue_and_colourless_names_have_none() -> None:
    # the simulator's pink (not the lexicon's), a blue distractor and a green one
    img = _image((0.95, 0.45, 0.70), (0.1, 0.2, 0.9), (0.1, 0.7, 0.2))
    m = colour_maps(img, ["grasp the pink cylinder"])[0, 0, 0]
    assert int(m.argmax()) == 0 and float(m[0]) > 0.3 and float(m[1:].max()) < 0.01
    for pale in ("white", "lavender", "beige"):
        assert float(colour_maps(img, [f"grasp the {pale} block"]).abs().sum()) == 0.0
