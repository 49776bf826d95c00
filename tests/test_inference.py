"""The actors' inference path against a direct implementation of the paper's encoder, on recorded observations.

The encoder an actor runs skips padding tokens, projects all GRU steps' inputs at once and folds
the pair-encoding weights once per weight version (`learner/models/encoder.py`), in eager torch or
through ONNX Runtime (`model.inference`, `learner/models/onnx_encoder.py`). The reference here is
the textbook form: every token, `nn.GRUCell` step by step, the full T x T x D pair encodings of
`naive_attention`.
"""

from __future__ import annotations

import dataclasses
import logging
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import torch
from numpy.typing import NDArray

from actors.env import DrivingEnv
from actors.episode import StepRecord, play
from actors.learned_agent import LearnedAgent
from actors.policies import make_policy
from actors.predictors import encode_observation
from actors.scenarios import Scenario
from common.config import Config, InferenceRuntime
from common.variants import get_variant
from learner.models.decoder import GMMDecoder
from learner.models.encoder import QueryCentricAttention, SceneEncoder, naive_attention, pose_features
from learner.models.frozen_graph import GraphSpec
from learner.models.networks import OBS_KEYS, Networks, obs_to_batch
from learner.models.onnx_encoder import OnnxEncoder, encoder_graph, encoder_spec

RUNTIMES: tuple[InferenceRuntime, ...] = ("onnx", "torch")


def agent_on(cfg: Config, runtime: InferenceRuntime) -> LearnedAgent:
    """The full method's agent, untrained, its encoder on `runtime`."""
    cfg = dataclasses.replace(cfg, model=dataclasses.replace(cfg.model, inference=runtime))
    return LearnedAgent(cfg, get_variant("mcts-dqn-online-ego"), Networks(cfg))


def reference_encoding(enc: SceneEncoder, batch: dict[str, torch.Tensor]) -> torch.Tensor:
    agents, amask, poly, pmask, rel_pose = (batch[k] for k in OBS_KEYS)
    amask, pmask = amask.bool(), pmask.bool()
    b, n, t, _ = agents.shape
    x = enc.agent_in(agents.reshape(b * n, t, -1))
    m = amask.reshape(b * n, t, 1).float()
    h = x.new_zeros(b * n, x.shape[-1])
    for step in range(t):
        h = m[:, step] * enc.agent_gru(x[:, step], h) + (1 - m[:, step]) * h
    f = enc.map_mlp(poly).masked_fill(~pmask[..., None], float("-inf")).max(dim=2).values
    f = torch.where(pmask.any(-1, keepdim=True), f, torch.zeros_like(f))
    token_mask = torch.cat([amask[..., -1], pmask.any(-1)], dim=1)
    h = torch.cat([h.view(b, n, -1), f], dim=1) * token_mask[..., None]
    e = enc.pe(pose_features(rel_pose))  # (B, T, T, D): every pair's encoding, built in full
    for layer in enc.layers:
        assert isinstance(layer, QueryCentricAttention)
        h = h + naive_attention(layer, layer.norm1(h), e, token_mask)
        h = (h + layer.ffn(layer.norm2(h))) * token_mask[..., None]
    return enc.norm(h) * token_mask[..., None]


@pytest.fixture(scope="module")
def recorded(smoke_cfg: Config) -> list[StepRecord]:
    """Every other step of an IDM-driven test scenario: agents come and go, polylines pad."""
    env = DrivingEnv(smoke_cfg, "test")
    steps = play(env, make_policy("idm", smoke_cfg), Scenario("intersection", 900000))
    return [r for i, r in enumerate(steps) if i % 2 == 0]


@pytest.fixture(scope="module")
def observations(recorded: list[StepRecord]) -> list[dict[str, NDArray[Any]]]:
    return [r.obs for r in recorded]


def test_recorded_observations_have_padding(observations: list[dict[str, NDArray[Any]]]) -> None:
    present = [int(o["agents_mask"][:, -1].sum()) for o in observations]
    assert len(observations) > 5 and min(present) < len(observations[0]["agents_mask"])


