"""``clapmpc collect`` and coarse training killed at random moments: resumed, nothing lost or duplicated."""

from __future__ import annotations

from pathlib import Path

import pytest

from clapmpc.eval.reliability.kills import compare, run_kills


def test_killed_collections_resume_to_the_uninterrupted_file(tmp_path: Path) -> None:
    result = run_kills(tmp_path, kills=3, seed=0, episodes=3)
    bad = [t for t in result["trials"] if t["unresumable"] or t["lost"] or t["duplicated"] or t["different"]]
    assert bad == []
    assert result["unresumable"] == result["lost"] == result["duplicated"] == result["different"] == 0
    assert all(t["killed"] for t in result["trials"])


@pytest.mark.slow
def test_killed_trainings_resume_to_the_uninterrupted_weights(tmp_path: Path) -> None:
    result = run_kills(tmp_path, kills=1, seed=1, episodes=2, train_kills=2)
    assert result["train_unresumable"] == result["train_different"] == 0
    assert result["unresumable"] == result["lost"] == result["duplicated"] == result["different"] == 0


def test_lost_duplicated_and_different_episodes_are_counted() -> None:
    def episode(variation: int, seed: int, checksum: str = "x") -> dict:
        return {"checksum": checksum, "variation": variation, "seed": seed, "success": True}

    reference = {0: episode(0, 0), 1: episode(1, 0), 2: episode(2, 0)}
    assert compare(reference, reference) == {"lost": 0, "duplicated": 0, "different": 0}
    found = {0: episode(0, 0), 1: episode(1, 0, "y"), 3: episode(0, 0)}
    assert compare(found, reference) == {"lost": 1, "duplicated": 2, "different": 1}
