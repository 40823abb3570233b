"""Language beyond the templates: the pretrained encoder offline and cached, grounding, low confidence, encoders."""

from __future__ import annotations

import re
import socket
from collections.abc import Iterator
from pathlib import Path

import pytest
import torch

from clapmpc.coarse import frozen_text
from clapmpc.coarse.checkpoint import save_model
from clapmpc.coarse.rewrite import AFTER, BEFORE, SYNONYMS, rewrite, rewrites
from clapmpc.coarse.step_planner import StepPlanner, StepPlannerConfig
from clapmpc.coarse.step_templates import DONE
from clapmpc.coarse.text import TextConfig, build_text_encoder, tokenize
from clapmpc.coarse.understanding import (
    Frame,
    Grounder,
    decode_frame,
    encode_frame,
    known_frames,
    mask,
    pointable,
    snap_to_phrase,
)
from clapmpc.errors import EncoderMismatchError, UsageError

TASKS = Path(__file__).resolve().parents[2] / "tasks"

# (instruction, the phrase each plan step points at, the plan's templates): the trained families' phrasings
PRESS = ("press the {}",)
IN = ("grasp the {}", "put it in the {}")
ON = ("grasp the {}", "place it on the {}")
PULL = ("pull the {} handle",)
DEMOS = [
    ("press the red button", [("red", "button")], PRESS),
    ("push the blue button", [("blue", "button")], PRESS),
    ("hit the green button", [("green", "button")], PRESS),
    ("put the green block in the bin", [("green", "block"), ("bin",)], IN),
    ("drop the red block into the bin", [("red", "block"), ("bin",)], IN),
    ("place the yellow block inside the bin", [("yellow", "block"), ("bin",)], IN),
    ("put the blue block on the green block", [("blue", "block"), ("green", "block")], ON),
    ("place the red block on top of the blue block", [("red", "block"), ("blue", "block")], ON),
    ("set the green block onto the red block", [("green", "block"), ("red", "block")], ON),
    ("open the bottom drawer", [("bottom", "drawer")], PULL),
    ("pull the bottom drawer open", [("bottom", "drawer")], PULL),
    ("slide out the bottom drawer", [("bottom", "drawer")], PULL),
]


@pytest.fixture(scope="session")
def offline_backbone() -> Iterator[tuple[frozen_text.FrozenText, list[object]]]:
    """MiniLM loaded once per session with networking disabled: the Hugging Face offline switches
    cleared first (the loader must set them itself) and every socket connection refused."""
    tried: list[object] = []

    def refuse(self: socket.socket, address: object) -> None:
        tried.append(address)
        raise OSError(f"networking is disabled in this test (tried {address})")

    with pytest.MonkeyPatch.context() as mp:
        for key in frozen_text.OFFLINE_ENV:
            mp.delenv(key, raising=False)
        mp.setattr(socket.socket, "connect", refuse)
        mp.setattr(socket.socket, "connect_ex", refuse)
        frozen_text.frozen_backbone.cache_clear()
        backbone = frozen_text.frozen_backbone()
        backbone.embed(["press the red button"])
        yield backbone, tried


@pytest.fixture(scope="session")
def grounder(offline_backbone: tuple[frozen_text.FrozenText, list[object]]) -> Grounder:
    frames, entities = known_frames(DEMOS, rewrites)
    return Grounder([decode_frame(f) for f in frames], entities, offline_backbone[0].embed)


def test_pretrained_encoder_loads_and_encodes_offline(offline_backbone: tuple[frozen_text.FrozenText, list]) -> None:
    backbone, tried = offline_backbone
    import os

    assert backbone.width == 384 and backbone.embed(["open the drawer"]).shape == (1, 384)

    assert all(os.environ.get(k) == v for k, v in frozen_text.OFFLINE_ENV.items())  # set by the loader
    enc = build_text_encoder(TextConfig(kind="pretrained", dim=16))
    f = enc(["could you press the red button", "open the bottom drawer"])
    assert f.words.shape == (2, 6, 16) and f.mask.sum(1).tolist() == [6, 4]
    assert torch.isfinite(f.sentence).all()
    assert tried == []  # nothing even tried to connect


