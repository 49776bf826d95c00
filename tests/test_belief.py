"""f_rho as a gated recurrent state, and the one recurrence that the actor and the learner share."""

from __future__ import annotations

import dataclasses
from typing import Any, Literal

import numpy as np
import pytest
import torch

from actors.geometry import to_global
from actors.learned_agent import BeliefTracker
from actors.online_actor import OnlineActor
from actors.scenarios import Scenario
from common.config import Config
from common.experience import EpisodeBuffer, Transitions
from common.variants import get_variant
from learner.hindsight import episode_beliefs, episodes_beliefs
from learner.models.belief import KEEP_BIAS_INIT, BeliefUpdate, held_prediction
from learner.models.gmm import GMMOutput
from learner.models.networks import Networks
from learner.online import Learner


def scrambled(net: Networks, seed: int = 0, scale: float = 0.3) -> Networks:
    """f_rho with every weight random (its initialisation keeps the gate shut and the candidate
    at z), so the recurrence does something worth checking."""
    gen = torch.Generator().manual_seed(seed)
    with torch.no_grad():
        for p in net.belief.parameters():
            p.copy_(scale * torch.randn(p.shape, generator=gen))
    return net


@pytest.mark.parametrize("with_plan", [False, True])
def test_a_keep_gate_near_one_returns_the_previous_belief(smoke_cfg: Config, with_plan: bool) -> None:
    d, t_o = smoke_cfg.model.hidden_dim, smoke_cfg.model.ego_plan_steps
    f_rho = scrambled(Networks(smoke_cfg)).belief
    z, prev = torch.randn(5, d), torch.randn(5, d)
    plan = torch.randn(5, t_o, 3) if with_plan else None
    assert not torch.allclose(f_rho(z, prev, plan), prev, atol=1e-2), "a random f_rho moves the belief"
    with torch.no_grad():
        f_rho.keep.bias.fill_(30.0)  # hand-set: sigmoid(30) = 1 - 1e-13
    torch.testing.assert_close(f_rho(z, prev, plan), prev)


@pytest.mark.parametrize("with_plan", [False, True])
def test_an_untrained_f_rho_follows_the_current_encoding(smoke_cfg: Config, with_plan: bool) -> None:
    """Online learning without pre-training starts from (nearly) the offline model's predictions."""
    d, t_o = smoke_cfg.model.hidden_dim, smoke_cfg.model.ego_plan_steps
    f_rho = BeliefUpdate(d, t_o)
    z, prev = torch.randn(4, d), torch.randn(4, d)
    plan = torch.randn(4, t_o, 3) if with_plan else None
    keep = torch.sigmoid(torch.tensor(KEEP_BIAS_INIT))
    torch.testing.assert_close(f_rho(z, prev, plan), keep * prev + (1 - keep) * z)


def test_the_ego_plan_is_an_input_of_a_trained_f_rho(smoke_cfg: Config) -> None:
    d, t_o = smoke_cfg.model.hidden_dim, smoke_cfg.model.ego_plan_steps
    f_rho = scrambled(Networks(smoke_cfg)).belief
    z, prev, plan = torch.randn(2, 3, d), torch.randn(2, 3, d), torch.randn(2, 3, t_o, 3)
    with_ego = f_rho(z, prev, plan)
    assert with_ego.shape == (2, 3, d)
    assert not torch.allclose(with_ego, f_rho(z, prev, None))


