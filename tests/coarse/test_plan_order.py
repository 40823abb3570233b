"""Support order: towers are built from the bottom whatever order they are spoken in."""

from __future__ import annotations

from clapmpc.coarse.plan_order import support_first


def primitive_of(step: str) -> str | None:
    verb = step.split()[0]
    return {"grasp": "grasp", "stack": "place", "place": "place", "put": "place", "pull": "pull"}.get(verb)


def test_a_tower_spoken_top_down_is_built_bottom_up() -> None:
    spoken = ["grasp the red block", "stack it on the green block",
              "grasp the green block", "place it on the blue block"]  # fmt: skip
    assert support_first(spoken, primitive_of) == [
        "grasp the green block", "place it on the blue block", "grasp the red block", "stack it on the green block",
    ]  # fmt: skip
    four = ["grasp the a block", "stack it on the b block", "grasp the b block", "stack it on the c block",
            "grasp the c block", "stack it on the d block"]  # fmt: skip
    built = support_first(four, primitive_of)
    assert built[::2] == ["grasp the c block", "grasp the b block", "grasp the a block"]


def test_plans_already_in_order_and_other_steps_stay_as_written() -> None:
    plans = [
        ["grasp the green block", "stack it on the blue block", "grasp the red block", "stack it on the green block"],
        ["pull the drawer handle", "grasp the red block", "put it in the drawer"],
        ["grasp the red block", "put it in the bin", "grasp the blue block", "put it in the bin"],
        ["grasp the red block", "stack it on the blue block", "grasp the blue block", "stack it on the red block"],
        [],
    ]  # the fourth is a cycle: no order can satisfy it
    for plan in plans:
        assert support_first(plan, primitive_of) == plan
