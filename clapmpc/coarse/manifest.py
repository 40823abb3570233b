"""The schema of a checkpoint manifest (``<name>.json``), checked before anything in it is used.

A manifest is a JSON object with exactly these fields:

=================  ==========================================================================
``format_version`` 1, or 2 (2 adds ``sha256``)
``name``           the model's registered name
``class``          ``"module:Class"`` it was saved from
``config``         the model config's ``to_dict`` (checked by the config class itself)
``extra``          the trainer's data; the known entries are checked (below)
``tensors``        tensor name → ``{"dtype": str, "shape": [int ≥ 0, …]}``
``weights``        ``{"file": "<name>.safetensors", "bytes": int ≥ 0, "sha256": 64 hex digits}``
``sha256``         (format 2) the SHA-256 of the manifest's other fields, so the manifest and,
                   through ``weights.sha256``, the weights are covered by one digest
=================  ==========================================================================

Known ``extra`` entries: ``templates`` (the step-template table of
:func:`~clapmpc.coarse.templates.template_table`: every row's primitive one of
:class:`~clapmpc.intent.Primitive`, its vectors finite and of the right length); for
``keypoint_zoom``, ``zoom`` (``scale`` > 0, ``splat`` ≥ 0); for ``tokens``, ``codec`` (a
:class:`~clapmpc.tokens.MacroTokenCodec`) with its ``chunk`` (≥ 1 samples). Other entries are the
trainer's (the refiners' ``options``, the data files, timings).
Every violation is a :class:`~clapmpc.errors.CheckpointError` naming the file and the field.
"""

from __future__ import annotations

import math
import re
from pathlib import Path
from typing import Any

from clapmpc.coarse.integrity import DIGEST_KEY, DamagedFileError, check_seal
from clapmpc.errors import CheckpointError, ClapmpcError
from clapmpc.intent import Primitive

FORMAT_VERSION = 2
READABLE_VERSIONS = (1, 2)
FIELDS = ("format_version", "name", "class", "config", "extra", "tensors", "weights")
_HEX64 = re.compile(r"^[0-9a-f]{64}$")
_CLASS = re.compile(r"^[A-Za-z_][\w.]*:[A-Za-z_][\w.]*$")
ROW_VECTORS = {"offset": 3, "approach": 3, "direction": 3}
ROW_NUMBERS = ("offset_spread", "distance")
ROW_FLAGS = ("keep_rotation", "top_down")
ROW_NULLABLE = ("gripper_width",)  # present, a number or null
ROW_OPTIONAL = ("above_floor",)  # absent (older tables), a number or null


def _number(value: Any) -> bool:
    return isinstance(value, int | float) and not isinstance(value, bool) and math.isfinite(value)


def _vector(value: Any, n: int) -> bool:
    return isinstance(value, list) and len(value) == n and all(_number(v) for v in value)


def _rotation(value: Any) -> bool:
    return isinstance(value, list) and len(value) == 3 and all(_vector(r, 3) for r in value)


def _fail(path: Path, field: str, expected: str, value: Any) -> CheckpointError:
    shown = repr(value)
    shown = shown if len(shown) <= 60 else shown[:57] + "..."
    return CheckpointError(f"{path}: {field}: expected {expected}, got {shown}")


def check_manifest(manifest: Any, path: Path, name: str) -> None:
    """Check a parsed manifest against the schema of the module docstring (not its digest: :func:`check_digest`).

    Raises:
        CheckpointError: naming ``path`` and the first field that is wrong.
    """
    if not isinstance(manifest, dict) or any(k not in manifest for k in FIELDS):
        keys = sorted(manifest) if isinstance(manifest, dict) else type(manifest).__name__
        raise CheckpointError(f"{path}: not a checkpoint manifest; expected keys {list(FIELDS)}, got {keys}")
    version = manifest["format_version"]
    if version not in READABLE_VERSIONS or isinstance(version, bool):
        raise CheckpointError(f"{path}: format_version {version!r}; this version of clapmpc reads {FORMAT_VERSION}")
    allowed = set(FIELDS) | ({DIGEST_KEY} if version >= 2 else set())
    unknown = sorted(set(manifest) - allowed)
    if unknown:
        raise CheckpointError(f"{path}: unknown fields {unknown} (format {version} has {sorted(allowed)})")
    if manifest["name"] != name:
        raise CheckpointError(f"{path}: holds model {manifest['name']!r}, not {name!r}")
    if not isinstance(manifest["class"], str) or not _CLASS.match(manifest["class"]):
        raise _fail(path, "class", "'module:Class'", manifest["class"])
    for key in ("config", "extra", "tensors", "weights"):
        if not isinstance(manifest[key], dict):
            raise _fail(path, key, "a JSON object", manifest[key])
    _check_tensors(manifest["tensors"], path)
    _check_weights(manifest["weights"], path, name)
    _check_extra(manifest["extra"], path, name)