@pytest.mark.parametrize(("bias", "held"), [(30.0, True), (-30.0, False)])
def test_a_frame_gate_near_one_holds_the_predictions_heading_in_the_world(
    smoke_cfg: Config, bias: float, held: bool
) -> None:
    net = Networks(dataclasses.replace(smoke_cfg, model=dataclasses.replace(smoke_cfg.model, frame_gate=True)))
    assert net.belief.frame is not None
    with torch.no_grad():
        net.belief.frame.bias.fill_(bias)  # hand-set: sigmoid(+-30) = 1 or 0 within 1e-13
    tracker, d = BeliefTracker(), smoke_cfg.model.hidden_dim
    # agent 7 turns left, is out of view for a step, then turns right; agent 9 appears later
    steps = [([7], [0.3]), ([7], [0.5]), ([9], [1.0]), ([7, 9], [0.2, 1.4])]
    with torch.no_grad():
        frames = [tracker.update(net, np.array(i), torch.randn(len(i), d), None, np.array(h))[1] for i, h in steps]
    phi_7 = [frames[0][0], frames[1][0], frames[3][0]]
    if held:  # the predictions keep the heading agent 7 was first seen with, through its absence
        torch.testing.assert_close(torch.stack(phi_7), torch.tensor([0.0, -0.2, 0.1]))
        torch.testing.assert_close(frames[3][1], torch.tensor(-0.4))
    else:  # shut: every prediction in the agent's current frame
        assert all(float(f.abs().max()) < 1e-12 for f in frames)


def test_without_a_frame_gate_predictions_are_in_the_current_frame(smoke_cfg: Config) -> None:
    cfg = dataclasses.replace(smoke_cfg, model=dataclasses.replace(smoke_cfg.model, frame_gate=False))
    net = Networks(cfg)
    assert net.belief.frame is None and not any(k.startswith("belief.frame") for k in net.state_dict())
    _, phi = BeliefTracker().update(net, np.array([1, 2]), torch.randn(2, cfg.model.hidden_dim), None, np.ones(2))
    assert torch.equal(phi, torch.zeros(2))


def test_modes_in_a_held_frame_are_the_modes_decoded_at_the_held_heading() -> None:
    gen = torch.Generator().manual_seed(0)
    out = GMMOutput(torch.randn(3, 2, 5, 2, generator=gen), torch.rand(3, 2, 5, 2), torch.randn(3, 2))
    phi = torch.tensor([0.1, -0.3, 0.0])
    pose = np.array([[1.0, 2.0, 0.5], [-4.0, 0.0, 3.0], [0.0, 0.0, -1.0]])
    world = to_global(held_prediction(out, phi).mean.double().numpy(), pose[:, None, None, :])
    at_held = pose + np.stack([np.zeros(3), np.zeros(3), phi.double().numpy()], -1)
    np.testing.assert_allclose(world, to_global(out.mean.double().numpy(), at_held[:, None, None, :]), atol=1e-6)


class RecordingTracker(BeliefTracker):
    """The actor's tracker, keeping every step's beliefs and frames."""

    def __init__(self) -> None:
        super().__init__()
        self.acted: list[torch.Tensor] = []
        self.frames: list[torch.Tensor] = []

    def update(self, *args: Any, **kwargs: Any) -> tuple[torch.Tensor, torch.Tensor]:
        b, phi = super().update(*args, **kwargs)
        self.acted.append(b.clone())
        self.frames.append(phi.clone())
        return b, phi


def test_the_learner_recomputes_the_beliefs_the_actor_acted_on(smoke_cfg: Config) -> None:
    variant = get_variant("mcts-dqn-online-ego")
    # with the frame gate, so the frames are recomputed too (without it they are zeros)
    cfg = dataclasses.replace(smoke_cfg, model=dataclasses.replace(smoke_cfg.model, frame_gate=True))
    # contracting random weights, as a trained f_rho's (its belief is a convex mix): with expanding
    # ones the recurrence amplifies the last-bit differences between batched and per-step products
    actor = OnlineActor(cfg, variant, scrambled(Networks(cfg), scale=0.1), seed=0, suite="test")
    tracker = RecordingTracker()
    actor.agent.tracker = tracker
    _, ep = actor.run_episode(Scenario("roundabout", 900000), 1.0, lambda t: None)
    assert len(ep) > 5 and (ep.ids[:, 0] >= 0).all()
    recomputed, frames = episode_beliefs(actor.agent.net, ep, use_ego=True)
    acted = tracker.acted
    assert len(acted) == len(ep) + 1  # the actor also encodes the final observation
    moved = turned = 0.0
    for t in range(len(ep)):
        torch.testing.assert_close(recomputed[t], acted[t], atol=1e-5, rtol=1e-5)
        torch.testing.assert_close(frames[t], tracker.frames[t], atol=1e-6, rtol=1e-5)
        moved = max(moved, float((acted[t] - torch.from_numpy(ep.z[t, : len(acted[t])])).abs().max()))
        turned = max(turned, float(tracker.frames[t].abs().max()))
    assert moved > 0.1, "beliefs differ from the encodings, so the comparison tests the recurrence"
    assert turned > 1e-3, "some agent turned under a held frame, so the frames are compared too"


