"""Two evaluation reports paired on their common scenarios."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import pytest

from distributed.compare import main, paired


def row(scenario: str, success: bool, reward: float, failure: str | None = None) -> dict[str, Any]:
    return {
        "scenario": scenario,
        "template": scenario.split(":")[0],
        "success": success,
        "reward": reward,
        "failure": failure,
    }


BASE = {
    "policy": "mcts-offline",
    "scenarios": [
        row("merge:1", True, 10.0),
        row("merge:2", False, 2.0, "cut_in"),
        row("roundabout:3", True, 8.0),
        row("highway:4", True, 9.0),
    ],
}
OTHER = {
    "policy": "mcts-dqn-online-ego",
    "scenarios": [
        row("merge:1", True, 12.0),
        row("merge:2", True, 9.0),
        row("roundabout:3", False, 1.0, "crossing"),
        row("intersection:5", False, 0.0, "timeout_slow"),  # not in BASE: left out
    ],
}


def test_reports_are_paired_on_their_common_scenarios_with_failures_by_class() -> None:
    c = paired(BASE, OTHER)
    assert c["scenarios"] == 3
    assert c["success"]["base"] == pytest.approx(2 / 3) and c["success"]["difference"] == pytest.approx(0.0)
    assert c["reward"]["difference"] == pytest.approx((2 + 7 - 7) / 3)
    assert c["won"] == [{"scenario": "merge:2", "base_failure": "cut_in"}]
    assert c["lost"] == [{"scenario": "roundabout:3", "other_failure": "crossing"}]
    assert c["failures_by_template"]["merge"] == {"base": {"cut_in": 1}, "other": {}}
    assert c["failures_by_template"]["roundabout"] == {"base": {}, "other": {"crossing": 1}}


def test_first_pairs_only_the_first_common_scenarios_in_the_base_order() -> None:
    c = paired(BASE, OTHER, first=2)
    assert c["scenarios"] == 2 and c["won"] == [{"scenario": "merge:2", "base_failure": "cut_in"}] and c["lost"] == []
    assert c["reward"]["difference"] == pytest.approx((2 + 7) / 2)


def test_the_command_writes_both_files_and_refuses_reports_with_nothing_in_common(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    a, b = tmp_path / "a.json", tmp_path / "b.json"
    a.write_text(json.dumps(BASE))
    b.write_text(json.dumps(OTHER))
    assert main([str(a), str(b), "--out", str(tmp_path / "c")]) == 0
    assert "Lost (1): roundabout:3 (crossing)" in (tmp_path / "c" / "compare.md").read_text()
    assert json.loads((tmp_path / "c" / "compare.json").read_text())["scenarios"] == 3
    assert main([str(a), str(b), "--first", "1", "--out", str(tmp_path / "d")]) == 0
    assert json.loads((tmp_path / "d" / "compare.json").read_text())["scenarios"] == 1
    b.write_text(json.dumps({**OTHER, "scenarios": OTHER["scenarios"][3:]}))
    capsys.readouterr()
    assert main([str(a), str(b)]) == 2
    assert "share no scenario" in capsys.readouterr().err
