"""The kept weights of a run (`training.keep_steps`) and their paired series (`distributed.series`)."""

from __future__ import annotations

import dataclasses
import json
import shutil
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import torch

from common.config import Config
from common.variants import get_variant
from distributed.local import LocalRunner
from distributed.series import main as series_main
from distributed.series import markdown_over_seeds, over_seeds, read_run, to_evaluate
from distributed.tune_prior import best
from learner.checkpoint import load_checkpoint
from tests.conftest import ROOT

VARIANT = get_variant("mcts-dqn-online-ego")
KEPT = (0, 50, 100)


def schedule(cfg: Config, steps: int, keep: tuple[int, ...]) -> Config:
    return dataclasses.replace(cfg, training=dataclasses.replace(cfg.training, online_steps=steps, keep_steps=keep))


@pytest.fixture(scope="module")
def kept_run(smoke_cfg: Config, tmp_path_factory: pytest.TempPathFactory) -> dict[str, Any]:
    """A local run to 120 steps keeping 0, 50 and 100, then resumed to 180 keeping 150 as well."""
    out = tmp_path_factory.mktemp("kept") / "run"
    runner = LocalRunner(schedule(smoke_cfg, 120, KEPT), VARIANT, out, progress=False)
    start = {k: v.clone() for k, v in runner.learner.net.state_dict().items()}
    runner.run()
    first = {p.name: p.read_bytes() for p in (out / "checkpoints").glob("step-*.pt")}
    resumed = LocalRunner(schedule(smoke_cfg, 180, (*KEPT, 150)), VARIANT, out, progress=False)
    resumed.restore(out / "checkpoints" / "last.pt")
    resumed.run()
    return {"out": out, "start": start, "first": first}


def test_a_run_keeps_its_weights_when_its_clock_first_reaches_each_step(
    kept_run: dict[str, Any], smoke_cfg: Config
) -> None:
    folder = kept_run["out"] / "checkpoints"
    assert sorted(kept_run["first"]) == [f"step-{n}.pt" for n in sorted(KEPT, key=str)]
    # the resumed run wrote the step it reached, and left the ones it had kept alone
    assert {p.name for p in folder.glob("step-*.pt")} == {f"step-{n}.pt" for n in (*KEPT, 150)}
    assert all((folder / name).read_bytes() == data for name, data in kept_run["first"].items())
    longest = smoke_cfg.scenario.max_steps  # one actor: the clock moves an episode at a time
    for n in (*KEPT, 150):
        ck = load_checkpoint(folder / f"step-{n}.pt")
        assert n <= ck.metadata["env_steps"] <= n + longest
        assert ck.state == {"variant": VARIANT.name} and ck.optimizer is None  # weights only
    start = load_checkpoint(folder / "step-0.pt").model
    assert all(torch.equal(start[k], v) for k, v in kept_run["start"].items())
    later = load_checkpoint(folder / "step-150.pt").model
    assert not all(torch.equal(later[k], v) for k, v in kept_run["start"].items())


def test_the_series_pairs_every_kept_checkpoint_with_the_start_and_a_control(
    kept_run: dict[str, Any], smoke_args: list[str], capsys: pytest.CaptureFixture[str]
) -> None:
    out = kept_run["out"]
    tuning = ["--temperatures", "1", "1000", "--tune-episodes", "1"]
    args = [str(out), *smoke_args, "--episodes", "2", "--no-progress", *tuning]
    assert series_main(args) == 0
    folder = out / "series" / f"{VARIANT.name}_test_2"
    result = json.loads((folder / "series.json").read_text())
    steps = [c["env_steps"] for c in result["checkpoints"]]
    names = ["step-0", "step-50", "step-100", "step-150", f"last-{steps[-1]}"]  # the last named by its steps
    assert [c["name"] for c in result["checkpoints"]] == names
    assert [r["checkpoint"] for r in result["rows"]] == [*names[:-1], "last"]
    assert steps == sorted(steps) and steps[0] == 0 and steps[-1] >= 180
    first = result["rows"][0]["success_vs_start"]
    assert first["scenarios"] == 2 and first["difference"] == result["rows"][0]["reward_vs_start"]["difference"] == 0.0
    start = json.loads((folder / "step-0" / "report.json").read_text())
    for r, name in zip(result["rows"], names, strict=True):  # each difference is its report's minus the start's
        report = json.loads((folder / name / "report.json").read_text())
        assert r["success"] == report["success_rate"] and r["env_steps"] == [steps[names.index(name)]]
        # each checkpoint planned at the tau its own sweep on held-out scenarios chose
        tuned = json.loads((folder / name / "prior_tuning.json").read_text())
        found = {f["prior_temperature"]: f for f in tuned["found"]}
        assert set(found) == {1.0, 1000.0} and tuned["suite"] == "online" and tuned["episodes"] == 1
        assert report["prior_temperature"] == tuned["prior_temperature"] == best(found) == r["prior_temperature"][0]
        assert r["reward_vs_start"]["difference"] == pytest.approx(report["episode_reward"] - start["episode_reward"])
    assert "| step-150 |" in capsys.readouterr().out and "| τ |" in (folder / "series.md").read_text()

    # a second call evaluates and tunes nothing again; a control report is paired like the start
    stamps = {p: p.stat().st_mtime_ns for p in (*folder.glob("*/report.json"), *folder.glob("*/prior_tuning.json"))}
    assert series_main([*args, "--control", str(folder / "step-0" / "report.json")]) == 0
    assert {p: p.stat().st_mtime_ns for p in stamps} == stamps
    again = json.loads((folder / "series.json").read_text())
    assert all(r[f"{k}_vs_control"] == r[f"{k}_vs_start"] for r in again["rows"] for k in ("success", "reward"))
    assert "success − control" in (folder / "series.md").read_text()


