"""Experiment specs: the shipped ones load, bad ones are clear errors, and their folder names."""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any

import pytest

from common.config import ConfigError, PredictorName
from distributed import specs
from distributed.specs import Row, load_spec
from tests.test_experiments import REACTIVE_SPECS, ROOT, SPECS, write_spec


@pytest.mark.parametrize("spec", [*SPECS, *REACTIVE_SPECS], ids=lambda p: f"{p.parent.name}/{p.stem}")
def test_shipped_specs_load_and_name_the_paper_numbers(spec: Path) -> None:
    s = load_spec(spec)
    assert s.seeds == (0, 1, 2)
    assert set(s.paper) == {r.name for r in s.rows}  # every row has the paper's numbers beside it
    traffic = specs.spec_config(s).scenario.traffic
    assert traffic == ("reactive" if spec in REACTIVE_SPECS else "replay")


@pytest.mark.parametrize(
    ("data", "needle"),
    [
        ({"rows": [{"row": "a", "policy": "idm"}], "seed": [0]}, "unknown key(s) ['seed']"),
        ({"rows": [{"row": "a", "policy": "nope"}]}, "unknown policy 'nope'"),
        ({"rows": [{"row": "a", "policy": "idm", "sets": []}]}, "rows[0] needs 'row' and 'policy'"),
        ({"rows": [{"row": "a", "policy": "idm"}, {"row": "a", "policy": "dqn"}]}, "duplicate row names"),
        ({"rows": []}, "no rows"),
        ({"rows": [{"row": "a", "policy": "idm"}], "paper": {"b": {"success_rate": 1}}}, "unknown rows ['b']"),
        ({"rows": [{"row": "a", "policy": "idm"}], "curves": ["idm"]}, "curves: unknown variant(s) ['idm']"),
        ({"rows": [{"row": "a", "policy": "mcts-dqn-offline", "predictor": "mtrx"}]}, "unknown predictor 'mtrx'"),
        ({"rows": [{"row": "a", "policy": "mcts-dqn-online", "predictor": "mtr"}]}, "keeps the offline model"),
        ({"rows": [{"row": "a", "policy": "idm", "predictor": "gameformer"}]}, "not 'idm'"),
        ({"rows": [{"row": "a", "policy": "idm", "train_set": ["training.lr=1"]}]}, "'idm', which does not train"),
        ({"rows": [{"row": "a", "policy": "idm"}], "series": ["a"]}, "series is a mapping with keys"),
        ({"rows": [{"row": "a", "policy": "idm"}], "series": {"rows": ["a"], "control": "a"}}, "'a' is not a row that"),
        (
            {"rows": [{"row": "a", "policy": "dqn"}, {"row": "b", "policy": "dqn", "set": ["seed=1"]}]}
            | {"series": {"rows": ["b"], "control": "a"}},
            "'b' is not a row that trains and is evaluated as trained",
        ),
        (
            {"rows": [{"row": "a", "policy": "dqn"}], "series": {"rows": ["a"], "control": "a"}},
            "control 'a' is not a row that learns nothing",
        ),
        (
            {"rows": [{"row": "a", "policy": "idm"}, {"row": "b", "policy": "dqn"}]}
            | {"series": {"rows": ["b"], "control": "a", "steps": 0}},
            "steps is a positive number of env steps, got 0",
        ),
        (
            {"rows": [{"row": "a", "policy": "idm"}], "series": {"rows": [], "control": "a", "step": 5}},
            "series is a mapping with keys ['control', 'rows'] (and optionally ['steps'])",
        ),
    ],
)
def test_bad_specs_are_clear_errors(tmp_path: Path, data: dict[str, Any], needle: str) -> None:
    with pytest.raises(ConfigError, match=None) as err:
        load_spec(write_spec(tmp_path, data))
    assert needle in str(err.value)


def test_eval_dir_encodes_overrides_and_seed() -> None:
    row = Row("1", "mcts-dqn-online-ego", ("planner.option_length=1",))
    assert specs.eval_dir(Path("r"), row, 2) == Path("r/eval/mcts-dqn-online-ego_option-length-1-s2")


@pytest.mark.parametrize(
    ("name", "predictor", "refined", "gated", "tau"),
    [
        ("offline_default.pt", "gmm", True, False, 1.0),  # 2 lane-refinement stages, as configs/default.yaml
        ("offline_straight.pt", "gmm", False, True, 1.0),  # the straight decoder docs/RESULTS.md was measured on
        ("full_method.pt", "gmm", True, False, 100.0),  # its DQN prior's tau chosen on held-out scenarios
        ("offline_mtr.pt", "mtr", False, False, 1.0),
        ("offline_gameformer.pt", "gameformer", False, False, 1.0),
    ],
)
def test_shipped_checkpoints_fit_the_results_config(
    name: str, predictor: PredictorName, refined: bool, gated: bool, tau: float
) -> None:
    from learner.checkpoint import load_checkpoint

    cfg = specs.spec_config(load_spec(SPECS[0]))
    # only the straight model's f_rho holds a frame; only the refined models have lane-refinement
    # stages, and they carry the map prior's W = 1; a run takes these keys from the checkpoint it
    # starts from
    model = dataclasses.replace(
        cfg.model,
        predictor=predictor,
        frame_gate=gated,
        lane_refinement=2 if refined else 0,
        offroad_prior=1.0 if refined else 0.0,
        prior_temperature=tau,
    )
    cfg = dataclasses.replace(cfg, model=model)
    ckpt = load_checkpoint(ROOT / "checkpoints" / name, expect=cfg)  # raises on any shape mismatch
    assert ckpt.config.model == cfg.model and ckpt.config.observation == cfg.observation
