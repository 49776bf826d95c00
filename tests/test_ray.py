"""The distributed run on a real Ray (two nodes of 1 CPU, no dashboard): streaming, weights, restarts, evaluation."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path
from typing import Any

import pytest
import ray

from common.config import Config
from common.variants import get_variant
from distributed.codec import SCHEMA_VERSION, encode
from distributed.evaluate import evaluate
from distributed.ray_runner import RayRunner, RunStopped
from learner.checkpoint import Checkpoint, load_checkpoint, save_checkpoint
from learner.models.networks import Networks

pytestmark = pytest.mark.slow
VARIANT = get_variant("mcts-dqn-online-ego")


@pytest.fixture(scope="module")
def local_ray(ray_cluster: Any) -> Any:
    ray.init(address=ray_cluster.address, configure_logging=False)
    yield
    ray.shutdown()


def steps(cfg: Config, n: int) -> Config:
    return dataclasses.replace(cfg, training=dataclasses.replace(cfg.training, online_steps=n))


def stop_when_both_acted_with_new_weights(r: RayRunner, status: dict[str, Any]) -> None:
    """End the run (gracefully) once 300 steps are in and both actors have played with version > 1:
    a fixed step budget could be used up by one actor while the other is still starting."""
    acted = [status["actors"].get(i, {}).get("version", 0.0) > 1 for i in (0, 1)]
    if all(acted) and status["env_steps"] >= 300:
        r.request_stop()


def test_two_actors_stream_to_the_learner_and_act_with_published_weights(
    local_ray: Any, smoke_cfg: Config, tmp_path: Path
) -> None:
    cfg = steps(smoke_cfg, 100_000)
    cfg = dataclasses.replace(cfg, training=dataclasses.replace(cfg.training, probe_every_steps=150, probe_episodes=1))
    runner = RayRunner(cfg, VARIANT, tmp_path, num_actors=2, progress=False)
    path = runner.run(on_status=stop_when_both_acted_with_new_weights)
    s = runner.status
    assert path.is_file() and s["env_steps"] >= 300
    assert set(s["accepted_by_actor"]) == {0, 1} and all(n > 0 for n in s["accepted_by_actor"].values())
    assert s["accepted"]["transitions"] == s["replay"] > 0
    assert s["rejected"] == 0 and s["staleness_median"] is not None
    assert sorted(runner.reports) == [0, 1]
    for r in runner.reports.values():
        assert r["version"] > 1 and max(r["versions_seen"]) > 1 and r["episodes"] > 0
    assert (tmp_path / "tb").is_dir()
    # the learner actor keeps the weights the run starts with, as the local runner does
    assert load_checkpoint(tmp_path / "checkpoints" / "step-0.pt").metadata["env_steps"] == 0
    # greedy probes of published weights, at step 0 and after crossing multiples of 150
    probes = [json.loads(line) for line in (tmp_path / "probes.jsonl").read_text().splitlines()]
    assert len(probes) >= 2 and probes[0]["env_steps"] < 150 and probes[-1]["version"] > probes[0]["version"]
    assert all(0.0 <= p["success"] <= 1.0 for p in probes)


def test_a_killed_actor_is_restarted_resyncs_and_the_run_goes_on(
    local_ray: Any, smoke_cfg: Config, tmp_path: Path
) -> None:
    killed: list[int] = []

    def kill_once(r: RayRunner, status: dict[str, Any]) -> None:
        if not killed and status["version"] > 1:  # something was published since the start
            ray.kill(r.actors[0], no_restart=False)
            killed.append(status["env_steps"])
        elif killed and status["actors"].get(0, {}).get("incarnation") == 1.0:
            r.request_stop()  # the restarted actor has finished an episode: end the run gracefully

    cfg = steps(smoke_cfg, 100_000)
    # the run lasts until the restarted actor finishes an episode, however many steps that takes:
    # a replay that never evicts keeps "every accepted transition is in the replay" exact
    cfg = dataclasses.replace(cfg, training=dataclasses.replace(cfg.training, replay_capacity=100_000))
    runner = RayRunner(cfg, VARIANT, tmp_path, num_actors=2, progress=False)
    runner.run(on_status=kill_once)
    s = runner.status
    assert killed and runner.deaths == [1, 0]
    assert s["incarnations"] == {0: 1, 1: 0}
    assert sorted(runner.reports) == [0, 1]  # the same number of actors finished the run
    restarted = runner.reports[0]
    assert restarted["incarnation"] == 1 and restarted["episodes"] > 0
    # its first pull after the restart was the learner's latest version, not version 1
    assert restarted["versions_seen"][0] > 1
    assert s["accepted"]["transitions"] == s["replay"]


def test_wrong_version_and_malformed_messages_are_rejected_over_ray(
    local_ray: Any, smoke_cfg: Config, tmp_path: Path
) -> None:
    from distributed.ray_learner import LearnerActor

    learner = LearnerActor.remote(smoke_cfg, VARIANT.name, None, None)  # type: ignore[attr-defined]
    ray.get(learner.register.remote(0))
    good = encode({"x": 1.0})
    bad_version = good.replace(b"\xa1v" + bytes([SCHEMA_VERSION]), b"\xa1v" + bytes([SCHEMA_VERSION + 1]))
    assert bad_version != good
    assert ray.get(learner.ingest.remote(good)) is True
    assert ray.get(learner.ingest.remote(bad_version)) is False
    assert ray.get(learner.ingest.remote(b"\x00\x01")) is False
    s = ray.get(learner.status.remote())
    assert s["rejected"] == 2 and any("schema version" in r for r in s["rejected_reasons"])
    ray.kill(learner)


@pytest.mark.parametrize("policy", ["mcts-cv", "mcts-dqn-online-ego"])
def test_evaluation_on_two_actors_equals_the_local_evaluation(
    local_ray: Any, smoke_cfg: Config, tmp_path: Path, policy: str
) -> None:
    cfg, name, predictor, ckpt = smoke_cfg, policy, None, None
    if policy == "mcts-cv":
        cfg = dataclasses.replace(smoke_cfg, planner=dataclasses.replace(smoke_cfg.planner, prior="uniform"))
        name, predictor = "mcts", "cv"
    else:  # a learned variant: the checkpoint travels to the actors as bytes
        ckpt = tmp_path / "model.pt"
        save_checkpoint(ckpt, Checkpoint(smoke_cfg, Networks(smoke_cfg).state_dict()))
    here = evaluate(cfg, name, "test", 4, False, predictor, ckpt)
    fanned = evaluate(cfg, name, "test", 4, False, predictor, ckpt, num_actors=2)
    timing = {"decision_ms_median", "decision_ms_p95"}
    assert {k: v for k, v in here.items() if k not in timing | {"scenarios"}} == {
        k: v for k, v in fanned.items() if k not in timing | {"scenarios"}
    }
    strip = [{k: v for k, v in row.items() if k not in timing} for row in here["scenarios"]]
    assert strip == [{k: v for k, v in row.items() if k not in timing} for row in fanned["scenarios"]]


def test_a_dead_learner_ends_the_run_with_a_clear_message(local_ray: Any, smoke_cfg: Config, tmp_path: Path) -> None:
    cfg = steps(smoke_cfg, 100_000)
    runner = RayRunner(cfg, VARIANT, tmp_path, num_actors=1, progress=False)

    def kill_learner(r: RayRunner, status: dict[str, Any]) -> None:
        if status["env_steps"] > 0:
            if r.last_checkpoint is None:
                r.save()
            else:
                ray.kill(r.learner)

    with pytest.raises(RunStopped, match="the learner died.*The last checkpoint is"):
        runner.run(on_status=kill_learner)
    assert runner.last_path.is_file()


def test_more_actors_than_the_cluster_holds_is_a_clear_error(local_ray: Any, smoke_cfg: Config, tmp_path: Path) -> None:
    with pytest.raises(RunStopped, match="3 rollout actors x 1 CPU .* the cluster has 2"):
        RayRunner(smoke_cfg, VARIANT, tmp_path, num_actors=3, progress=False)


def learner_schedule(s: dict[str, Any], cfg: Config) -> dict[str, int]:
    """What the learner did per committed episode, from a runner's status."""
    episodes, sent = s["accepted"]["episodes"], s["accepted"]["transitions"]
    return {
        "publishes_minus_episodes": s["version"] - 1 - episodes // cfg.distributed.publish_every_episodes,
        "belief_updates_minus_episodes": s["belief_updates"] - episodes,
        "updates_minus_credit": s["updates"] - int(sent * cfg.training.update_to_data),
    }


