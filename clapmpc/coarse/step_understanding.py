"""The step planner's understanding of an instruction: known frames at training, the check at prediction.

:func:`planner_frames` collects the known action frames (and referred phrases) of the training
demonstrations and their rewrites for the planner's config; :func:`understand` writes the plan of an
instruction and says how well it was understood (:mod:`clapmpc.coarse.understanding`).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import replace
from typing import Any

from clapmpc.coarse.rewrite import rewrites
from clapmpc.coarse.step_examples import StepExample
from clapmpc.coarse.step_templates import label_step
from clapmpc.coarse.text import tokenize
from clapmpc.coarse.understanding import MIN_TEMPLATE_PROB, Grounder, Understanding, decode_frame, known_frames


def planner_frames(planner: Any, examples: Sequence[StepExample]) -> tuple[tuple[str, ...], tuple[str, ...]]:
    """Encoded known frames and referred phrases of the demonstrations among ``examples``.

    Args:
        planner: a :class:`~clapmpc.coarse.step_planner.StepPlanner` (its templates label the plans).
        examples: training examples; each demonstration's done example carries its plan.
    """
    names = planner.config.templates
    demos = []
    for e in examples:
        if e.target is not None or not e.plan:
            continue
        inst = tokenize(e.instruction)[: planner.config.text.max_tokens]
        labels = [label_step(step, inst, names) for step in e.plan]
        if all(lab is not None for lab in labels):
            demos.append((e.instruction, planner.phrases(e), tuple(names[lab[0]] for lab in labels if lab)))
    return known_frames(demos, rewrites)


def planner_grounder(planner: Any) -> Grounder | None:
    """The grounder of a planner's known frames (None: no frames, or the hashed encoder, which has no backbone)."""
    cfg = planner.config
    found: Grounder | None = getattr(planner, "_grounder", None)
    if found is None and cfg.text.kind == "pretrained" and cfg.frames and cfg.entities:
        backbone = getattr(planner.text, "backbone", None)
        if backbone is not None:
            found = Grounder([decode_frame(f) for f in cfg.frames], cfg.entities, backbone.embed)
            planner._grounder = found
    return found


def understand(planner: Any, instruction: str, max_steps: int = 12) -> tuple[list[str], Understanding]:
    """The plan of an instruction and how well it was understood.

    Where the planner is unsure of a step's template (probability below ``MIN_TEMPLATE_PROB``)
    and the instruction's one clause is close to a known frame whose templates differ, the plan
    is written again from that frame filled with the instruction's referred phrases. Without a
    grounder (the hashed encoder) only the template probabilities count.

    Args:
        planner: a :class:`~clapmpc.coarse.step_planner.StepPlanner`.
        instruction: any text.
        max_steps: longest plan.
    """
    if not hasattr(planner, "rollout_scored"):  # a step planner that gives no scores: nothing to judge by
        return list(planner.rollout(instruction, max_steps)), Understanding()
    plan, templates, prob, spans = planner.rollout_scored(instruction, max_steps)
    grounder = planner_grounder(planner)
    if grounder is None:
        low = prob < MIN_TEMPLATE_PROB
        return plan, Understanding(round(prob, 4), low, instruction if low else "")
    u = grounder.ground(instruction, [s for s in spans if s])
    if u.low_confidence or prob >= MIN_TEMPLATE_PROB:
        return plan, u
    if u.canonical and tuple(templates) != grounder.template_plan(u.frame):
        again, _, prob2, _ = planner.rollout_scored(u.canonical, max_steps)
        if prob2 >= MIN_TEMPLATE_PROB:
            return again, u
    return plan, replace(u, low_confidence=True, phrase=instruction, confidence=round(min(u.confidence, prob), 4))
