"""Array-likes (numpy arrays, lists, tensors) to torch tensors, with errors that name the input."""

from __future__ import annotations

from typing import Any

import numpy as np
import torch
from torch import Tensor

from clapmpc.errors import PerceptionError


def as_tensor(x: Any, name: str, device: torch.device | str | None) -> Tensor:
    """``x`` as a tensor on ``device`` (its own dtype), a tensor moved there as is.

    Raises:
        PerceptionError: ``x`` is not an array (naming it ``name``).
    """
    try:
        return x.to(device) if isinstance(x, Tensor) else torch.as_tensor(np.asarray(x), device=device)
    except (TypeError, ValueError, RuntimeError) as exc:
        raise PerceptionError(f"{name}: not an array ({exc})") from None


def float_tensor(x: Any, name: str, device: torch.device | str | None) -> Tensor:
    """``x`` as a float32 tensor on ``device`` (default: a tensor's own device, else CPU).

    Raises:
        PerceptionError: ``x`` is not a numeric array (naming it ``name``).
    """
    try:
        t = x if isinstance(x, Tensor) else torch.as_tensor(np.asarray(x, dtype=np.float32))
    except (TypeError, ValueError) as exc:
        raise PerceptionError(f"{name}: not a numeric array ({exc})") from None
    return t.to(device=device if device is not None else t.device, dtype=torch.float32)
