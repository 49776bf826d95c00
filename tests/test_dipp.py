"""The DIPP-style planner: its optimiser, obstacle avoidance, and the policy in the harness."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch

from actors.env import Scene
from actors.geometry import ReferencePath
from actors.planner.dipp import STARTS, DIPPProblem, controls, multi_start, solve, unsquash
from actors.simulator import AgentStates
from common.config import PlannerConfig
from distributed.evaluate import main as evaluate

DT = 0.1


def straight_scene(speed: float = 10.0) -> Scene:
    path = ReferencePath(np.array([[0.0, 0.0], [300.0, 0.0]]), speed_limits=np.array([15.0, 15.0]))
    ego = AgentStates(np.array([0]), np.array([[0.0, 0.0, 0.0]]), np.array([speed]), np.array([[5.0, 2.0]]))
    return Scene(path, 300.0, 0.0, 0.0, speed, 0.0, ego, 0, DT)


def hold_speed(t: int) -> torch.Tensor:
    return torch.as_tensor(unsquash(np.zeros(t), np.zeros(t)))


def overlaps(problem: DIPPProblem, u: torch.Tensor, obstacle_xy: np.ndarray, size: float = 5.0) -> int:
    """Steps at which the ego's and the obstacle's (axis-aligned, straight road) rectangles overlap."""
    with torch.no_grad():
        r = problem.rollout(u)
    dx = np.abs(r["x"].numpy() - obstacle_xy[0])
    dy = np.abs(r["y"].numpy() - obstacle_xy[1])
    return int(((dx < size) & (dy < 2.0)).sum())


def test_controls_stay_in_the_macro_action_ranges_and_round_trip() -> None:
    acc, v_l = controls(torch.tensor([[-50.0, 50.0], [50.0, -50.0], [0.3, 0.1]], dtype=torch.float64))
    assert acc.min() >= -4.0 and acc.max() <= 3.0 and v_l.abs().max() <= 1.0
    back = unsquash(np.array([2.0, -3.0]), np.array([0.5, -0.25]))
    a2, v2 = controls(torch.as_tensor(back))
    assert np.allclose(a2.numpy(), [2.0, -3.0]) and np.allclose(v2.numpy(), [0.5, -0.25])


def test_the_optimiser_lowers_the_cost_on_a_free_road() -> None:
    cfg = PlannerConfig()
    problem = DIPPProblem(
        cfg, DT, straight_scene(speed=5.0), torch.zeros(0, 50, 2, dtype=torch.float64), torch.zeros(0, 2)
    )
    u, before, after = solve(problem, hold_speed(50), 20)
    assert after < before
    with torch.no_grad():
        r = problem.rollout(u)
    assert float(r["v"][-1]) > 5.0  # it speeds up towards the 15 m/s limit


@pytest.mark.parametrize("speed", [6.0, 10.0, 14.0])
def test_a_static_obstacle_on_the_reference_path_is_avoided(speed: float) -> None:
    cfg = PlannerConfig()
    obstacle = np.array([30.0, 0.0])
    agents = torch.as_tensor(np.tile(obstacle, (1, 50, 1)), dtype=torch.float64)
    problem = DIPPProblem(cfg, DT, straight_scene(speed), agents, torch.tensor([[5.0, 2.0]]))
    assert overlaps(problem, hold_speed(50), obstacle) > 0  # holding speed drives into it
    starts = [torch.as_tensor(unsquash(np.full(50, a), np.full(50, v))) for a, v in STARTS]
    u, best_start, after = multi_start(problem, starts, cfg.dipp_iterations)
    assert after < best_start
    assert overlaps(problem, u, obstacle) == 0


def test_dipp_runs_in_the_harness(smoke_args: list[str], tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    args = ["--policy", "dipp", "--episodes", "1", "--no-progress", "--out", str(tmp_path)]
    assert evaluate([*smoke_args, *args]) == 2
    assert "--policy dipp needs --predictor" in capsys.readouterr().err
    assert evaluate([*smoke_args, *args, "--predictor", "cv"]) == 0
    report = json.loads((tmp_path / "report.json").read_text())
    assert report["policy"] == "dipp" and report["episodes"] == 1 and report["decision_ms_median"] > 0
