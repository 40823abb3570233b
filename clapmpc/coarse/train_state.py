"""The resumable training state: one safetensors file that carries its own digest.

``<folder>/state.safetensors`` holds the model's weights (``model/<name>``) and the optimizer's
moments (``opt/<param>/<key>``); its metadata hold the state's JSON (``state``: the step reached
and what identifies the run) and the SHA-256 over that JSON and every tensor's name, dtype, shape
and bytes (``sha256``). The file is replaced atomically, so a kill leaves the previous state or
the new one, and a truncated, flipped or zeroed one is a :class:`~clapmpc.errors.CheckpointError`
naming the file, never a resumed run on other numbers.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import torch
from safetensors.torch import load as load_tensors
from safetensors.torch import save as save_tensors
from torch import nn

from clapmpc.coarse.integrity import DIGEST_KEY, tensors_digest, write_atomic
from clapmpc.errors import CheckpointError

STATE_FILE = "state.safetensors"
STATE_KEY = "state"


def state_path(folder: Path) -> Path:
    """Where the training state of ``folder`` lives."""
    return folder / STATE_FILE


def save_state(folder: Path, model: nn.Module, opt: torch.optim.Optimizer, step: int, info: dict[str, Any]) -> None:
    """Write the state of step ``step`` (``info``: what identifies the run, JSON-serializable)."""
    tensors = {f"model/{k}": v.detach().to("cpu").contiguous().clone() for k, v in model.state_dict().items()}
    for pid, entry in opt.state_dict()["state"].items():
        for key, value in entry.items():
            tensors[f"opt/{pid}/{key}"] = torch.as_tensor(value).detach().to("cpu").contiguous().clone()
    text = json.dumps({"step": step, **info}, sort_keys=True)
    data = save_tensors(tensors, metadata={STATE_KEY: text, DIGEST_KEY: tensors_digest(tensors, text)})
    write_atomic(state_path(folder), data)


def _metadata(data: bytes) -> dict[str, Any]:
    size = int.from_bytes(data[:8], "little")
    header = json.loads(data[8 : 8 + size].decode("utf-8"))
    meta = header.get("__metadata__") if isinstance(header, dict) else None
    return meta if isinstance(meta, dict) else {}


def read_state(folder: Path) -> tuple[dict[str, Any], dict[str, torch.Tensor]] | None:
    """The state's JSON and tensors, checked against their digest (None: no state to resume).

    Raises:
        CheckpointError: unreadable, truncated, without a digest (an older clapmpc's) or damaged.
    """
    path = state_path(folder)
    if not path.is_file():
        return None
    start_over = f"delete {folder} to start over"
    try:
        data = path.read_bytes()
        tensors = load_tensors(data)
        meta = _metadata(data)
    except Exception as exc:  # safetensors raises its own error types for a bad header or a short file
        raise CheckpointError(f"{path}: damaged training state (not readable: {exc}); {start_over}") from None
    text, digest = meta.get(STATE_KEY), meta.get(DIGEST_KEY)
    if not isinstance(text, str) or not isinstance(digest, str):
        why = "of an older clapmpc" if (folder / "state.json").is_file() else "damaged"
        raise CheckpointError(f"{path}: training state without a {DIGEST_KEY} digest ({why}); {start_over}")
    if tensors_digest(tensors, text) != digest:
        raise CheckpointError(f"{path}: damaged training state (its content differs from its digest); {start_over}")
    try:
        info = json.loads(text)
        int(info["step"])
    except (ValueError, KeyError, TypeError) as exc:
        raise CheckpointError(f"{path}: damaged training state (its JSON: {exc}); {start_over}") from None
    return info, tensors


def load_state(folder: Path, model: nn.Module, opt: torch.optim.Optimizer, settings: dict[str, Any]) -> int:
    """Restore ``model`` and ``opt`` from ``folder``'s state; the step to continue from (0: none).

    Raises:
        CheckpointError: a damaged state (see :func:`read_state`), one of other settings, or
            weights that do not fit the model.
    """
    found = read_state(folder)
    if found is None:
        return 0
    info, tensors = found
    theirs = {k: v for k, v in info.get("settings", {}).items() if k not in ("steps", "threads")}
    ours = {k: v for k, v in settings.items() if k not in ("steps", "threads")}
    if theirs != ours:
        diff = sorted(k for k in ours if ours.get(k) != theirs.get(k))
        raise CheckpointError(f"{folder}: was trained with other settings ({', '.join(diff)}); use another --out")
    model_state = {k.removeprefix("model/"): v for k, v in tensors.items() if k.startswith("model/")}
    try:
        model.load_state_dict(model_state)
    except RuntimeError as exc:
        raise CheckpointError(f"{folder}: the saved weights do not fit this model ({str(exc)[:200]})") from None
    opt_state = opt.state_dict()
    try:
        for key, value in tensors.items():
            if key.startswith("opt/"):
                _, pid, name = key.split("/", 2)
                opt_state["state"].setdefault(int(pid), {})[name] = value
        opt.load_state_dict(opt_state)
    except (ValueError, KeyError, RuntimeError) as exc:
        raise CheckpointError(f"{folder}: the saved optimizer state does not fit ({str(exc)[:200]})") from None
    return int(info["step"])