def test_frozen_outputs_are_cached_per_string_and_kept_out_of_the_state(offline_backbone: tuple) -> None:
    backbone = offline_backbone[0]
    enc = build_text_encoder(TextConfig(kind="pretrained", dim=16)).eval()
    state = sorted(enc.state_dict())
    assert "project.weight" in state and all(k.startswith(("project.", "surface.")) for k in state)  # no backbone
    texts = ["grasp the teal block", "grasp the teal block", "put it in the bin"]
    enc(texts)
    before = backbone.misses
    again = enc(list(reversed(texts)))
    assert backbone.misses == before  # every string came from the cache
    torch.testing.assert_close(again.sentence[0], enc(["put it in the bin"]).sentence[0])


def _verbs_of_training() -> set[str]:
    words: set[str] = set()
    for path in TASKS.rglob("*.toml"):
        words |= set(re.findall(r"[a-z]+", path.read_text().lower()))
    for vals in SYNONYMS.values():
        words |= {w for v in vals for w in v.split()}
    return words | set(SYNONYMS) | {w for f in (*BEFORE, *AFTER) for w in tokenize(f)}


@pytest.mark.parametrize(
    ("instruction", "plan"),
    [("poke the red button", PRESS), ("stick the green block in the bin", IN), ("yank the bottom drawer open", PULL)],
)
def test_an_unseen_verb_for_a_known_primitive_maps_to_it(grounder: Grounder, instruction: str, plan: tuple) -> None:
    verb = instruction.split()[0]
    assert verb not in _verbs_of_training()  # no task file, held-out phrasing or rewrite uses it
    u = grounder.ground(instruction)
    assert not u.low_confidence, u
    assert grounder.template_plan(u.frame) == plan, u
    assert u.canonical and all(w in u.canonical.split() for w in instruction.split()[1:] if w not in ("the",))


@pytest.mark.parametrize(
    "nonsense", ["sing a song about the moon", "what is the weather today", "tell me a joke", "dance with me"]
)
def test_nonsense_is_reported_low_confidence_with_the_phrase(grounder: Grounder, nonsense: str) -> None:
    u = grounder.ground(nonsense)
    assert u.low_confidence and u.phrase and u.phrase in nonsense, u


def test_training_instructions_are_understood(grounder: Grounder) -> None:
    for instruction, spans, _ in DEMOS:
        u = grounder.ground(instruction, spans)
        assert not u.low_confidence and u.confidence > 0.9, (instruction, u)


def test_masking_follows_the_referred_phrases_in_order() -> None:
    words = tokenize("put the red block and the blue block in the bin")
    masked, said, order = mask(words, [("red", "block"), ("blue", "block"), ("bin",)])
    assert masked == ["put", "{}", "in", "{}"]
    assert said[1] == "the red block and the blue block" and order[0] == ("red", "block")
    assert decode_frame(encode_frame(Frame("put {} in {}", IN))) == Frame("put {} in {}", IN)


def test_rewrites_keep_every_referred_phrase() -> None:
    import random

    text = "put the red block in the bin"
    rng = random.Random(0)
    for out in [*rewrites(text), *(rewrite(text, rng) for _ in range(50))]:
        w = " ".join(tokenize(out))
        assert "red block" in w and "bin" in w, out
    assert "in the bin , put the red block" in rewrites(text)
    assert "the red block : put it in the bin" in rewrites(text)


def _tiny_planner(kind: str) -> StepPlanner:
    text = TextConfig(kind=kind, dim=16, heads=2, layers=1, max_tokens=16)
    return StepPlanner(StepPlannerConfig(templates=(DONE, "press the {}"), text=text, layers=1, heads=2))


def test_checkpoints_record_their_encoder_and_refuse_the_other(tmp_path: Path, panda: object) -> None:
    from clapmpc.policy.learned import LearnedPlanner, check_text_encoder

    save_model(_tiny_planner("trainable"), tmp_path / "a")
    assert check_text_encoder(tmp_path / "a") == "trainable"
    with pytest.raises(EncoderMismatchError, match="'trainable' text encoder, not 'pretrained'"):
        check_text_encoder(tmp_path / "a", "pretrained")
    with pytest.raises(EncoderMismatchError, match="pretrained"):
        LearnedPlanner.load(tmp_path / "a", panda, text_encoder="pretrained")  # type: ignore[arg-type]
    save_model(_tiny_planner("pretrained"), tmp_path / "b")
    assert check_text_encoder(tmp_path / "b", "pretrained") == "pretrained"


