"""Greedy probes of the current weights on fixed held-out scenarios: the learning curve.

Training episodes are noisy as a curve: each one is a different scenario under exploration. A
probe replays the same held-out scenarios (the `online` candidates after those training draws
from) with epsilon = 0, so two probes differ only by the weights. It shares the actor's frozen
networks and touches no RNG the training loop uses, so probing does not change training.

A belief variant's probe also reports the run's offline model's (the checkpoint it started from)
prediction metrics on the same steps (`offline_minADE`, `offline_consistency`,
`offline_score_accuracy`).

A variant that searches with a learned Q prior is also probed with that Q acted on greedily, with
no search (`q_success`, `q_reward`): where the search alone already solves the scenarios, its
success cannot show what Q has learned, and Q alone can.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch.utils.tensorboard import SummaryWriter

from actors.env import DrivingEnv
from actors.episode import run_episode
from actors.expert import ExpertCache, admitted_scenarios
from actors.learned_agent import LearnedAgent
from actors.scenarios import load_suite
from common.config import Config
from common.variants import Variant, get_variant
from distributed.codec import Weights, decode
from learner.metrics import prediction_metrics, task_metrics
from learner.models.networks import Networks


def next_probe_step(env_steps: int, every: int) -> int:
    """The first multiple of `every` after `env_steps`: where the next probe falls due."""
    return (env_steps // every + 1) * every


def probe_bin(env_steps: float, every: int) -> int:
    """The multiple of `every` (as its index) a probe stands for: a probe starts at the first status
    tick past its due step, or later when the previous probe was still running, so it is taken
    at the nearest multiple."""
    return int(round(env_steps / every))


def read_probes(out: Path) -> list[dict[str, Any]]:
    """The probes `record_probe` wrote to OUT/probes.jsonl, oldest first (none without the file)."""
    f = out / "probes.jsonl"
    return [json.loads(line) for line in f.read_text().splitlines() if line.strip()] if f.is_file() else []


def resume_probe_step(out: Path, restored_steps: int, every: int) -> int:
    """Where a resumed run's next probe falls due: at once when the last probe due by its
    checkpoint is missing from OUT/probes.jsonl (it was still running when the run stopped, and
    its weights are gone), so the curve has no gap a resume made; else the next multiple."""
    due = restored_steps // every
    if not any(probe_bin(r["env_steps"], every) >= due for r in read_probes(out)):
        return restored_steps
    return next_probe_step(restored_steps, every)


class Probe:
    def __init__(
        self, cfg: Config, variant: Variant, networks: Networks, cache: ExpertCache, offline: Networks | None = None
    ) -> None:
        suite = load_suite("online")
        t = cfg.training
        self.agent = LearnedAgent(cfg, variant, networks, offline=offline)
        self.env = DrivingEnv(cfg, suite, expert_cache=cache)
        self.scenarios = admitted_scenarios(suite, t.probe_episodes, cache, start=t.online_scenarios)
        self.predicts = variant.search
        # the same networks under the DQN agent's policy: what the Q prior knows without the search
        with_q = variant.search and variant.prior == "q"
        self.q_agent = LearnedAgent(cfg, get_variant("dqn"), networks) if with_q else None

    def run(self) -> dict[str, float]:
        results = [run_episode(self.env, self.agent, s, self.agent) for s in self.scenarios]
        task = task_metrics(results)
        out = {"success": task["success_rate"], "reward": task["episode_reward"], "task_time": task["task_time"]}
        if self.predicts:
            found = prediction_metrics([(r.predictions, r.hindsight) for r in results if r.hindsight is not None])
            out.update({k: v for k, v in found.items() if not np.isnan(v)})
            if any(r.offline_predictions for r in results):  # a belief model: the offline model beside it
                pairs = [(r.offline_predictions, r.hindsight) for r in results if r.hindsight is not None]
                out.update({f"offline_{k}": v for k, v in prediction_metrics(pairs).items() if not np.isnan(v)})
        if self.q_agent is not None:
            greedy = task_metrics([run_episode(self.env, self.q_agent, s, self.q_agent) for s in self.scenarios])
            out.update(q_success=greedy["success_rate"], q_reward=greedy["episode_reward"])
        return out


def record_probe(writer: SummaryWriter, out: Path, env_steps: int, episodes: int, found: dict[str, float]) -> None:
    """A probe's figures as TensorBoard `probe/*` at `env_steps` and one line of out/probes.jsonl."""
    for k, v in found.items():
        writer.add_scalar(f"probe/{k}", v, env_steps)
    with open(out / "probes.jsonl", "a") as f:
        f.write(json.dumps({"env_steps": env_steps, "episodes": episodes, **found}) + "\n")


class ProbeWorker:
    """A probe as a Ray actor: loads a published weight version (wire bytes), then probes it."""

    def __init__(self, cfg: Config, variant: str, offline: bytes | None = None) -> None:
        """`offline`: the run's offline checkpoint (bytes), which a belief variant is compared with."""
        from learner.checkpoint import load_networks
        from learner.models.networks import InferenceSettings

        InferenceSettings(threads=1).apply()
        self.networks = Networks(cfg)
        reference = load_networks(offline, cfg) if offline is not None else None
        self.probe = Probe(cfg, get_variant(variant), self.networks, ExpertCache(cfg.scenario), reference)

    def run(self, weights_blob: bytes) -> dict[str, Any]:
        w = decode(weights_blob)
        assert isinstance(w, Weights)
        self.networks.load_weights({k: torch.from_numpy(v) for k, v in w.arrays.items()})
        return {"version": w.version, **self.probe.run()}
