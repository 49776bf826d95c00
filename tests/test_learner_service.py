"""The learner's ingest path without Ray: whole-or-nothing application, staging, staleness, incarnations."""

from __future__ import annotations

import dataclasses

import msgpack
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from actors.online_actor import OnlineActor
from actors.scenarios import Scenario
from common.config import Config
from common.experience import EpisodeBuffer, Transitions
from common.variants import get_variant
from distributed.builder import build_learner
from distributed.codec import SCHEMA_VERSION, Source, Weights, decode, encode
from distributed.learner_service import LearnerService, transitions_dropped
from learner.models.networks import Networks

VARIANT = "mcts-dqn-online-ego"


@pytest.fixture(scope="module")
def played(smoke_cfg: Config) -> tuple[list[Transitions], EpisodeBuffer]:
    actor = OnlineActor(smoke_cfg, get_variant(VARIANT), Networks(smoke_cfg), seed=0, suite="test")
    actor.update(Networks(smoke_cfg).state_dict(), 1)
    seen: list[Transitions] = []
    _, buf = actor.run_episode(Scenario("merge", 900001), 0.5, seen.append)
    return seen, buf


def service(cfg: Config) -> LearnerService:
    return LearnerService(cfg, build_learner(cfg, get_variant(VARIANT), None))


def send_episode(svc: LearnerService, played: tuple[list[Transitions], EpisodeBuffer], src: Source) -> None:
    steps, buf = played
    assert svc.ingest(encode(Transitions.concat(steps), src))
    assert svc.ingest(encode(buf, src))


def test_transitions_enter_replay_only_when_their_episode_arrives(smoke_cfg: Config, played) -> None:  # type: ignore[no-untyped-def]
    svc = service(smoke_cfg)
    assert svc.register(0) == 0
    src = Source(0, 0, 0)
    steps, buf = played
    n = sum(len(t) for t in steps)
    assert svc.ingest(encode(Transitions.concat(steps), src))
    assert len(svc.learner.replay) == 0 and svc.status()["staged"] == n
    v0 = svc.version
    assert svc.ingest(encode(buf, src))
    s = svc.status()
    assert len(svc.learner.replay) == n and s["staged"] == 0 and s["accepted"]["episodes"] == 1
    assert s["accepted_by_actor"] == {0: n} and svc.version == v0 + 1
    w = decode(svc.weights_blob)
    assert isinstance(w, Weights) and w.version == svc.version


def test_a_restarted_actor_loses_its_partial_episode_and_its_old_incarnation_is_ignored(
    smoke_cfg: Config,
    played,  # type: ignore[no-untyped-def]
) -> None:
    svc = service(smoke_cfg)
    steps, buf = played
    assert svc.register(0) == 0
    assert svc.ingest(encode(steps[0], Source(0, 0, 0)))
    assert svc.register(0) == 1  # the actor died mid-episode and came back
    assert svc.status()["staged"] == 0
    assert svc.status()["dropped"] == {"partial episode of a dead incarnation": len(steps[0])}
    assert not svc.ingest(encode(steps[1], Source(0, 0, 0)))  # a late message of the dead one
    assert not svc.ingest(encode(buf, Source(0, 0, 0)))
    assert len(svc.learner.replay) == 0
    send_episode(svc, played, Source(0, 1, 0))
    assert len(svc.learner.replay) == sum(len(t) for t in steps)


def test_unregistered_senders_are_ignored(smoke_cfg: Config, played) -> None:  # type: ignore[no-untyped-def]
    svc = service(smoke_cfg)
    assert not svc.ingest(encode(played[0][0], Source(5, 0, 0)))
    assert svc.status()["dropped"] == {"unregistered or replaced incarnation": len(played[0][0])}
    # one without transitions is counted too (the fuzz test found it went uncounted)
    assert not svc.ingest(encode({"episode_reward": 1.0}, Source(5, 0, 0)))
    assert svc.status()["dropped"]["messages of an unregistered or replaced incarnation"] == 1


def test_data_past_the_staleness_limit_is_dropped_and_counted(smoke_cfg: Config, played) -> None:  # type: ignore[no-untyped-def]
    cfg = dataclasses.replace(smoke_cfg, distributed=dataclasses.replace(smoke_cfg.distributed, max_staleness=2))
    svc = service(cfg)
    svc.register(0)
    for _ in range(5):
        svc.publish()  # the learner is now at version 6; the episode was played with version 1
    steps, buf = played
    n = sum(len(t) for t in steps)
    send_episode(svc, played, Source(0, 0, 0))
    s = svc.status()
    assert len(svc.learner.replay) == 0 and s["accepted"]["episodes"] == 0
    assert s["dropped"] == {"stale (acted on weights too old)": n, "stale episode buffer": 1}
    assert s["staleness_median"] == 5.0 and s["env_steps"] == n


def _tamper(blob: bytes, fn) -> bytes:  # type: ignore[no-untyped-def]
    msg = msgpack.unpackb(blob, raw=False)
    fn(msg)
    return msgpack.packb(msg, use_bin_type=True)


