"""Asynchronous planning (Libra-VLA's claim): token mode re-planned every K token steps, K ∈ {1, 2, 4, 8}.

One macro-token model (H = 8 token steps of 0.2 s per call) drives every cell; only how often
the policy asks it changes (:class:`~clapmpc.policy.token_rate.TokenRatePlanner`: ``plan_every``
= K token steps, so K = 8 = H is the token planner's own rate and K = 1 asks it 8 times as
often). Per level: success; per cell: coarse calls per episode and per 1000 control steps, and
the coarse compute per control step [ms] (each call's measured time spread over the ticks).
"""

from __future__ import annotations

import shutil
from pathlib import Path
from typing import Any

from clapmpc.eval.studies import common
from clapmpc.eval.studies.bins import train_tokens
from clapmpc.eval.studies.report import Panel, plot_rows
from clapmpc.eval.studies.runner import Cell, Context
from clapmpc.eval.studies.schema import CellResult
from clapmpc.policy.token_rate import write_rate

FULL: dict[str, Any] = {
    "tasks": ["press_button", "pick_and_lift"], "levels": ["L1", "L2"], "every": [1, 2, 4, 8], "bins": 32,
    "demos": 20, "episodes": 3, "eval_seeds": 3, "token_steps": 600, "image_size": 96,
    "text_encoder": "trainable", "val_fraction": 0.2,
}  # fmt: skip
QUICK: dict[str, Any] = {
    "tasks": ["press_button"], "levels": ["L1"], "every": [1, 8], "bins": 32, "demos": 1, "episodes": 1,
    "eval_seeds": 1, "token_steps": 20, "image_size": 48, "text_encoder": "trainable", "val_fraction": 0.34,
}  # fmt: skip
LOAD_KEYS = ("coarse_calls_per_episode", "coarse_calls_per_1k_steps", "coarse_ms_per_step", "coarse_ms_per_call")


class AsyncStudy:
    """See the module."""

    name = "async"
    title = "Asynchronous planning: token mode re-planned every K token steps"

    def settings(self, quick: bool) -> dict[str, Any]:
        return dict(QUICK if quick else FULL)

    def cells(self, settings: dict[str, Any]) -> list[Cell]:
        return [Cell(f"every{k}", {"every": k}) for k in settings["every"]]

    def run_cell(self, cell: Cell, ctx: Context) -> CellResult:
        s = ctx.settings
        data = common.demos(ctx, list(s["tasks"]), int(s["demos"]))
        model = ctx.out / "checkpoints" / "tokens"
        train_tokens(ctx, data, model, int(s["bins"]), int(s["token_steps"]))
        ckpt = ctx.out / "checkpoints" / cell.key  # the shared model and this cell's rate
        ckpt.mkdir(parents=True, exist_ok=True)
        for name in ("tokens.json", "tokens.safetensors"):
            shutil.copyfile(model / name, ckpt / name)
        write_rate(ckpt, int(cell.params["every"]))
        run = ctx.out / "runs" / cell.key
        summary = common.evaluate(ctx, run, "tokens_every", ckpt, list(s["tasks"]))
        return CellResult(key=cell.key, params=cell.params, levels=common.levels_of(summary), seconds=0.0,
                          metrics=common.coarse_load(run))  # fmt: skip

    def rows(self, cells: list[CellResult], settings: dict[str, Any]) -> list[dict[str, int | float | str]]:
        rows: list[dict[str, int | float | str]] = []
        for cell in cells:
            load = {k: cell.metrics[k] for k in LOAD_KEYS if k in cell.metrics}
            for lv, r in cell.levels.items():
                rows.append({"every": cell.params["every"], "level": lv, "success_mean": r.success_mean,
                             "success_std": r.success_std, "episodes": r.episodes, **load})  # fmt: skip
        return rows

    def plot(self, rows: list[dict[str, int | float | str]], path: Path | None = None) -> Any:
        panels = [Panel("success_mean", "success", "success_std"),
                  Panel("coarse_calls_per_1k_steps", "coarse calls / 1000 steps"),
                  Panel("coarse_ms_per_step", "coarse ms / control step")]  # fmt: skip
        return plot_rows(rows, "every", ("level",), panels, path, self.title, logx=True)
