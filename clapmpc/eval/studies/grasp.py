"""Mask-then-grasp (LGGD's claim): the grasp yaw from the mask + grasp maps against a direct head.

One learned planner (step planner, keypoint model, mask + grasp model) is trained on L1
demonstrations of grasping families. Both cells run it on the same L1 and L2 episodes and differ
only in where a grasp's yaw comes from:

* ``mask_grasp``: the best planar grasp inside the predicted mask of the referred object
  (:class:`~clapmpc.coarse.mask_grasp.MaskGraspModel`, LGGD);
* ``direct``: the keypoint model's own grasp-yaw head, regressed (as yaw bins) straight from the
  views and the step text, trained on the same key frames; the checkpoint folder of this cell
  holds the same planner and keypoint files without the mask model.

The grasp width is the step template's in both. Per level: task success, the share of episodes
failed as ``grasp_miss`` and as ``wrong_object`` (the harness's failure categories), and grasp
success, the share failed as neither.
"""

from __future__ import annotations

import shutil
from pathlib import Path
from typing import Any

from clapmpc.eval.studies import common
from clapmpc.eval.studies.report import Panel, plot_rows
from clapmpc.eval.studies.runner import Cell, Context
from clapmpc.eval.studies.schema import CellResult

FULL: dict[str, Any] = {
    "tasks": ["pick_and_lift", "put_in_bin"], "levels": ["L1", "L2"], "demos": 20, "episodes": 4, "eval_seeds": 3,
    "steps": {"planner": 300, "keypoint": 1000, "mask": 600}, "image_size": 96, "text_encoder": "pretrained",
}  # fmt: skip
QUICK: dict[str, Any] = {
    "tasks": ["pick_and_lift"], "levels": ["L1", "L2"], "demos": 1, "episodes": 1, "eval_seeds": 1,
    "steps": {"planner": 30, "keypoint": 20, "mask": 10}, "image_size": 48, "text_encoder": "pretrained",
}  # fmt: skip
METHODS = ("mask_grasp", "direct")


class GraspStudy:
    """See the module."""

    name = "grasp"
    title = "Grasp yaw: mask + grasp maps against a direct head"

    def settings(self, quick: bool) -> dict[str, Any]:
        return dict(QUICK if quick else FULL)

    def cells(self, settings: dict[str, Any]) -> list[Cell]:
        return [Cell(m, {"method": m}) for m in METHODS]

    def run_cell(self, cell: Cell, ctx: Context) -> CellResult:
        s = ctx.settings
        data = common.demos(ctx, list(s["tasks"]), int(s["demos"]))
        full = common.train_learned(ctx, data, ctx.out / "checkpoints" / "mask_grasp", dict(s["steps"]))
        ckpt = full
        if cell.params["method"] == "direct":
            ckpt = ctx.out / "checkpoints" / "direct"
            ckpt.mkdir(parents=True, exist_ok=True)
            for model in ("planner", "keypoint"):
                for suffix in (".json", ".safetensors"):
                    shutil.copyfile(full / f"{model}{suffix}", ckpt / f"{model}{suffix}")
        run = ctx.out / "runs" / cell.key
        summary = common.evaluate(ctx, run, "learned", ckpt, list(s["tasks"]))
        rates: dict[str, float] = {}
        for lv in s["levels"]:
            rates |= common.grasp_rates(run, lv)
        return CellResult(key=cell.key, params=cell.params, levels=common.levels_of(summary), seconds=0.0,
                          metrics=rates)  # fmt: skip

    def rows(self, cells: list[CellResult], settings: dict[str, Any]) -> list[dict[str, int | float | str]]:
        rows: list[dict[str, int | float | str]] = []
        for cell in cells:
            for lv, r in cell.levels.items():
                rows.append({"method": cell.params["method"], "level": lv, "success_mean": r.success_mean,
                             "success_std": r.success_std, "episodes": r.episodes,
                             "grasp_success": cell.metrics.get(f"{lv}_grasp_success", 0.0),
                             "wrong_object": cell.metrics.get(f"{lv}_wrong_object", 0.0),
                             "grasp_miss": cell.metrics.get(f"{lv}_grasp_miss", 0.0)})  # fmt: skip
        return rows

    def plot(self, rows: list[dict[str, int | float | str]], path: Path | None = None) -> Any:
        panels = [Panel("success_mean", "task success", "success_std"), Panel("grasp_success", "grasp success"),
                  Panel("wrong_object", "wrong-object rate")]  # fmt: skip
        return plot_rows(rows, "method", ("level",), panels, path, self.title)
