"""The held-out phrasings: disjoint from everything training reads, and valid for their families."""

from __future__ import annotations

import itertools
import random
import re
from pathlib import Path

import pytest

from clapmpc.coarse import plan_augment, rewrite
from clapmpc.errors import TaskSpecError, UnknownNameError
from clapmpc.robot.model import RobotModel
from clapmpc.sim.phrasing import held_out_templates, instruction_for, placeholders
from clapmpc.sim.task import instantiate, render
from clapmpc.sim.task_spec import available_families, find_family, load_family

N = 4  # words: no held-out phrase this long occurs in anything training reads


def _words(text: str) -> list[str]:
    return re.sub(r"[^a-z0-9{}_ ]", " ", text.lower()).split()


def _grams(text: str) -> set[tuple[str, ...]]:
    w = _words(text)
    return {tuple(w[i : i + N]) for i in range(len(w) - N + 1)}


def _training_texts() -> list[str]:
    """Every training instruction and step text, as templates and rendered for every variation,
    with the augmentation's sequences, *afters*, references back and coordinations of them, and
    every rewrite of :mod:`clapmpc.coarse.rewrite` (synonyms, fillers, word order, references)."""
    robot = RobotModel.from_name("panda")
    templates: list[str] = []
    rendered: list[str] = []
    for name in sorted(available_families()):
        family = find_family(name)
        texts = [*family.instructions, *(s.text for s in family.plan)]
        templates += texts
        for v in range(len(family.variations)):
            descriptions = instantiate(family, robot, v, 0).descriptions
            rendered += [render(t, descriptions) for t in texts]
            rendered += [r for t in family.instructions for r in rewrite.rewrites(render(t, descriptions))]
        rendered += [r for t in family.instructions for r in rewrite.rewrites(t)]
    out = templates + rendered
    instructions = templates  # compositions join the task files' forms, not their rewrites (StepPlanner.augment)
    forms = [*plan_augment.SEQUENCE_FORMS, *plan_augment.AFTER_FORMS]
    for a, b in itertools.product(instructions, repeat=2):
        out += [form.format(a=a, b=b) for form in forms]
        out.append(plan_augment.as_gerund(a) + " " + b)
    rng = random.Random(0)
    for text in instructions:
        for phrase in {tuple(w.split()) for w in re.findall(r"\{[a-z_]+\}", text)}:
            out.append(plan_augment.refer_back(text, phrase, rng))
    return out


def test_no_held_out_template_or_four_word_phrase_occurs_in_training() -> None:
    training = _training_texts()
    seen = set().union(*map(_grams, training))
    exact = {" ".join(_words(t)) for t in training}
    r = RobotModel.from_name("panda")
    for name in sorted(available_families()):
        family = find_family(name)
        for template in held_out_templates(family):
            assert " ".join(_words(template)) not in exact, (name, template)
            assert not _grams(template) & seen, (name, template, _grams(template) & seen)
        for v in range(len(family.variations)):  # rendered with real descriptions ("cabinet door" is two words)
            task = instantiate(family, r, v, 0)
            for template in held_out_templates(family):
                text = render(template, task.descriptions)
                shared = _grams(text) & seen
                assert not shared, (name, v, text, shared)


def test_every_family_has_held_out_templates_naming_its_entities() -> None:
    for name in sorted(available_families()):
        family = find_family(name)
        named = set.intersection(*(placeholders(t) for t in family.instructions))
        for template in held_out_templates(family):
            assert named <= placeholders(template) <= set(family.entity_names())


def test_an_episode_reads_its_held_out_instruction(panda: RobotModel) -> None:
    family = find_family("put_on")
    task = instantiate(family, panda, 0, 3)
    assert instruction_for(task, "train") == task.instruction
    text = instruction_for(task, "held_out")
    assert text != task.instruction and "{" not in text and task.descriptions["item"] in text
    assert instruction_for(task, "held_out") == text  # the same seed reads the same template
    with pytest.raises(UnknownNameError, match="held_out"):
        instruction_for(task, "casual")


def test_a_bad_held_out_file_names_the_file_and_the_family(tmp_path: Path) -> None:
    src = available_families()["put_on"]
    (tmp_path / "put_on.toml").write_text(src.read_text())
    family = load_family(tmp_path / "put_on.toml")
    with pytest.raises(TaskSpecError, match="no held-out phrasings"):
        held_out_templates(family)
    (tmp_path / "phrasings").mkdir()
    bad = tmp_path / "phrasings" / "held_out.toml"
    bad.write_text('[put_on]\ntemplates = ["move the {thing} somewhere"]\n')
    with pytest.raises(TaskSpecError, match=r"put_on\.templates\[0\]"):
        held_out_templates(family)
