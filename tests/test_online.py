"""Online learning in one process (Algorithm 2): Q targets, hindsight belief learning, beliefs, resume."""

from __future__ import annotations

import copy
import dataclasses
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import torch

from actors.expert import ExpertCache
from actors.learned_agent import BeliefTracker
from actors.online_actor import OnlineActor
from actors.scenarios import Scenario
from common.config import Config
from common.experience import EpisodeBuffer, Transitions
from common.variants import VARIANTS, get_variant
from distributed.launch import main as launch_main
from distributed.local import LocalRunner
from distributed.probe import Probe
from learner.checkpoint import Checkpoint, load_checkpoint, save_checkpoint
from learner.hindsight import consecutive_pairs
from learner.models.gmm import GMMOutput
from learner.models.networks import Networks
from learner.online import Learner, clipped_double_q_target, epsilon_at
from learner.replay import EPISODE_FIELDS_ADDED, ReplayBuffer, episode_from_state, episode_state
from tests.conftest import ROOT


def test_clipped_double_q_target_is_the_formula() -> None:
    q1_next = torch.tensor([[1.0, 3.0, 2.0], [0.0, -1.0, 5.0]])  # argmax: 1, 2
    q1_t = torch.tensor([[9.0, 4.0, 9.0], [9.0, 9.0, 7.0]])
    q2_t = torch.tensor([[0.0, 6.0, 0.0], [0.0, 0.0, 2.0]])
    reward = torch.tensor([1.0, -1.0])
    done = torch.tensor([False, True])
    y = clipped_double_q_target(q1_next, q1_t, q2_t, reward, done, gamma=0.9)
    # row 0: min(4, 6) = 4 -> 1 + 0.9 * 4; row 1 is terminal -> -1
    torch.testing.assert_close(y, torch.tensor([1.0 + 0.9 * 4.0, -1.0]))


def fixed_transitions(cfg: Config, n: int, seed: int = 0) -> Transitions:
    rng = np.random.default_rng(seed)
    d = cfg.model.hidden_dim
    return Transitions(
        rng.normal(size=(n, d)).astype(np.float32),
        rng.integers(cfg.model.num_actions, size=n),
        rng.normal(size=n).astype(np.float32),
        rng.normal(size=(n, d)).astype(np.float32),
        rng.random(n) < 0.1,
        np.zeros(n, np.int64),
    )


def test_q_learning_on_a_fixed_batch_lowers_the_td_loss_and_moves_every_q_net(smoke_cfg: Config) -> None:
    torch.manual_seed(0)
    learner = Learner(smoke_cfg, get_variant("mcts-dqn-offline"), Networks(smoke_cfg))
    q = learner.net.q
    before = {name: copy.deepcopy(m.state_dict()) for name, m in q.named_children()}
    learner.add_transitions(fixed_transitions(smoke_cfg, smoke_cfg.training.batch_size))
    batch = learner.replay.sample(smoke_cfg.training.batch_size, np.random.default_rng(1))
    losses = [learner.q_update(batch)["q_loss"] for _ in range(200)]
    assert np.mean(losses[-20:]) < 0.5 * np.mean(losses[:20])
    for name, m in q.named_children():  # q1, q2 by gradient; their targets by Polyak averaging
        moved = [not torch.equal(v, before[name][k]) for k, v in m.state_dict().items()]
        assert all(moved), f"{name} did not move"
    assert learner.counters.updates == 200


@pytest.mark.parametrize("ratio", [0.5, 1.0, 2.0])
def test_the_learner_runs_the_updates_the_update_to_data_ratio_credits(smoke_cfg: Config, ratio: float) -> None:
    cfg = dataclasses.replace(smoke_cfg, training=dataclasses.replace(smoke_cfg.training, update_to_data=ratio))
    learner = Learner(cfg, get_variant("mcts-dqn-offline"), Networks(cfg))
    b = cfg.training.batch_size
    learner.add_transitions(fixed_transitions(cfg, b - 1))
    learner.step()
    assert learner.counters.updates == 0, "no update before the replay holds a batch"
    sent = b - 1
    for k in range(5):
        learner.add_transitions(fixed_transitions(cfg, 7, seed=k + 1))
        sent += 7
        learner.step()
    # the credit accrues from the first transition on and is spent once a batch can be drawn
    assert learner.counters.updates == int(sent * ratio)