@pytest.fixture(scope="module")
def recorded(smoke_cfg: Config) -> EpisodeBuffer:
    actor = OnlineActor(smoke_cfg, get_variant("mcts-online"), Networks(smoke_cfg), seed=0, suite="test")
    return actor.run_episode(Scenario("intersection", 900001), 1.0, lambda t: None)[1]


def test_the_belief_learning_rate_decays_on_its_own_step_count(smoke_cfg: Config, recorded: EpisodeBuffer) -> None:
    t = dataclasses.replace(
        smoke_cfg.training, belief_lr=1e-3, belief_lr_decay_steps=2, lr_decay=0.5, belief_batch_episodes=1
    )
    variant = get_variant("mcts-dqn-online-ego")
    learner = Learner(dataclasses.replace(smoke_cfg, training=t), variant, Networks(smoke_cfg))
    ep = recorded
    rates = [learner.add_episode(ep)["belief_lr"] for _ in range(5)]
    assert rates == pytest.approx([1e-3, 1e-3, 5e-4, 5e-4, 2.5e-4])  # the rate each update used
    # Q updates (one per env step) do not advance it
    learner.add_transitions(
        Transitions(
            np.zeros((20, smoke_cfg.model.hidden_dim), np.float32),
            np.zeros(20, np.int64),
            np.zeros(20, np.float32),
            np.zeros((20, smoke_cfg.model.hidden_dim), np.float32),
            np.zeros(20, bool),
            np.zeros(20, np.int64),
        )
    )
    learner.step()
    assert learner.counters.updates == 20 and learner.b_opt.param_groups[0]["lr"] == pytest.approx(2.5e-4)


def test_belief_updates_replay_recent_episodes(smoke_cfg: Config, recorded: EpisodeBuffer) -> None:
    t = dataclasses.replace(smoke_cfg.training, belief_replay_episodes=2, belief_batch_episodes=3)
    learner = Learner(dataclasses.replace(smoke_cfg, training=t), get_variant("mcts-online"), Networks(smoke_cfg))
    episodes = [dataclasses.replace(recorded, scenario=f"episode {k}", version=k) for k in range(3)]
    seen = [learner.add_episode(ep)["belief_episodes"] for ep in episodes]
    assert seen == [1, 2, 3]  # the new episode, and up to two replayed ones
    assert [e.scenario for e in learner.episodes.items] == [episodes[1].scenario, episodes[2].scenario]
    restored = Learner(dataclasses.replace(smoke_cfg, training=t), get_variant("mcts-online"), Networks(smoke_cfg))
    restored.load_state_dict(learner.state_dict())
    for a, b in zip(restored.episodes.items, learner.episodes.items, strict=True):
        np.testing.assert_array_equal(a.z, b.z)
        assert (a.scenario, a.version) == (b.scenario, b.version)


