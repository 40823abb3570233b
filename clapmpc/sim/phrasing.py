"""The phrasing axis of the suite: the task files' instructions (``train``) or held-out ones.

Held-out templates live in ``phrasings/held_out.toml`` next to the task files, one list per family
(``[put_on] templates = [...]``), with the family's own placeholders. They are used only for
evaluation (``clapmpc eval --phrasing held_out``): no training path reads them. A test checks that
they share no template, and no phrase of four or more words, with any training instruction, step
text or augmentation.
"""

from __future__ import annotations

import re
import tomllib
from functools import cache
from pathlib import Path

import numpy as np

from clapmpc.errors import TaskSpecError, UnknownNameError
from clapmpc.sim.task import TaskInstance, render
from clapmpc.sim.task_spec import TaskFamily

PHRASINGS = ("train", "held_out")
HELD_OUT_FILE = Path("phrasings") / "held_out.toml"
_PLACEHOLDER = re.compile(r"\{([a-z_][a-z0-9_]*)\}")


def check_phrasing(name: str) -> str:
    """``name`` if it is one of :data:`PHRASINGS`; else UnknownNameError."""
    if name not in PHRASINGS:
        raise UnknownNameError("phrasing", name, list(PHRASINGS))
    return name


def placeholders(template: str) -> set[str]:
    return set(_PLACEHOLDER.findall(template))


@cache
def _read(path: Path) -> dict[str, object]:
    try:
        return tomllib.loads(path.read_text())
    except (OSError, UnicodeDecodeError, tomllib.TOMLDecodeError, RecursionError) as exc:
        raise TaskSpecError(f"cannot read the held-out phrasings: {exc}", file=path) from None


def held_out_templates(family: TaskFamily) -> tuple[str, ...]:
    """The family's held-out instruction templates, checked against its entities.

    Raises:
        TaskSpecError: no file or no entry for the family, an empty list, or a template whose
            placeholders are not the family's entities or leave out one its instructions name.
    """
    if family.spec_path is None:
        raise TaskSpecError(f"task family {family.family!r} has no file, so no held-out phrasings")
    path = Path(family.spec_path).parent / HELD_OUT_FILE
    if not path.is_file():
        raise TaskSpecError(f"no held-out phrasings for task family {family.family!r}", file=path)
    entry = _read(path).get(family.family)
    field = f"{family.family}.templates"
    templates = entry.get("templates") if isinstance(entry, dict) else None
    if not isinstance(templates, list) or not templates or not all(isinstance(t, str) and t.strip() for t in templates):
        raise TaskSpecError("expected a non-empty list of non-empty instruction templates", file=path, field=field)
    known = set(family.entity_names())
    named = set.intersection(*(placeholders(t) for t in family.instructions))  # what every instruction names
    for k, template in enumerate(templates):
        used = placeholders(template)
        if used - known or named - used:
            raise TaskSpecError(
                f"template {template!r} names {sorted(used)}; expected the family's entities {sorted(known)}, "
                f"including {sorted(named)}",
                file=path,
                field=f"{field}[{k}]",
            )
    return tuple(templates)


def instruction_for(task: TaskInstance, phrasing: str) -> str:
    """The episode's instruction: the task's own (``train``) or a held-out template rendered for its scene.

    The held-out template is picked by the task's seed, so an episode always reads the same one.
    """
    if check_phrasing(phrasing) == "train":
        return task.instruction
    templates = held_out_templates(task.family)
    pick = int(np.random.default_rng([task.seed, 7]).integers(len(templates)))
    return render(templates[pick], task.descriptions)
