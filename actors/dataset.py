"""Offline dataset logging: expert episodes of the `offline` suite, as shards plus a manifest, and
as the prediction buffers f_rho's offline pre-training learns from.

Every `stride`-th step of each episode becomes one sample: the observation (with token poses in
the ego frame instead of the T x T relative poses, which the reader recomputes) and, filled in
hindsight, every observed agent's ground-truth future in its own frame. Shards hold whole
episodes; a re-run reuses every shard the manifest lists with a matching checksum.
"""

from __future__ import annotations

import json
from functools import partial
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray
from tqdm import tqdm

from actors.env import DrivingEnv
from actors.episode import play
from actors.expert import ExpertCache, admitted_scenarios
from actors.learned_agent import LearnedAgent, plan_in_agent_frames
from actors.online_actor import OnlineActor, prediction_buffer
from actors.policies import ExpertPolicy
from actors.scenarios import Scenario, load_suite
from common.config import Config
from common.experience import EpisodeBuffer
from common.files import DATASET_FORMAT_VERSION as FORMAT_VERSION
from common.files import DATASET_SAMPLE_KEYS as SAMPLE_KEYS
from common.files import sha256, write_atomically
from common.variants import get_variant
from learner.models.networks import Networks

EPISODES_PER_SHARD = 20


def dataset_digest(cfg: Config) -> str:
    """What the data depends on: scenarios, observation layout, sampling stride."""
    return cfg.digest("scenario", "observation") + f"-s{cfg.training.offline_stride}"


def log_episode(env: DrivingEnv, scenario: Scenario, stride: int) -> dict[str, NDArray[Any]]:
    """Drive the expert through one scenario; return its samples stacked per key."""
    kept = [(t, rec.obs) for t, rec in enumerate(play(env, ExpertPolicy(), scenario)) if t % stride == 0]
    tf = env.cfg.observation.future_steps
    out: dict[str, list[NDArray[Any]]] = {k: [] for k in SAMPLE_KEYS}
    for step, o in kept:
        fut, valid = env.log.futures(step, o["agent_ids"], tf)
        out["agents"].append(o["agents"])
        out["agents_mask"].append(o["agents_mask"])
        out["polylines"].append(o["polylines"])
        out["polylines_mask"].append(o["polylines_mask"])
        out["token_pose"].append(o["rel_pose"][0])  # token poses in the ego frame
        out["futures"].append(fut.astype(np.float32))
        out["futures_valid"].append(valid)
    return {k: np.stack(v) for k, v in out.items()}


def expert_prediction_buffer(
    env: DrivingEnv, agent: LearnedAgent, scenario: Scenario, plan_steps: int
) -> EpisodeBuffer:
    """The expert driving one scenario, seen by the learned agent's frozen encoder: the prediction
    buffer the online actor would send. The ego's plan input at step t is what the online agent's
    plan from a step earlier stands for, known here in hindsight: the expert's own T_o poses from
    step t on (that plan's first point is where the ego is at step t); at step 0, with no plan
    before it, zeros, as online."""
    steps: list[dict[str, Any]] = []
    ego: list[NDArray[np.float64]] = []

    def decided(env: DrivingEnv, info: dict[str, Any]) -> dict[str, Any]:
        ego.append(info["scene"].agents.pose[0].copy())
        return dict(agent.last)

    last = None
    for last in play(env, ExpertPolicy(), scenario, agent, on_decision=decided):
        steps.append(last.decided)
    assert last is not None, "an episode has at least one step"
    ego.append(last.next_info["scene"].agents.pose[0].copy())
    poses = np.asarray(ego)
    # step 0 keeps the agent's own input: zeros, as this agent never plans
    for t, rec in enumerate(steps[1:], start=1):
        ahead = np.minimum(np.arange(t, t + plan_steps), len(poses) - 1)  # the last pose holds
        rec["plan"] = plan_in_agent_frames(poses[ahead], rec["poses"])
    return prediction_buffer(env.cfg, steps, last.next_info["hindsight"], str(scenario), agent.version)