def test_truncated_backpropagation_changes_gradients_never_beliefs(smoke_cfg: Config, recorded: EpisodeBuffer) -> None:
    net = scrambled(Networks(smoke_cfg))
    ep = recorded

    def last_step(bptt: int) -> tuple[list[torch.Tensor], torch.Tensor]:
        net.zero_grad()
        beliefs, _ = episode_beliefs(net, ep, use_ego=False, bptt_steps=bptt)
        beliefs[-1].sum().backward()
        assert net.belief.keep.weight.grad is not None
        return [b.detach() for b in beliefs], net.belief.keep.weight.grad.clone()

    full, g_full = last_step(0)
    cut, g_cut = last_step(1)  # every step its own window: only the last f_rho call reaches the loss
    for a, b in zip(full, cut, strict=True):
        torch.testing.assert_close(a, b)
    assert not torch.allclose(g_full, g_cut)


def test_pretraining_on_one_episode_is_a_clear_error(smoke_cfg: Config, recorded: EpisodeBuffer) -> None:
    from learner.belief_pretrain import pretrain_belief

    with pytest.raises(ValueError, match="needs at least 2, got 1"):
        pretrain_belief(smoke_cfg, Networks(smoke_cfg), [recorded], progress=False)


def test_episodes_side_by_side_get_the_beliefs_each_gets_alone(smoke_cfg: Config, recorded: EpisodeBuffer) -> None:
    net = scrambled(Networks(smoke_cfg), scale=0.1)
    short = recorded.first_steps(len(recorded) // 2)
    short.ids[short.ids >= 0] += 1000  # other agents, though agents of two episodes never share rows
    together = episodes_beliefs(net, [recorded, short], use_ego=True, bptt_steps=7)
    alone = [episodes_beliefs(net, [ep], use_ego=True, bptt_steps=7) for ep in (recorded, short)]
    rows = int((recorded.ids >= 0).sum() + (short.ids >= 0).sum())
    assert len(together[0]) == len(together[1]) == rows
    for k in range(2):  # latents, then frames
        torch.testing.assert_close(together[k], torch.cat([a[k] for a in alone]), atol=1e-5, rtol=1e-5)


@pytest.mark.parametrize("driver", ["expert", "planner"])
def test_pretraining_episodes_give_the_ego_plan_input_the_online_actor_gives(
    smoke_cfg: Config, driver: Literal["expert", "planner"]
) -> None:
    """Whoever drives f_rho's pre-training episodes, the ego's plan input at step t is a plan made a
    step earlier, as online: it starts where the ego is at step t, and is zeros at step 0."""
    from actors.dataset import log_belief_episodes
    from actors.env import DrivingEnv
    from actors.episode import play
    from actors.expert import ExpertCache, admitted_scenarios
    from actors.learned_agent import LearnedAgent
    from actors.policies import ExpertPolicy
    from actors.scenarios import load_suite

    t = dataclasses.replace(smoke_cfg.training, belief_pretrain_driver=driver, belief_pretrain_episodes=1)
    cfg = dataclasses.replace(smoke_cfg, training=t)
    torch.manual_seed(0)
    net = Networks(cfg)
    (buffer,) = log_belief_episodes(cfg, net, progress=False)
    # the same drive again, for the ego's poses (both drivers are deterministic)
    (scenario,) = admitted_scenarios(load_suite("offline"), 1, ExpertCache(cfg.scenario))
    agent = LearnedAgent(cfg, get_variant("mcts-offline"), net)
    policy = ExpertPolicy() if driver == "expert" else agent
    ego = np.array([r.info["scene"].agents.pose[0] for r in play(DrivingEnv(cfg, None), policy, scenario, agent)])
    assert len(ego) == len(buffer) > 2
    seen = buffer.ids >= 0
    assert not buffer.ego_plan[0].any()
    first = to_global(buffer.ego_plan[1:, :, 0, :2].astype(np.float64), buffer.pose[1:].astype(np.float64))
    gap = np.linalg.norm(first - ego[1:, None, :2], axis=-1)[seen[1:]]
    assert gap.max() < 1e-3
    # the input moves with the ego, so a plan a step ahead (or behind) would miss by a step's travel
    assert np.linalg.norm(np.diff(ego[:, :2], axis=0), axis=-1).min() > 0.1