def test_replay_buffer_round_trip_and_wraparound() -> None:
    buf = ReplayBuffer(capacity=5, dim=2)
    for k in range(3):
        n = 3
        buf.add(
            Transitions(
                np.full((n, 2), k, np.float32),
                np.arange(n) + 10 * k,
                np.ones(n, np.float32),
                np.zeros((n, 2), np.float32),
                np.zeros(n, bool),
                np.full(n, k),
            )
        )
    assert len(buf) == 5 and buf.ptr == 4
    restored = ReplayBuffer(capacity=5, dim=2)
    restored.load_state_dict(buf.state_dict())
    for f in ReplayBuffer.FIELDS:
        np.testing.assert_array_equal(getattr(restored, f), getattr(buf, f))
    assert sorted(buf.action.tolist()) == [2, 10, 11, 12, 20, 21, 22][2:]  # the oldest two were overwritten
    with pytest.raises(ValueError, match="capacity"):
        ReplayBuffer(capacity=6, dim=2).load_state_dict(buf.state_dict())


def test_a_vanished_agent_keeps_its_belief(smoke_cfg: Config) -> None:
    tracker = BeliefTracker()
    d = smoke_cfg.model.hidden_dim
    z0 = torch.randn(2, d)
    net_no_ego = Networks(smoke_cfg)
    first, _ = tracker.update(net_no_ego, np.array([3, 5]), z0, None, np.zeros(2))
    torch.testing.assert_close(first, z0)  # b_0 = z_0
    for _ in range(3):  # agent 5 is unseen for three steps
        tracker.update(net_no_ego, np.array([3]), torch.randn(1, d), None, np.zeros(1))
    held = tracker.belief(5)
    assert held is not None and torch.equal(held, first[1])
    z_back = torch.randn(1, d)
    back, _ = tracker.update(net_no_ego, np.array([5]), z_back, None, np.zeros(1))
    torch.testing.assert_close(back[0], net_no_ego.belief(z_back, first[1:2], None)[0])


@pytest.fixture(scope="module")
def episode(smoke_cfg: Config) -> EpisodeBuffer:
    torch.manual_seed(0)  # the same recorded episode whichever test builds it first
    actor = OnlineActor(smoke_cfg, get_variant("mcts-dqn-online-ego"), Networks(smoke_cfg), seed=0, suite="test")
    seen: list[Transitions] = []
    stats, buf = actor.run_episode(Scenario("intersection", 900000), 0.3, seen.append)
    assert len(seen) == stats.steps == len(buf) and stats.steps > 5
    assert all(t.version[0] == 0 for t in seen)
    assert (buf.ids >= 0).any() and buf.future_valid.any()
    return buf


@pytest.mark.parametrize("finetune", [False, True])
def test_hindsight_belief_learning_lowers_the_loss(smoke_cfg: Config, episode: EpisodeBuffer, finetune: bool) -> None:
    torch.manual_seed(0)
    t = dataclasses.replace(smoke_cfg.training, lr=1e-3, finetune_decoder=finetune)
    learner = Learner(
        dataclasses.replace(smoke_cfg, training=t), get_variant("mcts-dqn-online-ego"), Networks(smoke_cfg)
    )
    before = float(learner.belief_loss([episode])[0].detach())
    for _ in range(20):
        learner.add_episode(episode)
    after = float(learner.belief_loss([episode])[0].detach())
    # f_rho alone, on an untrained decoder, gets less far in 20 updates than f_rho with f_phi
    # (at the default consistency weight 0.3: 0.965 of the loss, against 0.95 or less at weight 1)
    assert after < (0.7 if finetune else 0.98) * before
    assert learner.counters.belief_updates == 20
    # f_theta stays frozen
    assert not any(p.requires_grad for p in learner.net.encoder.parameters())


