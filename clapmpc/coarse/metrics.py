"""Offline metrics of a learned planner's models on demonstration files, per level.

* planner: next-step accuracy (given the true memory) and whole-plan accuracy (rolled out on
  its own predictions), :func:`evaluate_step_planner`;
* keypoint: error of the lifted 3D keypoint against the label target [cm] (mean, median);
* mask: IoU of the predicted top-view mask (probability ≥ 0.5) with the referred entity's;
* tokens: accuracy of the macro tokens that have a label.
"""

from __future__ import annotations

from collections import defaultdict
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import torch

from clapmpc.coarse.checkpoint import load_model
from clapmpc.coarse.dataset import PreparedKeyframes, TokenSettings
from clapmpc.coarse.step_examples import StepExample, demo_plans
from clapmpc.coarse.text import normalize
from clapmpc.data.labels import TARGET
from clapmpc.errors import CheckpointError
from clapmpc.geometry.lifting import lift_heatmaps
from clapmpc.geometry.workspace import DEFAULT_WORKSPACE
from clapmpc.schema import batch as K

if TYPE_CHECKING:
    from clapmpc.coarse.step_planner import StepPlanner

BATCH = 32


def score_checkpoint(checkpoint: Path, files: Sequence[Path], cache: Path | None = None) -> dict[str, dict[str, Any]]:
    """Metrics of every model found in ``checkpoint`` on the key frames of ``files``, per level."""
    if not checkpoint.is_dir():
        raise CheckpointError(f"{checkpoint}: no such checkpoint folder")
    out: dict[str, dict[str, Any]] = defaultdict(dict)
    if (checkpoint / "planner.json").is_file():
        from clapmpc.coarse.step_examples import step_examples

        planner: Any = load_model(checkpoint, "planner")[0]
        order = None
        if (checkpoint / "keypoint.json").is_file():  # the plan as the learned planner carries it out
            from clapmpc.coarse.plan_order import support_first
            from clapmpc.coarse.templates import template_row

            templates = load_model(checkpoint, "keypoint")[1].get("templates") or {}

            def primitive_of(step: str) -> str | None:
                row = template_row(templates, step)
                return None if row is None else str(row["primitive"])

            def order(plan: list[str]) -> list[str]:
                return support_first(plan, primitive_of)

        for level, m in evaluate_step_planner(planner, step_examples(files), order).items():
            out[level].update({k: v for k, v in m.items() if k != "steps"})
    vision = [n for n in ("keypoint", "mask", "tokens") if (checkpoint / f"{n}.json").is_file()]
    if not vision:
        return dict(out)
    first: Any = load_model(checkpoint, vision[0])[0]
    size = int(first.config.image_size)
    codec, settings = None, None
    if "tokens" in vision:  # score against the labels the model was trained to give: its own codec
        from clapmpc.tokens import MacroTokenCodec

        extra = load_model(checkpoint, "tokens")[1]
        codec = MacroTokenCodec.from_dict(extra["codec"])
        settings = TokenSettings(bins=codec.bins, chunk=int(extra["chunk"]))
    data = PreparedKeyframes.build(files, cache, size, settings, codec=codec)
    levels = np.asarray(data.texts["level"])
    for name in vision:
        model, extra = load_model(checkpoint, name)
        per_frame = _per_frame(name, model, extra, data)
        for level in [*sorted(set(levels)), "all"]:
            keep = np.ones(len(levels), bool) if level == "all" else levels == level
            out[level].update(_aggregate(name, per_frame, keep))
    return dict(out)


def evaluate_step_planner(
    model: StepPlanner,
    examples: Sequence[StepExample],
    order: Callable[[list[str]], list[str]] | None = None,
) -> dict[str, Any]:
    """Next-step accuracy (true memory) and whole-plan exact match (own predictions as memory), per level.

    Args:
        model: the step planner.
        examples: the demonstrations' step examples.
        order: how the plan written is carried out (the learned planner's support order); with
            it, ``ordered_plan_acc`` is the whole-plan match of the plan as carried out.

    Returns:
        ``{level: {"step_acc", "steps", "plan_acc", "plans"[, "ordered_plan_acc"]}}`` plus ``"all"``
        over every example.
    """
    groups: dict[str, list[StepExample]] = {}
    for e in examples:
        groups.setdefault(e.level or "?", []).append(e)
    groups["all"] = list(examples)
    out: dict[str, Any] = {}
    for level, exs in sorted(groups.items()):
        preds = model.predict_batch([e.instruction for e in exs], [e.memory for e in exs]) if exs else []
        step_ok = [
            (p is None and e.target is None) or (p is not None and e.target is not None and p == normalize(e.target))
            for p, e in zip(preds, exs, strict=True)
        ]
        plans = [
            (model.rollout(e.instruction, len(plan) + 3), [normalize(s) for s in plan]) for e, plan in demo_plans(exs)
        ]
        plan_ok = [written == wanted for written, wanted in plans]
        out[level] = {
            "step_acc": sum(step_ok) / max(len(step_ok), 1),
            "steps": len(step_ok),
            "plan_acc": sum(plan_ok) / max(len(plan_ok), 1),
            "plans": len(plan_ok),
        }
        if order is not None:
            out[level]["ordered_plan_acc"] = sum(order(w) == t for w, t in plans) / max(len(plans), 1)
    return out


@torch.no_grad()
def _per_frame(name: str, model: Any, extra: dict[str, Any], data: PreparedKeyframes) -> dict[str, np.ndarray]:
    n = len(data)
    err, iou, tok_ok, tok_n = np.full(n, np.nan), np.full(n, np.nan), np.zeros(n), np.zeros(n)
    for start in range(0, n, BATCH):
        idx = list(range(start, min(n, start + BATCH)))
        b = data.batch(idx, "instruction" if name == "tokens" else "step_text")
        if name == "keypoint":
            pred = model.predict(b[K.VIEWS], b[K.VALID], b[K.TEXT])
            points = lift_heatmaps(pred.heatmaps, DEFAULT_WORKSPACE).point
            err[idx] = (100 * torch.linalg.norm(points - b[TARGET], dim=-1)).numpy()
        elif name == "mask":
            pred = model.predict(b[K.VIEWS], b[K.VALID], b[K.TEXT])
            p, t = pred.mask >= 0.5, b[K.MASK] > 0.5
            inter, union = (p & t).flatten(1).sum(1).float(), (p | t).flatten(1).sum(1).float()
            iou[idx] = torch.where(t.flatten(1).any(1), inter / union.clamp(min=1), torch.nan).numpy()
        else:
            pred = model.predict(b[K.VIEWS], b[K.VALID], b[K.TEXT], b[K.PROPRIO])
            labels = b[K.TOKENS]
            valid = labels != K.IGNORE_INDEX
            tok_ok[idx] = ((pred.tokens == labels) & valid).flatten(1).sum(1).numpy()
            tok_n[idx] = valid.flatten(1).sum(1).numpy()
    return {"err": err, "iou": iou, "tok_ok": tok_ok, "tok_n": tok_n}


def _aggregate(name: str, f: dict[str, np.ndarray], keep: np.ndarray) -> dict[str, float]:
    if name == "keypoint":
        e = f["err"][keep]
        return {"keypoint_cm_mean": float(np.nanmean(e)), "keypoint_cm_median": float(np.nanmedian(e))}
    if name == "mask":
        v = f["iou"][keep]
        v = v[~np.isnan(v)]
        return {"mask_iou": float(v.mean()) if len(v) else float("nan")}
    total = f["tok_n"][keep].sum()
    return {"token_acc": float(f["tok_ok"][keep].sum() / total) if total else float("nan")}
