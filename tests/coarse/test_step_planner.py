"""Step planner: examples from demonstration files, templates and spans, the model contract, learning."""

from __future__ import annotations

import json
from collections.abc import Iterable, Iterator
from pathlib import Path
from typing import Any

import h5py
import pytest
import torch
import torch._dynamo  # before any test renders: importing triton (optimizers do) after Mesa's EGL crashes

from clapmpc.coarse.metrics import evaluate_step_planner
from clapmpc.coarse.plan_order import support_first
from clapmpc.coarse.step_augment import compose, substitute
from clapmpc.coarse.step_examples import StepExample, demo_plans, step_examples
from clapmpc.coarse.step_planner import StepPlanner, StepPlannerConfig, examples_training_data
from clapmpc.coarse.step_templates import DONE, induce_templates, label_step, render
from clapmpc.coarse.text import TextConfig, tokenize
from clapmpc.coarse.train import TrainSettings, train_model
from clapmpc.errors import ConfigError, DatasetError
from clapmpc.robot.model import RobotModel
from clapmpc.schema import demo as S

# ---------------------------------------------------------------- test data from task specs


def spec_examples(level: str, seeds: Iterable[int], robot: RobotModel) -> list[StepExample]:
    """Planner examples straight from the task specs (instruction and plan texts only, no episodes)."""
    from clapmpc.sim.task import instantiate
    from clapmpc.sim.task_spec import available_families, find_family

    out: list[StepExample] = []
    seeds = list(seeds)
    for name in sorted(available_families()):
        family = find_family(name)
        if level not in family.levels():
            continue
        for v in family.variations_at(level):
            for seed in seeds:
                ti = instantiate(family, robot, v, seed)
                plan = tuple(ti.step_texts)
                for k in range(len(plan) + 1):
                    target = plan[k] if k < len(plan) else None
                    out.append(StepExample(ti.instruction, plan[:k], target, name, level, f"{name}:{v}:{seed}", plan))
    return out


@pytest.fixture(scope="module", autouse=True)
def _one_thread() -> Iterator[None]:
    # two cores are shared: one intra-op thread trains these tiny models faster than two
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


@pytest.fixture(scope="module")
def l1(panda: RobotModel) -> list[StepExample]:
    return spec_examples("L1", range(6), panda)


def small_config(examples: list[StepExample], **kw: object) -> StepPlannerConfig:
    text = TextConfig(dim=64, layers=1, heads=4, max_tokens=64)
    return StepPlannerConfig.from_examples(examples, text=text, layers=1, **kw)  # type: ignore[arg-type]


def fit(examples: list[StepExample], steps: int, config: StepPlannerConfig) -> StepPlanner:
    """A planner trained on ``examples`` by the one training loop (the planner's lr and schedule, batches of 32)."""
    torch.manual_seed(0)
    model = StepPlanner(config)
    settings = TrainSettings(steps=steps, batch_size=32, eval_every=steps)
    run = train_model(examples_training_data(model, examples, range(len(examples))), settings)
    assert run.finished and run.step == steps
    return model


# ---------------------------------------------------------------- reading demonstration files


def _write_demo(
    data: h5py.Group,
    i: int,
    instruction: str,
    success: bool,
    steps: list[tuple[str, str]],
    repeat: set[int] | None = None,
) -> None:
    """Key frames as the runtime writes them (memory before each step); steps in ``repeat`` span two key frames."""
    demo = data.create_group(f"{S.DEMO_PREFIX}{i}")
    demo.attrs.update({"instruction": instruction, "success": success, "task": "put_in_bin", "level": "L1"})
    memory: list[str] = []
    k = 0
    for j, (text, referred) in enumerate(steps):
        for _ in range(2 if j in (repeat or set()) else 1):
            intent = demo.create_group(f"{S.KEYFRAMES}/{k}/{S.INTENT}")
            attrs = {"step_text": text, "referred": referred, "primitive": "x", "memory": json.dumps(memory)}
            intent.attrs.update(attrs)
            k += 1
        memory = [*memory, text]


def test_step_examples_skip_retracts_and_failures_and_add_done(tmp_path: Path) -> None:
    path = tmp_path / "demos.h5"
    with h5py.File(path, "w") as f:
        data = f.create_group(S.DATA)
        data.attrs.update({"format_version": S.FORMAT_VERSION, "robot": "panda"})
        steps = [("grasp the red block", "obj/item"), ("move back", ""), ("put it in the bin", "container/bin")]
        _write_demo(data, 0, "put the red block in the bin", True, steps, repeat={2})
        _write_demo(data, 1, "put the blue block in the bin", False, [("grasp the blue block", "obj/item")])
    ex = step_examples([path])
    plan = ("grasp the red block", "put it in the bin")
    assert [(e.memory, e.target) for e in ex] == [((), plan[0]), (plan[:1], plan[1]), (plan, None)]
    assert all(e.plan == plan and e.task == "put_in_bin" and e.level == "L1" for e in ex)
    assert len(step_examples([path], successes_only=False)) == 4  # the failure's step, without a done
    assert demo_plans(ex) == [(ex[-1], plan)]