@pytest.mark.parametrize("runtime", RUNTIMES)
def test_the_actor_encoder_equals_the_reference(
    smoke_cfg: Config, observations: list[dict[str, NDArray[Any]]], runtime: InferenceRuntime
) -> None:
    agent = agent_on(smoke_cfg, runtime)
    with torch.inference_mode():
        for obs in observations:
            _, ctx, _ = encode_observation(agent.net, obs)
            torch.testing.assert_close(
                ctx.z, reference_encoding(agent.net.encoder, obs_to_batch([obs])), atol=1e-4, rtol=0
            )


@pytest.mark.parametrize("runtime", RUNTIMES)
def test_a_new_weight_version_is_used_without_a_restart(
    smoke_cfg: Config, observations: list[dict[str, NDArray[Any]]], runtime: InferenceRuntime
) -> None:
    agent = agent_on(smoke_cfg, runtime)
    obs = observations[len(observations) // 2]
    with torch.inference_mode():
        before = encode_observation(agent.net, obs)[1].z  # folds the pair weights of version 0
    newer = Networks(smoke_cfg)
    with torch.no_grad():
        for p in newer.parameters():
            p.add_(0.05 * torch.randn_like(p))
    assert agent.update(newer.state_dict(), version=1)
    with torch.inference_mode():
        after = encode_observation(agent.net, obs)[1].z
        want = reference_encoding(newer.encoder, obs_to_batch([obs]))
    torch.testing.assert_close(after, want, atol=1e-4, rtol=0)
    assert float((after - before).abs().max()) > 1e-2
    assert (agent.net._onnx is not None) == (runtime == "onnx")  # the runtime under test ran


def scrambled_networks(cfg: Config, seed: int) -> Networks:
    """Every weight random, so f_rho's gates, the ego gate and the decoders all do something."""
    net = Networks(cfg)
    gen = torch.Generator().manual_seed(seed)
    with torch.no_grad():
        for p in net.parameters():
            p.add_(0.1 * torch.randn(p.shape, generator=gen))
    return net


def test_the_actors_decision_is_the_same_on_both_runtimes(smoke_cfg: Config, recorded: list[StepRecord]) -> None:
    """Beliefs, predictions, Q and the IL head through ONNX Runtime within 1e-4 of torch over a
    recorded episode, before and after a new weight version (taken without a restart)."""
    onnx_agent, torch_agent = agent_on(smoke_cfg, "onnx"), agent_on(smoke_cfg, "torch")
    for version, seed in ((1, 0), (2, 1)):
        weights = scrambled_networks(smoke_cfg, seed).state_dict()
        assert onnx_agent.update(weights, version) and torch_agent.update(weights, version)
        for agent in (onnx_agent, torch_agent):
            agent.tracker.reset()
            agent._prev_plan = None
        with torch.inference_mode():
            for r in recorded:
                scene = r.info["scene"]
                a, b = onnx_agent.predict(r.obs, scene), torch_agent.predict(r.obs, scene)
                np.testing.assert_allclose(a.local(), b.local(), atol=1e-4, rtol=0)
                np.testing.assert_allclose(a.probs, b.probs, atol=1e-4, rtol=0)
                assert a.q_values is not None and b.q_values is not None
                np.testing.assert_allclose(a.q_values, b.q_values, atol=1e-4, rtol=0)
                for agent in (onnx_agent, torch_agent):  # the plan the next decision's beliefs see
                    agent.select_action(r.obs, {**r.info, "prediction": a})
            assert onnx_agent.tracker.table is not None and torch_agent.tracker.table is not None
            torch.testing.assert_close(
                onnx_agent.tracker.table.beliefs, torch_agent.tracker.table.beliefs, atol=1e-4, rtol=0
            )
            z, anchor = onnx_agent.last["z"], torch.from_numpy(onnx_agent.last["anchor"])
            ego = [agent.net.decode_ego(torch.from_numpy(z[0]), anchor[0]) for agent in (onnx_agent, torch_agent)]
            torch.testing.assert_close(ego[0].mean, ego[1].mean, atol=1e-4, rtol=0)
            torch.testing.assert_close(ego[0].logits, ego[1].logits, atol=1e-4, rtol=0)
    assert set(onnx_agent.net._graphs) == {"belief_input", "belief_cell", "decoder", "ego_head"}
    assert not torch_agent.net._graphs


def test_a_weight_version_rebuilds_only_what_its_changed_weights_feed(
    smoke_cfg: Config, observations: list[dict[str, NDArray[Any]]]
) -> None:
    """Online, f_theta is frozen: a version that changes only Q keeps the encoder's session."""
    agent = agent_on(smoke_cfg, "onnx")
    obs = observations[len(observations) // 2]
    with torch.inference_mode():
        encode_observation(agent.net, obs)
    assert agent.net._onnx is not None
    session = agent.net._onnx.frozen._session
    weights = {k: v.clone() for k, v in agent.net.state_dict().items()}
    q_key = next(k for k in weights if k.startswith("q.q1."))
    weights[q_key] += 1.0
    assert agent.update(weights, version=1)
    assert torch.equal(agent.net.state_dict()[q_key], weights[q_key])
    with torch.inference_mode():
        encode_observation(agent.net, obs)
    assert agent.net._onnx.frozen._session is session
    enc_key = next(k for k in weights if k.startswith("encoder."))
    weights[enc_key] += 0.1
    assert agent.update(weights, version=2)
    with torch.inference_mode():
        z = encode_observation(agent.net, obs)[1].z
    assert agent.net._onnx.frozen._session is not session
    torch.testing.assert_close(z, reference_encoding(agent.net.encoder, obs_to_batch([obs])), atol=1e-4, rtol=0)
    with pytest.raises(RuntimeError, match="Missing key"):
        agent.update({k: v for k, v in weights.items() if k != q_key}, version=3)
    with pytest.raises(RuntimeError, match="size mismatch"):
        agent.update({**weights, q_key: weights[q_key][:1]}, version=3)


@pytest.mark.parametrize("change", ["optimiser step", "new storage"])
def test_a_weight_changed_outside_load_weights_is_seen_on_the_next_call(
    smoke_cfg: Config, observations: list[dict[str, NDArray[Any]]], change: str
) -> None:
    """The graphs check their parameters by storage and version counter: an in-place update (an
    optimiser step) and a tensor swapped under the same parameter (`.to`, `.data =`) are both seen."""
    net = Networks(smoke_cfg)
    batch = obs_to_batch([observations[len(observations) // 2]])
    with torch.inference_mode():
        before = net.encode(batch)[0]
    layer = net.encoder.agent_in[0]
    assert isinstance(layer, torch.nn.Linear)
    p = layer.weight
    with torch.no_grad():
        if change == "optimiser step":
            p.add_(0.5)
        else:
            p.data = p.data + 0.5
    with torch.inference_mode():
        after = net.encode(batch)[0]
    assert float((after - before).abs().max()) > 1e-3
    torch.testing.assert_close(after, reference_encoding(net.encoder, batch), atol=1e-4, rtol=0)


def test_the_onnx_graph_is_exported_once_per_model_size(
    smoke_cfg: Config, monkeypatch: pytest.MonkeyPatch, caplog: pytest.LogCaptureFixture
) -> None:
    """Read back from the cache on later uses; an unreadable entry is exported again, not fatal."""
    from learner.models import frozen_graph

    net = Networks(smoke_cfg)
    cache = Path(smoke_cfg.scenario.cache_dir)
    encoder_graph(net.encoder, cache)  # exported here, or by an earlier test of this session
    path = cache / f"onnx-encoder-{encoder_spec(net.encoder).digest()}.onnx"
    assert path.exists()

    def exported_again(spec: GraphSpec) -> None:
        raise AssertionError("exported again")

    monkeypatch.setattr(frozen_graph, "export", exported_again)
    OnnxEncoder(Networks(smoke_cfg).encoder, cache)
    wider = dataclasses.replace(smoke_cfg.model, hidden_dim=2 * smoke_cfg.model.hidden_dim)
    wide = Networks(dataclasses.replace(smoke_cfg, model=wider)).encoder
    assert encoder_spec(wide).digest() != encoder_spec(net.encoder).digest()
    broken = Path(str(cache) + "-broken")
    broken.mkdir(exist_ok=True)
    (broken / path.name).write_bytes(b"not a graph")
    monkeypatch.setattr(frozen_graph, "export", lambda spec: frozen_graph.onnx.load(str(path)))
    with caplog.at_level(logging.WARNING):
        OnnxEncoder(net.encoder, broken)
    assert "re-exporting" in caplog.text
    assert (broken / path.name).read_bytes() == path.read_bytes()  # the bad entry replaced


def test_the_onnx_encoder_runs_one_observation(smoke_cfg: Config, observations: list[dict[str, NDArray[Any]]]) -> None:
    """Batches stay in torch (`Networks.encode`); the runtime itself refuses them."""
    net = Networks(smoke_cfg).eval()
    batch = obs_to_batch(observations[:2])
    with torch.inference_mode():
        net.encode(batch)
        assert net._onnx is None
        with pytest.raises(ValueError, match="one observation at a time"):
            OnnxEncoder(net.encoder, Path(smoke_cfg.scenario.cache_dir))(*(batch[k] for k in OBS_KEYS))


def test_a_batch_encodes_each_observation_as_alone(
    smoke_cfg: Config, observations: list[dict[str, NDArray[Any]]]
) -> None:
    """Training batches keep the tokens valid in any of their samples: the same encodings."""
    net = Networks(smoke_cfg).eval()
    with torch.no_grad():
        together = net.encode(obs_to_batch(observations))[0]
        alone = torch.cat([net.encode(obs_to_batch([o]))[0] for o in observations])
    np.testing.assert_allclose(together.numpy(), alone.numpy(), atol=1e-5)


def test_the_actors_map_prior_is_the_one_validation_applies(smoke_cfg: Config, recorded: list[StepRecord]) -> None:
    """Only the scores move, by `model.offroad_prior` nats per share of a mode off the lanes, the
    share found as `learner.offline` validation finds it."""
    import dataclasses

    from actors.predictors import ModelPredictor, tracked_rows
    from learner.drivable import lane_waypoints, offroad_share

    weight, moved = 3.0, 0
    plain = Networks(dataclasses.replace(smoke_cfg, model=dataclasses.replace(smoke_cfg.model, offroad_prior=0.0)))
    with torch.no_grad():  # modes 5 m apart sideways, so some leave the lanes and some do not
        decoder = plain.decoder
        assert isinstance(decoder, GMMDecoder)
        last = decoder.traj[-1]
        assert isinstance(last, torch.nn.Linear)
        n, m = decoder.basis.degree, smoke_cfg.model.modes
        bias = last.bias.view(m, -1)
        bias[:, : 2 * n].view(m, n, 2)[..., 1] = (torch.arange(m) - (m - 1) / 2)[:, None]
    priored = Networks(dataclasses.replace(smoke_cfg, model=dataclasses.replace(smoke_cfg.model, offroad_prior=weight)))
    priored.load_state_dict(plain.state_dict())
    with torch.inference_mode():
        for r in recorded[::4]:
            a = ModelPredictor(plain).predict(r.obs, r.info["scene"])
            b = ModelPredictor(priored).predict(r.obs, r.info["scene"])
            np.testing.assert_array_equal(a.traj, b.traj)
            batch = obs_to_batch([r.obs])
            others, _, _ = plain.predict_offline(batch)
            waypoints, valid = lane_waypoints(batch, 1, batch["agents"].shape[1] - 1)
            share = offroad_share(others.mean, waypoints, valid)[0, tracked_rows(r.obs) - 1].double().numpy()
            want = a.probs * np.exp(-weight * share)
            np.testing.assert_allclose(b.probs, want / want.sum(-1, keepdims=True), atol=1e-5)
            moved += int((share.std(-1) > 0).sum())
    assert moved > 0  # some agent had modes on and off the lanes
