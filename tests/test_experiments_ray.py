"""The experiment runner end to end on the session's Ray cluster: train, evaluate, the series, the results."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import pytest
import yaml

from common.config import Config
from distributed import experiments, results
from distributed.experiments import plan
from distributed.recorded import total_hours
from distributed.specs import load_spec
from tests.conftest import ROOT
from tests.test_experiments import runner_args


def smoke_spec(tmp_path: Path, smoke_cfg: Config) -> Path:
    cfg = tmp_path / "smoke.yaml"
    data = yaml.safe_load((ROOT / "configs" / "smoke.yaml").read_text())
    data["scenario"]["cache_dir"] = smoke_cfg.scenario.cache_dir
    cfg.write_text(yaml.safe_dump(data))
    spec = {
        "config": str(cfg),
        "seeds": [0],
        "rows": [{"row": "IDM Agent", "policy": "idm"}, {"row": "DQN Agent", "policy": "dqn"}],
        "paper": {"DQN Agent": {"success_rate": 0.53}},
        "series": {"rows": ["DQN Agent"], "control": "IDM Agent"},
    }
    path = tmp_path / "table1.yaml"
    path.write_text(yaml.safe_dump(spec))
    return path


@pytest.mark.slow
def test_experiments_end_to_end_on_ray(ray_cluster: Any, tmp_path: Path, smoke_cfg: Config) -> None:
    """Train the DQN row on Ray, evaluate both rows and the DQN run's series, re-run (nothing left),
    then the results."""
    spec = smoke_spec(tmp_path, smoke_cfg)
    out = tmp_path / "runs"
    assert experiments.main([str(spec), "--out", str(out), "--num-actors", "1", "--address", ray_cluster.address]) == 0
    assert experiments.main([str(spec), "--out", str(out), "--num-actors", "1", "--dry-run"]) == 0
    assert plan([load_spec(spec)], out, runner_args(num_actors=1)) == []
    runs = [json.loads(line) for line in (out / "durations.jsonl").read_text().splitlines()]
    assert [r["rc"] for r in runs] == [0, 0, 0, 0] and total_hours(out) > 0  # train, 2 evaluations, series
    series = json.loads(next((out / "train" / "dqn-s0" / "series").glob("*/series.json")).read_text())
    assert [r["checkpoint"].split("-")[0] for r in series["rows"]] == ["step", "last"]  # step 0, then the end
    assert series["control"] == "idm" and all(r["success_vs_control"]["scenarios"] > 0 for r in series["rows"])
    doc = tmp_path / "RESULTS.md"
    doc.write_text("<!-- table1 -->\n<!-- /table1 -->\n<!-- findings -->\n<!-- /findings -->\n")
    doc.write_text(doc.read_text() + "<!-- table1series -->\n<!-- /table1series -->\n")
    docs = tmp_path / "docs"
    assert results.main([str(spec), "--runs", str(out), "--out", str(docs), "--doc", str(doc)]) == 0
    table = json.loads((docs / "table1.json").read_text())
    dqn = table["DQN Agent"]
    raw = [json.loads((docs / name).read_text()) for name in dqn["reports"]]
    assert dqn["success_rate"] == pytest.approx(sum(r["success_rate"] for r in raw) / len(raw))
    assert dqn["paper"] == {"success_rate": 0.53} and dqn["minADE"] is None  # DQN predicts nothing
    assert table["IDM Agent"]["deterministic"] and not dqn["deterministic"]
    assert "| DQN Agent |" in doc.read_text() and "(0.53)" in doc.read_text()
    assert (docs / "fig4.png").stat().st_size > 0
    learned = json.loads((docs / "table1_series.json").read_text())["DQN Agent"]
    assert [e["checkpoint"] for e in learned] == ["step-0", "last"]
    assert learned[0]["success_vs_start"]["difference"] == 0.0 and learned[0]["seeds"] == 1
    assert (docs / "raw" / "series" / "dqn-s0" / "series.json").is_file() and "**DQN Agent**" in doc.read_text()
    assert (docs / "fig4_table1_series.png").stat().st_size > 0 and "fig4_table1_series.png)" in doc.read_text()
    again = tmp_path / "again"  # the series table follows from the raw copies, as the tables do
    assert (
        results.main([str(spec), "--raw", str(docs / "raw"), "--out", str(again), "--doc", str(doc), "--no-plots"]) == 0
    )
    assert json.loads((again / "table1_series.json").read_text())["DQN Agent"] == learned
    curves = json.loads((docs / "curves.json").read_text())
    assert len(curves["dqn"]["success"]["mean"]) == len(curves["env_steps"])
