"""Damaged copies of demonstrations, checkpoints, training states, caches and JSON files: never a silent misread."""

from __future__ import annotations

from pathlib import Path

from clapmpc.eval.reliability.corruption import TARGETS, classify, run_corruption


def test_a_small_campaign_has_no_failure(tmp_path: Path) -> None:
    result = run_corruption(tmp_path, budget=40, seed=0)
    assert result["failures"] == 0, result["failed"]
    assert result["trials"] == 40 and result["clean"] + result["identical"] + result["rebuilt"] == 40
    assert set(result["by_target"]) == set(TARGETS)
    assert result["by_target"]["cache"].get("rebuilt", 0) >= 1  # a damaged cache is prepared again
    assert all(result["by_target"][t].get("clean", 0) >= 1 for t in ("demos", "checkpoint", "train_state", "json"))


def test_what_counts_as_a_failure() -> None:
    message = "DatasetError: /tmp/x/demos.h5: demo_1: its data differ from their checksum"
    clean: dict[str, object] = {"error": message, "clean": True}
    assert classify("demos", "demos.h5", clean, "abc") == "clean"
    assert classify("demos", "demos.h5", {**clean, "clean": False}, "abc") == "failure"  # not a ClapmpcError
    assert classify("demos", "other.h5", clean, "abc") == "failure"  # the damaged file is not named
    assert classify("demos", "demos.h5", {**clean, "error": message + "\nTraceback"}, "abc") == "failure"
    assert classify("cache", "demos.h5", clean, "abc") == "failure"  # a cache must be prepared again
    assert classify("json", "a.json", {"fingerprint": "abc", "rebuilt": False}, "abc") == "identical"
    assert classify("cache", "a.json", {"fingerprint": "abc", "rebuilt": True}, "abc") == "rebuilt"
    assert classify("json", "a.json", {"fingerprint": "abd", "rebuilt": False}, "abc") == "failure"  # silently other