def check_digest(manifest: dict[str, Any], path: Path) -> None:
    """Check a schema-checked manifest against its digest (format 2; format 1 has none).

    Raises:
        CheckpointError: no digest, or one that does not match the manifest.
    """
    if manifest["format_version"] >= 2:
        try:
            check_seal(manifest)
        except DamagedFileError as exc:
            raise CheckpointError(f"{path}: {exc}; the checkpoint is damaged, train or copy it again") from None


def _check_tensors(tensors: dict[str, Any], path: Path) -> None:
    for key, spec in tensors.items():
        if not isinstance(spec, dict) or not isinstance(spec.get("dtype"), str):
            raise _fail(path, f"tensors.{key}", "{'dtype': str, 'shape': [int, ...]}", spec)
        shape = spec.get("shape")
        if not isinstance(shape, list) or not all(isinstance(n, int) and not isinstance(n, bool) and n >= 0
                                                  for n in shape):  # fmt: skip
            raise _fail(path, f"tensors.{key}.shape", "a list of integers >= 0", shape)


def _check_weights(weights: dict[str, Any], path: Path, name: str) -> None:
    if not isinstance(weights.get("file"), str):
        raise _fail(path, "weights.file", f"a file name ({name}.safetensors)", weights.get("file"))
    size = weights.get("bytes")
    if not isinstance(size, int) or isinstance(size, bool) or size < 0:
        raise _fail(path, "weights.bytes", "an integer >= 0", size)
    if not isinstance(weights.get(DIGEST_KEY), str) or not _HEX64.match(weights[DIGEST_KEY]):
        raise _fail(path, f"weights.{DIGEST_KEY}", "64 hex digits", weights.get(DIGEST_KEY))


def _check_extra(extra: dict[str, Any], path: Path, name: str) -> None:
    if "templates" in extra:
        check_templates(extra["templates"], path)
    if "zoom" in extra and name == "keypoint_zoom":
        zoom = extra["zoom"]
        if not isinstance(zoom, dict) or not (_number(zoom.get("scale")) and zoom["scale"] > 0):
            raise _fail(path, "extra.zoom.scale", "a number > 0", zoom.get("scale") if isinstance(zoom, dict) else zoom)
        if not isinstance(zoom.get("splat"), int) or isinstance(zoom["splat"], bool) or zoom["splat"] < 0:
            raise _fail(path, "extra.zoom.splat", "an integer >= 0", zoom.get("splat"))
    if "codec" in extra and name == "tokens":
        from clapmpc.tokens import MacroTokenCodec

        try:
            MacroTokenCodec.from_dict(extra["codec"])
        except ClapmpcError as exc:
            raise CheckpointError(f"{path}: extra.codec: {exc}") from None
        chunk = extra.get("chunk")
        if not isinstance(chunk, int) or isinstance(chunk, bool) or chunk < 1:
            raise _fail(path, "extra.chunk", "an integer >= 1 (samples a token spans)", chunk)


def check_templates(templates: Any, path: Path) -> None:
    """Check a step-template table (``extra["templates"]``) row by row.

    Raises:
        CheckpointError: naming the row and field (an unknown primitive, a vector of the wrong length…).
    """
    if not isinstance(templates, dict):
        raise _fail(path, "extra.templates", "an object (step template -> row)", templates)
    primitives = [p.value for p in Primitive]
    for key, row in templates.items():
        where = f"extra.templates[{key!r}]"
        if not isinstance(row, dict):
            raise _fail(path, where, "an object", row)
        if row.get("primitive") not in primitives:
            raise _fail(path, f"{where}.primitive", f"one of {primitives}", row.get("primitive"))
        for field, n in ROW_VECTORS.items():
            if not _vector(row.get(field), n):
                raise _fail(path, f"{where}.{field}", f"{n} finite numbers", row.get(field))
        for field in ROW_NUMBERS:
            if not _number(row.get(field)):
                raise _fail(path, f"{where}.{field}", "a finite number", row.get(field))
        for field in ROW_FLAGS:
            if not isinstance(row.get(field), bool):
                raise _fail(path, f"{where}.{field}", "true or false", row.get(field))
        for field in (*ROW_NULLABLE, *ROW_OPTIONAL):
            if (field in ROW_NULLABLE and field not in row) or (row.get(field) is not None and not _number(row[field])):
                raise _fail(path, f"{where}.{field}", "a finite number or null", row.get(field, "(missing)"))
        if "rotation" not in row or (row["rotation"] is not None and not _rotation(row["rotation"])):
            raise _fail(path, f"{where}.rotation", "a 3x3 matrix or null", row.get("rotation"))
        rotations = row.get("rotations", [])
        if not isinstance(rotations, list) or not all(_rotation(r) for r in rotations):
            raise _fail(path, f"{where}.rotations", "a list of 3x3 matrices", rotations)