def test_a_bad_instruction_is_a_one_line_error() -> None:
    from clapmpc.cli.run import MAX_INSTRUCTION, check_instruction

    assert check_instruction("  poke   the red button ", "learned") == "poke the red button"
    assert check_instruction(None, "oracle") is None
    for bad, planner, match in [
        ("   ", "learned", "empty"),
        ("x" * (MAX_INSTRUCTION + 1), "learned", "at most"),
        ("press\x00 it", "learned", "control character"),
        ("press the red button", "oracle", "only --planner learned"),
    ]:
        with pytest.raises(UsageError, match=match):
            check_instruction(bad, planner)


def test_a_low_confidence_episode_names_the_phrase_as_its_failure() -> None:
    from clapmpc.errors import LowConfidenceError
    from clapmpc.eval.episode import EpisodeRecord

    exc = LowConfidenceError("sing a song about the moon", 0.25, "sing a song about the moon")
    rec = EpisodeRecord.failed(exc, "press_button", 0, "L1", 0, "panda", "learned")
    assert rec.failure == "low_confidence" and "sing a song about the moon" in (rec.error or "")
    assert EpisodeRecord.failed(RuntimeError("x"), "press_button", 0, "L1", 0, "panda", "learned").failure == "error"


def test_the_frozen_part_is_left_out_of_some_training_texts_only(offline_backbone: tuple) -> None:
    enc = build_text_encoder(TextConfig(kind="pretrained", dim=16))
    texts = ["grasp the teal block"] * 64
    enc.eval()
    a, b = enc(texts), enc(texts)
    torch.testing.assert_close(a.words, b.words)  # at prediction every text reads both parts
    enc.train()
    enc.surface.eval()  # its own dropout aside
    torch.manual_seed(0)
    trained = enc(texts).words
    surface_only = enc.surface(texts).words
    left_out = [bool(torch.allclose(trained[i], surface_only[i])) for i in range(len(texts))]
    assert 10 < sum(left_out) < 54  # about half of them


def _logits(words: list[str], start: str, end: str) -> tuple[torch.Tensor, torch.Tensor]:
    """Pointer scores that favour ``start`` and, from any start, ``end`` (the first of each word)."""
    t = len(words)
    s_log = torch.zeros(t)
    s_log[words.index(start)] = 5.0
    e_log = torch.zeros(t, t)
    e_log[:, words.index(end)] = 5.0
    return s_log, e_log


@pytest.mark.parametrize(
    ("start", "end", "phrase"),
    [
        ("cylinder", "cylinder", "the orange cylinder"),  # a new colour cut off: the whole phrase
        ("cylinder", "block", "the orange cylinder"),  # carried on into the next object: cut at "on"
        ("the", "cylinder", "the orange cylinder"),  # a whole phrase already: as it is
        ("cyan", "block", "cyan block"),  # right after an article: a template with "the" before its slot
    ],
)
def test_the_pointer_span_is_snapped_to_a_whole_referred_phrase(start: str, end: str, phrase: str) -> None:
    words = tokenize("put the orange cylinder on the cyan block")
    s_log, e_log = _logits(words, start, end)
    s = words.index(start)
    e = words.index(end)
    if start == "cylinder" and end == "cylinder":
        s_log[1] = 1.0  # the article scores above the colour it never saw
    lo, hi = snap_to_phrase(words, s, e, s_log, e_log, 6)
    assert " ".join(words[lo : hi + 1]) == phrase


def test_pointable_phrases_never_hold_a_preposition_after_their_first_word() -> None:
    words = tokenize("build a tower: red block on green block, please")
    ok = pointable(words, 6)
    spans = {" ".join(words[s : e + 1]) for s in range(len(words)) for e in range(len(words)) if ok[s, e]}
    assert {"red block", "green block", "a tower", "tower"} <= spans
    assert not any(w in span.split() for span in spans for w in ("on", ",", ":"))
    assert "block" not in spans  # inside "red block": it starts further left
