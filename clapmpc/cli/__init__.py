"""The ``clapmpc`` command: one module per verb group. Nothing in the library imports this package.

Every user error is a :class:`ClapmpcError`: it is printed on one line and the command exits
with status 2 (1 means "ran, but a check failed").
"""

from __future__ import annotations

import os
import sys

os.environ.setdefault("MUJOCO_GL", "egl")  # offscreen rendering on a CPU; before mujoco loads

from clapmpc.cli import (  # noqa: F401 (registers the verbs)
    bench,
    bench_coarse,
    collect,
    demo,
    eval,
    robot,
    run,
    study,
    task,
    train,
    train_flat,
)
from clapmpc.cli.app import app
from clapmpc.errors import ClapmpcError


def main() -> None:
    """Entry point of the console script."""
    try:
        app(prog_name="clapmpc")
    except ClapmpcError as exc:
        print(f"error: {' '.join(str(exc).split())}", file=sys.stderr)  # one line, whatever a library said
        sys.exit(2)
    except OSError as exc:  # an unwritable --out or --json, a full disk…
        where = f"{exc.filename}: " if exc.filename else ""
        print(f"error: {where}{exc.strerror or exc}", file=sys.stderr)
        sys.exit(2)
