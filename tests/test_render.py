"""Rendered frames, GIFs and the Fig. 5 composite, on real smoke episodes."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import matplotlib.pyplot as plt
import pytest
from PIL import Image

from actors.env import DrivingEnv
from actors.episode import run_episode
from actors.expert import ExpertCache, admitted_scenarios
from actors.policies import make_policy
from actors.predictors import ConstantVelocityPredictor
from actors.render import EpisodeRecorder, draw_scene
from actors.scenarios import load_suite
from common.config import Config
from distributed import evaluate, plots


def smoke_env(cfg: Config) -> tuple[DrivingEnv, Any]:
    cache = ExpertCache(cfg.scenario)
    scenario = admitted_scenarios(load_suite("test"), 1, cache)[0]
    return DrivingEnv(cfg, "test", expert_cache=cache), scenario


def test_recorder_writes_a_frame_per_step_and_a_gif(smoke_cfg: Config, tmp_path: Path) -> None:
    env, scenario = smoke_env(smoke_cfg)
    recorder = EpisodeRecorder(tmp_path / "ep", "idm + cv")
    predictor = ConstantVelocityPredictor(smoke_cfg.observation.future_steps, smoke_cfg.scenario.dt)
    result = run_episode(env, make_policy("idm", smoke_cfg), scenario, predictor, recorder.on_step)
    gif = recorder.close()
    assert len(list((tmp_path / "ep").glob("frame_*.png"))) == result.steps
    assert gif is not None and getattr(Image.open(gif), "n_frames", 1) == result.steps


def test_each_tracked_agent_gets_its_most_likely_mode_and_probability(smoke_cfg: Config) -> None:
    env, scenario = smoke_env(smoke_cfg)
    obs, info = env.reset(options={"scenario": scenario})
    predictor = ConstantVelocityPredictor(smoke_cfg.observation.future_steps, smoke_cfg.scenario.dt)
    pred = predictor.predict(obs, info["scene"])
    fig, ax = plt.subplots()
    draw_scene(ax, env, info["scene"], pred, "t")
    assert len(ax.lines) == len(pred.ids) > 0
    assert sorted(t.get_text() for t in ax.texts) == sorted(f"{p:.2f}" for p in pred.probs.max(axis=1))
    plt.close(fig)


def test_render_needs_this_process(smoke_args: list[str], tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    args = ["--policy", "idm", "--episodes", "1", "--out", str(tmp_path), "--render", str(tmp_path / "r")]
    assert evaluate.main([*smoke_args, *args, "--num-actors", "1"]) == 2
    assert "--render draws in this process" in capsys.readouterr().err


def test_evaluate_render_draws_the_first_episodes(smoke_args: list[str], tmp_path: Path) -> None:
    args = ["--policy", "idm", "--predictor", "cv", "--episodes", "2", "--no-progress", "--out", str(tmp_path)]
    assert evaluate.main([*smoke_args, *args, "--render", str(tmp_path / "r"), "--render-episodes", "1"]) == 0
    assert len(list((tmp_path / "r").glob("*.gif"))) == 1


def test_figure5_has_a_row_per_model(smoke_cfg: Config, smoke_args: list[str], tmp_path: Path) -> None:
    from learner.checkpoint import Checkpoint, save_checkpoint
    from learner.models.networks import Networks

    ckpt = tmp_path / "m.pt"
    save_checkpoint(ckpt, Checkpoint(smoke_cfg, Networks(smoke_cfg).state_dict()))
    _, scenario = smoke_env(smoke_cfg)
    png = tmp_path / "fig5.png"
    models = ["--policy", "mcts-offline", str(ckpt), "--policy", "mcts-online", str(ckpt)]
    argv = ["fig5", *smoke_args, *models, "--steps", "2", "4", "--out", str(png), "--scenario"]
    assert plots.main([*argv, str(scenario)]) == 0
    width, height = Image.open(png).size
    assert height > width / 2  # two rows of two panels
    assert plots.main([*argv, "nowhere:1"]) == 2