def test_the_consistency_weight_makes_the_beliefs_predictions_steadier(
    smoke_cfg: Config, episode: EpisodeBuffer
) -> None:
    assert len(consecutive_pairs([episode])) > 10
    after = {}
    for weight in (0.0, 10.0):
        torch.manual_seed(0)
        t = dataclasses.replace(
            smoke_cfg.training, belief_lr=1e-3, belief_consistency_weight=weight, finetune_decoder=True
        )
        learner = Learner(
            dataclasses.replace(smoke_cfg, training=t), get_variant("mcts-dqn-online-ego"), Networks(smoke_cfg)
        )
        for _ in range(10):
            stats = learner.add_episode(episode)
        assert stats["belief_loss"] == pytest.approx(stats["gmm_loss"] + weight * stats["consistency_loss"], rel=1e-5)
        after[weight] = learner.belief_loss([episode])[1]["consistency_loss"]
    assert after[10.0] < 0.5 * after[0.0]


@pytest.mark.parametrize("field", ["pose", "anchor", "lanes"])
def test_a_replayed_episode_of_an_older_release_is_a_clear_error(episode: EpisodeBuffer, field: str) -> None:
    state = episode_state(episode)
    np.testing.assert_array_equal(getattr(episode_from_state(state), field), getattr(episode, field))
    del state[field]  # what a run saved before buffers carried the field holds
    if field == "lanes":
        del state["lanes_valid"], state["lane_index"]
    with pytest.raises(ValueError, match="older release.*start a new run") as err:
        episode_from_state(state)
    assert field in str(err.value) and EPISODE_FIELDS_ADDED[field] in str(err.value)


@pytest.mark.parametrize("slots", [None, 0])
def test_a_replayed_episode_with_one_lane_table_per_step_is_read_as_the_same_lanes(
    episode: EpisodeBuffer, slots: int | None
) -> None:
    lanes, valid = (a[:, :slots] for a in episode.step_lanes())
    # what a release that saved one table per step holds: values wherever a waypoint does not
    # exist too, and a validity array of whatever integer type
    old = np.where(valid[..., None], lanes, np.float32(7.5))
    state = episode_state(episode)
    del state["lane_index"]
    state["lanes"], state["lanes_valid"] = torch.from_numpy(old), torch.from_numpy(valid.astype(np.int8))
    back = episode_from_state(state)
    assert back.lane_index.shape == valid.shape[:2] and back.lanes.dtype == np.float32
    assert len(back.lanes) <= len(np.unique(episode.lane_index[episode.lane_index >= 0]))
    again, again_valid = back.step_lanes()
    np.testing.assert_array_equal(again_valid, valid)
    np.testing.assert_array_equal(np.where(valid[..., None], again, 0), np.where(valid[..., None], lanes, 0))


def test_a_variant_without_belief_learning_leaves_the_decoder_alone(smoke_cfg: Config, episode: EpisodeBuffer) -> None:
    learner = Learner(smoke_cfg, get_variant("mcts-dqn-offline"), Networks(smoke_cfg))
    before = copy.deepcopy(learner.net.decoder.state_dict())
    assert learner.add_episode(episode) == {}
    for k, v in learner.net.decoder.state_dict().items():
        assert torch.equal(v, before[k])


@pytest.mark.parametrize("finetune", [True, False])
def test_finetune_decoder_decides_whether_f_phi_moves_with_f_rho(
    smoke_cfg: Config, episode: EpisodeBuffer, finetune: bool
) -> None:
    t = dataclasses.replace(smoke_cfg.training, finetune_decoder=finetune, belief_lr=1e-3)
    learner = Learner(dataclasses.replace(smoke_cfg, training=t), get_variant("mcts-online"), Networks(smoke_cfg))
    decoder, belief = (copy.deepcopy(m.state_dict()) for m in (learner.net.decoder, learner.net.belief))
    for _ in range(2):  # the first step moves only f_rho's zero-initialised candidate and keep gate
        assert "gmm_loss" in learner.add_episode(episode)
    assert any(not torch.equal(v, decoder[k]) for k, v in learner.net.decoder.state_dict().items()) == finetune
    assert any(not torch.equal(v, belief[k]) for k, v in learner.net.belief.state_dict().items())
    assert learner.b_opt.param_groups[0]["lr"] == 1e-3


