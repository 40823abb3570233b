"""Whether the planner understood an instruction: its clauses grounded to the training tasks' action frames.

An instruction is read as *action frames* and *referred phrases*. The referred phrases are spans of
the instruction (the ones the step planner's pointer chose, or noun phrases after an article);
masking each as ``the thing`` leaves the frame (``toss the thing into the thing``). The training
demonstrations give the known frames, each with the step templates of its plan; with the
rewrites of :mod:`clapmpc.coarse.rewrite` they are the planner's vocabulary of actions
(:attr:`~clapmpc.coarse.step_planner.StepPlannerConfig.frames`).

Every clause of the instruction is compared with the known frames by the cosine similarity of
their sentence embeddings in the frozen pretrained encoder (:mod:`clapmpc.coarse.frozen_text`).
A clause whose best similarity is below :data:`MIN_SIMILARITY` is the phrase the planner could not
ground, and the instruction is ``low_confidence``. A one-clause instruction whose best frame is
close also names the action to do in words the planner knows: the frame's template with the
instruction's own referred phrases (:attr:`Understanding.canonical`), so a new verb for a known
action still maps to it.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass

import torch

from clapmpc.coarse.text import tokenize
from clapmpc.errors import ConfigError

MIN_SIMILARITY = 0.55  # cosine similarity [-1, 1] of a clause to its nearest known frame
MIN_ENTITY_SIMILARITY = 0.3  # of a referred phrase to its nearest known one (objects the training named)
MIN_TEMPLATE_PROB = 0.5  # the step planner's probability of a step's template, below which it is unsure
THING = ("the", "thing")
SLOT = "{}"
DETERMINERS = frozenset({"the", "a", "an", "this", "that", "these", "those", "my", "your", "both"})
BREAKS = frozenset({",", ";", ".", ":", "and", "then", "after", "afterwards", "once", "first", "before", "so"})
FILLERS: tuple[tuple[str, ...], ...] = tuple(
    tuple(f.split())
    for f in (
        "could you", "can you", "would you", "will you", "please", "kindly", "for me", "thanks", "thank you",
        "now", "go ahead and", "when you are ready", "okay", "right away", "i want you to", "i would like you to",
    )
)  # fmt: skip
"""Politeness and time words that carry no action: left out of a clause before it is compared."""
NOUN_STOPS = DETERMINERS | BREAKS | frozenset({"in", "into", "inside", "on", "onto", "to", "of", "at", "from",
                                               "with", "for", "it", "up", "out", "off", "open", "shut", "please",
                                               "is", "are", "be", "by", "next", "upon", "over", "under",
                                               "about", "near", "beside", "behind", "around", "down", "away",
                                               "back", "too", "again", "toward", "towards", "through"})  # fmt: skip
MAX_NOUN_WORDS = 4


@dataclass(frozen=True)
class Frame:
    """A known action frame: its words with ``{}`` where a referred phrase goes, and the plan's step templates."""

    text: str
    templates: tuple[str, ...]

    def masked(self) -> str:
        """The frame as compared: fillers left out, each slot read as ``the thing``."""
        return as_compared(_strip_fillers(self.text.split()))


@dataclass(frozen=True)
class Understanding:
    """How well an instruction was understood.

    Attributes:
        confidence: the lowest clause similarity (1.0 where nothing was compared).
        low_confidence: the planner is not sure what the instruction asks.
        phrase: the clause (or step) it could not ground ("" when it understood).
        frame: the nearest known frame of a one-clause instruction ("" otherwise).
        canonical: that frame filled with the instruction's referred phrases, where their number fits ("" else).
        clauses: (clause as compared, its best similarity) of every clause.
    """

    confidence: float = 1.0
    low_confidence: bool = False
    phrase: str = ""
    frame: str = ""
    canonical: str = ""
    clauses: tuple[tuple[str, float], ...] = ()


def _strip_fillers(words: list[str]) -> list[str]:
    out, i = [], 0
    while i < len(words):
        hit = next((f for f in FILLERS if tuple(words[i : i + len(f)]) == f), None)
        if hit is None:
            out.append(words[i])
            i += 1
        else:
            i += len(hit)
    return out


