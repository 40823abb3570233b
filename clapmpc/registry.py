"""Name → ``"package.module:Attr"`` registries whose entries are imported only when asked for.

The IK backends, the coarse models, the planners and the policies each keep one
:class:`Registry`, so a new one is a module plus one line, and heavy dependencies (mink, placo,
torch models, the simulator) load only when their entry is used.
"""

from __future__ import annotations

import importlib
from collections.abc import Iterator, Mapping
from typing import Any

from clapmpc.errors import ClapmpcError, UnknownNameError


def import_target(target: str) -> Any:
    """Import ``"package.module:Attr"``.

    Raises:
        ClapmpcError: the string is malformed, or the module or attribute does not exist.
    """
    module_name, sep, attr = target.partition(":")
    if not sep or not module_name or not attr:
        raise ClapmpcError(f"registry target {target!r}: expected 'package.module:Attr'")
    try:
        module = importlib.import_module(module_name)
    except ImportError as e:
        raise ClapmpcError(f"registry target {target!r}: cannot import {module_name} ({e})") from None
    try:
        return getattr(module, attr)
    except AttributeError:
        raise ClapmpcError(f"registry target {target!r}: {module_name} has no attribute {attr!r}") from None


class Registry(Mapping[str, str]):
    """A read-only mapping of names to import targets, with :meth:`load` to import one.

    Args:
        kind: what the entries are ("IK backend", "planner" …), for error messages.
        targets: name → ``"package.module:Attr"``.
    """

    def __init__(self, kind: str, targets: Mapping[str, str]):
        self.kind = kind
        self._targets = dict(targets)

    def __getitem__(self, name: str) -> str:
        return self._targets[name]

    def __iter__(self) -> Iterator[str]:
        return iter(self._targets)

    def __len__(self) -> int:
        return len(self._targets)

    def __repr__(self) -> str:
        return f"Registry({self.kind!r}, {self._targets})"

    def load(self, name: str) -> Any:
        """The object registered under ``name`` (its module is imported now).

        Raises:
            UnknownNameError: ``name`` is not registered (the message lists the registered names).
        """
        if name not in self._targets:
            raise UnknownNameError(self.kind, name, self._targets)
        return import_target(self._targets[name])
