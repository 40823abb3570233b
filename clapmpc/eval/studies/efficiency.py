"""Sample efficiency (CLAP's claim): coarse-to-fine against the flat policy at 5, 10, 20 and 40 demonstrations.

Both are trained on the same L1 demonstrations (the first k per variation of one nested
collection, :func:`~clapmpc.eval.studies.common.demos`), once per training seed, and evaluated on
the very same episodes with the QP fine stage. A row is (method, demonstrations, level): the
success mean ± std over the training seeds.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from clapmpc.eval.studies import common
from clapmpc.eval.studies.report import Panel, plot_rows
from clapmpc.eval.studies.runner import Cell, Context
from clapmpc.eval.studies.schema import CellResult

METHODS = {"coarse_to_fine": "learned", "flat": "flat"}  # method → the planner the harness runs

FULL: dict[str, Any] = {
    "tasks": ["press_button", "pick_and_lift"], "levels": ["L1", "L2"], "demos": [5, 10, 20, 40], "seeds": 5,
    "episodes": 3, "eval_seeds": 1, "steps": {"planner": 300, "keypoint": 1000}, "flat_steps": 2000,
    "image_size": 96, "text_encoder": "pretrained",
}  # fmt: skip
QUICK: dict[str, Any] = {
    "tasks": ["press_button"], "levels": ["L1"], "demos": [1, 2], "seeds": 1, "episodes": 1, "eval_seeds": 1,
    "steps": {"planner": 30, "keypoint": 20}, "flat_steps": 20, "image_size": 48, "text_encoder": "pretrained",
}  # fmt: skip


class EfficiencyStudy:
    """See the module."""

    name = "efficiency"
    title = "Sample efficiency: coarse-to-fine against a flat policy"

    def settings(self, quick: bool) -> dict[str, Any]:
        return dict(QUICK if quick else FULL)

    def cells(self, settings: dict[str, Any]) -> list[Cell]:
        return [Cell(f"{method}_n{n}_s{seed}", {"method": method, "demos": n, "seed": seed})
                for n in settings["demos"] for seed in range(settings["seeds"]) for method in METHODS]  # fmt: skip

    def run_cell(self, cell: Cell, ctx: Context) -> CellResult:
        s = ctx.settings
        n, seed, method = int(cell.params["demos"]), int(cell.params["seed"]), str(cell.params["method"])
        data = common.demos(ctx, list(s["tasks"]), n)
        ckpt = ctx.out / "checkpoints" / cell.key
        if method == "flat":
            common.train_flat_into(ctx, data, ckpt, int(s["flat_steps"]), seed)
        else:
            common.train_learned(ctx, data, ckpt, dict(s["steps"]), seed)
        summary = common.evaluate(ctx, ctx.out / "runs" / cell.key, METHODS[method], ckpt, list(s["tasks"]))
        return CellResult(key=cell.key, params=cell.params, levels=common.levels_of(summary), seconds=0.0,
                          metrics=common.coarse_load(ctx.out / "runs" / cell.key))  # fmt: skip

    def rows(self, cells: list[CellResult], settings: dict[str, Any]) -> list[dict[str, int | float | str]]:
        return common.seed_rows(cells, ("method", "demos"), list(settings["levels"]))

    def plot(self, rows: list[dict[str, int | float | str]], path: Path | None = None) -> Any:
        return plot_rows(rows, "demos", ("method", "level"), [Panel("success_mean", "success", "success_std")], path,
                  self.title, logx=True)  # fmt: skip