def _bare_words(phrase: Sequence[str]) -> tuple[str, ...]:
    """A referred phrase without its leading articles (``the red block`` → ``red block``)."""
    words = tuple(phrase)
    while words[:1] and words[0] in DETERMINERS:
        words = words[1:]
    return words


def _bare(phrase: str) -> str:
    return " ".join(_bare_words(phrase.split())) or phrase


def noun_phrases(words: Sequence[str]) -> list[tuple[str, ...]]:
    """Phrases that follow an article, up to a preposition, conjunction or punctuation (``the red block``)."""
    out = []
    for i, w in enumerate(words):
        if w not in DETERMINERS:
            continue
        j = i + 1
        while j < len(words) and words[j] not in NOUN_STOPS and j - i <= MAX_NOUN_WORDS:
            j += 1
        if j > i + 1:
            out.append(tuple(words[i + 1 : j]))
    return out


def pointable(words: Sequence[str], max_span: int) -> torch.Tensor:
    """Which spans ``[start, end]`` of ``words`` may be a step's referred phrase, (T, T) bool.

    A referred phrase names an object, as the training's step texts do (``the red block``): it
    starts at an article, right after one, or after a preposition, conjunction or punctuation (or at
    the first word), holds no preposition, conjunction or punctuation after its first word, and is at
    most ``max_span`` words long.
    """
    t = len(words)
    ok = torch.zeros(t, t, dtype=torch.bool)
    for s, w in enumerate(words):
        if w in NOUN_STOPS and w not in DETERMINERS:
            continue
        if w not in DETERMINERS and s > 0 and words[s - 1] not in NOUN_STOPS:
            continue  # inside a phrase: it starts further left
        for e in range(s, min(t, s + max_span)):
            if e > s and words[e] in NOUN_STOPS:
                break
            ok[s, e] = True
    return ok


def snap_to_phrase(
    words: Sequence[str], start: int, end: int, start_logits: torch.Tensor, end_logits: torch.Tensor, max_span: int
) -> tuple[int, int]:
    """The pointer's span ``[start, end]`` made a whole referred phrase (:func:`pointable`), where it is not one.

    A word the training never saw in an object's name can pull the pointer inside the phrase or
    across into the next one (``grasp cylinder`` or ``grasp cylinder on the cyan block`` for *the
    orange cylinder*). The phrase kept is the one the pointer's start lies in: it starts where the
    pointer scores highest among that phrase's possible starts (with or without its article, as the
    training's templates have it) and ends where the end scores given the pointer's start are
    highest, at or after that start. A start on a preposition or a conjunction is left as it is.

    Args:
        start_logits: (T,) the pointer's start scores; ``end_logits``: (T_start, T_end) its end
            scores given each start.
    """
    ok = pointable(words, max_span)
    if bool(ok[start, end]):
        return start, end
    starts = [k for k in range(start + 1) if ok[k, start]]
    if not starts:
        return start, end
    first = max(starts, key=lambda k: float(start_logits[k]))
    ends = [k for k in range(start, len(words)) if ok[first, k]]
    return first, max(ends, key=lambda k: float(end_logits[start, k]))


def mask(
    words: Sequence[str], spans: Sequence[tuple[str, ...]], fallback: Sequence[tuple[str, ...]] = ()
) -> tuple[list[str], list[str], list[tuple[str, ...]]]:
    """The words with every span (and its article) as ``{}``, what each word stands for, and the spans in order.

    Scans left to right, taking the longest of ``spans`` that starts at a word (or after its
    article), else the longest of ``fallback``; two slots joined by ``and`` become one (coordination).
    """
    known = sorted({b for s in spans if (b := _bare_words(s))}, key=len, reverse=True)
    known += sorted({b for s in fallback if (b := _bare_words(s))} - set(known), key=len, reverse=True)
    out: list[str] = []
    said: list[str] = []
    order: list[tuple[str, ...]] = []
    i = 0
    while i < len(words):
        lo = i + 1 if words[i] in DETERMINERS else i  # a phrase with or without its article
        span = next((s for s in known if tuple(words[lo : lo + len(s)]) == s), None)
        if span is None:
            out.append(words[i])
            said.append(words[i])
            i += 1
            continue
        if span not in order:
            order.append(span)
        text = " ".join(words[i : lo + len(span)])
        if len(out) >= 2 and out[-1] == "and" and out[-2] == SLOT:
            out.pop()
            said[-2:] = [f"{said[-2]} and {text}"]
        else:
            out.append(SLOT)
            said.append(text)
        i = lo + len(span)
    return out, said, order


