"""Checkpoints of the coarse models: ``<name>.safetensors`` (weights) + ``<name>.json`` (manifest).

The manifest holds the format version, the model name and class, its config (``to_dict``), the
caller's ``extra`` (normalizers, the token codec, the step-template table …), the name, dtype and
shape of every tensor, the size and SHA-256 of the weights file, and the SHA-256 of all of that
(:mod:`clapmpc.coarse.manifest` has the schema): one digest covers the manifest and, through it,
the weights. Nothing is pickled: weights go through safetensors and everything else through
JSON. Every way a checkpoint can be wrong (missing, truncated, corrupt, a manifest off its schema
or its digest, an unknown name or primitive, another format version, a config or tensor shapes
that do not match, weights that are not finite) raises :class:`~clapmpc.errors.CheckpointError`
naming the file and the problem. Manifests of format 1 (no digest) are still read.
"""

from __future__ import annotations

import hashlib
import json
import os
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import torch
from safetensors.torch import load as load_tensors
from safetensors.torch import save as save_tensors
from torch import nn

from clapmpc.coarse.integrity import seal
from clapmpc.coarse.manifest import FORMAT_VERSION, check_digest, check_manifest
from clapmpc.coarse.registry import MODELS, config_class, model_class
from clapmpc.errors import CheckpointError, ClapmpcError

__all__ = ["FORMAT_VERSION", "load_model", "read_manifest", "save_model"]


def _paths(directory: str | Path, name: str) -> tuple[Path, Path]:
    d = Path(directory)
    return d / f"{name}.json", d / f"{name}.safetensors"


def _write_atomic(path: Path, data: bytes) -> None:
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_bytes(data)
    os.replace(tmp, path)


def _class_path(cls: type) -> str:
    return f"{cls.__module__}:{cls.__qualname__}"


def save_model(model: nn.Module, directory: str | Path, extra: dict[str, Any] | None = None) -> Path:
    """Write ``model``'s weights and manifest into ``directory`` (created if needed).

    Args:
        model: a registered coarse model (``name``, ``config.to_dict()``, ``state_dict()``).
        directory: the checkpoint folder; files are replaced atomically.
        extra: JSON-serializable data saved beside the config (normalizers, the token codec).

    Returns:
        The manifest path ``<directory>/<name>.json``.

    Raises:
        CheckpointError: the model lacks a name or config, ``extra`` is not JSON-serializable, or
            the folder cannot be written.
    """
    name = getattr(model, "name", None)
    config = getattr(model, "config", None)
    if not isinstance(name, str) or not name or not hasattr(config, "to_dict"):
        raise CheckpointError(f"{type(model).__name__}: a checkpointed model needs a name and a config with to_dict")
    manifest_path, weights_path = _paths(directory, name)
    tensors = {k: v.detach().to("cpu").contiguous().clone() for k, v in model.state_dict().items()}
    weights = save_tensors(tensors, metadata={"format": "pt", "model": name})
    manifest = {
        "format_version": FORMAT_VERSION,
        "name": name,
        "class": _class_path(type(model)),
        "config": config.to_dict(),  # type: ignore[union-attr]
        "extra": extra or {},
        "tensors": {
            k: {"dtype": str(v.dtype).removeprefix("torch."), "shape": list(v.shape)} for k, v in tensors.items()
        },
        "weights": {"file": weights_path.name, "bytes": len(weights), "sha256": hashlib.sha256(weights).hexdigest()},
    }
    try:
        text = json.dumps(seal(json.loads(json.dumps(manifest, allow_nan=False))), indent=2, allow_nan=False)
    except (TypeError, ValueError) as e:
        raise CheckpointError(f"{manifest_path}: extra or config is not JSON-serializable ({e})") from None
    try:
        manifest_path.parent.mkdir(parents=True, exist_ok=True)
        _write_atomic(weights_path, weights)
        _write_atomic(manifest_path, text.encode("utf-8"))
    except OSError as e:
        raise CheckpointError(f"{manifest_path}: cannot write the checkpoint ({e.strerror or e})") from None
    return manifest_path


def read_manifest(directory: str | Path, name: str) -> dict[str, Any]:
    """The parsed manifest ``<directory>/<name>.json``, checked against its schema and digest.

    Raises:
        CheckpointError: missing, unreadable, not a manifest, off the schema of
            :mod:`clapmpc.coarse.manifest` (a missing field, an unknown primitive…), not matching its
            digest, another format version or model name.
    """
    path, _ = _paths(directory, name)
    manifest = _parsed_manifest(path, name)
    check_digest(manifest, path)
    return manifest


