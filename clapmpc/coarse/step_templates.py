"""The step planner's vocabulary: step templates induced from the training plans, labels, rendering.

A step is a *template* (``"grasp the {}"``, ``"put it in {}"``, ``"pull {} handle"`` …, and DONE)
plus a *pointer*: a start/end span over the instruction's words that fills the slot. Rendering is
the template with the span's words, so the planner can name objects it never saw in training.

Labels come from the data only: :func:`induce_templates` splits every step text of the training
plans at every span that also occurs in its instruction and keeps, per step, the split shared by
the most training steps. No rule looks at instructions at prediction time.
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Iterable, Sequence

from clapmpc.coarse.plan_augment import find_phrase
from clapmpc.coarse.step_examples import StepExample
from clapmpc.coarse.text import tokenize

DONE = "<done>"
SLOT = "{}"
IGNORE = -100
"""Label of a target outside the vocabulary, or of a span where the template has no slot."""


def _splits(step: list[str], instruction: list[str]) -> list[tuple[str, int, int]]:
    """Every (template, start, end) that renders ``step`` from a span of ``instruction`` (end inclusive)."""
    out = [(" ".join(step), IGNORE, IGNORE)]  # no slot
    for i in range(len(step)):
        for j in range(i + 1, len(step) + 1):
            if j - i == len(step):
                continue  # a template needs at least one literal word
            start = find_phrase(instruction, step[i:j])
            if start >= 0:
                out.append((" ".join([*step[:i], SLOT, *step[j:]]), start, start + j - i - 1))
    return out


def induce_templates(examples: Iterable[StepExample], max_tokens: int = 64) -> tuple[str, ...]:
    """Template vocabulary of the training plans, DONE first, then by how many steps each explains.

    For each step, every split into (template, instruction span) is a candidate; a template's
    score is the number of training steps it explains. Each step is labelled by its best
    candidate (most steps, then fewest literal words, then alphabetical) and only the templates
    some step uses are kept, in that order (the order is how :func:`label_step` breaks ties).
    """
    cands: list[list[str]] = []
    counts: Counter[str] = Counter()
    for e in examples:
        if e.target is None:
            continue
        temps = sorted({t for t, _, _ in _splits(tokenize(e.target), tokenize(e.instruction)[:max_tokens])})
        cands.append(temps)
        counts.update(temps)

    def key(t: str) -> tuple[int, int, str]:
        return (-counts[t], len(t.split(" ")) - (SLOT in t.split(" ")), t)

    used = {min(c, key=key) for c in cands}
    return (DONE, *sorted(used, key=key))


def label_step(target: str | None, instruction: list[str], templates: Sequence[str]) -> tuple[int, int, int] | None:
    """(template index, span start, span end) of a target under a vocabulary; None if it has none.

    ``start``/``end`` are word indices into ``instruction`` (end inclusive), ``IGNORE`` without slot.
    """
    if target is None:
        return (templates.index(DONE), IGNORE, IGNORE)
    found = {t: (s, e) for t, s, e in reversed(_splits(tokenize(target), instruction))}
    for i, t in enumerate(templates):
        if t in found:
            return (i, *found[t])
    return None


def render(template: str, words: Sequence[str]) -> str:
    """Fill a template's slot with words."""
    return " ".join(" ".join(words) if w == SLOT else w for w in template.split(" "))