def test_epsilon_decays_to_its_end_by_mid_training(smoke_cfg: Config) -> None:
    t = smoke_cfg.training
    assert epsilon_at(smoke_cfg, 0) == pytest.approx(t.epsilon_start)
    assert epsilon_at(smoke_cfg, int(t.online_steps * t.epsilon_decay_fraction)) == pytest.approx(t.epsilon_end)
    assert epsilon_at(smoke_cfg, t.online_steps) == pytest.approx(t.epsilon_end)


@pytest.mark.parametrize("variant", list(VARIANTS))
def test_every_variant_runs_in_local_mode(smoke_cfg: Config, tmp_path: Path, variant: str) -> None:
    runner = LocalRunner(smoke_cfg, get_variant(variant), tmp_path, progress=False)
    path = runner.run(max_episodes=1)
    assert path.is_file() and runner.progress.episodes == 1 and runner.env_steps > 0
    v = get_variant(variant)
    assert (runner.learner.counters.updates > 0) == (
        v.train_q and len(runner.learner.replay) >= smoke_cfg.training.batch_size
    )
    assert runner.learner.counters.belief_updates == int(v.train_belief)
    # the learner publishes after every committed episode (distributed.publish_every_episodes = 1)
    assert runner.actor.version == 2


def test_a_probe_reports_what_the_q_prior_knows_without_search(smoke_cfg: Config) -> None:
    cfg = dataclasses.replace(smoke_cfg, training=dataclasses.replace(smoke_cfg.training, probe_episodes=2))
    torch.manual_seed(0)
    net = Networks(cfg)
    cache = ExpertCache(cfg.scenario)
    full = Probe(cfg, get_variant("mcts-dqn-online-ego"), net, cache).run()
    greedy = Probe(cfg, get_variant("dqn"), net, cache).run()
    # the same networks and scenarios under the DQN agent's policy
    assert (full["q_success"], full["q_reward"]) == (greedy["success"], greedy["reward"])
    belief = Probe(cfg, get_variant("mcts-online"), net, cache, offline=Networks(cfg)).run()
    assert "q_success" not in belief
    # a belief variant is compared with its offline model on the same steps
    assert {"offline_minADE", "offline_consistency", "offline_score_accuracy"} <= set(belief)
    assert belief["offline_minADE"] != belief["minADE"]


def _runner(cfg: Config, out: Path) -> LocalRunner:
    return LocalRunner(cfg, get_variant("mcts-dqn-online-ego"), out, progress=False)


def test_resume_continues_exactly(smoke_cfg: Config, tmp_path: Path) -> None:
    cfg = dataclasses.replace(smoke_cfg, training=dataclasses.replace(smoke_cfg.training, online_steps=10_000))
    straight = _runner(cfg, tmp_path / "a")
    straight.run(max_episodes=3)
    first = _runner(cfg, tmp_path / "b")
    path = first.run(max_episodes=2)
    resumed = _runner(cfg, tmp_path / "b")
    resumed.restore(path)
    resumed.run(max_episodes=1)
    a, b = straight.learner, resumed.learner
    assert len(a.replay) == len(b.replay) and a.counters == b.counters
    for f in ReplayBuffer.FIELDS:
        np.testing.assert_array_equal(getattr(a.replay, f), getattr(b.replay, f))
    for (k, v), w in zip(a.net.state_dict().items(), b.net.state_dict().values(), strict=True):
        torch.testing.assert_close(v, w, msg=k)


