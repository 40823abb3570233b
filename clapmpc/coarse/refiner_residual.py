"""The residual refiner's network: a bounded correction of the key pose from what the robot sees near it.

    local map, intent vector, step sentence ─► LocalEncoder ─► MLP ─► tanh ─► × bounds
        ─► Δx, Δy, Δz (±max_shift [m]), Δyaw (±max_yaw_deg [°]), Δwidth (±max_width [m])

The output is bounded by construction, whatever the input. Trained on the rows of
:mod:`clapmpc.coarse.refiner_data` whose input target was predicted (the coarse stage's, or the
demonstrated key pose with a bootstrapped coarse error) to the demonstrated key pose: a smooth-L1
loss on the bound-normalized correction (labels beyond the bounds saturate), the width's only where
the intent commands one. The demonstrations' TCP went to the demonstrated key pose, so its offset
from the input target would give the label away: half the training rows (and every validation
row) show the TCP as if it had followed the input target instead, and the correction must be read
off the map. Validation is on the test-time targets of grasps and places and reports
their key-position error before and after the correction (``key_err_coarse_cm``, ``key_err_refined_cm``).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any, ClassVar

import torch
import torch.nn.functional as F
from torch import nn

from clapmpc.coarse.config import check_nonnegative, check_positive_real
from clapmpc.coarse.contract import Progress, TrainDefaults, TrainingData
from clapmpc.coarse.losses import masked_mean
from clapmpc.coarse.refiner_layers import LocalEncoder, RefinerNetConfig, check_inputs
from clapmpc.errors import DatasetError
from clapmpc.schema import batch as K

if TYPE_CHECKING:
    from clapmpc.coarse.train import TrainSettings

SHIFTED = 0.5
"""The share of training rows whose intent vector is of the TCP as if it had followed the input target."""


@dataclass(frozen=True)
class ResidualConfig(RefinerNetConfig):
    """Configuration of :class:`ResidualRefinerNet` (the encoder's fields: :class:`RefinerNetConfig`).

    Attributes:
        max_shift: bound of each position component of the correction [m].
        max_yaw_deg: bound of the yaw correction [°].
        max_width: bound of the gripper width correction [m].
        position_weight, yaw_weight, width_weight: loss weights.
    """

    max_shift: float = 0.03
    max_yaw_deg: float = 10.0
    max_width: float = 0.01
    position_weight: float = 1.0
    yaw_weight: float = 0.5
    width_weight: float = 0.5

    def __post_init__(self) -> None:
        super().__post_init__()
        owner = type(self).__name__
        check_positive_real(owner, max_shift=self.max_shift, max_yaw_deg=self.max_yaw_deg, max_width=self.max_width)
        check_nonnegative(owner, position_weight=self.position_weight, yaw_weight=self.yaw_weight,
                          width_weight=self.width_weight)  # fmt: skip

    @property
    def bounds(self) -> tuple[float, float, float, float, float]:
        """The correction's bounds: x, y, z [m], yaw [rad], width [m]."""
        s = self.max_shift
        return (s, s, s, math.radians(self.max_yaw_deg), self.max_width)


class ResidualRefinerNet(nn.Module):
    """Bounded key-pose correction (Δposition, Δyaw, Δwidth) from the local map, intent and step text."""

    name: ClassVar[str] = "residual"
    config_class: ClassVar[type[ResidualConfig]] = ResidualConfig
    train_defaults: ClassVar[TrainDefaults] = TrainDefaults(steps=2000, lr=1e-3, batch_size=64)
    bounds: torch.Tensor

    def __init__(self, config: ResidualConfig | None = None):
        super().__init__()
        self.config = config = config or ResidualConfig()
        h = config.hidden
        self.encoder = LocalEncoder(config)
        self.head = nn.Sequential(nn.Linear(h, h), nn.GELU())
        self.out = nn.Linear(h, 5)
        nn.init.zeros_(self.out.weight)  # starts at no correction
        nn.init.zeros_(self.out.bias)
        self.register_buffer("bounds", torch.tensor(config.bounds, dtype=torch.float32), persistent=False)

    @classmethod
    def training_data(
        cls, files: list[Path], out: Path, settings: TrainSettings, progress: Progress | None = None
    ) -> TrainingData:
        """The rows of ``files`` with a predicted input target; validated on the test-time ones (see the module)."""
        from clapmpc.coarse.refiner_data import AUG, COARSE, eval_rows, refiner_rows

        samples, options = refiner_rows(cls.name, files, out, settings.seed, settings.val_fraction, progress)
        train = sorted(samples.rows(COARSE, False) + samples.rows(AUG, False))
        if not train:
            raise DatasetError(f"{', '.join(map(str, files))}: no rows with a predicted target to train the residual "
                               "on (no coarse targets and augment = 0)")  # fmt: skip
        model = cls()

        def batch(rows: Sequence[int]) -> dict[str, Any]:
            return samples.batch(rows, SHIFTED if model.training else 1.0)

        extra = {"options": options.to_dict(), "rows": len(samples), "demos": len(samples.demos)}
        return TrainingData(model, train, eval_rows(samples), batch, extra)

    def correction(self, local_map: torch.Tensor, intent: torch.Tensor, sentence: torch.Tensor) -> torch.Tensor:
        """(B, 5) the bounded correction: Δx, Δy, Δz [m], Δyaw [rad], Δwidth [m]."""
        bounds = self.bounds
        return torch.tanh(self.out(self.head(self.encoder(local_map, intent, sentence)))) * bounds

    def forward(self, batch: dict[str, Any]) -> tuple[torch.Tensor, dict[str, float]]:
        """Training loss and metrics of one batch (keys in :mod:`clapmpc.schema.batch`)."""
        check_inputs(self.name, self.config, batch)
        if K.RESIDUAL not in batch:
            raise DatasetError(f"batch for model {self.name!r} lacks key {K.RESIDUAL!r}; it has {sorted(batch)}")
        cfg = self.config
        bounds = self.bounds
        sentence = self.encoder.sentence(batch[K.TEXT])
        pred = self.correction(batch[K.LOCAL_MAP], batch[K.INTENT].float(), sentence)
        label = batch[K.RESIDUAL].float()
        keep_w = torch.isfinite(label[:, 4])
        target = (torch.nan_to_num(label) / bounds).clamp(-1.0, 1.0)
        err = F.smooth_l1_loss(pred / bounds, target, reduction="none", beta=0.1)
        pos, yaw = err[:, :3].mean(), err[:, 3].mean()
        width = masked_mean(err[:, 4], keep_w)
        loss = cfg.position_weight * pos + cfg.yaw_weight * yaw + cfg.width_weight * width
        with torch.no_grad():
            before = label[:, :3].norm(dim=-1)
            after = (label[:, :3] - pred[:, :3]).norm(dim=-1)
        metrics = {
            "position_loss": pos.item(),
            "yaw_loss": yaw.item(),
            "width_loss": width.item(),
            "key_err_coarse_cm": 100.0 * before.mean().item(),
            "key_err_refined_cm": 100.0 * after.mean().item(),
            "yaw_err_deg": math.degrees((label[:, 3] - pred[:, 3]).abs().mean().item()),
        }
        return loss, metrics

    @torch.no_grad()
    def predict(self, local_map: torch.Tensor, intent: torch.Tensor, texts: list[str]) -> torch.Tensor:
        """(B, 5) the bounded correction for a batch (call ``eval()`` first)."""
        return self.correction(local_map.float(), intent.float(), self.encoder.sentence(list(texts)))
