"""The step planner's composition augmentations: generic English operations on L1 tasks."""

from __future__ import annotations

import random

import pytest

from clapmpc.coarse.plan_augment import (
    as_gerund,
    bind,
    compose_tasks,
    coordinate,
    gerund,
    refer_back,
    replace_phrase,
)

DRAWER = ("open the bottom drawer", ("pull the bottom drawer handle",))
DRAWER_PHRASES = [("bottom", "drawer")]
BIN = ("place the red block inside the bin", ("grasp the red block", "put it in the bin"))
BIN_PHRASES = [("red", "block"), ("bin",)]


@pytest.mark.parametrize(
    ("verb", "expected"),
    [("open", "opening"), ("put", "putting"), ("close", "closing"), ("push", "pushing"), ("grab", "grabbing"),
     ("press", "pressing"), ("lift", "lifting"), ("see", "seeing"), ("tie", "tying")],
)  # fmt: skip
def test_gerund(verb: str, expected: str) -> None:
    assert gerund(verb) == expected
    assert as_gerund(f"{verb} the box") == f"{expected} the box"


def test_replace_phrase_replaces_whole_word_sequences_only() -> None:
    text = "put the red block on the red blocks"
    assert replace_phrase(text, ["red", "block"], ["x"]) == "put the x on the red blocks"


def test_refer_back_replaces_only_the_second_mention() -> None:
    rng = random.Random(0)
    text = "open the bottom drawer and put the red block in the bottom drawer"
    seen = {refer_back(text, ("bottom", "drawer"), rng) for _ in range(20)}
    assert seen == {
        "open the bottom drawer and put the red block in it",
        "open the bottom drawer and put the red block inside",
    }
    assert refer_back("push the red button", ("red", "button"), rng) == "push the red button"  # one mention


def test_bind_makes_the_second_task_act_on_the_first_tasks_object() -> None:
    task, phrase = bind(BIN, DRAWER_PHRASES, BIN_PHRASES)
    assert phrase == ("bottom", "drawer")
    assert task[0] == "place the red block inside the bottom drawer"
    assert task[1] == ("grasp the red block", "put it in the bottom drawer")
    assert bind(BIN, [()], BIN_PHRASES) == (BIN, ())  # nothing to bind to


def test_compositions_keep_the_plan_in_the_order_of_execution() -> None:
    rng = random.Random(1)
    forms = set()
    for _ in range(60):
        instruction, plan = compose_tasks(DRAWER, DRAWER_PHRASES, BIN, BIN_PHRASES, rng, bind_prob=1.0)
        assert plan == ("pull the bottom drawer handle", "grasp the red block", "put it in the bottom drawer")
        assert instruction.count("bottom drawer") == 1  # the second mention is referred to
        forms.add(instruction)
    assert "place the red block inside the bottom drawer after opening it" in forms
    assert "open the bottom drawer and place the red block inside" in forms
    instruction, plan = compose_tasks(DRAWER, DRAWER_PHRASES, BIN, BIN_PHRASES, rng, bind_prob=0.0)
    assert plan == (*DRAWER[1], *BIN[1]) and "bin" in instruction


def test_coordination_repeats_the_plan_for_the_second_phrase() -> None:
    rng = random.Random(0)
    task = coordinate(BIN, BIN_PHRASES, [("green", "block"), ("blue", "button")], rng)
    assert task is not None
    instruction, plan = task
    assert instruction.endswith("the red block and the green block inside the bin")
    assert plan == ("grasp the red block", "put it in the bin", "grasp the green block", "put it in the bin")
    # without a phrase of the same head noun, the second phrase gets a new modifier word
    instruction, plan = coordinate(BIN, BIN_PHRASES, [], rng) or ("", ())
    second = plan[2].split()[2]
    assert plan[2].endswith(f"{second} block") and f"and the {second} block" in instruction
    assert coordinate(("press it", ("press the red button",)), [("red", "button")], [], rng) is None
