"""The evaluation harness, through its command line."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np
import pytest

from common.config import Config
from common.variants import get_variant
from distributed.evaluate import main
from tests.conftest import ROOT

REPORT_KEYS = {
    "traffic",
    "policy",
    "suite",
    "episodes",
    "success_rate",
    "task_time",
    "log_divergence",
    "episode_reward",
    "minADE",
    "consistency",
    "score_accuracy",
    "reaction_events",
    "reaction_steps",
    "reaction_missed",
    "decision_ms_median",
    "decision_ms_p95",
    "prior_entropy",
    "failures",
    "failures_by_template",
    "scenarios",
}


def run(smoke_args: list[str], *args: str) -> int:
    return main([*smoke_args, "--no-progress", *args])


def test_idm_report(smoke_args: list[str], tmp_path: Path) -> None:
    assert run(smoke_args, "--policy", "idm", "--suite", "test", "--episodes", "3", "--out", str(tmp_path)) == 0
    report = json.loads((tmp_path / "report.json").read_text())
    assert set(report) == REPORT_KEYS
    assert report["policy"] == "idm" and report["episodes"] == 3 and len(report["scenarios"]) == 3
    assert report["minADE"] is None and report["prior_entropy"] is None  # IDM predicts nothing, searches nothing
    assert 0.0 <= report["success_rate"] <= 1.0
    rows = report["scenarios"]
    assert report["task_time"] == pytest.approx(sum(r["steps"] for r in rows) / 3)
    assert report["success_rate"] == pytest.approx(sum(r["success"] for r in rows) / 3)
    # every failed episode has a class, counted once pooled and once in its template
    assert sum(report["failures"].values()) == sum(not r["success"] for r in rows)
    assert all((r["failure"] is None) == r["success"] for r in rows)
    for name, counts in report["failures_by_template"].items():
        assert sum(counts.values()) == sum(not r["success"] for r in rows if r["template"] == name)
    md = (tmp_path / "report.md").read_text()
    assert "success_rate" in md and rows[0]["scenario"] in md


def test_expert_scores_perfectly_on_its_own_suite(smoke_args: list[str], tmp_path: Path) -> None:
    assert run(smoke_args, "--policy", "expert", "--episodes", "2", "--out", str(tmp_path)) == 0
    report = json.loads((tmp_path / "report.json").read_text())
    assert report["success_rate"] == 1.0 and report["log_divergence"] < 1e-6


@pytest.mark.parametrize(
    ("args", "needle"),
    [
        (["--policy", "magic"], "unknown policy 'magic' (known: constant, dipp, expert, idm, mcts)"),
        (["--policy", "idm", "--suite", "nosuch"], "no such suite"),
        (["--policy", "idm", "--episodes", "0"], "--episodes must be at least 1, got 0"),
        (["--policy", "idm", "--set", "planner.gamma=2"], "'planner.gamma' = 2.0 is outside"),
        (
            ["--policy", "mcts-dqn-online-ego", "--set", "planner.prior=uniform"],
            "--set planner.prior=uniform: the variant mcts-dqn-online-ego plans with planner.prior=q",
        ),
        (
            ["--policy", "idm", "--set", "scenario.traffic=nonsense"],
            "'scenario.traffic' must be one of ['replay', 'reactive'], got 'nonsense'",
        ),
    ],
)
def test_bad_arguments_are_clear_errors(
    smoke_args: list[str], tmp_path: Path, capsys: pytest.CaptureFixture[str], args: list[str], needle: str
) -> None:
    assert run(smoke_args, *args, "--out", str(tmp_path)) == 2
    assert needle in capsys.readouterr().err
    assert not (tmp_path / "report.json").exists()


@pytest.mark.parametrize("predictor", ["log", "route", "cv"])
def test_mcts_reports_prediction_metrics(smoke_args: list[str], tmp_path: Path, predictor: str) -> None:
    args = ["--policy", "mcts", "--predictor", predictor, "--set", "planner.prior=uniform", "--episodes", "2"]
    assert run(smoke_args, *args, "--out", str(tmp_path)) == 0
    report = json.loads((tmp_path / "report.json").read_text())
    assert report["predictor"] == predictor
    assert report["minADE"] >= 0 and report["consistency"] >= 0 and report["score_accuracy"] == 1.0  # one mode
    assert report["prior_entropy"] == pytest.approx(np.log(11))  # the uniform root prior


def test_mcts_with_a_checkpoint_predictor(smoke_cfg: Config, smoke_args: list[str], tmp_path: Path) -> None:
    from learner.checkpoint import Checkpoint, save_checkpoint
    from learner.models.networks import Networks

    ckpt = tmp_path / "model.pt"
    save_checkpoint(ckpt, Checkpoint(smoke_cfg, Networks(smoke_cfg).state_dict()))
    args = ["--policy", "mcts", "--predictor", "checkpoint", "--checkpoint", str(ckpt), "--episodes", "1"]
    assert run(smoke_args, *args, "--out", str(tmp_path / "out")) == 0  # prior 'q' from the checkpoint
    report = json.loads((tmp_path / "out" / "report.json").read_text())
    assert 0.0 <= report["score_accuracy"] <= 1.0 and report["minADE"] > 0
    assert report["traffic"] == report["checkpoint_traffic"] == "replay" and "warning" not in report


def test_a_checkpoint_is_enough_and_a_contradicting_config_is_a_clear_error(
    smoke_cfg: Config, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    from learner.checkpoint import Checkpoint, save_checkpoint
    from learner.models.networks import Networks

    ckpt = tmp_path / "model.pt"
    save_checkpoint(ckpt, Checkpoint(smoke_cfg, Networks(smoke_cfg).state_dict()))
    args = ["--policy", "mcts", "--predictor", "checkpoint", "--checkpoint", str(ckpt), "--no-progress"]
    cache = f"scenario.cache_dir={smoke_cfg.scenario.cache_dir}"
    # no --config: the smoke model's sizes come from the checkpoint, everything else is the default
    scenario = {k: list(v) if isinstance(v, tuple) else v for k, v in vars(smoke_cfg.scenario).items()}
    smoke_scenarios = [f"scenario.{k}={json.dumps(v)}" for k, v in scenario.items()]
    planner = ["planner.iterations=5", "planner.horizon=20", "planner.option_length=5", *smoke_scenarios]
    quick = ["--set", cache, *(a for kv in planner for a in ("--set", kv))]
    assert main([*args, *quick, "--episodes", "1", "--out", str(tmp_path / "a")]) == 0
    # a config that sets a size to another value names the key and both values
    paper = ["--config", str(ROOT / "configs" / "paper.yaml"), "--set", cache]
    assert main([*args, *paper, "--episodes", "1", "--out", str(tmp_path / "b")]) == 2
    err = capsys.readouterr().err
    assert f"'model.hidden_dim' is 256, but {ckpt} was trained with 32" in err
    assert not (tmp_path / "b").exists()


def test_a_checkpoint_evaluated_in_the_other_traffic_mode_says_so(
    smoke_cfg: Config, smoke_args: list[str], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    import dataclasses

    from learner.checkpoint import Checkpoint, save_checkpoint
    from learner.models.networks import Networks

    reactive = dataclasses.replace(smoke_cfg, scenario=dataclasses.replace(smoke_cfg.scenario, traffic="reactive"))
    ckpt = tmp_path / "model.pt"
    save_checkpoint(ckpt, Checkpoint(reactive, Networks(reactive).state_dict()))
    args = ["--policy", "mcts", "--predictor", "checkpoint", "--checkpoint", str(ckpt), "--episodes", "1"]
    assert run(smoke_args, *args, "--out", str(tmp_path / "out")) == 0
    report = json.loads((tmp_path / "out" / "report.json").read_text())
    assert (report["traffic"], report["checkpoint_traffic"]) == ("replay", "reactive")
    assert "trained in 'reactive' traffic and is evaluated in 'replay'" in report["warning"]
    assert "Warning" in (tmp_path / "out" / "report.md").read_text()
    assert "warning:" in capsys.readouterr().err


@pytest.mark.parametrize(
    ("args", "needle"),
    [
        (["--policy", "mcts"], "--policy mcts needs --predictor"),
        (["--policy", "mcts", "--predictor", "cv"], "planner.prior 'q' needs a predictor with a Q network"),
        (["--policy", "mcts", "--predictor", "checkpoint"], "--predictor checkpoint needs --checkpoint"),
        (["--policy", "mcts", "--predictor", "checkpoint", "--checkpoint", "/nonexistent.pt"], "no such checkpoint"),
    ],
)
def test_mcts_argument_errors(
    smoke_args: list[str], tmp_path: Path, capsys: pytest.CaptureFixture[str], args: list[str], needle: str
) -> None:
    assert run(smoke_args, *args, "--episodes", "1", "--out", str(tmp_path)) == 2
    assert needle in capsys.readouterr().err


@pytest.mark.parametrize("variant", ["dqn", "mcts-dqn-online-ego", "mcts-il-offline"])
def test_learned_variants_run_in_the_harness(
    smoke_cfg: Config, smoke_args: list[str], tmp_path: Path, variant: str
) -> None:
    from learner.checkpoint import Checkpoint, save_checkpoint
    from learner.models.networks import Networks

    ckpt = tmp_path / "model.pt"
    save_checkpoint(ckpt, Checkpoint(smoke_cfg, Networks(smoke_cfg).state_dict()))
    assert (
        run(smoke_args, "--policy", variant, "--checkpoint", str(ckpt), "--episodes", "1", "--out", str(tmp_path / "o"))
        == 0
    )
    report = json.loads((tmp_path / "o" / "report.json").read_text())
    assert report["policy"] == variant
    assert (report["minADE"] is None) == (variant == "dqn")
    # the root prior's entropy: none without search, below uniform's log 11 where softmax(Q) sets it
    prior = get_variant(variant).prior if get_variant(variant).search else None
    if prior is None:
        assert report["prior_entropy"] is None
    else:
        assert 0.0 < report["prior_entropy"] <= np.log(11) + 1e-9
        assert (report["prior_entropy"] < np.log(11) - 1e-6) == (prior != "uniform")


@pytest.mark.parametrize("keep_bias", [-30.0, 0.5])
def test_a_belief_model_is_compared_with_the_offline_model_on_the_same_steps(
    smoke_cfg: Config, smoke_args: list[str], tmp_path: Path, keep_bias: float
) -> None:
    import torch

    from learner.checkpoint import Checkpoint, save_checkpoint
    from learner.models.networks import Networks

    gated = dataclasses.replace(smoke_cfg, model=dataclasses.replace(smoke_cfg.model, frame_gate=True))
    net = Networks(gated)
    # the offline model saved without the frame gate: a compared model need not share f_rho's shape
    state = {k: v for k, v in net.state_dict().items() if not k.startswith("belief.frame.")}
    offline = tmp_path / "offline.pt"
    save_checkpoint(offline, Checkpoint(smoke_cfg, state))
    assert net.belief.frame is not None
    with torch.no_grad():  # -30: both gates shut and the candidate z, so beliefs are the latents
        net.belief.keep.bias.fill_(keep_bias)
        net.belief.frame.bias.fill_(keep_bias)
    ckpt = tmp_path / "model.pt"
    save_checkpoint(ckpt, Checkpoint(gated, net.state_dict()))
    out = tmp_path / "o"
    args = ("--policy", "mcts-online", "--checkpoint", str(ckpt), "--episodes", "1", "--out", str(out))
    assert run(smoke_args, *args, "--compare-offline", str(offline)) == 0
    report = json.loads((out / "report.json").read_text())
    assert report["offline_model"] == "offline.pt"  # a committed report names no folder of this machine
    for k in ("minADE", "consistency", "score_accuracy"):
        assert report[f"offline_{k}"] is not None
    same = [report[k] == pytest.approx(report[f"offline_{k}"], abs=1e-6) for k in ("minADE", "consistency")]
    if keep_bias < 0:  # the same predictions react to the same manoeuvres at the same steps
        assert report["reaction_steps"] == report["offline_reaction_steps"]
    assert all(same) == (keep_bias < 0)
    # one episode, so its template's pooled metrics are the report's, for both models
    ((template, row),) = report["prediction_by_template"].items()
    assert template == report["scenarios"][0]["template"] and row["episodes"] == 1
    for k in ("minADE", "consistency", "score_accuracy", "offline_minADE", "offline_consistency"):
        assert row[k] == pytest.approx(report[k])
    assert "## Predictions by template" in (out / "report.md").read_text()


def test_the_compared_offline_models_time_is_not_the_decisions(smoke_cfg: Config) -> None:
    import time

    from actors.env import DrivingEnv, Scene
    from actors.episode import play
    from actors.learned_agent import LearnedAgent
    from actors.policies import ConstantPolicy
    from actors.predictors import Prediction
    from actors.scenarios import Scenario
    from learner.models.networks import Networks

    agent = LearnedAgent(smoke_cfg, get_variant("mcts-online"), Networks(smoke_cfg), offline=Networks(smoke_cfg))
    assert agent.offline is not None
    model = agent.offline

    class SlowOffline:  # the offline model, taking a known 0.3 s longer per step
        name = model.name

        def reset(self, env: DrivingEnv) -> None:
            model.reset(env)

        def predict(self, obs: dict[str, np.ndarray], scene: Scene) -> Prediction:
            time.sleep(0.3)
            return model.predict(obs, scene)

    agent.offline = SlowOffline()  # type: ignore[assignment]
    # the agent predicts; a fixed action is the decision, so its time is the prediction's alone
    steps = play(DrivingEnv(smoke_cfg, "test"), ConstantPolicy(), Scenario("intersection", 900000), agent)
    for _, record in zip(range(3), steps, strict=False):
        assert record.info["prediction"].offline_ms >= 300
        assert record.decision_ms < 300
