"""Digests that make damage detectable: of JSON documents, of tensors, and files replaced atomically.

A *sealed* JSON document carries, under :data:`DIGEST_KEY`, the SHA-256 of its canonical form
(the other keys, sorted, compact separators), so a truncated file, a flipped byte or a deleted key
no longer reads as a valid document. A tensor digest covers names, dtypes, shapes and bytes.
Files are written under a temporary name and renamed, so a reader sees the old file or the new
one, never half of one.

A damaged *cache* is no error: its owner prepares it again and says so with a :class:`CacheWarning`.
"""

from __future__ import annotations

import hashlib
import json
import os
import warnings
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import torch

DIGEST_KEY = "sha256"


class DamagedFileError(ValueError):
    """A file does not hold what was written (its owner turns this into a one-line project error)."""


class CacheWarning(UserWarning):
    """A cache file was damaged or stale and is being prepared again."""


def warn_rebuilt(path: str | Path, reason: str) -> None:
    """Say, once per call site and file, that the cache ``path`` is prepared again and why."""
    warnings.warn(f"{path}: damaged cache ({reason}); preparing it again", CacheWarning, stacklevel=3)


def canonical(doc: Any) -> bytes:
    """The canonical JSON bytes of ``doc`` (sorted keys, compact, NaN kept as JSON's ``NaN``)."""
    return json.dumps(doc, sort_keys=True, separators=(",", ":")).encode("utf-8")


def json_digest(doc: Mapping[str, Any]) -> str:
    """SHA-256 (hex) of a document's canonical form, leaving :data:`DIGEST_KEY` out."""
    return hashlib.sha256(canonical({k: v for k, v in doc.items() if k != DIGEST_KEY})).hexdigest()


def seal(doc: Mapping[str, Any]) -> dict[str, Any]:
    """``doc`` as it reads back from JSON, with its digest under :data:`DIGEST_KEY`."""
    plain = json.loads(json.dumps({k: v for k, v in doc.items() if k != DIGEST_KEY}))
    return {**plain, DIGEST_KEY: json_digest(plain)}


def check_seal(doc: Any, required: bool = True) -> None:
    """Check a parsed document's digest.

    Raises:
        DamagedFileError: not a JSON object, no digest (where ``required``) or another digest.
    """
    if not isinstance(doc, dict):
        raise DamagedFileError(f"a JSON object expected, found {type(doc).__name__}")
    if DIGEST_KEY not in doc:
        if required:
            raise DamagedFileError(f"no {DIGEST_KEY!r} digest: damaged, or written by an older clapmpc")
        return
    if doc[DIGEST_KEY] != json_digest(doc):
        raise DamagedFileError(f"content differs from its {DIGEST_KEY} digest (damaged)")


def read_sealed(path: Path, required: bool = True) -> dict[str, Any]:
    """The sealed JSON document at ``path``, its digest checked.

    Raises:
        DamagedFileError: unreadable, not JSON, or a digest that does not match.
    """
    try:
        doc = json.loads(path.read_bytes().decode("utf-8"))
    except (OSError, UnicodeDecodeError, ValueError) as exc:
        raise DamagedFileError(f"not readable JSON ({exc})") from None
    check_seal(doc, required)
    return dict(doc)


def write_atomic(path: Path, data: bytes) -> None:
    """Write ``data`` to ``path`` through a temporary file and a rename (parents created)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    with open(tmp, "wb") as f:
        f.write(data)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)


def write_sealed(path: Path, doc: Mapping[str, Any], indent: int | None = None) -> dict[str, Any]:
    """Seal ``doc`` and write it atomically to ``path``; the sealed document."""
    sealed = seal(doc)
    write_atomic(path, json.dumps(sealed, indent=indent).encode("utf-8"))
    return sealed


def tensors_digest(tensors: Mapping[str, torch.Tensor], context: str = "") -> str:
    """SHA-256 (hex) over ``context`` and every tensor's name, dtype, shape and bytes, by name."""
    h = hashlib.sha256(context.encode("utf-8"))
    for name in sorted(tensors):
        t = tensors[name].detach().to("cpu").contiguous()
        h.update(f"\0{name}\0{t.dtype}\0{tuple(t.shape)}\0".encode())
        h.update(t.reshape(-1).view(torch.uint8).numpy().tobytes())
    return h.hexdigest()


def file_digest(data: bytes) -> dict[str, Any]:
    """``{"bytes", "sha256"}`` of a file's content."""
    return {"bytes": len(data), DIGEST_KEY: hashlib.sha256(data).hexdigest()}


def check_file_digest(data: bytes, expected: Any) -> None:
    """Check content against :func:`file_digest`'s record.

    Raises:
        DamagedFileError: no record, another size (truncated) or another digest.
    """
    if not isinstance(expected, dict) or not isinstance(expected.get("bytes"), int):
        raise DamagedFileError("no size and digest recorded for it")
    if len(data) != expected["bytes"]:
        raise DamagedFileError(f"{len(data)} bytes, {expected['bytes']} recorded (truncated or replaced)")
    if hashlib.sha256(data).hexdigest() != expected.get(DIGEST_KEY):
        raise DamagedFileError("content differs from its recorded SHA-256 (damaged)")