@pytest.mark.parametrize(
    ("make", "reason"),
    [
        (lambda t, b: _tamper(encode(t), lambda m: m.update(v=SCHEMA_VERSION - 1)), "schema version"),
        (lambda t, b: _tamper(encode(t), lambda m: m["body"].pop("z")), "fields"),
        (
            lambda t, b: encode(dataclasses.replace(t, z=t.z[:, :3].copy(), z_next=t.z_next[:, :3].copy())),
            "latent size",
        ),
        (lambda t, b: encode(dataclasses.replace(t, action=t.action + 100)), "option index"),
        (
            lambda t, b: encode(
                dataclasses.replace(b, futures=b.futures[:, :, :3].copy(), future_valid=b.future_valid[:, :, :3].copy())
            ),
            "future steps",
        ),
        (
            lambda t, b: encode(dataclasses.replace(b, lane_index=b.lane_index[:, :3].copy())),
            "(polyline slots, waypoints)",
        ),
        (
            lambda t, b: encode(dataclasses.replace(b, lanes=np.full_like(b.lanes, np.nan))),
            "non-finite values",
        ),
        (lambda t, b: encode(Weights({}, 1, 0.0)), "does not accept"),
        (lambda t, b: b"\x93garbage", "not a"),
        (lambda t, b: "not bytes", "is bytes"),
    ],
)
def test_malformed_and_wrong_version_messages_are_rejected_whole(smoke_cfg: Config, played, make, reason: str) -> None:  # type: ignore[no-untyped-def]
    svc = service(smoke_cfg)
    svc.register(0)
    steps, buf = played
    before = svc.status()
    assert not svc.ingest(make(Transitions.concat(steps), buf))
    after = svc.status()
    assert after["rejected"] == 1 and any(reason in r for r in after["rejected_reasons"])
    assert after["staged"] == 0 and after["replay"] == 0 and after["version"] == before["version"]
    assert after["env_steps"] == 0
    send_episode(svc, played, Source(0, 0, 0))  # and the service goes on as if nothing happened
    assert svc.status()["replay"] == sum(len(t) for t in steps)


def test_checkpoint_keeps_replay_and_counters(smoke_cfg: Config, played, tmp_path) -> None:  # type: ignore[no-untyped-def]
    svc = service(smoke_cfg)
    svc.register(0)
    send_episode(svc, played, Source(0, 0, 0))
    svc.ingest(b"junk")
    path = svc.save(tmp_path / "last.pt")
    back = service(smoke_cfg)
    back.restore(path)
    keys = ("env_steps", "version", "updates", "replay", "accepted", "rejected", "dropped")
    assert {k: back.status()[k] for k in keys} == {k: svc.status()[k] for k in keys}
    np.testing.assert_array_equal(back.learner.replay.z, svc.learner.replay.z)
    assert decode(back.weights_blob).version == svc.version  # type: ignore[union-attr]
    assert back.register(0) == 1  # a resumed run's actors come back as new incarnations


def test_transitions_staged_when_the_learner_stopped_are_counted_on_resume(smoke_cfg: Config, played, tmp_path) -> None:  # type: ignore[no-untyped-def]
    svc = service(smoke_cfg)
    svc.register(0)
    steps, _ = played
    svc.ingest(encode(steps[0], Source(0, 0, 0)))  # an episode in progress when the learner stops
    back = service(smoke_cfg)
    back.restore(svc.save(tmp_path / "last.pt"))
    assert back.status()["dropped"] == {"staged when the learner stopped": len(steps[0])}
    assert _accounted(back.status())


_FUZZ: dict[str, LearnerService] = {}


def _accounted(s: dict) -> bool:  # type: ignore[type-arg]
    """Every transition received from a live incarnation is in replay, staged, or dropped with a reason."""
    return bool(s["env_steps"] == s["accepted"]["transitions"] + s["staged"] + transitions_dropped(s["dropped"]))


@settings(
    max_examples=200, deadline=None, derandomize=True, suppress_health_check=[HealthCheck.function_scoped_fixture]
)
@given(
    kind=st.sampled_from(["transitions", "episode", "random"]),
    position=st.integers(0, 10**6),
    value=st.integers(0, 255),
    junk=st.binary(max_size=300),
)
def test_fuzzed_messages_are_applied_whole_or_rejected_and_counted(
    smoke_cfg: Config,
    played,  # type: ignore[no-untyped-def]
    kind: str,
    position: int,
    value: int,
    junk: bytes,
) -> None:
    if "svc" not in _FUZZ:
        _FUZZ["svc"] = service(smoke_cfg)
        _FUZZ["svc"].register(0)
    svc = _FUZZ["svc"]
    steps, buf = played
    if kind == "random":
        blob = junk
    else:
        good = bytearray(encode(Transitions.concat(steps) if kind == "transitions" else buf, Source(0, 0, 0)))
        good[position % len(good)] = value
        blob = bytes(good)
    before = svc.status()
    ok = svc.ingest(blob)  # never raises
    after = svc.status()
    assert ok or after["rejected"] == before["rejected"] + 1 or after["dropped"] != before["dropped"]
    if not ok:  # nothing of it was applied
        assert (after["replay"], after["staged"], after["version"]) == (
            before["replay"],
            before["staged"],
            before["version"],
        )
    assert _accounted(after)
    r = svc.learner.replay
    assert len(r) == min(after["accepted"]["transitions"], r.capacity)
    assert np.isfinite(r.z[: len(r)]).all() and np.isfinite(r.reward[: len(r)]).all()
    assert ((r.action[: len(r)] >= 0) & (r.action[: len(r)] < 11)).all()
