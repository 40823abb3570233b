"""Reading spec files (robots, tasks): TOML in, a validated pydantic model out, or one error
that names the file, the first offending field and what was expected.

Fields declare their meaning with the validators below: :func:`number` (a real number, never a
boolean, within a physical range, with its unit in the message), :func:`whole` (an integer),
:data:`Name` / :func:`nonblank` (a non-empty string) and :func:`inside_path` (a path that stays
inside the spec's folder).
"""

from __future__ import annotations

import math
import tomllib
from collections.abc import Callable
from pathlib import Path, PurePosixPath, PureWindowsPath
from typing import Annotated, Any, TypeVar

from pydantic import AfterValidator, BaseModel, PlainValidator, ValidationError

from clapmpc.errors import SpecError

M = TypeVar("M", bound=BaseModel)
MAX_SPEC_BYTES = 1 << 20  # a spec file is a few kB; anything larger is not one
MAX_NESTING = 16  # tables and arrays inside each other; the project's specs use at most 6


def field_path(loc: tuple[Any, ...]) -> str:
    """pydantic's error location as a dotted path: ``arm.joints[2]``."""
    out = ""
    for part in loc:
        out += f"[{part}]" if isinstance(part, int) else (f".{part}" if out else str(part))
    return out


def validate(model: type[M], data: dict[str, Any], path: Path | None, error: type[SpecError]) -> M:
    """``model`` from ``data``; a validation failure becomes ``error`` naming file and field.

    Checks of meaning that raise a :class:`SpecError` themselves (they name their own field)
    pass through unchanged.
    """
    try:
        return model.model_validate({**data, "spec_path": path})
    except ValidationError as exc:
        errors = exc.errors()
        msg = errors[0]["msg"].removeprefix("Value error, ")
        if len(errors) > 1:
            msg += f" (and {len(errors) - 1} more problem{'s' if len(errors) > 2 else ''})"
        raise error(msg, file=path, field=field_path(tuple(errors[0]["loc"])) or None) from None
    except RecursionError:
        raise error(f"nested more than {MAX_NESTING} levels deep", file=path) from None


def nesting_depth(value: Any, limit: int = MAX_NESTING) -> int:
    """How deeply tables and arrays nest in ``value`` (a scalar: 0); stops counting past ``limit``."""
    stack: list[tuple[Any, int]] = [(value, 0)]
    deepest = 0
    while stack:
        item, depth = stack.pop()
        deepest = max(deepest, depth)
        if deepest > limit:
            return deepest
        children = item.values() if isinstance(item, dict) else item if isinstance(item, list) else ()
        stack.extend((child, depth + 1) for child in children)
    return deepest


def read_toml(path: Path, error: type[SpecError]) -> dict[str, Any]:
    """The parsed TOML file; a missing, unreadable, oversized, malformed or too deeply nested file becomes ``error``."""
    if not path.is_file():
        raise error("file not found", file=path)
    try:
        raw = path.read_bytes()
    except OSError as exc:
        raise error(f"cannot read the file: {exc.strerror or exc}", file=path) from None
    if len(raw) > MAX_SPEC_BYTES:
        raise error(f"{len(raw)} bytes; a spec file holds at most {MAX_SPEC_BYTES} bytes", file=path)
    try:
        data = tomllib.loads(raw.decode("utf-8"))
    except UnicodeDecodeError:
        raise error("not a UTF-8 text file", file=path) from None
    except tomllib.TOMLDecodeError as exc:
        raise error(f"malformed TOML: {exc}", file=path) from None
    except RecursionError:
        raise error(f"malformed TOML: nested more than {MAX_NESTING} levels deep", file=path) from None
    if nesting_depth(data) > MAX_NESTING:
        raise error(f"nested more than {MAX_NESTING} levels deep; a spec needs at most {MAX_NESTING}", file=path)
    return data


# -- field validators -------------------------------------------------------------------------
def _shown(value: Any) -> str:
    if isinstance(value, bool):
        return f"{str(value).lower()} (a boolean)"
    text = repr(value)
    return text if len(text) <= 40 else text[:37] + "..."


def _interval(lo: float, hi: float, lo_open: bool, hi_open: bool) -> str:
    return f"{'(' if lo_open else '['}{lo:g}, {hi:g}{')' if hi_open else ']'}"


def number(lo: float, hi: float, unit: str, *, lo_open: bool = False, hi_open: bool = False) -> PlainValidator:
    """A real number in ``[lo, hi]`` (``lo_open``/``hi_open``: bound excluded); ``unit`` goes in the message.

    Integers are accepted, booleans, strings, NaN and infinities are not.
    """
    expected = f"a number in {_interval(lo, hi, lo_open, hi_open)}{' ' + unit if unit else ''}"

    def check(value: Any) -> float:
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise ValueError(f"expected {expected}, got {_shown(value)}")
        x = float(value)
        if not math.isfinite(x):
            raise ValueError(f"expected a finite number: {expected}, got {_shown(value)}")
        if not ((lo < x if lo_open else lo <= x) and (x < hi if hi_open else x <= hi)):
            raise ValueError(f"expected {expected}, got {_shown(value)}")
        return x

    return PlainValidator(check, json_schema_input_type=float)


def whole(lo: int, hi: int, what: str = "") -> PlainValidator:
    """An integer in ``[lo, hi]`` (not a boolean, not a float); ``what`` names the quantity in the message."""
    expected = f"a whole number in [{lo}, {hi}]{' ' + what if what else ''}"

    def check(value: Any) -> int:
        if isinstance(value, bool) or not isinstance(value, int) or not lo <= value <= hi:
            raise ValueError(f"expected {expected}, got {_shown(value)}")
        return value

    return PlainValidator(check, json_schema_input_type=int)


def nonblank(value: str) -> str:
    """A string with more than white space in it."""
    if not value.strip():
        raise ValueError("expected a non-empty text, got an empty one")
    return value


Name = Annotated[str, AfterValidator(nonblank)]


def _relative_inside(value: str) -> str:
    nonblank(value)
    parts = PurePosixPath(value.replace("\\", "/")).parts
    if PurePosixPath(value).is_absolute() or PureWindowsPath(value).is_absolute() or value.startswith("~"):
        raise ValueError(f"expected a path relative to the spec's folder, got the absolute path {value!r}")
    if ".." in parts:
        raise ValueError(f"expected a path inside the spec's folder (or package), got {value!r}, which leaves it")
    return value


def inside_path() -> AfterValidator:
    """A relative path without ``..``: it stays inside the folder (or package) it is resolved against."""
    return AfterValidator(_relative_inside)


def is_inside(path: Path, roots: list[Path]) -> bool:
    """Whether ``path`` (symbolic links resolved) lies inside one of ``roots``."""
    resolved = path.resolve()
    return any(resolved.is_relative_to(root.resolve()) for root in roots)


def unique(what: str) -> Callable[[tuple[str, ...]], tuple[str, ...]]:
    """A validator: no item of the tuple twice (``what`` names the items in the message)."""

    def check(items: tuple[str, ...]) -> tuple[str, ...]:
        dup = sorted({i for i in items if items.count(i) > 1})
        if dup:
            raise ValueError(f"{what} listed twice: {dup}")
        return items

    return check