def test_launch_cli_local_and_resume(
    smoke_args: list[str], smoke_cfg: Config, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out, start = tmp_path / "run", tmp_path / "start.pt"
    save_checkpoint(start, Checkpoint(smoke_cfg, Networks(smoke_cfg).state_dict()))
    base = smoke_args
    first = ["--local", "--init", str(start), "--out", str(out), "--episodes", "1", "--no-progress"]
    assert launch_main([*base, *first]) == 0
    assert load_checkpoint(out / "checkpoints" / "last.pt").config.training.init == str(start.resolve())
    assert launch_main(["--local", "--resume", str(out), "--init", str(start), "--no-progress"]) == 2
    assert "a resumed run keeps its own" in capsys.readouterr().err
    assert launch_main(["--local", "--resume", str(out), "--set", "training.init=null", "--no-progress"]) == 2
    assert "keeps the start it was trained from" in capsys.readouterr().err
    start.unlink()  # a run resumes without its start model; only its probes needed it
    assert launch_main(["--local", "--resume", str(out), "--episodes", "1", "--no-progress"]) == 0
    captured = capsys.readouterr()
    assert '"episodes": 2' in captured.out and "the probes compare with no offline model" in captured.err
    assert launch_main([*base, "--local", "--out", str(out), "--no-progress"]) == 2
    assert "already holds a run" in capsys.readouterr().err
    assert launch_main(["--local", "--resume", str(tmp_path), "--no-progress"]) == 2
    assert "is not a run directory" in capsys.readouterr().err
    assert launch_main([*base, "--local", "--variant", "magic", "--out", str(tmp_path / "x")]) == 2
    assert "unknown variant 'magic'" in capsys.readouterr().err


def test_local_mode_never_imports_ray(smoke_args: list[str], tmp_path: Path) -> None:
    import subprocess
    import sys

    args = [
        *smoke_args,
        "--local",
        "--out",
        str(tmp_path / "r"),
        "--episodes",
        "1",
        "--no-progress",
    ]
    code = f"import sys\nfrom distributed.launch import main\nassert main({args!r}) == 0\nprint('ray' in sys.modules)\n"
    out = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, check=True)
    assert out.stdout.strip().splitlines()[-1] == "False"


def test_learner_hands_out_weights_only_when_newer(smoke_cfg: Config) -> None:
    learner = Learner(smoke_cfg, get_variant("mcts-dqn-online-ego"), Networks(smoke_cfg))
    assert learner.get_weights(0) is None
    _, v1 = learner.publish()
    pulled = learner.get_weights(0)
    assert pulled is not None and pulled[1] == v1 == 1
    assert learner.get_weights(v1) is None


def test_reward_scale_scales_what_q_learns_from_not_the_episode(smoke_cfg: Config) -> None:
    rewards, totals = {}, {}
    weights = Networks(smoke_cfg).state_dict()
    for scale in (1.0, 0.25):
        cfg = dataclasses.replace(smoke_cfg, training=dataclasses.replace(smoke_cfg.training, reward_scale=scale))
        net = Networks(smoke_cfg)
        net.load_state_dict(weights)  # the same agent twice: only the scale differs
        actor = OnlineActor(cfg, get_variant("mcts-dqn-online-ego"), net, seed=0, suite="test")
        seen: list[Transitions] = []
        stats, _ = actor.run_episode(Scenario("intersection", 900000), 0.3, seen.append)
        rewards[scale], totals[scale] = np.concatenate([t.reward for t in seen]), stats.reward
    assert np.abs(rewards[1.0]).max() > 0
    np.testing.assert_allclose(rewards[0.25], 0.25 * rewards[1.0], rtol=1e-6)
    assert totals[0.25] == totals[1.0]  # the episode's own reward is reported unscaled


@pytest.mark.parametrize("epsilon", [0.0, 1.0])
def test_an_exploring_decision_skips_the_decoder_and_records_its_latents(
    smoke_cfg: Config, epsilon: float, monkeypatch: pytest.MonkeyPatch
) -> None:
    actor = OnlineActor(smoke_cfg, get_variant("mcts-dqn-online-ego"), Networks(smoke_cfg), seed=0, suite="test")
    decoded: list[int] = []
    decode = actor.agent.net.decode  # f_phi, whichever runtime runs it

    def counted(*args: Any) -> GMMOutput:
        out = decode(*args)
        decoded.append(out.mean.shape[1])
        return out

    monkeypatch.setattr(actor.agent.net, "decode", counted)
    seen: list[Transitions] = []
    stats, buf = actor.run_episode(Scenario("intersection", 900000), epsilon, seen.append)
    # one prediction per decision plus the final observation's (its latent is the last next state)
    assert len(decoded) == (stats.steps + 1 if epsilon == 0.0 else 0)
    assert len(seen) == stats.steps == len(buf) and (buf.ids >= 0).any()
    assert np.abs(buf.z[buf.ids >= 0]).sum(-1).min() > 0  # every tracked agent's latent recorded
    if epsilon == 1.0:
        assert actor.agent.planner.prior_entropy is None  # no decision searched
