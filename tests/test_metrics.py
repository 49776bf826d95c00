"""Prediction and task metrics on hand-made numbers."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import pytest
import torch

from learner.losses import change_frame, consistency_loss
from learner.metrics import consistency, min_ade, prediction_metrics, score_accuracy, task_metrics


def test_min_ade_takes_the_best_mode_over_valid_steps() -> None:
    target = np.zeros((1, 3, 2))
    mean = np.stack([np.full((3, 2), [3.0, 4.0]), np.full((3, 2), [0.0, 1.0])])[None]  # ADE 5 and 1
    assert float(min_ade(mean, target, np.ones((1, 3), bool))) == pytest.approx(1.0)
    # an agent with no valid future step is left out
    mean2 = np.concatenate([mean, mean + 10])
    valid2 = np.array([[True] * 3, [False] * 3])
    assert float(min_ade(mean2, np.zeros((2, 3, 2)), valid2)) == pytest.approx(1.0)


def test_score_accuracy() -> None:
    target = np.zeros((2, 2, 2))
    mean = np.stack([np.stack([np.ones((2, 2)), np.zeros((2, 2))])] * 2)  # mode 1 is closest for both
    logits = np.array([[0.0, 2.0], [2.0, 0.0]])  # agent 0 right, agent 1 wrong
    assert float(score_accuracy(mean, logits, target, np.ones((2, 2), bool))) == pytest.approx(0.5)


def test_consistency_is_the_papers_formula() -> None:
    prev = np.arange(10, dtype=float).reshape(1, 1, 5, 2)
    curr = prev[:, :, 1:].copy()  # the same future, one step later: perfectly consistent
    curr = np.concatenate([curr, curr[:, :, -1:] + 1], axis=2)
    assert float(consistency(curr, prev)) == pytest.approx(0.0)
    shifted = curr + np.array([1.0, 0.0])
    assert float(consistency(shifted, prev)) == pytest.approx(1.0)  # every point moved by 1 m


@dataclass
class Rec:
    ids: np.ndarray
    local: np.ndarray
    world: np.ndarray
    logits: np.ndarray


def to_world(local: np.ndarray, pose: np.ndarray) -> np.ndarray:
    c, s = np.cos(pose[2]), np.sin(pose[2])
    return local @ np.array([[c, s], [-s, c]]) + pose[:2]


def test_the_consistency_loss_is_the_metric_between_moving_frames() -> None:
    rng = np.random.default_rng(0)
    # one agent on a curve: a world path, and its frames at two consecutive steps
    t = np.arange(12) * 0.1
    path = np.stack([10 * np.sin(t), 10 * (1 - np.cos(t))], -1) + [50.0, -20.0]
    heading = t  # tangent of the circle
    poses = np.array([[*path[0], heading[0]], [*path[1], heading[1]]])
    # a prediction that is the true path, seen from each frame, is perfectly consistent
    local = np.stack([to_world(path[k + 1 : k + 11] - poses[k, :2], np.array([0, 0, -poses[k, 2]])) for k in (0, 1)])[
        :, None
    ]  # (2 rows, 1 mode, 10 steps, 2)
    mean = torch.tensor(local, dtype=torch.float32)
    pose, pairs = torch.tensor(poses, dtype=torch.float32), torch.tensor([[1, 0]])
    assert float(consistency_loss(mean, pose, pairs)) == pytest.approx(0.0, abs=1e-9)
    # any predictions: the loss is the paper's metric on their world-frame versions
    noisy = mean + torch.tensor(rng.normal(size=mean.shape), dtype=torch.float32)
    worlds = [to_world(noisy[k].numpy().astype(np.float64), poses[k]) for k in (0, 1)]
    assert float(consistency_loss(noisy, pose, pairs)) == pytest.approx(
        float(consistency(worlds[1], worlds[0])), rel=1e-5
    )
    # a frame change and its inverse are the identity
    back = change_frame(change_frame(noisy, pose[[0, 1]], pose[[1, 0]]), pose[[1, 0]], pose[[0, 1]])
    torch.testing.assert_close(back, noisy, atol=1e-4, rtol=0)


def test_prediction_metrics_pool_steps_and_match_agents_by_id() -> None:
    fut = np.zeros((2, 2, 3, 2))
    valid = np.ones((2, 2, 3), bool)
    truth = {"ids": np.array([[4, 7], [7, 4]]), "futures": fut, "valid": valid}
    zero = np.zeros((2, 1, 3, 2))
    steps = [
        Rec(np.array([4, 7]), zero, zero, np.zeros((2, 1))),
        Rec(np.array([7, 4]), zero + 1.0, zero, np.zeros((2, 1))),
    ]
    m = prediction_metrics([(steps, truth)])
    assert m["minADE"] == pytest.approx((0 + 0 + np.sqrt(2) + np.sqrt(2)) / 4)
    assert m["consistency"] == pytest.approx(0.0)
    assert m["score_accuracy"] == pytest.approx(1.0)
    bad = {"ids": np.array([[4, 8], [7, 4]]), "futures": fut, "valid": valid}
    with pytest.raises(ValueError, match="differ from the hindsight ids"):
        prediction_metrics([(steps, bad)])


@dataclass
class Ep:
    success: bool
    steps: int
    reward: float
    log_divergence: float
    decision_ms: list[float] = field(default_factory=list)
    prior_entropy: list[float] = field(default_factory=list)


def test_task_metrics() -> None:
    m = task_metrics([Ep(True, 100, 10.0, 1.0, [1.0, 3.0], [2.0, 1.0]), Ep(False, 50, -2.0, 3.0, [2.0], [0.0])])
    assert m == {
        "episodes": 2,
        "success_rate": 0.5,
        "task_time": 75.0,
        "log_divergence": 2.0,
        "episode_reward": 4.0,
        "decision_ms_median": 2.0,
        "decision_ms_p95": pytest.approx(2.9),
        "prior_entropy": 1.0,  # over decisions, not episodes
    }
    assert task_metrics([Ep(True, 10, 1.0, 0.0, [1.0])])["prior_entropy"] is None  # no search, no prior
    with pytest.raises(ValueError):
        task_metrics([])
