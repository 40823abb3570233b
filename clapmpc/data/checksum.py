"""Checksums of demonstration files: one SHA-256 per episode, one over the file's header.

An episode's digest (:func:`episode_digest`, its group's ``sha256`` attribute) covers its name
and every dataset (path, dtype, shape, bytes) and attribute (path, name, value) under its group.
The header's (``/data``'s ``header_sha256``) covers the other ``/data`` attributes, among them
``episodes``, the JSON list of the episode indices written, so an episode cannot go missing or
appear unnoticed. Files written before checksums existed have no header digest; their episodes
are read unchecked (those with a digest are still checked).

Reading every byte of an episode costs about as much as reading it, so each episode is checked
once per process and file version (path, inode, size, modification time).
"""

from __future__ import annotations

import hashlib
import json
import os
from collections.abc import Iterable
from typing import Any

import h5py
import numpy as np

from clapmpc.errors import DatasetError
from clapmpc.schema import demo as S

_VERIFIED: set[tuple[Any, ...]] = set()
READ_ERRORS = (OSError, KeyError, ValueError, TypeError, RuntimeError)
"""What h5py raises on a damaged file (a bad chunk, a broken object header, an unreadable attribute)."""


def _record(h: Any, *parts: object) -> None:
    for part in parts:
        data = part if isinstance(part, bytes) else str(part).encode("utf-8")
        h.update(len(data).to_bytes(8, "little") + data)


def _value_bytes(value: Any) -> bytes:
    if isinstance(value, bytes):
        return b"b" + value
    if isinstance(value, str):
        return b"s" + value.encode("utf-8")
    a = np.asarray(value)
    if a.dtype.kind in "OSU":
        return b"o" + repr(a.tolist()).encode("utf-8")
    return b"n" + a.dtype.str.encode() + repr(a.shape).encode() + np.ascontiguousarray(a).tobytes()


def _attrs(h: Any, path: str, attrs: h5py.AttributeManager, skip: Iterable[str] = ()) -> None:
    skipped = set(skip)
    for key in sorted(k for k in attrs if k not in skipped):
        _record(h, "A", path, key, _value_bytes(attrs[key]))


def episode_digest(group: h5py.Group, name: str) -> str:
    """SHA-256 (hex) of an episode group's content, as if it were named ``name``.

    Raises:
        OSError, KeyError, ValueError…: h5py cannot read part of the group (see :data:`READ_ERRORS`).
    """
    h = hashlib.sha256()
    _record(h, "episode", name)
    _attrs(h, "", group.attrs, (S.CHECKSUM_ATTR,))
    items: list[tuple[str, Any]] = []
    group.visititems(lambda path, obj: items.append((path, obj)))
    for path, obj in sorted(items, key=lambda item: item[0]):
        if isinstance(obj, h5py.Dataset):
            a = np.asarray(obj[()])
            _record(h, "D", path, a.dtype.str, a.shape, _value_bytes(a))
        else:
            _record(h, "G", path)
        _attrs(h, path, obj.attrs)
    return h.hexdigest()


def header_digest(attrs: h5py.AttributeManager) -> str:
    """SHA-256 (hex) of the ``/data`` attributes but the digest itself."""
    h = hashlib.sha256()
    _attrs(h, S.DATA, attrs, (S.HEADER_DIGEST_ATTR,))
    return h.hexdigest()


def seal_header(data: h5py.Group, episodes: Iterable[int]) -> None:
    """Record the written episode indices and the header's digest on ``/data``."""
    data.attrs[S.EPISODES_ATTR] = json.dumps(sorted(set(episodes)))
    data.attrs[S.HEADER_DIGEST_ATTR] = header_digest(data.attrs)


def _text(value: Any) -> str:
    return value.decode() if isinstance(value, bytes) else str(value)


def listed_episodes(f: h5py.File) -> set[int] | None:
    """The episode indices the header records (None: a file without checksums).

    Raises:
        DatasetError: the header does not match its digest or its list is unreadable.
    """
    try:
        attrs = f[S.DATA].attrs
        if S.HEADER_DIGEST_ATTR not in attrs:
            return None
        stored = _text(attrs[S.HEADER_DIGEST_ATTR])
        actual = header_digest(attrs)
        listed = json.loads(_text(attrs[S.EPISODES_ATTR]))
    except READ_ERRORS as exc:
        raise DatasetError(f"{f.filename}: the /{S.DATA} header cannot be read ({exc}); the file is damaged") from None
    if stored != actual:
        raise DatasetError(f"{f.filename}: the /{S.DATA} header differs from its checksum; the file is damaged")
    if not isinstance(listed, list) or not all(isinstance(i, int) for i in listed):
        raise DatasetError(f"{f.filename}: /{S.DATA}.{S.EPISODES_ATTR} must be a list of episode indices")
    return set(listed)


def _file_key(f: h5py.File) -> tuple[Any, ...]:
    st = os.stat(f.filename)
    return os.path.realpath(f.filename), st.st_ino, st.st_size, st.st_mtime_ns


def verify_episode(f: h5py.File, name: str, required: bool) -> None:
    """Check episode ``name`` against its digest (once per process and file version).

    Args:
        f: an open demonstration file.
        name: the episode's group name (``demo_<i>``).
        required: the file has checksums (a header digest), so the episode must have one.

    Raises:
        DatasetError: the episode cannot be read, has no digest though ``required``, or its
            content differs from its digest.
    """
    where = f"{f.filename}: {name}"
    try:
        group = f[S.DATA][name]
        stored = group.attrs.get(S.CHECKSUM_ATTR)
    except READ_ERRORS as exc:
        raise DatasetError(f"{where}: cannot be read ({exc}); the file is damaged") from None
    if stored is None:
        if required:
            raise DatasetError(f"{where}: has no {S.CHECKSUM_ATTR!r} checksum; the file is damaged")
        return
    key = (*_file_key(f), name, _text(stored))
    if key in _VERIFIED:
        return
    try:
        actual = episode_digest(group, name)
    except READ_ERRORS as exc:
        raise DatasetError(f"{where}: cannot be read ({exc}); the file is damaged") from None
    if actual != _text(stored):
        raise DatasetError(f"{where}: its data differ from their checksum; the file is damaged")
    _VERIFIED.add(key)
