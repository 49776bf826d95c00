"""Rendered frames, GIFs and the Fig. 5 composite, on real smoke episodes."""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any

import matplotlib.pyplot as plt
import numpy as np
import pytest
from PIL import Image

from actors import render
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


def test_every_mode_is_drawn_as_opaque_as_it_is_likely_and_the_most_likely_labelled(smoke_cfg: Config) -> None:
    env, scenario = smoke_env(smoke_cfg)
    obs, info = env.reset(options={"scenario": scenario})
    predictor = ConstantVelocityPredictor(smoke_cfg.observation.future_steps, smoke_cfg.scenario.dt)
    pred = predictor.predict(obs, info["scene"])
    pred.probs = np.tile(np.linspace(1.0, 0.0, pred.probs.shape[1]), (len(pred.ids), 1))
    pred.probs /= pred.probs.sum(axis=1, keepdims=True)
    fig, ax = plt.subplots()
    draw_scene(ax, env, info["scene"], pred, "t")
    assert len(ax.lines) == pred.probs.size > 0
    alphas = np.array([line.get_alpha() for line in ax.lines]).reshape(pred.probs.shape)
    assert np.allclose(alphas, np.clip(pred.probs, render.MIN_OPACITY, 1.0))
    assert sorted(t.get_text() for t in ax.texts) == sorted(f"{p:.2f}" for p in pred.probs.max(axis=1))
    plt.close(fig)


def test_a_focused_view_holds_the_ego_its_plan_and_the_agents_near_it(smoke_cfg: Config) -> None:
    env, scenario = smoke_env(smoke_cfg)
    obs, info = env.reset(options={"scenario": scenario})
    scene = info["scene"]
    pred = ConstantVelocityPredictor(smoke_cfg.observation.future_steps, smoke_cfg.scenario.dt).predict(obs, scene)
    ego = scene.agents.pose[0, :2]
    plan = ego + np.linspace(0.0, 40.0, 50)[:, None] * np.array([1.0, 0.0])
    x, y, half = render.focus(scene, pred, plan)
    assert 2 * render.FOCUS_PAD_M <= half <= render.VIEW_M
    near = [p[:2] for i, p in zip(scene.agents.ids, scene.agents.pose, strict=True) if i in set(pred.ids.tolist())]
    near = [p for p in near if np.linalg.norm(p - ego) <= render.FOCUS_M]
    for point in [ego, plan[-1], *near]:
        assert abs(point[0] - x) <= half and abs(point[1] - y) <= half
    fig, ax = plt.subplots()
    draw_scene(ax, env, scene, pred, "t", plan=plan, view=(x, y, half))
    assert ax.get_xlim() == (x - half, x + half)
    assert ax.lines[-1].get_linestyle() == "--" and np.array_equal(ax.lines[-1].get_xydata(), plan)
    plt.close(fig)


def test_render_needs_this_process(smoke_args: list[str], tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    args = ["--policy", "idm", "--episodes", "1", "--out", str(tmp_path), "--render", str(tmp_path / "r")]
    assert evaluate.main([*smoke_args, *args, "--num-actors", "1"]) == 2
    assert "--render draws in this process" in capsys.readouterr().err


def test_evaluate_render_draws_the_first_episodes(smoke_args: list[str], tmp_path: Path) -> None:
    args = ["--policy", "idm", "--predictor", "cv", "--episodes", "2", "--no-progress", "--out", str(tmp_path)]
    assert evaluate.main([*smoke_args, *args, "--render", str(tmp_path / "r"), "--render-episodes", "1"]) == 0
    assert len(list((tmp_path / "r").glob("*.gif"))) == 1


def test_figure5_has_a_row_per_model_each_at_its_own_checkpoints_keys(
    smoke_cfg: Config, smoke_args: list[str], tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    from learner.checkpoint import Checkpoint, save_checkpoint
    from learner.models.networks import Networks

    ckpt, tuned = tmp_path / "m.pt", tmp_path / "tuned.pt"
    weights = Networks(smoke_cfg).state_dict()
    save_checkpoint(ckpt, Checkpoint(smoke_cfg, weights))
    at_10 = dataclasses.replace(smoke_cfg, model=dataclasses.replace(smoke_cfg.model, prior_temperature=10.0))
    save_checkpoint(tuned, Checkpoint(at_10, weights))  # a checkpoint tuned_prior chose tau = 10 for
    _, scenario = smoke_env(smoke_cfg)
    png = tmp_path / "fig5.png"
    built: list[float] = []
    real = evaluate.build_policy

    def recording(cfg: Config, *args: Any) -> Any:
        built.append(cfg.model.prior_temperature)
        return real(cfg, *args)

    monkeypatch.setattr(evaluate, "build_policy", recording)
    models = ["--policy", "mcts-offline", str(ckpt), "--policy", "mcts-dqn-online-ego", str(tuned)]
    argv = ["fig5", *smoke_args, *models, "--steps", "2", "4", "--out", str(png), "--scenario"]
    assert plots.main([*argv, str(scenario)]) == 0
    width, height = Image.open(png).size
    assert height > width / 2  # two rows of two panels
    assert built == [smoke_cfg.model.prior_temperature, 10.0]  # each row plans at its own checkpoint's tau
    assert plots.main([*argv, "nowhere:1"]) == 2