def clauses(words: Sequence[str], said: Sequence[str]) -> list[tuple[list[str], str]]:
    """The masked words split at clause breaks (commas, ``and``, ``then`` …), fillers left out, empty ones
    dropped; each with its original text."""
    out: list[tuple[list[str], list[str]]] = [([], [])]
    for w, s in zip(words, said, strict=True):
        if w in BREAKS:
            out.append(([], []))
        else:
            out[-1][0].append(w)
            out[-1][1].append(s)
    kept = [(_strip_fillers(c), " ".join(s)) for c, s in out]
    return [(c, s) for c, s in kept if any(x not in (SLOT, "it") for x in c)]


def as_compared(clause: Sequence[str]) -> str:
    """A clause as embedded: slots read as ``the thing``."""
    return " ".join(" ".join(THING) if w == SLOT else w for w in clause)


def fill(frame: str, spans: Sequence[tuple[str, ...]]) -> str:
    """A frame's slots filled with spans in order (``""`` where their numbers differ)."""
    parts = frame.split()
    if parts.count(SLOT) != len(spans):
        return ""
    it = iter(spans)
    out = []
    for p in parts:
        span = next(it) if p == SLOT else ()
        out.append(" ".join(span if span[:1] and span[0] in DETERMINERS else ("the", *span)) if p == SLOT else p)
    return " ".join(out)


def frame_of(instruction: str, phrases: Sequence[tuple[str, ...]]) -> str:
    """The frame of a training instruction whose plan points at ``phrases`` (``put {} in {}``), fillers left out."""
    words = _strip_fillers(mask(tokenize(instruction), list(phrases))[0])
    while words and words[0] in BREAKS:  # what a filler left at the front ("when you are ready, …")
        words = words[1:]
    return " ".join(words)


