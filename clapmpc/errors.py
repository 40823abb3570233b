"""All errors a user can cause, in one place.

Every error carries enough context to act on: the file, the field or name, and what was
expected. The CLI prints ``str(error)`` on one line and exits with status 2.
"""

from __future__ import annotations

from collections.abc import Iterable
from pathlib import Path


class ClapmpcError(Exception):
    """Base class of every error raised for bad input or an impossible request."""


def _where(file: str | Path | None, field: str | None) -> str:
    parts = [str(p) for p in (file, field) if p]
    return ": ".join(parts)


class SpecError(ClapmpcError):
    """A spec file (robot or task) is missing, malformed or inconsistent.

    Args:
        message: what is wrong and what was expected.
        file: the file that holds the error.
        field: dotted path of the offending field (``arm.joints[2]``).
    """

    def __init__(self, message: str, file: str | Path | None = None, field: str | None = None):
        self.file = str(file) if file is not None else None
        self.field = field
        where = _where(file, field)
        super().__init__(f"{where}: {message}" if where else message)


class RobotSpecError(SpecError):
    """A robot spec or its URDF is invalid."""


class TaskSpecError(SpecError):
    """A task spec is invalid."""


class CellSpecError(SpecError):
    """A cell calibration file (the calibrated fixtures) that cannot be used."""


class UnknownNameError(ClapmpcError):
    """A name (robot, task, backend, solver…) is not one of the available ones."""

    def __init__(self, kind: str, name: str, available: Iterable[str]):
        self.kind = kind
        self.name = name
        self.available = sorted(available)
        listing = ", ".join(self.available) if self.available else "(none)"
        super().__init__(f"unknown {kind} {name!r}; available: {listing}")


class SolverError(ClapmpcError):
    """An optimization problem could not be solved or was ill-posed."""


class TargetError(ClapmpcError):
    """A target is not finite, or lies outside the reachable workspace."""


class CheckpointError(ClapmpcError):
    """A checkpoint is missing, corrupt or does not match the model."""


class DatasetError(ClapmpcError):
    """A dataset is missing, corrupt or does not follow the schema."""


class ConfigError(ClapmpcError):
    """A model or training configuration holds an invalid value or an unknown key."""


class MissingExtraError(ClapmpcError):
    """An optional feature needs a package (an install extra) or local files that are not there."""


class PerceptionError(ClapmpcError):
    """Perception input is unusable: non-finite or negative depth, mismatched shapes, an empty cloud, an empty box."""


class ObservationError(ClapmpcError):
    """An observation lacks what its consumer needs (camera views on a planning tick, say)."""


class PlannerError(ClapmpcError):
    """A planner produced something the policy cannot carry out (a step it has no template for, too many intents)."""


class UsageError(ClapmpcError):
    """An API was called out of order or with arguments that do not fit (``step`` before ``reset``)."""


class EncoderMismatchError(CheckpointError):
    """A checkpoint records another text encoder than the one asked for."""


class LowConfidenceError(PlannerError):
    """The planner did not understand the instruction well enough to act on it.

    Args:
        phrase: the phrase it could not ground.
        confidence: how sure it was (a similarity or a probability in [0, 1]).
        instruction: the whole instruction.
    """

    failure = "low_confidence"  # the episode's failure reason

    def __init__(self, phrase: str, confidence: float, instruction: str):
        self.phrase, self.confidence, self.instruction = phrase, confidence, instruction
        super().__init__(
            f"low_confidence: could not ground {phrase!r} of the instruction {instruction!r} "
            f"(confidence {confidence:.2f}); rephrase it with an action and an object the planner knows"
        )
