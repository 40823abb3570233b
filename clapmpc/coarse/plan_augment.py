"""Training augmentations of the step planner: new tasks composed from L1 demonstrations.

The planner only sees L1 plans, each one short task. To compose long tasks from them it is
trained on synthetic instructions built from two L1 demonstrations (or one) by a few generic
operations of English, each with the plan it implies:

* **sequence** — ``"a and b"``, ``"a and then b"``, ``"first a then b"``: plan of a, then of b;
* **after** — ``"b after <a as a gerund>"`` (``"after opening the drawer"``): plan of a, then of b;
* **coordination** — a referred noun phrase widened to two (``"put the red block and the green
  block in the bin"``): the plan, then the plan again for the second phrase;
* **binding and reference** — before a sequence or an *after*, b's last referred phrase may become
  a's first one (b then acts on what a acted on), and its later mention in the instruction is
  replaced by ``"it"``, or ``"in/into/inside the X"`` by ``"inside"``;
* **substitution** — a referred word replaced everywhere by a random letter string, so the
  pointer learns to copy by position rather than by word identity.

No operation looks at a task family, a level or a held-out instruction: they take the phrases to
bind, coordinate and refer to from the pointer labels of the demonstrations' own steps.
"""

from __future__ import annotations

import random
import string
from collections.abc import Sequence

from clapmpc.coarse.text import tokenize

SEQUENCE_FORMS = ("{a} and {b}", "{a} and then {b}", "first {a} then {b}")
AFTER_FORMS = ("{b} after {a}", "after {a} {b}")
CONTAINER_PREPOSITIONS = ("in", "into", "inside")


def replace_phrase(text: str, old: Sequence[str], new: Sequence[str]) -> str:
    """``text`` (normalized) with every occurrence of the word sequence ``old`` replaced by ``new``."""
    w, n, out, i = tokenize(text), len(old), [], 0
    while i < len(w):
        if n and w[i : i + n] == list(old):
            out += list(new)
            i += n
        else:
            out.append(w[i])
            i += 1
    return " ".join(out)


def find_phrase(w: Sequence[str], phrase: Sequence[str], start: int = 0) -> int:
    """First index ≥ ``start`` where ``phrase`` occurs in ``w``, or -1."""
    n = len(phrase)
    for i in range(start, len(w) - n + 1):
        if n and list(w[i : i + n]) == list(phrase):
            return i
    return -1


def gerund(verb: str) -> str:
    """The -ing form of an English verb (``open`` → ``opening``, ``put`` → ``putting``)."""
    vowels = "aeiou"
    if verb.endswith("ie"):
        return verb[:-2] + "ying"
    if verb.endswith("e") and not verb.endswith("ee") and len(verb) > 2:
        return verb[:-1] + "ing"
    groups = sum(1 for i, c in enumerate(verb) if c in vowels and (i == 0 or verb[i - 1] not in vowels))
    if (
        groups == 1
        and len(verb) >= 3
        and verb[-1] not in vowels + "wxy"
        and verb[-2] in vowels
        and verb[-3] not in vowels
    ):
        return verb + verb[-1] + "ing"
    return verb + "ing"


def as_gerund(instruction: str) -> str:
    """An imperative clause as a gerund clause (``open the drawer`` → ``opening the drawer``)."""
    w = tokenize(instruction)
    return " ".join([gerund(w[0]), *w[1:]]) if w else ""


def pseudo_word(rng: random.Random) -> str:
    return "".join(rng.choice(string.ascii_lowercase) for _ in range(rng.randint(3, 8)))


def refer_back(instruction: str, phrase: Sequence[str], rng: random.Random) -> str:
    """The instruction with the *last* mention of ``the <phrase>`` (when it has two) referred to.

    ``in/into/inside the X`` becomes ``inside``; any other mention becomes ``it``.
    """
    w = tokenize(instruction)
    target = ["the", *phrase]
    hits, i = [], find_phrase(w, target)
    while i >= 0:
        hits.append(i)
        i = find_phrase(w, target, i + 1)
    if len(hits) < 2:
        return instruction
    i = hits[-1]
    if i > 0 and w[i - 1] in CONTAINER_PREPOSITIONS and rng.random() < 0.5:
        return " ".join([*w[: i - 1], "inside", *w[i + len(target) :]])
    return " ".join([*w[:i], "it", *w[i + len(target) :]])


Task = tuple[str, tuple[str, ...]]  # (instruction, plan)
Phrases = Sequence[tuple[str, ...]]  # the referred phrase of each plan step (empty: none)


def sequence(a: Task, b: Task, rng: random.Random) -> Task:
    """``"a and b"`` and its variants: the plan of a, then the plan of b."""
    form = rng.choice(SEQUENCE_FORMS)
    return form.format(a=a[0], b=b[0]), (*a[1], *b[1])


def after(a: Task, b: Task, rng: random.Random) -> Task:
    """``"b after <a as a gerund>"`` and its variant: the plan of a, then the plan of b."""
    form = rng.choice(AFTER_FORMS)
    return form.format(a=as_gerund(a[0]), b=b[0]), (*a[1], *b[1])


def bind(b: Task, pa: Phrases, pb: Phrases) -> tuple[Task, tuple[str, ...]]:
    """b acting on a's first referred phrase instead of its own last one; and that phrase.

    Returns b unchanged and ``()`` where either has no referred phrase or they are the same.
    """
    src = next((p for p in reversed(pb) if p), ())
    dst = next((p for p in pa if p), ())
    if not src or not dst or src == dst:
        return b, ()
    return (replace_phrase(b[0], src, dst), tuple(replace_phrase(s, src, dst) for s in b[1])), dst


def coordinate(e: Task, pe: Phrases, pool: Sequence[tuple[str, ...]], rng: random.Random) -> Task | None:
    """The first referred phrase widened to two (``"the red block and the green block"``).

    The second phrase is one of ``pool`` with the same head noun (or the first with a new
    modifier word); the plan is carried out for the first phrase, then again for the second.
    None where the instruction does not mention its first step's phrase as ``the <phrase>``.
    """
    first = next((p for p in pe if p), ())
    w = tokenize(e[0])
    at = find_phrase(w, ["the", *first]) if first else -1
    if at < 0:
        return None
    same_head = [p for p in pool if p and p[-1] == first[-1] and p != first and find_phrase(w, p) < 0]
    second = rng.choice(same_head) if same_head else (pseudo_word(rng), *first[1:])
    both = ["both"] if rng.random() < 0.3 else []
    widened = [*both, "the", *first, "and", "the", *second]
    instruction = " ".join([*w[:at], *widened, *w[at + 1 + len(first) :]])
    return instruction, (*e[1], *(replace_phrase(s, first, second) for s in e[1]))


def compose_tasks(a: Task, pa: Phrases, b: Task, pb: Phrases, rng: random.Random, bind_prob: float = 0.5) -> Task:
    """A sequence or an *after* of two tasks, b bound to a's phrase and referring back with ``bind_prob``."""
    phrase: tuple[str, ...] = ()
    if rng.random() < bind_prob:
        b, phrase = bind(b, pa, pb)
    task = after(a, b, rng) if rng.random() < 0.5 else sequence(a, b, rng)
    if phrase:
        task = (refer_back(task[0], phrase, rng), task[1])
    return task
