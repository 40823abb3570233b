"""The ``clapmpc`` Typer application, its sub-command groups and what every verb module shares."""

from __future__ import annotations

import json
import math
import sys
from pathlib import Path
from typing import Annotated, Any

import typer
from rich.console import Console

from clapmpc.errors import ClapmpcError

app = typer.Typer(
    help="Coarse-to-fine, language-aligned robot manipulation.",
    no_args_is_help=True,
    pretty_exceptions_enable=False,
    add_completion=False,
)
robot_app = typer.Typer(help="Robots: list, check, import from URDF.", no_args_is_help=True)
app.add_typer(robot_app, name="robot")
task_app = typer.Typer(help="Task families: list and check them.", no_args_is_help=True)
app.add_typer(task_app, name="task")
bench_app = typer.Typer(help="Benchmarks: print a table, optionally write JSON.", no_args_is_help=True)
app.add_typer(bench_app, name="bench")
train_app = typer.Typer(help="Training: the learned coarse planner's models.", no_args_is_help=True)
app.add_typer(train_app, name="train")
console = Console(width=None if sys.stdout.isatty() else 140)

# options several verbs share, declared once
RobotOption = Annotated[str, typer.Option("--robot", help="robot name or robot.toml")]
PlannerOption = Annotated[str, typer.Option("--planner", help="a registered planner: oracle, learned, tokens")]
CheckpointOption = Annotated[str, typer.Option("--checkpoint", help="learned planner folder")]
RefinerOption = Annotated[
    str, typer.Option("--refiner", help="the fine stage's refiner: qp, residual, diffusion, diffusion_unfiltered")
]
RefinerCheckpointOption = Annotated[
    str, typer.Option("--refiner-checkpoint", help="learned refiner folder (clapmpc train refiner)")
]
IkOption = Annotated[
    str, typer.Option("--ik", help="the fine stage's IK backend: pinocchio (QP on coal), mink or placo")
]
WristEveryOption = Annotated[
    float,
    typer.Option(
        "--wrist-every",
        min=0.0,
        help="with a perceived world, refresh it from the wrist camera every this many seconds between "
        "planning ticks (0: never)",
    ),
]
WorldOption = Annotated[
    str | None,
    typer.Option(
        "--world",
        help="what the fine stage avoids: perceived (from the cameras; default for learned and tokens), "
        "privileged (the simulator's scene; default for the oracle) or table (the calibrated fixtures only)",
    ),
]
WorkersOption = Annotated[int, typer.Option("--workers", min=1, max=256, help="episodes run in this many workers")]
BackendOption = Annotated[str, typer.Option("--backend", help="the parallel backend: process or ray")]
AddressOption = Annotated[
    str,
    typer.Option("--address", help="with --backend ray: a running cluster, 'auto' or HOST:PORT (default: a local one)"),
]


def positive_finite(value: float | None) -> float | None:
    """A typer callback: the option, if given, is a finite number > 0 (a learning rate, say)."""
    if value is not None and not (math.isfinite(value) and value > 0):
        raise typer.BadParameter(f"expected a finite number > 0, got {value}")
    return value


def finite(value: float | None) -> float | None:
    """A typer callback: the option, if given, is a finite number (``min``/``max`` let NaN through)."""
    if value is not None and not math.isfinite(value):
        raise typer.BadParameter(f"expected a finite number, got {value}")
    return value


SeedOption = Annotated[int, typer.Option("--seed", min=0, max=2**31 - 1, help="first seed (≥ 0)")]


def one_line(error: BaseException) -> str:
    """An error's message on one line, whatever a library put in it."""
    text = " ".join(str(error).split())
    return text if isinstance(error, ClapmpcError) else f"{type(error).__name__}: {text}"


def write_json(path: Path, payload: Any) -> None:
    """Write ``payload`` as JSON atomically (a temporary file renamed) and say so."""
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(path.suffix + ".tmp")
    tmp.write_text(json.dumps(payload, indent=2))
    tmp.replace(path)
    console.print(f"wrote {path}")


def parallel_backend(backend: str, address: str) -> str:
    """Check ``--backend`` and ``--address`` together; an address is handed to Ray as ``RAY_ADDRESS``."""
    import os

    from clapmpc.eval.parallel import check_backend

    check_backend(backend)
    if address:
        if backend != "ray":
            raise ClapmpcError(f"--address {address} needs --backend ray (got --backend {backend})")
        os.environ["RAY_ADDRESS"] = address
    return backend


def split_list(text: str) -> tuple[str, ...]:
    """``"a,b,,c"`` → ``("a", "b", "c")``."""
    return tuple(item for item in text.split(",") if item)
