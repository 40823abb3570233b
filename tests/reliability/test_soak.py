"""A small fixed-seed soak of the fine stage on every backend: no limit violation, no NaN, no penetration."""

from __future__ import annotations

import pytest

from clapmpc.eval.reliability.soak import soak

TARGETS = 60
PENETRATION = 1e-3  # [m] the deepest a link may go into an obstacle


@pytest.mark.parametrize("backend", ["pinocchio", "mink", "placo"])
def test_a_random_target_soak_keeps_every_command_safe(backend: str) -> None:
    result = soak("panda", backend, TARGETS, seed=0, timeout=1.0, check_every=10)
    assert result["failure_count"] == 0, result["failures"]
    assert result["joint_limit_violations"] == 0, result["violations"]
    assert result["non_finite_commands"] == 0
    assert result["invalid_accepted"] == 0
    assert result["penetration"] <= PENETRATION, result["worst"]
    kinds = result["kinds"]
    assert kinds["cartesian"] >= 20 and kinds["joint"] >= 15 and kinds.get("invalid", 0) >= 1, kinds
    assert result["refused"] >= kinds.get("invalid", 0)  # every invalid intent is refused, some others too
    assert sum(result["statuses"].values()) + result["refused"] == TARGETS
    assert any(status.endswith("reached") for status in result["statuses"]), result["statuses"]
