"""Choosing the DQN prior's temperature on held-out scenarios, stored in the checkpoint it tunes."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import torch

from common.config import Config
from distributed.evaluate import main as evaluate_main
from distributed.tune_prior import best
from distributed.tune_prior import main as tune_main
from learner.checkpoint import Checkpoint, load_checkpoint, save_checkpoint
from learner.models.networks import Networks


def test_the_best_tau_has_the_highest_success_then_reward_then_is_the_smallest() -> None:
    found = {
        1.0: {"success_rate": 0.8, "episode_reward": 90.0},
        3.0: {"success_rate": 0.9, "episode_reward": 80.0},
        10.0: {"success_rate": 0.9, "episode_reward": 85.0},
        30.0: {"success_rate": 0.9, "episode_reward": 85.0},
    }
    assert best(found) == 10.0


def test_a_tuned_checkpoint_plans_with_its_tau(
    smoke_cfg: Config, smoke_args: list[str], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    torch.manual_seed(0)
    net = Networks(smoke_cfg)
    last = net.q.q1.net[-1]
    assert isinstance(last, torch.nn.Linear)
    with torch.no_grad():  # Q values far apart, so tau visibly changes the prior
        last.bias.copy_(torch.linspace(-30, 30, smoke_cfg.model.num_actions))
    trained = tmp_path / "last.pt"
    save_checkpoint(trained, Checkpoint(smoke_cfg, net.state_dict(), state={"variant": "mcts-dqn-online-ego"}))
    tuned = tmp_path / "tuned.pt"
    args = [*smoke_args, "--checkpoint", str(trained), "--out", str(tuned), "--episodes", "1"]
    assert tune_main([*args, "--temperatures", "1", "1000"]) == 0
    lines = [json.loads(line) for line in capsys.readouterr().out.splitlines() if line.startswith("{")]
    entropy = {line["prior_temperature"]: line["prior_entropy"] for line in lines[:2]}
    assert entropy[1.0] < entropy[1000.0]  # the flatter prior
    ck = load_checkpoint(tuned)
    tau = ck.config.model.prior_temperature
    assert tau == lines[-1]["prior_temperature"] and set(ck.state["prior_tuning"]["found"]) == {1.0, 1000.0}
    assert ck.state["variant"] == "mcts-dqn-online-ego" and ck.state["prior_tuning"]["suite"] == "online"
    # every later evaluation of the tuned checkpoint plans with its tau
    out = tmp_path / "eval"
    common = ["--no-progress", "--policy", "mcts-dqn-online-ego", "--suite", "online", "--episodes", "1"]
    assert evaluate_main([*smoke_args, *common, "--checkpoint", str(tuned), "--out", str(out)]) == 0
    report = json.loads((out / "report.json").read_text())
    assert report["prior_entropy"] != pytest.approx(entropy[1.0 if tau != 1.0 else 1000.0])


def test_a_variant_without_the_dqn_prior_and_a_prior_the_variant_overrides_are_refused(
    smoke_cfg: Config, smoke_args: list[str], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    ckpt = tmp_path / "online.pt"
    save_checkpoint(ckpt, Checkpoint(smoke_cfg, Networks(smoke_cfg).state_dict(), state={"variant": "mcts-online"}))
    assert tune_main([*smoke_args, "--checkpoint", str(ckpt), "--out", str(tmp_path / "t.pt")]) == 2
    assert "no DQN prior to tune" in capsys.readouterr().err and not (tmp_path / "t.pt").exists()
    # a --set the tuned variant would override is refused, as in evaluation and training
    q = tmp_path / "q.pt"
    save_checkpoint(q, Checkpoint(smoke_cfg, Networks(smoke_cfg).state_dict(), state={"variant": "mcts-dqn-online"}))
    args = ["--checkpoint", str(q), "--out", str(tmp_path / "t.pt"), "--set", "planner.prior=uniform"]
    assert tune_main([*smoke_args, *args]) == 2
    assert "the variant mcts-dqn-online plans with planner.prior=q" in capsys.readouterr().err
    assert not (tmp_path / "t.pt").exists()
