"""One builder for the local and the distributed runner (Acme's pattern): networks, learner, actor, pool."""

from __future__ import annotations

import copy
from pathlib import Path

import torch

from actors.expert import ExpertCache
from actors.online_actor import OnlineActor
from actors.scenario_pool import ScenarioPool
from actors.scenarios import load_suite
from common.config import Config
from common.variants import Variant
from learner.checkpoint import load_networks
from learner.models.networks import Networks
from learner.online import Learner


def build_networks(cfg: Config, init: Path | None) -> Networks:
    """Fresh networks seeded by the config, loaded from an offline checkpoint when given."""
    torch.manual_seed(cfg.seed)
    return load_networks(init, cfg) if init is not None else Networks(cfg)


def build_learner(cfg: Config, variant: Variant, init: Path | None) -> Learner:
    return Learner(cfg, variant, build_networks(cfg, init), seed=cfg.seed)


def build_pool(cfg: Config, cache: ExpertCache) -> ScenarioPool:
    """Where online training draws its scenarios: the first `online_scenarios` of the `online` suite."""
    return ScenarioPool(load_suite("online"), cfg.training.online_scenarios, cache)


def build_actor(cfg: Config, variant: Variant, networks: Networks, seed: int) -> OnlineActor:
    """An actor with its own copy of the networks (it only ever loads published weights into it)."""
    return OnlineActor(cfg, variant, copy.deepcopy(networks), seed=seed)
