"""Jerk-limited joint references reach their targets within the limits."""

from __future__ import annotations

import numpy as np
import pytest

from clapmpc.errors import TargetError
from clapmpc.fine.reference import JointReference


def make() -> JointReference:
    ones = np.ones(3)
    return JointReference(ones, 4 * ones, 50 * ones, 0.002, -2 * ones, 2 * ones)


def test_reaches_target_within_limits() -> None:
    ref = make()
    ref.reset(np.zeros(3))
    target = np.array([1.0, -0.5, 0.2])
    ref.set_target(target)
    q_prev, dq_prev = np.zeros(3), np.zeros(3)
    for _ in range(5000):
        q, dq = ref.step()
        assert np.all(np.abs(dq) <= 1.0 + 1e-9)
        assert np.all(np.abs(dq - dq_prev) / 0.002 <= 4.0 + 1e-6)
        q_prev, dq_prev = q.copy(), dq.copy()
        if ref.finished:
            break
    assert ref.finished
    np.testing.assert_allclose(q_prev, target, atol=1e-9)


def test_retarget_mid_motion_keeps_velocity_continuous() -> None:
    ref = make()
    ref.reset(np.zeros(3))
    ref.set_target(np.ones(3))
    for _ in range(300):
        _, dq = ref.step()
    ref.set_target(-np.ones(3))
    _, dq2 = ref.step()
    assert np.all(np.abs(dq2 - dq) <= 4.0 * 0.002 + 1e-9)


@pytest.mark.parametrize("target", [[np.nan, 0, 0], [0, np.inf, 0], [0, 0, 3.0], [0, 0]])
def test_bad_targets_raise(target: list[float]) -> None:
    ref = make()
    ref.reset(np.zeros(3))
    with pytest.raises(TargetError):
        ref.set_target(np.array(target, dtype=float))
