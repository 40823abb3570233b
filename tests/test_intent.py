"""Intents: validation and the FIFO buffer."""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest

from clapmpc.errors import TargetError
from clapmpc.intent import Intent, IntentBuffer, Primitive


def _pose(x: float = 0.4) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = pin.exp3(np.array([np.pi, 0.0, 0.0]))
    T[:3, 3] = [x, 0.0, 0.3]
    return T


def test_valid_intent_passes() -> None:
    Intent(Primitive.GRASP, _pose(), gripper_width=0.02).validate()


@pytest.mark.parametrize(
    "R",
    [
        np.diag([1.0, 1.0, 2.0]),
        np.diag([1.0, 1.0, -1.0]),
        np.array([[1.0, 0.1, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]),
    ],
)
def test_rejects_non_orthonormal_rotations(R: np.ndarray) -> None:
    T = _pose()
    T[:3, :3] = R
    with pytest.raises(TargetError, match="orthonormal"):
        Intent(Primitive.REACH, T).validate()


@pytest.mark.parametrize(
    "kwargs",
    [
        {"gripper_width": np.nan},
        {"distance": np.inf},
        {"approach": (0.0, np.nan, -1.0)},
        {"direction": (np.inf, 0.0, 0.0)},
        {"confidence": np.nan},
        {"roi": ((0.0, 0.0, 0.0), (np.nan, 0.1, 0.1))},
        {"q_target": (0.0, np.inf, 0.0)},
    ],
)
def test_rejects_non_finite_values(kwargs: dict) -> None:
    with pytest.raises(TargetError):
        Intent(Primitive.REACH, _pose(), **kwargs).validate()


@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
def test_rejects_non_finite_pose(bad: float) -> None:
    T = _pose()
    T[1, 3] = bad
    with pytest.raises(TargetError, match="finite"):
        Intent(Primitive.REACH, T).validate()


def test_push_needs_a_direction() -> None:
    with pytest.raises(TargetError, match="direction"):
        Intent(Primitive.PUSH, _pose(), distance=0.1).validate()
    Intent(Primitive.PUSH, _pose(), direction=(1.0, 0.0, 0.0), distance=0.1).validate()


def test_buffer_is_fifo() -> None:
    buffer = IntentBuffer()
    intents = [Intent(Primitive.REACH, _pose(0.3 + 0.01 * i), step_text=str(i)) for i in range(5)]
    for intent in intents:
        buffer.push(intent)
    assert len(buffer) == 5
    assert [i.step_text for i in buffer] == ["0", "1", "2", "3", "4"]
    assert buffer.peek() is intents[0]
    popped = [buffer.pop() for _ in range(5)]
    assert popped == intents
    assert buffer.pop() is None and buffer.peek() is None and len(buffer) == 0


def test_buffer_validates_and_clears() -> None:
    buffer = IntentBuffer(capacity=2)
    T = _pose()
    T[0, 3] = np.nan
    with pytest.raises(TargetError):
        buffer.push(Intent(Primitive.REACH, T))
    assert len(buffer) == 0
    for i in range(3):
        buffer.push(Intent(Primitive.REACH, _pose(), step_text=str(i)))
    assert [i.step_text for i in buffer] == ["1", "2"]  # bounded: the oldest is dropped
    assert "reach" in repr(buffer)
    buffer.clear()
    assert len(buffer) == 0