def test_local_and_ray_runs_apply_the_same_learner_schedule_and_resume_each_other(
    local_ray: Any, smoke_cfg: Config, tmp_path: Path
) -> None:
    from distributed.local import LocalRunner

    cfg = steps(smoke_cfg, 100)
    ray_run = RayRunner(cfg, VARIANT, tmp_path / "ray", num_actors=1, progress=False)
    ray_path = ray_run.run()
    local = LocalRunner(cfg, VARIANT, tmp_path / "local", progress=False)
    local_path = local.run()
    zero = {"publishes_minus_episodes": 0, "belief_updates_minus_episodes": 0, "updates_minus_credit": 0}
    assert learner_schedule(ray_run.status, cfg) == learner_schedule(local.service.status(), cfg) == zero
    assert local.service.status()["accepted"]["transitions"] >= cfg.training.batch_size
    # one checkpoint format: each runner continues the other's run
    longer = steps(smoke_cfg, 200)
    from_ray = LocalRunner(longer, VARIANT, tmp_path / "ray", progress=False)
    from_ray.restore(ray_path)
    before = from_ray.service.status()
    from_ray.run(max_episodes=1)
    after = from_ray.service.status()
    assert after["accepted"]["episodes"] == before["accepted"]["episodes"] + 1
    assert from_ray.progress.episodes == ray_run.episodes + 1  # the run's counters go on
    assert learner_schedule(after, longer) == zero
    from_local = RayRunner(longer, VARIANT, tmp_path / "local", num_actors=1, resume=local_path, progress=False)
    assert from_local.episodes == local.progress.episodes
    from_local.run()
    assert from_local.status["env_steps"] >= 200
    assert from_local.status["accepted"]["episodes"] > local.service.status()["accepted"]["episodes"]
