"""Scenario templates over real highway-env environments, and suites of seeded scenarios.

A scenario is (template, seed). A suite is a YAML file naming a half-open seed range and template
weights; scenario k of a suite has seed `start + k` and a template drawn from the weights with an
RNG keyed by that seed, so suites are reproducible and any user YAML works the same way.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from actors.vehicles import BehaviourProfile
from common.config import ConfigError, ScenarioConfig

SUITES_DIR = Path(__file__).resolve().parent.parent / "configs" / "suites"


@dataclass(frozen=True)
class Template:
    """How one highway-env environment becomes a scenario family."""

    name: str
    env_id: str
    distance_wanted: float
    comfort_acc_max: float
    comfort_acc_min: float
    goal_rule: str
    """'after:PREFIX:OFFSET' = OFFSET m into the first route lane leaving a node named PREFIX*;
    'route_end' = end of highway-env's planned route; 'absolute:S' = arc length S;
    'travel' = highway_route_m beyond the start."""

    def env_config(self, cfg: ScenarioConfig) -> dict[str, Any]:
        hz = round(1.0 / cfg.dt)
        base: dict[str, Any] = {
            "simulation_frequency": hz,
            "policy_frequency": hz,
            "other_vehicles_type": "actors.vehicles.IntentionVehicle",
            "duration": cfg.max_steps * cfg.dt + 1.0,
            # highway-env computes its own observation on reset; keep it tiny since we do not use it
            "observation": {"type": "Kinematics", "vehicles_count": 1},
        }
        if self.name == "intersection":
            base.update(
                initial_vehicle_count=cfg.intersection_vehicles,
                spawn_probability=cfg.intersection_spawn_probability,
                destination=None,
            )
        if self.name == "highway":
            base.update(vehicles_count=cfg.highway_vehicles, lanes_count=cfg.highway_lanes)
        return base

    def profile(self, cfg: ScenarioConfig) -> BehaviourProfile:
        return BehaviourProfile(
            distance_wanted=self.distance_wanted,
            comfort_acc_max=self.comfort_acc_max,
            comfort_acc_min=self.comfort_acc_min,
            desired_speed_factor=cfg.desired_speed_factor,
            time_headway_s=cfg.time_headway_s,
            politeness=cfg.politeness,
        )


# The intersection keeps highway-env's own style (jam distance 7 m, comfort 6 / -3 m/s^2), the others
# highway-env's IDM defaults (5 m + vehicle length, 3 / -5 m/s^2), now per instance (see vehicles.py).
TEMPLATES: dict[str, Template] = {
    t.name: t
    for t in (
        Template("intersection", "intersection-v2", 7.0, 6.0, -3.0, "after:il:25"),
        Template("roundabout", "roundabout-v1", 10.0, 3.0, -5.0, "route_end"),
        Template("merge", "merge-v1", 10.0, 3.0, -5.0, "absolute:370"),
        Template("highway", "highway-v0", 10.0, 3.0, -5.0, "travel"),
    )
}


@dataclass(frozen=True, order=True)
class Scenario:
    template: str
    seed: int

    def __str__(self) -> str:
        return f"{self.template}:{self.seed}"


@dataclass(frozen=True)
class Suite:
    name: str
    seed_start: int
    seed_stop: int
    weights: dict[str, float]

    def candidate(self, k: int) -> Scenario:
        """The k-th candidate scenario (before the expert filter)."""
        seed = self.seed_start + k
        if seed >= self.seed_stop:
            raise IndexError(f"suite '{self.name}' has only {self.seed_stop - self.seed_start} seeds")
        names = sorted(self.weights)
        p = np.array([self.weights[n] for n in names], dtype=np.float64)
        rng = np.random.default_rng([seed, 0x5EED])
        return Scenario(names[int(rng.choice(len(names), p=p / p.sum()))], seed)

    @property
    def size(self) -> int:
        return self.seed_stop - self.seed_start


def load_suite(name_or_path: str) -> Suite:
    """Load `configs/suites/NAME.yaml`, or any suite YAML by path."""
    path = Path(name_or_path)
    if not path.suffix:
        path = SUITES_DIR / f"{name_or_path}.yaml"
    src = str(path)
    if not path.is_file():
        known = ", ".join(sorted(p.stem for p in SUITES_DIR.glob("*.yaml")))
        raise ConfigError(f"{src}: no such suite (built-in suites: {known})")
    data = yaml.safe_load(path.read_text())
    if not isinstance(data, dict):
        raise ConfigError(f"{src}: a suite must be a mapping")
    unknown = sorted(set(data) - {"name", "seeds", "templates"})
    if unknown:
        raise ConfigError(f"{src}: unknown key '{unknown[0]}' (known: name, seeds, templates)")
    seeds = data.get("seeds")
    if (
        not isinstance(seeds, list)
        or len(seeds) != 2
        or not all(isinstance(s, int) and not isinstance(s, bool) for s in seeds)
        or not 0 <= seeds[0] < seeds[1]
    ):
        raise ConfigError(f"{src}: 'seeds' must be [start, stop) with 0 <= start < stop, got {seeds!r}")
    weights = data.get("templates")
    if not isinstance(weights, dict) or not weights:
        raise ConfigError(f"{src}: 'templates' must map template names to weights")
    for key, w in weights.items():
        if key not in TEMPLATES:
            raise ConfigError(f"{src}: unknown template 'templates.{key}' (known: {', '.join(TEMPLATES)})")
        if isinstance(w, bool) or not isinstance(w, (int, float)) or w < 0:
            raise ConfigError(f"{src}: 'templates.{key}' must be a non-negative number, got {w!r}")
    if sum(weights.values()) <= 0:
        raise ConfigError(f"{src}: template weights sum to zero")
    name = data.get("name", path.stem)
    return Suite(str(name), seeds[0], seeds[1], {k: float(v) for k, v in weights.items()})