def test_step_examples_bad_files(tmp_path: Path) -> None:
    with pytest.raises(DatasetError, match="not found"):
        step_examples([tmp_path / "missing.h5"])
    path = tmp_path / "bad.h5"
    with h5py.File(path, "w") as f:
        data = f.create_group(S.DATA)
        data.attrs["format_version"] = S.FORMAT_VERSION
        data.create_group(f"{S.DEMO_PREFIX}0/{S.KEYFRAMES}/0/{S.INTENT}").attrs["step_text"] = "grasp"
        data[f"{S.DEMO_PREFIX}0"].attrs.update({"instruction": "x", "success": True})
    with pytest.raises(DatasetError, match="demo_0"):
        step_examples([path])


def test_step_examples_of_a_recorded_demonstration(tmp_path: Path) -> None:
    from clapmpc.eval.collect import collect

    path = tmp_path / "bin.h5"
    collect("put_in_bin", "panda", "L1", 1, path)
    ex = step_examples([path])
    assert [e.target for e in ex] == ["grasp the red block", "put it in the bin", None]
    assert ex[0].instruction and ex[-1].memory == ("grasp the red block", "put it in the bin")


# ---------------------------------------------------------------- templates and spans


def test_templates_are_induced_from_the_plans(l1: list[StepExample]) -> None:
    templates = induce_templates(l1)
    assert templates[0] == DONE
    assert {"grasp the {}", "put it in {}", "pull {} handle", "push {} in", "press {}"} <= set(templates)
    assert len(templates) <= 12  # one per kind of step, not one per object
    for e in l1:
        words = tokenize(e.instruction)
        label = label_step(e.target, words, templates)
        assert label is not None, e
        t, s, end = label
        if e.target is None:
            assert templates[t] == DONE
        else:
            assert render(templates[t], words[s : end + 1] if s >= 0 else []) == " ".join(tokenize(e.target))


def test_held_out_levels_are_expressible_with_l1_templates(l1: list[StepExample], panda: RobotModel) -> None:
    templates = induce_templates(l1)
    for level in ("L2", "L3", "L4"):
        for e in spec_examples(level, range(2), panda):
            if e.task in NOT_NAMED:
                continue
            assert label_step(e.target, tokenize(e.instruction), templates) is not None, e


# families whose step texts do not name the object as the instruction does
# ("swing the cabinet door open" → "pull the door handle"): no span of the instruction renders them
NOT_NAMED = {"open_door"}


def test_augmentations() -> None:
    a = StepExample("put the red block in the bin", (), "grasp the red block", plan=("grasp the red block", "x"))
    b = StepExample("press the blue button", (), "press the blue button", plan=("press the blue button",))
    c = compose(a, b, 2)
    assert c.instruction == "put the red block in the bin and press the blue button"
    assert c.memory == ("grasp the red block", "x") and c.target == "press the blue button"
    assert compose(a, b, 3).target is None
    s = substitute(a, "red", "zorp")
    assert s.instruction == "put the zorp block in the bin" and s.target == "grasp the zorp block"
    assert s.plan[0] == "grasp the zorp block"


# ---------------------------------------------------------------- model contract


def test_config_round_trip_and_validation(l1: list[StepExample]) -> None:
    cfg = small_config(l1)
    again = StepPlannerConfig.from_dict(json.loads(json.dumps(cfg.to_dict())))
    assert again == cfg
    with pytest.raises(ConfigError, match="unknown keys"):
        StepPlannerConfig.from_dict({**cfg.to_dict(), "extra": 1})
    with pytest.raises(ConfigError, match="first"):
        StepPlannerConfig(templates=("grasp the {}",))
    with pytest.raises(ConfigError, match="probability"):
        StepPlannerConfig(templates=(DONE,), compose_prob=2.0)