def log_belief_episodes(cfg: Config, networks: Networks, progress: bool = True) -> list[EpisodeBuffer]:
    """`training.belief_pretrain_episodes` episodes of the `offline` suite (the first admitted, the
    dataset's own) as prediction buffers of the frozen offline model: the consecutive frames f_rho's
    offline pre-training learns from. `training.belief_pretrain_driver` says who drives them: the
    expert, or the planner on the offline model's predictions, through the online actor's own
    episode (epsilon 0), so the buffers are what an online actor of the offline model would send."""
    t = cfg.training
    cache = ExpertCache(cfg.scenario)
    scenarios = admitted_scenarios(load_suite("offline"), t.belief_pretrain_episodes, cache)
    bar = tqdm(scenarios, desc=f"{t.belief_pretrain_driver} episodes for f_rho", unit="ep", disable=not progress)
    if t.belief_pretrain_driver == "planner":
        actor = OnlineActor(cfg, get_variant("mcts-offline"), networks, cfg.seed, "offline", cache)
        return [actor.run_episode(sc, 0.0, lambda _: None)[1] for sc in bar]
    env = DrivingEnv(cfg, None, expert_cache=cache)
    agent = LearnedAgent(cfg, get_variant("mcts-offline"), networks)
    return [expert_prediction_buffer(env, agent, sc, cfg.model.ego_plan_steps) for sc in bar]


def log_offline_dataset(cfg: Config, out: Path, progress: bool = True) -> Path:
    """Write (or complete) the dataset in `out`; returns the manifest path."""
    out.mkdir(parents=True, exist_ok=True)
    manifest_path = out / "manifest.json"
    digest = dataset_digest(cfg)
    old: dict[str, Any] = {}
    if manifest_path.is_file():
        old = json.loads(manifest_path.read_text())
        if old.get("config_digest") != digest or old.get("format_version") != FORMAT_VERSION:
            raise ValueError(
                f"{out} holds a dataset for another config or format "
                f"(digest {old.get('config_digest')} vs {digest}); use a new --out"
            )
    cache = ExpertCache(cfg.scenario)
    scenarios = admitted_scenarios(load_suite("offline"), cfg.training.offline_episodes, cache)
    env = DrivingEnv(cfg, None, expert_cache=cache)
    done_shards = {s["file"]: s for s in old.get("shards", [])}
    shards, fields = [], old.get("fields", {})
    chunks = [scenarios[i : i + EPISODES_PER_SHARD] for i in range(0, len(scenarios), EPISODES_PER_SHARD)]
    bar = tqdm(total=len(scenarios), desc="offline dataset", unit="ep", disable=not progress)
    for k, chunk in enumerate(chunks):
        name = f"shard_{k:05d}.npz"
        prev = done_shards.get(name)
        reusable = prev is not None and prev["scenarios"] == [str(s) for s in chunk] and (out / name).is_file()
        if reusable and prev is not None and sha256(out / name) == prev["sha256"]:
            shards.append(prev)
            bar.update(len(chunk))
            continue
        episodes = []
        for sc in chunk:
            episodes.append(log_episode(env, sc, cfg.training.offline_stride))
            bar.update(1)
        data = {key: np.concatenate([e[key] for e in episodes]) for key in SAMPLE_KEYS}
        data["episode"] = np.concatenate(
            [np.full(len(e["agents"]), k * EPISODES_PER_SHARD + j) for j, e in enumerate(episodes)]
        )
        write_atomically(out / name, partial(np.savez, **data))  # type: ignore[arg-type]
        fields = {key: {"shape": list(v.shape[1:]), "dtype": str(v.dtype)} for key, v in data.items()}
        shards.append(
            {
                "file": name,
                "samples": len(data["agents"]),
                "scenarios": [str(s) for s in chunk],
                "sha256": sha256(out / name),
            }
        )
        # the manifest is rewritten after every shard so an interrupted run resumes where it stopped
        _write_manifest(manifest_path, digest, fields, shards, cfg)
    bar.close()
    if shards != old.get("shards"):
        _write_manifest(manifest_path, digest, fields, shards, cfg)
    return manifest_path


def _write_manifest(path: Path, digest: str, fields: dict[str, Any], shards: list[dict[str, Any]], cfg: Config) -> None:
    manifest = {
        "format_version": FORMAT_VERSION,
        "config_digest": digest,
        "stride": cfg.training.offline_stride,
        "fields": fields,
        "shards": shards,
        "samples": sum(s["samples"] for s in shards),
    }
    write_atomically(path, lambda tmp: tmp.write_text(json.dumps(manifest, indent=1)))
