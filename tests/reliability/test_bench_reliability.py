from __future__ import annotations

import json
from pathlib import Path

from tests.helpers import clapmpc


def test_the_suite_runs_its_campaigns_and_writes_targets(tmp_path: Path) -> None:
    path = tmp_path / "reliability.json"
    out = clapmpc("bench", "reliability", "--campaigns", "soak", "--budget", "4", "--json", str(path))
    assert out.returncode in (0, 1), out.stdout + out.stderr
    saved = json.loads(path.read_text())
    rows = saved["campaigns"]["soak"]["backends"]
    assert set(rows) == {"pinocchio", "mink", "placo"} and all(r["targets"] == 4 for r in rows.values())
    assert "soak pinocchio: penetration <= 1 mm" in saved["targets"]
    assert saved["command"].startswith("clapmpc bench reliability --budget 4")
    assert (out.returncode == 0) == all(t["met"] for t in saved["targets"].values())


def test_an_unknown_campaign_is_one_line() -> None:
    out = clapmpc("bench", "reliability", "--campaigns", "chaos")
    assert out.returncode == 2 and "unknown campaign 'chaos'" in out.stdout + out.stderr
