"""Rewrites of training instructions that teach language rather than templates.

Rules of English, applied in code to the training instructions only (no file of held-out phrasings
is read): each keeps every referred phrase word for word, so the step planner's pointer labels
still find their spans, and changes what the task files never vary:

* **synonyms** — the verb that opens a clause is replaced by another one of the same action
  (``put`` → ``place``, ``press`` → ``push down``), particles included;
* **fillers** — politeness and time clauses around the command (``please``, ``when you are ready``);
* **word order** — a trailing place phrase moves to the front (``into the bin, drop the block``);
* **references** — the object is named first and referred to by ``it`` (``the block: put it in
  the bin``).

:func:`rewrites` lists every rewrite of a text (the test of the phrasing axis checks them against
the held-out phrasings); :func:`rewrite` draws one.
"""

from __future__ import annotations

import random
from collections.abc import Sequence

from clapmpc.coarse.text import tokenize

SYNONYMS: dict[str, tuple[str, ...]] = {
    "put": ("place", "move", "set", "transfer"),
    "place": ("put", "move", "set"),
    "set": ("put", "place"),
    "drop": ("put", "place", "deposit"),
    "press": ("push down", "depress", "activate"),
    "push": ("press", "push down"),
    "hit": ("press", "strike"),
    "open": ("pull open", "slide open"),
    "pull": ("drag", "tug"),
    "grasp": ("pick up", "grip"),
    "pick": ("collect",),
    "stack": ("put", "place"),
    "lift": ("pick up",),
}
"""Clause-opening verb → other verbs of the same action (generic English, no task file's words for it)."""

BEFORE = ("please", "now", "when you are ready,", "okay,")  # no "and": it marks two tasks in a row
AFTER = ("please", "now", "when you are ready", "thanks", "right away")
"""Filler clauses put before or after a command."""

PLACE_WORDS = frozenset({"in", "into", "inside", "on", "onto"})
CLAUSE_STARTS = frozenset({"and", "then", ",", ";", "first", "after"})


def _clause_verbs(words: Sequence[str]) -> list[int]:
    """Indices of the words that open a clause and have synonyms."""
    return [i for i, w in enumerate(words) if w in SYNONYMS and (i == 0 or words[i - 1] in CLAUSE_STARTS)]


def synonym_rewrites(text: str) -> list[str]:
    """The text with one clause-opening verb replaced by each of its synonyms."""
    w = tokenize(text)
    out = []
    for i in _clause_verbs(w):
        out += [" ".join([*w[:i], other, *w[i + 1 :]]) for other in SYNONYMS[w[i]]]
    return out


def filler_rewrites(text: str) -> list[str]:
    """The text with a filler clause before or after it."""
    t = " ".join(tokenize(text))
    return [f"{f} {t}" for f in BEFORE] + [f"{t} {f}" for f in AFTER]


def fronted(text: str) -> str | None:
    """A single command's last place phrase moved to the front (``put the x in the y`` → ``in the y, put the x``).

    None where the text has no such phrase, or more than one clause.
    """
    w = tokenize(text)
    if any(x in CLAUSE_STARTS for x in w):
        return None
    at = max((i for i, x in enumerate(w) if x in PLACE_WORDS and i + 1 < len(w) and w[i + 1] == "the"), default=-1)
    if at <= 1:
        return None
    return " ".join([*w[at:], ",", *w[:at]])


def referred(text: str) -> list[str]:
    """Reference rewrites of a single command on two objects: name the first, then refer to it.

    ``put the x in the y`` → ``the x : put it in the y``. (No ``and``: it marks two tasks in a row,
    see :mod:`clapmpc.coarse.plan_augment`; no ``this`` for ``the``: the step texts keep ``the``.)
    """
    w = tokenize(text)
    out: list[str] = []
    if any(x in CLAUSE_STARTS for x in w) or not w or w[0] not in SYNONYMS:
        return out
    at = next((i for i, x in enumerate(w) if x in PLACE_WORDS and i > 2 and w[1] == "the"), -1)
    if at < 0:
        return out
    thing, rest = w[1:at], w[at:]
    out.append(" ".join([*thing, ":", w[0], "it", *rest]))
    return out


def rewrites(text: str) -> list[str]:
    """Every single rewrite of ``text`` by the rules of this module (fillers over the others too)."""
    base = [*synonym_rewrites(text), *referred(text)]
    front = fronted(text)
    if front is not None:
        base.append(front)
    out = list(base)
    for t in [text, *base]:
        out += filler_rewrites(t)
    return list(dict.fromkeys(out))


def rewrite(text: str, rng: random.Random) -> str:
    """One rewrite drawn from the rules: a synonym, a reference or the order, then a filler, each by chance."""
    t = text
    options = [*synonym_rewrites(t), *referred(t)]
    front = fronted(t)
    if front is not None:
        options.append(front)
    if options and rng.random() < 0.8:
        t = rng.choice(options)
    if rng.random() < 0.5:
        t = rng.choice(filler_rewrites(t))
    return t