class Grounder:
    """Compares the clauses of an instruction with known frames, and its referred phrases with known ones.

    Args:
        frames: the known frames.
        entities: referred phrases of the training plans (``red block``, ``bin``).
        embed: texts → (B, W) L2-normalized sentence embeddings (``FrozenText.embed``).
        min_similarity: below it a clause is not understood.
        min_entity_similarity: below it a referred phrase is not understood.
    """

    def __init__(
        self,
        frames: Sequence[Frame],
        entities: Sequence[str],
        embed: Callable[[list[str]], torch.Tensor],
        min_similarity: float = MIN_SIMILARITY,
        min_entity_similarity: float = MIN_ENTITY_SIMILARITY,
    ):
        if not frames or not entities:
            raise ConfigError(f"Grounder: expected known frames and entities, got {len(frames)} and {len(entities)}")
        self.frames = list(frames)
        self.entities = list(entities)
        self.embed = embed
        self.min_similarity = float(min_similarity)
        self.min_entity_similarity = float(min_entity_similarity)

    def __repr__(self) -> str:
        return (
            f"Grounder(frames={len(self.frames)}, entities={len(self.entities)}, "
            f"min_similarity={self.min_similarity}, min_entity_similarity={self.min_entity_similarity})"
        )

    def _best(self, texts: list[str], known: list[str]) -> tuple[torch.Tensor, torch.Tensor]:
        """Best similarity of each text to the known ones, and which."""
        emb = self.embed([*texts, *known])
        return (emb[: len(texts)] @ emb[len(texts) :].T).max(dim=1)

    def ground(self, instruction: str, spans: Sequence[tuple[str, ...]] = ()) -> Understanding:
        """How well ``instruction`` is understood, its referred phrases being ``spans`` (and noun phrases)."""
        words = tokenize(instruction)
        masked, said, order = mask(words, spans, () if spans else noun_phrases(words))
        parts = clauses(masked, said)
        if not parts:
            return Understanding(0.0, True, instruction.strip() or "(empty)")
        if spans:  # the phrases the planner acts on are the ones to check
            acted = {_bare_words(s) for s in spans}
            order = [s for s in order if s in acted]
        texts = [as_compared(c) for c, _ in parts]
        best, which = self._best(texts, [f.masked() for f in self.frames])
        scores = tuple((t, round(float(s), 4)) for t, s in zip(texts, best.tolist(), strict=True))
        worst = int(best.argmin())
        confidence = float(best[worst])
        phrase = parts[worst][1] if confidence < self.min_similarity else ""
        if order and not phrase:
            named = [_bare(" ".join(s)) for s in order]
            ent, _ = self._best(named, [_bare(e) for e in self.entities])
            k = int(ent.argmin())
            if float(ent[k]) < self.min_entity_similarity:
                phrase, confidence = named[k], min(confidence, float(ent[k]))
        if phrase:
            return Understanding(round(confidence, 4), True, phrase, clauses=scores)
        frame = canonical = ""
        if len(parts) == 1:
            frame = self.frames[int(which[0])].text
            canonical = fill(frame, order)
        return Understanding(round(confidence, 4), False, "", frame, canonical, scores)

    def template_plan(self, frame: str) -> tuple[str, ...]:
        """The step templates of the known frame ``frame`` (empty if it is not one)."""
        return next((f.templates for f in self.frames if f.text == frame), ())


FRAME_SEPARATOR = " => "
TEMPLATE_SEPARATOR = " | "


def encode_frame(frame: Frame) -> str:
    """A frame as one string of a config (``put {} in {} => grasp the {} | put it in the {}``)."""
    return frame.text + FRAME_SEPARATOR + TEMPLATE_SEPARATOR.join(frame.templates)


def decode_frame(text: str) -> Frame:
    """The frame of :func:`encode_frame`'s string.

    Raises:
        ConfigError: the string lacks the separator.
    """
    if FRAME_SEPARATOR not in text:
        raise ConfigError(f"known frame {text!r}: expected '<frame>{FRAME_SEPARATOR}<templates>'")
    words, templates = text.split(FRAME_SEPARATOR, 1)
    return Frame(words, tuple(templates.split(TEMPLATE_SEPARATOR)) if templates else ())


def known_frames(
    demos: Sequence[tuple[str, Sequence[tuple[str, ...]], tuple[str, ...]]], rewrites: Callable[[str], list[str]]
) -> tuple[tuple[str, ...], tuple[str, ...]]:
    """Encoded frames and referred phrases of training demonstrations.

    Only phrasings that name the objects in the order the plan acts on them are frames (a frame's
    slots are filled in the order the instruction names its phrases): ``in {} , put {}`` is not one.

    Args:
        demos: (instruction, the phrase each plan step points at, the plan's step templates).
        rewrites: more phrasings of an instruction that keep its phrases (:func:`clapmpc.coarse.rewrite.rewrites`).
    """
    frames: dict[str, None] = {}
    entities: dict[str, None] = {}
    for instruction, phrases, templates in demos:
        spans = [p for p in phrases if p]
        entities.update(dict.fromkeys(" ".join(_bare_words(p)) for p in spans))
        in_plan = list(dict.fromkeys(_bare_words(p) for p in spans))
        for text in (instruction, *rewrites(instruction)):
            if mask(tokenize(text), spans)[2] != in_plan:  # slots filled in textual order must keep their roles
                continue
            frames[encode_frame(Frame(frame_of(text, spans), templates))] = None
    return tuple(sorted(frames)), tuple(sorted(entities))