def _parsed_manifest(path: Path, name: str) -> dict[str, Any]:
    """The manifest at ``path`` checked against its schema, not yet against its digest."""
    if not path.is_file():
        raise CheckpointError(f"{path}: no checkpoint manifest (save_model writes <name>.json and <name>.safetensors)")
    try:
        manifest = json.loads(path.read_bytes().decode("utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as e:
        raise CheckpointError(f"{path}: not a readable JSON manifest ({e})") from None
    check_manifest(manifest, path, name)
    return dict(manifest)


def _read_weights(path: Path, spec: dict[str, Any], manifest: str) -> dict[str, torch.Tensor]:
    """The tensors of the weights file ``path``, checked against the manifest's ``weights`` entry ``spec``."""
    if not path.is_file():
        raise CheckpointError(f"{path}: weights file is missing")
    try:
        data = path.read_bytes()
    except OSError as e:
        raise CheckpointError(f"{path}: cannot read the weights ({e.strerror or e})") from None
    if len(data) != spec["bytes"]:
        raise CheckpointError(
            f"{path}: {len(data)} bytes, the manifest {manifest} expects {spec['bytes']} (truncated or replaced)"
        )
    if hashlib.sha256(data).hexdigest() != spec["sha256"]:
        raise CheckpointError(f"{path}: SHA-256 differs from the one in the manifest {manifest} (corrupt or replaced)")
    try:
        tensors = load_tensors(data)
    except Exception as e:  # safetensors raises its own error types for a bad header
        raise CheckpointError(f"{path}: not a readable safetensors file ({e})") from None
    for key in sorted(tensors):
        t = tensors[key]
        if (t.is_floating_point() or t.is_complex()) and not bool(torch.isfinite(t).all()):
            bad = int((~torch.isfinite(t)).sum())
            raise CheckpointError(
                f"{path}: tensor {key!r} holds {bad} of {t.numel()} values that are not finite (NaN or inf); "
                "the model cannot run, train it again"
            )
    return tensors


def _describe_mismatch(expected: Mapping[str, torch.Tensor], found: Mapping[str, torch.Tensor]) -> str:
    missing = sorted(set(expected) - set(found))
    unexpected = sorted(set(found) - set(expected))
    shapes = [
        f"{k}: {tuple(found[k].shape)} {found[k].dtype} vs model {tuple(expected[k].shape)} {expected[k].dtype}"
        for k in sorted(set(expected) & set(found))
        if found[k].shape != expected[k].shape or found[k].dtype != expected[k].dtype
    ]
    parts = []
    if missing:
        parts.append(f"missing tensors {missing[:5]}{' …' if len(missing) > 5 else ''}")
    if unexpected:
        parts.append(f"unexpected tensors {unexpected[:5]}{' …' if len(unexpected) > 5 else ''}")
    if shapes:
        parts.append(f"other shapes {shapes[:3]}{' …' if len(shapes) > 3 else ''}")
    return "; ".join(parts)


def load_model(
    directory: str | Path,
    name: str,
    registry: Mapping[str, str] | None = None,
    *,
    config: Any = None,
) -> tuple[nn.Module, dict[str, Any]]:
    """Rebuild a saved model (in eval mode) and return it with the saved ``extra``.

    Args:
        directory: the checkpoint folder.
        name: the model name (``<name>.json`` / ``<name>.safetensors``).
        registry: name → ``"module:Class"``; :data:`~clapmpc.coarse.registry.MODELS` by default.
        config: if given, the saved config must equal it.

    Raises:
        CheckpointError: see the module docstring.
    """
    manifest_path, weights_path = _paths(directory, name)
    manifest = _parsed_manifest(manifest_path, name)  # its digest last: the specific problems are named first
    registry = MODELS if registry is None else registry
    try:
        cls = model_class(name, registry)
        cfg_cls = config_class(cls)
    except ClapmpcError as e:
        raise CheckpointError(f"{manifest_path}: {e}") from None
    if manifest["class"] != _class_path(cls):
        raise CheckpointError(f"{manifest_path}: saved from class {manifest['class']}, registry has {_class_path(cls)}")
    try:
        saved = cfg_cls.from_dict(manifest["config"])  # type: ignore[attr-defined]
    except (ClapmpcError, TypeError, ValueError) as e:
        raise CheckpointError(f"{manifest_path}: config does not fit {cfg_cls.__name__} ({e})") from None
    if config is not None and saved != config:
        theirs, ours = saved.to_dict(), config.to_dict()
        diff = sorted(k for k in set(theirs) | set(ours) if theirs.get(k) != ours.get(k))
        raise CheckpointError(f"{manifest_path}: saved config differs from the expected one in {diff}")
    tensors = _read_weights(weights_path, manifest["weights"], manifest_path.name)
    listed = manifest["tensors"]
    if sorted(listed) != sorted(tensors):
        raise CheckpointError(f"{weights_path}: tensor names differ from those listed in {manifest_path.name}")
    for key, t in tensors.items():
        found, want = [str(t.dtype).removeprefix("torch."), list(t.shape)], [listed[key]["dtype"], listed[key]["shape"]]
        if found != want:
            raise CheckpointError(f"{weights_path}: tensor {key!r} is {found}, {manifest_path.name} lists {want}")
    model = cls(saved)
    expected = model.state_dict()
    problem = _describe_mismatch(expected, tensors)
    if problem:
        raise CheckpointError(
            f"{weights_path}: does not match {cls.__name__} built from the config in {manifest_path.name}: {problem}"
        )
    check_digest(manifest, manifest_path)
    model.load_state_dict(tensors, strict=True)
    model.eval()
    extra = manifest["extra"]
    return model, extra if isinstance(extra, dict) else {}
