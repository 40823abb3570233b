"""Token bins (Libra-VLA's "Libra point"): macro tokens of N ∈ {8 … 256} bins, offline and in token mode.

For each N a macro-token model is trained on the same L1 demonstrations with an N-bin codec
(:class:`~clapmpc.tokens.MacroTokenCodec` fitted on them); its token accuracy (and the share
within one bin) is measured on the held-out demonstrations of the split, and the token planner
(:class:`~clapmpc.policy.learned.TokenPlanner`, the QP fine stage tracking its chunks) is evaluated
per level on the same episodes for every N. Accuracies of different N are not on one scale (a
finer bin is harder to hit); the success per level is.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from clapmpc.eval.studies import common
from clapmpc.eval.studies.report import Panel, plot_rows
from clapmpc.eval.studies.runner import Cell, Context
from clapmpc.eval.studies.schema import CellResult

FULL: dict[str, Any] = {
    "tasks": ["press_button", "pick_and_lift"], "levels": ["L1", "L2"], "bins": [8, 16, 32, 64, 128, 256],
    "demos": 20, "episodes": 3, "eval_seeds": 3, "token_steps": 600, "image_size": 96,
    "text_encoder": "trainable", "val_fraction": 0.2,
}  # fmt: skip
QUICK: dict[str, Any] = {
    "tasks": ["press_button"], "levels": ["L1"], "bins": [8, 32], "demos": 2, "episodes": 1, "eval_seeds": 1,
    "token_steps": 20, "image_size": 48, "text_encoder": "trainable", "val_fraction": 0.34,
}  # fmt: skip


def train_tokens(ctx: Context, data: Path, out: Path, bins: int, steps: int) -> dict[str, float]:
    """A macro-token model with ``bins`` bins in ``out`` (``tokens.json``); its validation metrics.

    The model and its data are built as :meth:`~clapmpc.coarse.macro_tokens.MacroTokenModel.training_data`
    builds them, with the codec's bin count set; the run goes through the one training loop.
    """
    import json

    from clapmpc.coarse.checkpoint import save_model
    from clapmpc.coarse.dataset import KeyframeTraining, TokenSettings
    from clapmpc.coarse.macro_tokens import MacroTokenConfig, MacroTokenModel
    from clapmpc.coarse.proprio import PROPRIO_DIM
    from clapmpc.coarse.train import demo_files, train_model

    scores = out / "scores.json"
    if (out / "tokens.json").is_file() and scores.is_file():
        return {k: float(v) for k, v in json.loads(scores.read_text()).items()}
    s = common.train_settings(ctx, steps)
    tokens = TokenSettings(bins=bins)
    files = demo_files(data)
    frames = KeyframeTraining.build("tokens", files, out, s, text="instruction", tokens=tokens)
    codec = frames.data.codec
    assert codec is not None  # fitted whenever token settings are given
    config = MacroTokenConfig(image_size=s.image_size, horizon=tokens.horizon, action_dims=codec.dims, bins=bins,
                              proprio_dim=PROPRIO_DIM)  # fmt: skip
    task = frames.with_model(MacroTokenModel(config), codec=codec.to_dict(), chunk=tokens.chunk)
    ctx.log(f"training tokens with {bins} bins ({steps} steps) into {out}")
    run = train_model(task, s, out / "train" / "tokens", record={"files": [str(f) for f in files]})
    save_model(task.model, out, dict(task.extra, trained_steps=steps, data=[str(f) for f in files]))
    metrics = {k.removeprefix("val/"): round(v, 4) for k, v in run.metrics.items()
               if k in ("val/token_accuracy", "val/token_within_one")}  # fmt: skip
    scores.write_text(json.dumps(metrics))
    return metrics


class BinsStudy:
    """See the module."""

    name = "bins"
    title = "Macro-token bins: offline token accuracy and token-mode success against N"

    def settings(self, quick: bool) -> dict[str, Any]:
        return dict(QUICK if quick else FULL)

    def cells(self, settings: dict[str, Any]) -> list[Cell]:
        return [Cell(f"bins{n}", {"bins": n}) for n in settings["bins"]]

    def run_cell(self, cell: Cell, ctx: Context) -> CellResult:
        s = ctx.settings
        data = common.demos(ctx, list(s["tasks"]), int(s["demos"]))
        ckpt = ctx.out / "checkpoints" / cell.key
        offline = train_tokens(ctx, data, ckpt, int(cell.params["bins"]), int(s["token_steps"]))
        summary = common.evaluate(ctx, ctx.out / "runs" / cell.key, "tokens", ckpt, list(s["tasks"]))
        return CellResult(key=cell.key, params=cell.params, levels=common.levels_of(summary), seconds=0.0,
                          metrics=offline | common.coarse_load(ctx.out / "runs" / cell.key))  # fmt: skip

    def rows(self, cells: list[CellResult], settings: dict[str, Any]) -> list[dict[str, int | float | str]]:
        rows: list[dict[str, int | float | str]] = []
        for cell in cells:
            for lv, r in cell.levels.items():
                offline: dict[str, float] = {
                    k: cell.metrics[k] for k in ("token_accuracy", "token_within_one") if k in cell.metrics
                }
                rows.append({"bins": cell.params["bins"], "level": lv, **offline, "success_mean": r.success_mean,
                             "success_std": r.success_std, "episodes": r.episodes})  # fmt: skip
        return rows

    def plot(self, rows: list[dict[str, int | float | str]], path: Path | None = None) -> Any:
        panels = [Panel("token_accuracy", "token accuracy (held out)"), Panel("success_mean", "success", "success_std")]
        return plot_rows(rows, "bins", ("level",), panels, path, self.title, logx=True)
