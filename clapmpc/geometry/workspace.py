"""The workspace box: an axis-aligned box in the world frame, one or one per batch element.

Canonical views are rendered from it (:mod:`clapmpc.geometry.views`), points are cropped to it, and
its box coordinates (0 at ``lo``, 1 at ``hi``) normalize positions for the networks.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import torch
from torch import Tensor

from clapmpc.errors import PerceptionError
from clapmpc.geometry.tensors import float_tensor


class Workspace:
    """An axis-aligned box in the world frame [m]: one box, or one per batch element.

    Args:
        lo: (3,) or (B, 3) lower corner [m].
        hi: same shape, upper corner [m]; ``hi > lo`` on every axis.
        device: where the bounds live (default CPU, or the tensors' device).

    Raises:
        PerceptionError: shapes that differ or are not (3,) / (B, 3), non-finite bounds, lo ≥ hi.
    """

    __slots__ = ("_scalars", "hi", "lo")
    lo: Tensor
    hi: Tensor
    _scalars: tuple[float, ...] | None

    def __init__(self, lo: Any, hi: Any, device: torch.device | str | None = None):
        lo_t = float_tensor(lo, "Workspace.lo", device)
        hi_t = float_tensor(hi, "Workspace.hi", lo_t.device)
        if lo_t.shape != hi_t.shape or lo_t.shape[-1:] != (3,) or lo_t.ndim not in (1, 2):
            raise PerceptionError(
                f"Workspace: lo and hi must both be (3,) or (B, 3), got {tuple(lo_t.shape)} and {tuple(hi_t.shape)}"
            )
        if not bool(torch.isfinite(lo_t).all() and torch.isfinite(hi_t).all()):
            raise PerceptionError("Workspace: bounds must be finite")
        if not bool((hi_t > lo_t).all()):
            bad = (hi_t <= lo_t).nonzero()[0].tolist()
            raise PerceptionError(
                f"Workspace: lo must be < hi on every axis; got lo {lo_t.tolist()}, hi {hi_t.tolist()} (at {bad})"
            )
        object.__setattr__(self, "lo", lo_t)
        object.__setattr__(self, "hi", hi_t)
        object.__setattr__(self, "_scalars", tuple(lo_t.tolist() + hi_t.tolist()) if lo_t.ndim == 1 else None)

    def __setattr__(self, name: str, value: Any) -> None:
        raise AttributeError("Workspace is immutable")

    @classmethod
    def around(cls, center: Any, half_extent: Any) -> Workspace:
        """The box ``center ± half_extent`` (both (3,) / (B, 3) or scalars for the half extent) [m]."""
        c = float_tensor(center, "center", None)
        h = float_tensor(half_extent, "half_extent", c.device)
        if not bool((h > 0).all()):
            raise PerceptionError(f"half_extent: expected > 0 m, got {h.tolist()}")
        return cls(c - h, c + h)

    @classmethod
    def from_roi(cls, roi: Any) -> Workspace:
        """From an intent's ROI: (2, 3) or (B, 2, 3) rows lo, hi [m]."""
        r = float_tensor(roi, "roi", None)
        if r.shape[-2:] != (2, 3):
            raise PerceptionError(f"roi: expected shape (2, 3) or (B, 2, 3), got {tuple(r.shape)}")
        return cls(r[..., 0, :], r[..., 1, :])

    @property
    def batch_size(self) -> int | None:
        """B for a batch of boxes, None for one box shared by any batch."""
        return int(self.lo.shape[0]) if self.lo.ndim == 2 else None

    @property
    def device(self) -> torch.device:
        return self.lo.device

    @property
    def center(self) -> Tensor:
        return (self.lo + self.hi) / 2

    @property
    def extent(self) -> Tensor:
        """Side lengths [m]."""
        return self.hi - self.lo

    def bounds(self, batch: int, device: torch.device | str | None = None) -> tuple[Tensor, Tensor]:
        """(B, 3) lo and hi for a batch of ``batch`` elements (a single box is repeated)."""
        lo, hi = self.lo, self.hi
        if device is not None:
            lo, hi = lo.to(device), hi.to(device)
        if lo.ndim == 1:
            return lo.expand(batch, 3), hi.expand(batch, 3)
        if lo.shape[0] != batch:
            raise PerceptionError(f"Workspace holds {lo.shape[0]} boxes but the batch has {batch} elements")
        return lo, hi

    def _lo_hi_for(self, points: Tensor) -> tuple[Tensor, Tensor]:
        """lo, hi shaped to broadcast against ``points`` (..., 3) whose first dim is the batch."""
        lo, hi = self.lo.to(points.device), self.hi.to(points.device)
        if lo.ndim == 2:
            if points.ndim < 2 or points.shape[0] != lo.shape[0]:
                raise PerceptionError(
                    f"points {tuple(points.shape)}: a batch of {lo.shape[0]} boxes needs (B, ..., 3) points"
                )
            shape = (lo.shape[0],) + (1,) * (points.ndim - 2) + (3,)
            lo, hi = lo.reshape(shape), hi.reshape(shape)
        return lo, hi

    def normalize(self, points: Tensor) -> Tensor:
        """Box coordinates of world points (..., 3): 0 at ``lo``, 1 at ``hi``."""
        lo, hi = self._lo_hi_for(points)
        return (points - lo) / (hi - lo)

    def denormalize(self, s: Tensor) -> Tensor:
        """World points [m] of box coordinates (..., 3)."""
        lo, hi = self._lo_hi_for(s)
        return lo + s * (hi - lo)

    def contains(self, points: Tensor) -> Tensor:
        """(...,) bool: which points (..., 3) lie in the box (faces included)."""
        if self._scalars is not None:  # one box: six comparisons against numbers (twice as fast)
            x0, y0, z0, x1, y1, z1 = self._scalars
            x, y, z = points.unbind(dim=-1)
            return (x >= x0) & (x <= x1) & (y >= y0) & (y <= y1) & (z >= z0) & (z <= z1)
        lo, hi = self._lo_hi_for(points)
        return ((points >= lo) & (points <= hi)).all(dim=-1)

    def scaled(self, scale: float | Sequence[float] | Tensor, center: Any | None = None) -> Workspace:
        """A box ``scale`` times this one's extent (one factor or per axis), centred on ``center``.

        ``center`` (3,) or (B, 3) defaults to this box's centre; a batch of centres gives a batch of
        boxes. This is the zoom of a coarse-to-fine stage.
        """
        k = float_tensor(scale, "scale", self.device)
        if not bool((k > 0).all()):
            raise PerceptionError(f"scale: expected > 0, got {k.tolist()}")
        c = self.center if center is None else float_tensor(center, "center", self.device)
        half = self.extent * k / 2
        return Workspace(c - half, c + half)

    def select(self, b: int) -> Workspace:
        """The box of batch element ``b`` (a single box is returned as is)."""
        return self if self.lo.ndim == 1 else Workspace(self.lo[b], self.hi[b])

    def to(self, device: torch.device | str) -> Workspace:
        """This box on ``device`` (itself if it is there already)."""
        if self.lo.device == torch.device(device):
            return self
        return Workspace(self.lo.to(device), self.hi.to(device))

    def __repr__(self) -> str:
        def fmt(t: Tensor) -> str:
            return "(" + ", ".join(f"{v:.3f}" for v in t.tolist()) + ")"

        if self.lo.ndim == 1:
            return f"Workspace(lo={fmt(self.lo)}, hi={fmt(self.hi)})"
        return f"Workspace(batch={self.lo.shape[0]}, lo[0]={fmt(self.lo[0])}, hi[0]={fmt(self.hi[0])})"


# Holds everything the tasks' planners must see: objects and bins (x 0.32…1.0, y −0.37…0.29 m),
# the cabinets (up to 0.48 m tall, drawers pulled out to x 0.51 m), lifted objects, and the TCP
# targets (the Panda's home at z 0.49 m). The table top (z = 0) is inside, the robot's base is not.
DEFAULT_WORKSPACE = Workspace((0.12, -0.48, -0.02), (1.08, 0.48, 0.54))
