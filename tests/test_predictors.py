"""MTR-style and GameFormer-style predictors: shapes, probabilities, their own losses overfit a tiny
batch, parameter counts near our model's, intention points, offline training, and the harness."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np
import pytest
import torch

from common.config import Config, PredictorName
from common.loading import load_config
from learner.models.context import SceneContext
from learner.models.mtr import MTRDecoder, kmeans, last_valid
from learner.models.networks import Networks, current_speed, other_tokens
from learner.offline import offline_losses
from tests.conftest import ROOT
from tests.test_models import make_batch

torch.set_num_threads(1)
ATTENTION: list[PredictorName] = ["mtr", "gameformer"]


def with_predictor(cfg: Config, name: PredictorName) -> Config:
    return dataclasses.replace(cfg, model=dataclasses.replace(cfg.model, predictor=name))


@pytest.fixture(scope="module")
def cfg() -> Config:
    return load_config(ROOT / "configs" / "smoke.yaml")


def targets(cfg: Config, b: int) -> dict[str, torch.Tensor]:
    o = cfg.observation
    g = torch.Generator().manual_seed(1)
    fut = torch.cumsum(torch.rand(b, o.num_agents, o.future_steps, 2, generator=g), dim=2)
    return {"futures": fut, "futures_valid": torch.ones(b, o.num_agents, o.future_steps, dtype=torch.bool)}


@pytest.mark.parametrize("name", ATTENTION)
def test_output_shapes_and_probabilities(cfg: Config, name: PredictorName) -> None:
    net = Networks(with_predictor(cfg, name))
    others, ego, _ = net.predict_offline(make_batch(cfg))
    o, m = cfg.observation, cfg.model
    assert others.mean.shape == others.sigma.shape == (2, o.num_agents - 1, m.modes, o.future_steps, 2)
    assert (others.sigma > 0).all() and torch.isfinite(others.mean).all()
    torch.testing.assert_close(others.probs.sum(-1), torch.ones(2, o.num_agents - 1))


@pytest.mark.parametrize("name", ["gmm", *ATTENTION])
def test_a_scene_with_no_tracked_agent_decodes_to_nothing(cfg: Config, name: PredictorName) -> None:
    # what an actor sees on a step where no other vehicle is in range (a crash mid-training before)
    net = Networks(with_predictor(cfg, name)).eval()
    batch = make_batch(cfg, b=1)
    ctx = net.context(batch)
    d = cfg.model.hidden_dim
    out = net.decoder(
        torch.zeros(1, 0, d), torch.zeros(1, 0, 1, len(net.anchor_times), 2), ctx, torch.zeros(1, 0, dtype=torch.long)
    )
    assert out.mean.shape == (1, 0, cfg.model.modes, cfg.observation.future_steps, 2)


@pytest.mark.parametrize("name", ATTENTION)
def test_they_need_the_scene(cfg: Config, name: PredictorName) -> None:
    net = Networks(with_predictor(cfg, name))
    with pytest.raises(ValueError, match="attends to the scene"):
        net.decoder(torch.zeros(1, 2, cfg.model.hidden_dim), torch.zeros(1, 2, 1, len(net.anchor_times), 2))


@pytest.mark.parametrize("name", ATTENTION)
def test_a_padded_agent_changes_no_other_prediction(cfg: Config, name: PredictorName) -> None:
    net = Networks(with_predictor(cfg, name)).eval()
    batch = make_batch(cfg, b=1)
    batch["agents_mask"][0, 3] = False  # agent token 3 is padding
    base, _, _ = net.predict_offline(batch)
    batch["agents"][0, 3] = 99.0  # whatever the padding holds
    batch["rel_pose"][0, 3, :] = 7.0
    batch["rel_pose"][0, :, 3] = 7.0
    changed, _, _ = net.predict_offline(batch)
    keep = [i for i in range(cfg.observation.num_agents - 1) if i != 2]  # row i is token i + 1
    torch.testing.assert_close(changed.mean[0, keep], base.mean[0, keep], atol=1e-4, rtol=0)


@pytest.mark.parametrize("name", ["gmm", *ATTENTION])
def test_their_own_loss_overfits_a_tiny_batch(cfg: Config, name: PredictorName) -> None:
    torch.manual_seed(0)
    net = Networks(with_predictor(cfg, name))
    batch = {**make_batch(cfg, b=4), **targets(cfg, 4)}
    if isinstance(net.decoder, MTRDecoder):
        end, _ = last_valid(batch["futures"][:, 1:], batch["futures_valid"][:, 1:])
        net.decoder.set_intentions(kmeans(end.reshape(-1, 2).numpy().astype(float), cfg.model.modes))
    opt = torch.optim.AdamW([*net.encoder.parameters(), *net.decoder.parameters()], lr=3e-3)
    losses = []
    for _ in range(60):
        loss = offline_losses(net, batch)[0]["agent_gmm"]
        opt.zero_grad()
        loss.backward()
        opt.step()
        losses.append(loss.item())
    assert losses[-1] < 0.5 * losses[0]


@pytest.mark.parametrize("name", ATTENTION)
def test_parameter_counts_are_within_1_5x_of_our_model(name: PredictorName) -> None:
    cfg = load_config(ROOT / "configs" / "experiments" / "results.yaml")
    ours = sum(p.numel() for p in Networks(cfg).parameters())
    theirs = sum(p.numel() for p in Networks(with_predictor(cfg, name)).parameters())
    assert 1 / 1.5 <= theirs / ours <= 1.5


def test_kmeans_finds_separated_clusters() -> None:
    rng = np.random.default_rng(0)
    centres = np.array([[0.0, 0.0], [50.0, 0.0], [0.0, 40.0]])
    pts = np.concatenate([c + rng.normal(0, 1, (100, 2)) for c in centres])
    found = kmeans(pts, 3)
    assert np.abs(np.sort(found, axis=0) - np.sort(centres, axis=0)).max() < 1.0
    with pytest.raises(ValueError, match="at least 3 points"):
        kmeans(pts[:2], 3)


def test_last_valid_takes_each_agents_last_valid_step() -> None:
    target = torch.arange(12.0).view(1, 2, 3, 2)
    valid = torch.tensor([[[True, True, False], [False, False, False]]])
    end, has = last_valid(target, valid)
    assert end[0, 0].tolist() == [2.0, 3.0] and has.tolist() == [[True, False]]


def test_the_context_gives_each_agent_the_scene_in_its_own_frame(cfg: Config) -> None:
    net = Networks(with_predictor(cfg, "mtr"))
    batch = make_batch(cfg, b=1)
    z, mask = net.encode(batch)
    ctx = SceneContext(z, mask, batch["rel_pose"])
    tokens = other_tokens(z, cfg.observation.num_agents)

    class FirstFeature(torch.nn.Module):
        def forward(self, f: torch.Tensor) -> torch.Tensor:
            return f[..., :1].expand(*f.shape[:-1], z.shape[-1]) * 0 + f[..., :1]

    kv, key_mask = ctx.keys_for(tokens, FirstFeature())
    # with PE = the scaled dx of token j in agent a's frame, kv - z_j is that dx for every j
    expected = batch["rel_pose"][0, 1 : cfg.observation.num_agents, :, 0] / 20.0
    torch.testing.assert_close((kv - z[:, None])[0, ..., 0], expected)
    assert key_mask.shape == (1, cfg.observation.num_agents - 1, z.shape[1])
    assert current_speed(batch["agents"]).shape == (1, cfg.observation.num_agents)


@pytest.mark.parametrize("name", ATTENTION)
def test_offline_training_and_evaluation_in_mcts_dqn(
    name: PredictorName, smoke_cfg: Config, smoke_args: list[str], tmp_path: Path
) -> None:
    from distributed.evaluate import main as evaluate
    from distributed.launch import main as launch
    from distributed.offline import main as offline_main
    from learner.checkpoint import load_checkpoint

    args = [*smoke_args, "--set", f"model.predictor={name}"]
    assert offline_main([*args, "--out", str(tmp_path), "--no-progress"]) == 0
    ckpt = load_checkpoint(tmp_path / "checkpoints" / "last.pt")
    assert ckpt.config.model.predictor == name
    if name == "mtr":
        assert ckpt.model["decoder.intentions"].abs().sum() > 0  # the k-means points travel with the weights
    # Table I's row: Q-learning (MCTS + DQN) on top of the fixed offline predictor, then its evaluation
    learned = tmp_path / "q"
    train = ["--variant", "mcts-dqn-offline", "--init", str(tmp_path / "checkpoints" / "last.pt")]
    assert launch([*args, *train, "--local", "--out", str(learned), "--episodes", "1", "--no-progress"]) == 0
    q = load_checkpoint(learned / "checkpoints" / "last.pt")
    assert q.config.model.predictor == name
    for k in (k for k in ckpt.model if k.startswith("decoder.")):  # the predictor stays as trained offline
        torch.testing.assert_close(q.model[k], ckpt.model[k])
    out = tmp_path / "eval"
    ckpt_q = str(learned / "checkpoints" / "last.pt")
    run = ["--policy", "mcts-dqn-offline", "--predictor", name, "--checkpoint", ckpt_q]
    assert evaluate([*smoke_args, *run, "--episodes", "1", "--no-progress", "--out", str(out)]) == 0
    report = json.loads((out / "report.json").read_text())
    assert report["minADE"] > 0 and report["policy"] == "mcts-dqn-offline"


def test_online_belief_learning_is_refused_for_attention_decoders(cfg: Config) -> None:
    from common.variants import get_variant
    from learner.online import Learner

    mtr = with_predictor(cfg, "mtr")
    with pytest.raises(ValueError, match="GMM decoder only"):
        Learner(mtr, get_variant("mcts-dqn-online"), Networks(mtr))
    Learner(mtr, get_variant("mcts-dqn-offline"), Networks(mtr))  # Q learning with a fixed MTR predictor
