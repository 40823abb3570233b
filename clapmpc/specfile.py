"""Reading spec files (robots, tasks): TOML in, a validated pydantic model out, or one error
that names the file, the first offending field and what was expected."""

from __future__ import annotations

import tomllib
from pathlib import Path
from typing import Any, TypeVar

from pydantic import BaseModel, ValidationError

from clapmpc.errors import SpecError

M = TypeVar("M", bound=BaseModel)


def field_path(loc: tuple[Any, ...]) -> str:
    """pydantic's error location as a dotted path: ``arm.joints[2]``."""
    out = ""
    for part in loc:
        out += f"[{part}]" if isinstance(part, int) else (f".{part}" if out else str(part))
    return out


def validate(model: type[M], data: dict[str, Any], path: Path | None, error: type[SpecError]) -> M:
    """``model`` from ``data``; a validation failure becomes ``error`` naming file and field."""
    try:
        return model.model_validate({**data, "spec_path": path})
    except ValidationError as exc:
        errors = exc.errors()
        msg = errors[0]["msg"].removeprefix("Value error, ")
        if len(errors) > 1:
            msg += f" (and {len(errors) - 1} more problem{'s' if len(errors) > 2 else ''})"
        raise error(msg, file=path, field=field_path(tuple(errors[0]["loc"])) or None) from None


def read_toml(path: Path, error: type[SpecError]) -> dict[str, Any]:
    """The parsed TOML file; a missing, unreadable or malformed file becomes ``error``."""
    if not path.is_file():
        raise error("file not found", file=path)
    try:
        return tomllib.loads(path.read_text())
    except tomllib.TOMLDecodeError as exc:
        raise error(f"malformed TOML: {exc}", file=path) from None
    except UnicodeDecodeError:
        raise error("not a UTF-8 text file", file=path) from None
