from __future__ import annotations

from pathlib import Path

import pytest

from common.config import ConfigError
from common.loading import load_config
from learner.checkpoint import CheckpointError, load_checkpoint

ROOT = Path(__file__).resolve().parent.parent


@pytest.mark.parametrize("name", ["smoke", "default", "paper"])
def test_shipped_configs_load(name: str) -> None:
    cfg = load_config(ROOT / "configs" / f"{name}.yaml")
    assert cfg.planner.horizon % cfg.planner.option_length == 0


def test_paper_config_holds_the_papers_numbers() -> None:
    cfg = load_config(ROOT / "configs" / "paper.yaml")
    o, m, p, t = cfg.observation, cfg.model, cfg.planner, cfg.training
    assert (o.num_agents, o.history_steps, o.num_polylines, o.waypoints, o.num_tracked, o.future_steps) == (
        16,
        20,
        50,
        20,
        8,
        80,
    )
    assert (m.hidden_dim, m.attention_layers, m.modes, m.num_actions) == (256, 3, 6, 11)
    assert (p.option_length, p.horizon, p.iterations, p.gamma, p.c_p, p.p_threshold) == (
        20,
        80,
        100,
        0.8,
        100.0,
        0.15,
    )
    assert (t.offline_epochs, t.offline_lr, t.offline_lr_halving_epochs, t.offline_batch_size) == (
        40,
        2e-4,
        5,
        256,
    )
    assert (t.online_steps, t.lr, t.lr_decay, t.lr_decay_steps) == (300_000, 3e-4, 0.7, 50_000)
    assert (t.epsilon_start, t.epsilon_end, t.epsilon_decay_fraction) == (0.8, 0.05, 0.5)
    assert (t.gamma, t.replay_capacity, t.batch_size) == (0.99, 100_000, 128)
    assert (cfg.scenario.dt, cfg.scenario.collision_reward, cfg.scenario.expert_weight) == (0.1, -10.0, 0.01)


def test_overrides_apply_with_yaml_types() -> None:
    cfg = load_config(None, ["planner.iterations=7", "planner.time_budget_ms=12.5", "planner.prior=uniform"])
    assert load_config(None, ["training.keep_steps=[0, 500, 20]"]).training.keep_steps == (0, 500, 20)
    assert load_config(None, ["training.keep_steps=[]"]).training.keep_steps == ()
    assert cfg.planner.iterations == 7
    assert cfg.planner.time_budget_ms == 12.5
    assert cfg.planner.prior == "uniform"


@pytest.mark.parametrize(
    ("text", "value"), [("3e-5", 3e-5), ("2.5E-1", 0.25), ("1e0", 1.0), (".5e-2", 0.005), ("0.001", 0.001)]
)
def test_exponent_floats_without_a_dot_are_numbers(text: str, value: float) -> None:
    # YAML 1.1 (PyYAML) reads 3e-5 as the string '3e-5'
    assert load_config(None, [f"training.lr={text}"]).training.lr == pytest.approx(value)


@pytest.mark.parametrize(
    ("text", "needle"),
    [
        ("planner:\n  iteratons: 5\n", "unknown key 'planner.iteratons'"),
        ("plannr:\n  iterations: 5\n", "unknown key 'plannr'"),
        ("planner:\n  iterations: many\n", "'planner.iterations' must be an integer"),
        ("planner:\n  iterations: 2.5\n", "'planner.iterations' must be an integer"),
        ("planner:\n  gamma: 1.5\n", "'planner.gamma' = 1.5 is outside [0.0, 1.0]"),
        ("planner:\n  prior: magic\n", "'planner.prior' must be one of"),
        ("planner:\n  option_length: 30\n", "must be a multiple of"),
        ("scenario:\n  politeness: [0.1]\n", "'scenario.politeness' must be a list of 2"),
        ("training:\n  keep_steps: 1000\n", "'training.keep_steps' must be a list"),
        ("training:\n  keep_steps: [0, -5]\n", "'training.keep_steps' = -5 is outside"),
        ("training:\n  keep_steps: [0, 2.5]\n", "'training.keep_steps' must be an integer"),
        ("observation:\n  num_agents: 4\n  num_tracked: 4\n", "num_tracked"),
        ("model:\n  num_actions: 5\n", "'model.num_actions' (5) must equal the planner's 11 macro-actions"),
        ("scenario:\n  traffic: nonsense\n", "'scenario.traffic' must be one of ['replay', 'reactive']"),
        ("- a\n- b\n", "top level must be a mapping"),
        ("planner: [1, 2\n", "invalid YAML"),
    ],
)
def test_bad_files_name_the_key_and_the_file(tmp_path: Path, text: str, needle: str) -> None:
    f = tmp_path / "bad.yaml"
    f.write_text(text)
    with pytest.raises(ConfigError) as err:
        load_config(f)
    assert needle in str(err.value)
    assert str(f) in str(err.value)


