"""``clapmpc collect``, ``eval``, ``study`` and coarse training killed at random moments: resumed, nothing lost."""

from __future__ import annotations

from pathlib import Path

import pytest

from clapmpc.errors import UnknownNameError
from clapmpc.eval.reliability.kills import compare, run_kills


def _clean(figures: dict) -> bool:
    return figures["unresumable"] == figures["lost"] == figures["duplicated"] == figures["different"] == 0


def test_killed_collections_and_evaluations_resume_to_the_uninterrupted_output(tmp_path: Path) -> None:
    result = run_kills(tmp_path, kills=2, seed=0, episodes=2, commands=("collect", "eval"))
    for name in ("collect", "eval"):
        figures = result["commands"][name]
        bad = [t for t in figures["trials"] if t["unresumable"] or t["lost"] or t["duplicated"] or t["different"]]
        assert bad == [], name
        assert all(t["killed"] for t in figures["trials"]), name
    assert result["commands"]["eval"]["items"] == 3  # two episode records and the summary
    assert _clean(result) and result["kills"] == 4


@pytest.mark.slow
def test_killed_trainings_resume_to_the_uninterrupted_weights(tmp_path: Path) -> None:
    result = run_kills(tmp_path, kills=2, seed=1, episodes=2, commands=("train",))
    assert _clean(result["commands"]["train"]) and result["commands"]["train"]["items"] > 0


@pytest.mark.slow
def test_killed_studies_resume_to_the_uninterrupted_cells(tmp_path: Path) -> None:
    result = run_kills(tmp_path, kills=2, seed=2, commands=("study",))
    figures = result["commands"]["study"]
    assert _clean(figures) and figures["items"] == 3  # two cells and study.json


def test_an_unknown_command_is_refused(tmp_path: Path) -> None:
    with pytest.raises(UnknownNameError, match="report"):
        run_kills(tmp_path, kills=1, commands=("report",))


def test_lost_duplicated_and_different_items_are_counted() -> None:
    reference = {"a": "1", "b": "2", "c": "3"}
    assert compare(list(reference.items()), reference) == {"lost": 0, "duplicated": 0, "different": 0}
    found = [("a", "1"), ("b", "9"), ("a", "1"), ("d", "4")]  # c lost, a twice, d unknown, b changed
    assert compare(found, reference) == {"lost": 1, "duplicated": 2, "different": 1}