@pytest.mark.parametrize(
    ("extra", "needle"),
    [
        (["--policy", "idm"], "is not a learned variant"),
        (["--episodes", "0"], "--episodes must be at least 1"),
        (["--temperatures", "0"], "--temperatures must be positive"),
        (["--tune-episodes", "0"], "--tune-episodes at least 1"),
    ],
)
def test_series_argument_errors(
    kept_run: dict[str, Any], smoke_args: list[str], capsys: pytest.CaptureFixture[str], extra: list[str], needle: str
) -> None:
    assert series_main([str(kept_run["out"]), *smoke_args, *extra]) == 2
    assert needle in capsys.readouterr().err


def test_a_last_checkpoint_with_the_weights_last_kept_is_not_evaluated_twice(
    kept_run: dict[str, Any], tmp_path: Path
) -> None:
    run = tmp_path / "run"
    shutil.copytree(kept_run["out"] / "checkpoints", run / "checkpoints")
    names = [name for name, *_ in to_evaluate(run)]
    assert names[:-1] == ["step-0", "step-50", "step-100", "step-150"] and names[-1].startswith("last-")
    shutil.copy(run / "checkpoints" / "step-150.pt", run / "checkpoints" / "last.pt")  # ended at a kept step
    assert [name for name, *_ in to_evaluate(run)] == names[:-1]


def test_a_folder_without_kept_weights_is_a_clear_error(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert series_main([str(tmp_path)]) == 2
    assert "holds no kept weights" in capsys.readouterr().err


def report(policy: str, success: list[float], reward: list[float]) -> dict[str, Any]:
    rows = [
        {"scenario": f"s{i}", "success": s, "reward": r} for i, (s, r) in enumerate(zip(success, reward, strict=True))
    ]
    mean = {"success_rate": sum(success) / len(success), "episode_reward": sum(reward) / len(reward)}
    return {"policy": policy, "suite": "test", "scenarios": rows, **mean}


def test_seeds_are_pooled_scenario_by_scenario_against_each_runs_own_start() -> None:
    seed0 = [("step-0", 0, report("p", [1, 0, 0], [1, 2, 3])), ("last-90", 90, report("p", [1, 1, 0], [2, 2, 5]))]
    seed1 = [("step-0", 0, report("p", [0, 0, 1], [3, 3, 3])), ("last-95", 95, report("p", [1, 0, 1], [3, 5, 3]))]
    control = report("c", [1, 1, 1], [0, 0, 0])
    first, last = over_seeds([seed0, seed1], control)
    assert first["success_vs_start"]["difference"] == 0.0 and last["checkpoint"] == "last"
    assert last["env_steps"] == [90, 95] and last["success"] == pytest.approx((2 / 3 + 2 / 3) / 2)
    # per scenario, the mean over seeds of last - start: success (0+1)/2, (1+0)/2, (0+0)/2
    d = np.array([0.5, 0.5, 0.0])
    assert last["success_vs_start"]["difference"] == pytest.approx(d.mean())
    assert last["success_vs_start"]["se"] == pytest.approx(d.std(ddof=1) / np.sqrt(3))
    # reward: (1+0)/2, (0+2)/2, (2+0)/2 against each start; against the control: the seeds' mean
    assert last["reward_vs_start"]["difference"] == pytest.approx(np.mean([0.5, 1.0, 1.0]))
    assert last["reward_vs_control"]["difference"] == pytest.approx(np.mean([2.5, 3.5, 4.0]))
    assert "| last | 90–95 |" in markdown_over_seeds({"row": [first, last]})


RESULTS = ROOT / "docs" / "results" / "replay"
LONG_RUNS = sorted(str(p.relative_to(RESULTS)) for p in RESULTS.glob("long-runs*/*-s*"))


@pytest.mark.parametrize("run", LONG_RUNS)
def test_the_committed_long_runs_tables_follow_from_their_raw_reports(run: str) -> None:
    folder = RESULTS / run
    control = json.loads((folder.parent / "control" / "report.json").read_text())
    text = (folder / "series.md").read_text()
    title = text.split("**")[1]  # the policy and run the table was written for
    assert markdown_over_seeds({title: over_seeds([read_run(folder)], control)}) == text
