"""Policies the evaluation harness and actors run, selectable by name.

A policy sees the observation and the public `Scene` (info["scene"]); only policies marked
privileged may look at the simulator (the expert, which is the "logged human driver").
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, Protocol

import numpy as np
from numpy.typing import NDArray

from actors.env import DrivingEnv, Scene
from actors.expert import FORESIGHT_TIMES, privileged_futures
from actors.idm import IDMParams, conflict_idm, constant_velocity_futures
from common.config import Config, ConfigError

Action = NDArray[np.float32]
EGO_LENGTH = 5.0  # highway-env's vehicle length


class Policy(Protocol):
    name: str

    def reset(self, env: DrivingEnv) -> None:
        """Called at the start of each episode."""

    def select_action(self, obs: dict[str, NDArray[Any]], info: dict[str, Any]) -> Action:
        """(acceleration, lateral speed) for the next step."""
        ...


class IDMPolicy:
    """Non-privileged baseline: conflict-aware IDM that extrapolates observed velocities."""

    name = "idm"

    def __init__(self, params: IDMParams | None = None) -> None:
        self.params = params or IDMParams()

    def reset(self, env: DrivingEnv) -> None:
        pass

    def select_action(self, obs: dict[str, NDArray[Any]], info: dict[str, Any]) -> Action:
        scene: Scene = info["scene"]
        others = scene.agents
        futures = constant_velocity_futures(others.pose[1:], others.speed[1:], FORESIGHT_TIMES)
        acc = conflict_idm(scene.path, scene.s, scene.speed, EGO_LENGTH, futures, FORESIGHT_TIMES, self.params)
        return np.array([acc, 0.0], dtype=np.float32)


class ExpertPolicy:
    """The privileged expert as a policy: replays exactly the cached expert trajectory."""

    name = "expert"
    privileged = True

    def __init__(self) -> None:
        self.params = IDMParams()
        self.env: DrivingEnv | None = None

    def reset(self, env: DrivingEnv) -> None:
        self.env = env

    def select_action(self, obs: dict[str, NDArray[Any]], info: dict[str, Any]) -> Action:
        assert self.env is not None, "reset() first"
        sim = self.env.sim
        futures = privileged_futures(sim.others, FORESIGHT_TIMES)
        acc = conflict_idm(sim.path, sim.ego.s, sim.ego.v, sim.ego.LENGTH, futures, FORESIGHT_TIMES, self.params)
        return np.array([acc, 0.0], dtype=np.float32)


class ConstantPolicy:
    """Fixed (acceleration, lateral speed); for tests and sanity checks."""

    name = "constant"

    def __init__(self, acceleration: float = 0.0, lateral_speed: float = 0.0) -> None:
        self.action = np.array([acceleration, lateral_speed], dtype=np.float32)

    def reset(self, env: DrivingEnv) -> None:
        pass

    def select_action(self, obs: dict[str, NDArray[Any]], info: dict[str, Any]) -> Action:
        return self.action.copy()


def _mcts(cfg: Config) -> Policy:
    from actors.planner.agent import MCTSPolicy  # the planner imports the env; keep this module light

    return MCTSPolicy(cfg.planner, cfg.scenario.dt, cfg.model.prior_temperature)


def _dipp(cfg: Config) -> Policy:
    from actors.planner.dipp import DIPPPolicy  # imports torch; keep this module light

    return DIPPPolicy(cfg.planner, cfg.scenario.dt)


POLICIES: dict[str, Callable[[Config], Policy]] = {
    "mcts": _mcts,
    "dipp": _dipp,
    "idm": lambda cfg: IDMPolicy(),
    "expert": lambda cfg: ExpertPolicy(),
    "constant": lambda cfg: ConstantPolicy(),
}


def make_policy(name: str, cfg: Config) -> Policy:
    if name not in POLICIES:
        raise ConfigError(f"unknown policy '{name}' (known: {', '.join(sorted(POLICIES))})")
    return POLICIES[name](cfg)