def test_contract_and_checkpoint_round_trip(l1: list[StepExample]) -> None:
    torch.manual_seed(0)
    model = StepPlanner(small_config(l1))
    assert model.name == "planner"
    batch = model.make_batch(l1[:5])
    loss, metrics = model(batch)
    assert loss.ndim == 0 and torch.isfinite(loss)
    assert {"template_acc", "span_acc", "step_acc"} <= set(metrics)
    assert all(isinstance(v, float) for v in metrics.values())
    loss.backward()
    model.eval()
    clone = StepPlanner(StepPlannerConfig.from_dict(model.config.to_dict()))
    clone.load_state_dict(model.state_dict())
    clone.eval()
    instr = "put the red block in the bin"
    assert clone.predict(instr, []) == model.predict(instr, [])
    out = model.predict_batch([instr, instr], [[], ["grasp the red block"]])
    assert all(o is None or isinstance(o, str) for o in out)


def test_make_batch_marks_targets_outside_the_vocabulary(l1: list[StepExample]) -> None:
    model = StepPlanner(small_config(l1)).eval()
    batch = model.make_batch([StepExample("wave at the camera", (), "wave at the camera please")])
    assert batch["template"].tolist() == [-100]
    loss, metrics = model(batch)
    assert float(loss.detach()) == 0.0 and metrics["labelled"] == 0.0


def test_overfits_a_tiny_batch(l1: list[StepExample]) -> None:
    torch.manual_seed(0)
    tiny = l1[::9][:8]
    model = StepPlanner(small_config(tiny, dropout=0.0, compose_prob=0.0, substitute_prob=0.0))
    opt = torch.optim.Adam(model.parameters(), lr=5e-3)
    batch = model.make_batch(tiny)
    first = float(model(batch)[0].detach())
    for _ in range(60):
        loss, metrics = model(batch)
        opt.zero_grad()
        loss.backward()
        opt.step()
    assert float(loss.detach()) < first / 10
    assert metrics["step_acc"] == 1.0


# ---------------------------------------------------------------- learning from L1


@pytest.fixture(scope="module")
def trained(l1: list[StepExample]) -> StepPlanner:
    return fit(l1, 300, small_config(l1))


def test_short_training_handles_unseen_colours_and_shapes(trained: StepPlanner) -> None:
    # "magenta" and "cylinder" never occur in L1: the pointer copies them from the instruction.
    instr = "put the magenta cylinder in the bin"
    assert trained.predict(instr, []) == "grasp the magenta cylinder"
    assert trained.predict(instr, ["grasp the magenta cylinder"]) == "put it in the bin"
    assert trained.predict(instr, ["grasp the magenta cylinder", "put it in the bin"]) is None
    assert trained.rollout("press the turquoise button") == ["press the turquoise button"]


def test_short_training_composes_conjoined_l1_tasks(trained: StepPlanner) -> None:
    # a two-task instruction never seen whole: the plan of each part, in order, then done
    plan = trained.rollout("put the green block in the bin and press the red button")
    assert plan == ["grasp the green block", "put it in the bin", "press the red button"]


@pytest.mark.slow
def test_training_on_l1_per_level(l1: list[StepExample], panda: RobotModel) -> None:
    held_out = [e for level in ("L2", "L3", "L4") for e in spec_examples(level, range(2), panda)]
    model = fit(l1, 1000, small_config(l1))
    val = evaluate_step_planner(model, held_out)
    assert evaluate_step_planner(model, l1)["L1"]["plan_acc"] > 0.95
    assert val["L2"]["step_acc"] > 0.9
    # L4 phrasings ("put A and B in the bin", "stack A on B and B on C") are not compositions the
    # L1 data shows; measured whole-plan accuracy is low (see the report), so only steps are checked
    assert val["L4"]["step_acc"] > 0.4


def test_whole_plans_are_also_scored_as_carried_out() -> None:
    """A tower spoken top down is written in that order; in support order it is built as demonstrated."""
    spoken = ["grasp the red block", "stack it on the green block",
              "grasp the green block", "stack it on the blue block"]  # fmt: skip
    built = [*spoken[2:], *spoken[:2]]
    instruction = "stack the red block on the green block and the green block on the blue block"

    class Spoken:
        def predict_batch(self, instructions: list[str], memories: list[tuple[str, ...]]) -> list[str | None]:
            return [spoken[len(m)] if len(m) < len(spoken) else None for m in memories]

        def rollout(self, instruction: str, max_steps: int) -> list[str]:
            return list(spoken)

    done = StepExample(instruction, tuple(built), None, "stack_three", "L4", "f:demo_0")
    primitive = {"grasp": "grasp", "stack": "place"}
    model: Any = Spoken()

    def order(plan: list[str]) -> list[str]:
        return support_first(plan, lambda s: primitive.get(s.split()[0]))

    scores = evaluate_step_planner(model, [done], order)
    assert scores["L4"]["plan_acc"] == 0.0 and scores["L4"]["ordered_plan_acc"] == 1.0
    assert "ordered_plan_acc" not in evaluate_step_planner(model, [done])["L4"]
