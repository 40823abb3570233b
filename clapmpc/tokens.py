"""Macro tokens (Libra-VLA): continuous actions normalized to [−1, 1] and quantized into N bins per dimension.

Each action dimension i is mapped to a = 2 (x − low_i) / (high_i − low_i) − 1 and clipped to [−1, 1],
with ``low`` and ``high`` fitted on a dataset as percentiles (1st and 99th by default), then
quantized as y = clip(⌊(a + 1) / 2 · N⌋, 0, N − 1). Decoding returns the bin centre
a = −1 + (2y + 1) / N in the original units, so a value inside the bounds decodes within half a bin
(``bin_width / 2``) of itself.

The codec is plain data: :meth:`MacroTokenCodec.to_dict` / :meth:`from_dict` round-trip through JSON,
so it can be saved beside a model's configuration. It works on numpy arrays and torch tensors alike
(the result has the input's kind and device).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any, TypeVar, cast

import numpy as np
import torch

from clapmpc.errors import ConfigError

ArrayT = TypeVar("ArrayT", np.ndarray, torch.Tensor)
KIND = "macro_tokens"
MIN_SPAN = 1e-6  # a dimension that never varies gets bounds this far apart


class MacroTokenCodec:
    """N uniform bins per action dimension between fitted bounds.

    Args:
        low: (A,) lower bound of each dimension (maps to −1).
        high: (A,) upper bound (maps to +1), ``high > low``.
        bins: N ≥ 2 bins per dimension.
        names: optional names of the A dimensions (``("dx", "dy", "dz")``).

    Raises:
        ConfigError: fewer than 2 bins, bounds that are not finite, of different lengths or not ordered.
    """

    def __init__(
        self,
        low: Sequence[float] | np.ndarray,
        high: Sequence[float] | np.ndarray,
        bins: int,
        names: Sequence[str] | None = None,
    ):
        lo = np.asarray(low, dtype=np.float64).reshape(-1)
        hi = np.asarray(high, dtype=np.float64).reshape(-1)
        if not isinstance(bins, int | np.integer) or bins < 2:
            raise ConfigError(f"bins: expected an integer ≥ 2, got {bins!r}")
        if lo.shape != hi.shape or lo.size == 0:
            raise ConfigError(f"low and high must have the same length ≥ 1; got {lo.size} and {hi.size}")
        if not (np.isfinite(lo).all() and np.isfinite(hi).all()):
            raise ConfigError(f"bounds must be finite; got low {lo.tolist()}, high {hi.tolist()}")
        if not (hi > lo).all():
            raise ConfigError(f"high must exceed low in every dimension; got low {lo.tolist()}, high {hi.tolist()}")
        if names is not None and len(names) != lo.size:
            raise ConfigError(f"names: expected {lo.size} names, got {len(names)}")
        self.low, self.high, self.bins = lo, hi, int(bins)
        self.names = tuple(names) if names is not None else tuple(f"a{i}" for i in range(lo.size))

    # -- construction ----------------------------------------------------------------------
    @classmethod
    def fit(
        cls,
        values: Any,
        bins: int,
        percentiles: tuple[float, float] = (1.0, 99.0),
        symmetric: bool = False,
        names: Sequence[str] | None = None,
    ) -> MacroTokenCodec:
        """Bounds from the percentiles of ``values`` (..., A); NaN entries are ignored.

        With ``symmetric``, each dimension's bounds are ±max(|low|, |high|), so zero sits in the middle.

        Raises:
            ConfigError: no finite value in some dimension, or percentiles not in 0 ≤ p_lo < p_hi ≤ 100.
        """
        v = values.detach().cpu().numpy() if isinstance(values, torch.Tensor) else np.asarray(values, dtype=float)
        if v.ndim < 1 or v.shape[-1] == 0:
            raise ConfigError(f"values: expected shape (..., A), got {v.shape}")
        v = v.reshape(-1, v.shape[-1])
        p_lo, p_hi = percentiles
        if not 0.0 <= p_lo < p_hi <= 100.0:
            raise ConfigError(f"percentiles: expected 0 ≤ low < high ≤ 100, got {percentiles}")
        finite = np.isfinite(v)
        if not finite.any(axis=0).all():
            empty = [i for i in range(v.shape[1]) if not finite[:, i].any()]
            raise ConfigError(f"values: no finite value in dimensions {empty}")
        lo = np.array([np.percentile(v[finite[:, i], i], p_lo) for i in range(v.shape[1])])
        hi = np.array([np.percentile(v[finite[:, i], i], p_hi) for i in range(v.shape[1])])
        if symmetric:
            m = np.maximum(np.abs(lo), np.abs(hi))
            lo, hi = -m, m
        narrow = hi - lo < MIN_SPAN
        mid = (lo + hi) / 2
        lo = np.where(narrow, mid - MIN_SPAN / 2, lo)
        hi = np.where(narrow, mid + MIN_SPAN / 2, hi)
        return cls(lo, hi, bins, names)

    # -- properties ------------------------------------------------------------------------
    @property
    def dims(self) -> int:
        """A, the number of action dimensions."""
        return int(self.low.size)

    @property
    def bin_width(self) -> np.ndarray:
        """(A,) width of one bin in the original units."""
        return (self.high - self.low) / self.bins

    # -- maps ------------------------------------------------------------------------------
    def _bounds_like(self, x: ArrayT) -> tuple[ArrayT, ArrayT]:
        if isinstance(x, torch.Tensor):
            dtype = x.dtype if x.is_floating_point() else torch.float32
            return (
                torch.as_tensor(self.low, dtype=dtype, device=x.device),
                torch.as_tensor(self.high, dtype=dtype, device=x.device),
            )
        return self.low, self.high

    def _check(self, x: Any, name: str) -> None:
        if x.shape[-1:] != (self.dims,):
            raise ConfigError(f"{name}: expected shape (..., {self.dims}), got {tuple(x.shape)}")

    def normalize(self, x: ArrayT) -> ArrayT:
        """Values (..., A) → [−1, 1] (clipped)."""
        self._check(x, "values")
        lo, hi = self._bounds_like(x)
        a = 2 * (x - lo) / (hi - lo) - 1
        return cast(ArrayT, a.clamp(-1.0, 1.0) if isinstance(a, torch.Tensor) else np.clip(a, -1.0, 1.0))

    def denormalize(self, a: ArrayT) -> ArrayT:
        """[−1, 1] (..., A) → values in the original units."""
        self._check(a, "normalized values")
        lo, hi = self._bounds_like(a)
        return lo + (a + 1) * (hi - lo) / 2

    def encode(self, x: ArrayT) -> ArrayT:
        """Values (..., A) → token ids (..., A) in [0, N), int64.

        Raises:
            ConfigError: a wrong last dimension or a NaN value.
        """
        self._check(x, "values")
        if isinstance(x, torch.Tensor):
            if bool(torch.isnan(x).any()):
                raise ConfigError("values: NaN cannot be encoded (mask it out and use the ignore id instead)")
            y = torch.floor((self.normalize(x.double()) + 1) / 2 * self.bins).long()
            return y.clamp(0, self.bins - 1)
        arr = np.asarray(x, dtype=np.float64)
        if np.isnan(arr).any():
            raise ConfigError("values: NaN cannot be encoded (mask it out and use the ignore id instead)")
        return np.clip(np.floor((self.normalize(arr) + 1) / 2 * self.bins), 0, self.bins - 1).astype(np.int64)

    def decode(self, tokens: ArrayT) -> ArrayT:
        """Token ids (..., A) → bin centres (..., A) in the original units (float64 for numpy).

        Raises:
            ConfigError: a wrong last dimension or an id outside [0, N).
        """
        self._check(tokens, "tokens")
        bad = (tokens < 0) | (tokens >= self.bins)
        if bool(bad.any()):
            raise ConfigError(f"tokens: ids must be in [0, {self.bins}); got values outside (ignored entries?)")
        if isinstance(tokens, torch.Tensor):
            a = -1 + (2 * tokens.double() + 1) / self.bins
            return self.denormalize(a).float()
        return self.denormalize(-1 + (2 * np.asarray(tokens, dtype=np.float64) + 1) / self.bins)

    # -- serialization ---------------------------------------------------------------------
    def to_dict(self) -> dict[str, Any]:
        """JSON-ready parameters."""
        return {
            "kind": KIND,
            "bins": self.bins,
            "low": self.low.tolist(),
            "high": self.high.tolist(),
            "names": list(self.names),
        }

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> MacroTokenCodec:
        """The codec saved by :meth:`to_dict`.

        Raises:
            ConfigError: not a codec's dictionary, or invalid parameters.
        """
        if not isinstance(data, dict) or data.get("kind") != KIND:
            raise ConfigError(f"not a macro-token codec (expected kind {KIND!r}); got {str(data)[:80]}")
        try:
            return cls(data["low"], data["high"], int(data["bins"]), data.get("names"))
        except (KeyError, TypeError, ValueError) as exc:
            raise ConfigError(f"macro-token codec: bad field ({exc})") from None

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, MacroTokenCodec):
            return NotImplemented
        return (
            self.bins == other.bins
            and self.names == other.names
            and np.array_equal(self.low, other.low)
            and np.array_equal(self.high, other.high)
        )

    __hash__ = None  # type: ignore[assignment]

    def __repr__(self) -> str:
        bounds = ", ".join(
            f"{n}: [{lo:.4g}, {hi:.4g}]" for n, lo, hi in zip(self.names, self.low, self.high, strict=True)
        )
        return f"MacroTokenCodec(bins={self.bins}, {bounds})"