def test_bad_override_names_the_key() -> None:
    with pytest.raises(ConfigError, match="'training.batch_size' = 0 is outside"):
        load_config(None, ["training.batch_size=0"])
    with pytest.raises(ConfigError, match="expected key=value"):
        load_config(None, ["training.batch_size"])


def test_missing_file_is_a_clear_error(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="cannot read config"):
        load_config(tmp_path / "nope.yaml")


def test_digest_tracks_content() -> None:
    a, b = load_config(), load_config(None, ["model.hidden_dim=64"])
    assert a.digest("model") != b.digest("model")
    assert a.digest("planner") == b.digest("planner")


@pytest.mark.parametrize(("override", "error"), [("model.offroad_prior=2.0", None), ("model.modes=4", "model.modes")])
def test_a_stored_model_runs_under_any_untrained_key_and_no_other(override: str, error: str | None) -> None:
    from common.loading import load_config_for

    stored = load_config(None)
    if error is None:
        assert load_config_for(stored, "ckpt", None, [override]).model.offroad_prior == 2.0
    else:
        with pytest.raises(ConfigError, match=rf"'{error}' is 4, but ckpt was trained with 6"):
            load_config_for(stored, "ckpt", None, [override])


@pytest.mark.parametrize(
    ("config", "overrides", "starts"),
    [
        ("default.yaml", [], "shipped"),  # its defaults are the shipped model's method, refinement included
        ("experiments/results.yaml", [], "shipped"),  # leaves the refinement and the map prior to the model
        ("default.yaml", ["model.offroad_prior=0"], "shipped"),  # no network learns it
        ("default.yaml", ["model.lane_refinement=0"], "refused"),  # another decoder than the shipped one
        ("default.yaml", ["model.lane_refinement=0", "training.init=null"], "random"),
        ("smoke.yaml", [], "random"),  # other sizes: the smoke config starts from none
    ],
)
def test_a_new_run_starts_from_the_model_training_init_names(config: str, overrides: list[str], starts: str) -> None:
    """A new run starts from `training.init` (the shipped model by default) and takes the model keys
    its config leaves unset from it; a config that sets one differently is an error that says how
    to start otherwise."""
    from distributed.launch import new_run_config, offline_checkpoint

    path = ROOT / "configs" / config
    if starts == "refused":
        with pytest.raises(ConfigError, match=r"lane_refinement.* trained with 2; .*training\.init=null"):
            new_run_config(path, overrides)
        return
    cfg, init = new_run_config(path, overrides)
    if starts == "random":
        assert init is None and cfg == load_config(path, overrides)
        return
    shipped = load_checkpoint(offline_checkpoint()).config
    assert init == offline_checkpoint()
    assert cfg.model.lane_refinement == shipped.model.lane_refinement == 2
    assert cfg.model.offroad_prior == (0.0 if overrides else shipped.model.offroad_prior)
    assert cfg.model.hidden_dim == shipped.model.hidden_dim


def test_a_missing_start_model_is_a_clear_error(tmp_path: Path) -> None:
    from distributed.launch import new_run_config

    with pytest.raises(CheckpointError, match=r"training\.init: .*nothing\.pt: no such checkpoint"):
        new_run_config(None, [f"training.init={tmp_path / 'nothing.pt'}"])
