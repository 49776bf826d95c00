"""The online learner of Algorithm 2: replay + clipped double Q-learning, and hindsight belief learning.

f_theta stays frozen (transitions carry its ego token). The Q update is CleanRL-style: twin q1/q2,
target y = r + gamma (1 - done) min(q1_target, q2_target)(z', a*), a* = argmax_a q1(z', a), both
heads regressed on y, targets Polyak-averaged. The belief update re-runs f_rho over each received
episode with the current weights and applies the GMM loss at every step whose future is known, plus
`training.belief_consistency_weight` times the paper's consistency between consecutive steps.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import Tensor
from torch.nn import functional as F

from common.config import Config
from common.experience import EpisodeBuffer, Transitions
from common.variants import Variant
from learner.checkpoint import Checkpoint, load_checkpoint, save_checkpoint
from learner.hindsight import hindsight_belief_loss
from learner.models.networks import Networks
from learner.replay import EpisodeReplay, ReplayBuffer


def clipped_double_q_target(
    q1_next: Tensor, q1_target_next: Tensor, q2_target_next: Tensor, reward: Tensor, done: Tensor, gamma: float
) -> Tensor:
    """The clipped double-Q target of the paper's Q learning (Sec. III-D, after Fujimoto et al.):
    y = r + gamma (1 - done) min(Q1', Q2')(s', argmax_a Q1(s', a))."""
    a_star = q1_next.argmax(dim=-1, keepdim=True)
    next_q = torch.min(q1_target_next.gather(-1, a_star), q2_target_next.gather(-1, a_star)).squeeze(-1)
    return reward + gamma * (1.0 - done.float()) * next_q


def epsilon_at(cfg: Config, env_steps: int) -> float:
    """lambda: linear from epsilon_start to epsilon_end over the first decay fraction of training."""
    t = cfg.training
    horizon = max(1.0, t.epsilon_decay_fraction * t.online_steps)
    frac = min(1.0, env_steps / horizon)
    return t.epsilon_start + frac * (t.epsilon_end - t.epsilon_start)


@dataclass
class LearnerCounters:
    updates: int = 0
    belief_updates: int = 0
    version: int = 0
    transitions: int = 0
    episodes: int = 0


class Learner:
    def __init__(self, cfg: Config, variant: Variant, networks: Networks, seed: int = 0) -> None:
        t = cfg.training
        if variant.train_belief and cfg.model.predictor != "gmm":
            raise ValueError(
                f"variant {variant.name} learns the belief update, which this project defines for the GMM decoder "
                f"only; model.predictor={cfg.model.predictor} runs with the offline variants (e.g. mcts-dqn-offline)"
            )
        self.cfg, self.variant, self.net = cfg, variant, networks
        self.net.encoder.requires_grad_(False)  # f_theta is frozen online
        if networks.refine is not None:
            networks.refine.requires_grad_(False)  # and so is the lane refinement
        self.replay = ReplayBuffer(t.replay_capacity, cfg.model.hidden_dim)
        q_params = [*networks.q.q1.parameters(), *networks.q.q2.parameters()]
        self.q_opt = torch.optim.Adam(q_params, lr=t.lr, fused=True)  # one kernel, not a loop over tensors
        self.q_sched = torch.optim.lr_scheduler.StepLR(self.q_opt, t.lr_decay_steps, gamma=t.lr_decay)
        self.b_params = [*networks.belief.parameters()]
        if t.finetune_decoder:
            self.b_params += [*networks.decoder.parameters()]
        else:
            networks.decoder.requires_grad_(False)
        self.b_opt = torch.optim.Adam(self.b_params, lr=t.lr if t.belief_lr is None else t.belief_lr)
        # the belief learns once per episode, so its schedule counts belief updates, not env steps
        self.b_sched = torch.optim.lr_scheduler.StepLR(self.b_opt, t.belief_lr_decay_steps, gamma=t.lr_decay)
        self.episodes = EpisodeReplay(t.belief_replay_episodes)
        self.rng = np.random.default_rng(seed)
        self.counters = LearnerCounters()
        self._pending = 0.0  # update-to-data credit
        self._published: dict[str, Tensor] | None = None

    # ---- ingest ------------------------------------------------------------------------------
    def add_transitions(self, t: Transitions) -> None:
        self.replay.add(t)
        self.counters.transitions += len(t)
        self._pending += len(t) * self.cfg.training.update_to_data

    # ---- learning ----------------------------------------------------------------------------
    def step(self) -> dict[str, float]:
        """Run the Q updates the update-to-data ratio allows; returns the last update's metrics."""
        out: dict[str, float] = {}
        if not self.variant.train_q:
            self._pending = 0.0
            return out
        while self._pending >= 1.0 and len(self.replay) >= self.cfg.training.batch_size:
            self._pending -= 1.0
            out = self.q_update(self.replay.sample(self.cfg.training.batch_size, self.rng))
        return out

    def q_update(self, batch: dict[str, Tensor]) -> dict[str, float]:
        q = self.net.q
        with torch.no_grad():
            y = clipped_double_q_target(
                q.q1(batch["z_next"]),
                q.q1_target(batch["z_next"]),
                q.q2_target(batch["z_next"]),
                batch["reward"],
                batch["done"],
                self.cfg.training.gamma,
            )
        a = batch["action"][:, None]
        q1 = q.q1(batch["z"]).gather(-1, a).squeeze(-1)
        q2 = q.q2(batch["z"]).gather(-1, a).squeeze(-1)
        loss = F.mse_loss(q1, y) + F.mse_loss(q2, y)
        self.q_opt.zero_grad()
        loss.backward()
        self.q_opt.step()
        self.q_sched.step()
        q.soft_update(self.cfg.training.target_tau)
        self.counters.updates += 1
        return {"q_loss": float(loss.detach()), "q_mean": float(q1.detach().mean())}

    def belief_loss(self, episodes: list[EpisodeBuffer]) -> tuple[Tensor, dict[str, float]]:
        use_ego, t = self.variant.belief == "online_ego", self.cfg.training
        return hindsight_belief_loss(self.net, episodes, use_ego, t.belief_bptt_steps, t.belief_consistency_weight)

    def add_episode(self, ep: EpisodeBuffer) -> dict[str, float]:
        """Learn f_rho (and f_phi) from a finished episode, with a few recent ones replayed beside
        it so one episode's scenes do not drag the decoder away from the others."""
        self.counters.episodes += 1
        if not self.variant.train_belief:
            return {}
        t = self.cfg.training
        batch = [ep, *self.episodes.sample(t.belief_batch_episodes - 1, self.rng)]
        self.episodes.add(ep)
        return self.belief_update(batch)

    def belief_update(self, episodes: list[EpisodeBuffer]) -> dict[str, float]:
        loss, parts = self.belief_loss(episodes)
        if not loss.requires_grad:
            return {}
        self.b_opt.zero_grad()
        loss.backward()
        torch.nn.utils.clip_grad_norm_(self.b_params, 5.0)
        self.b_opt.step()
        lr = self.b_opt.param_groups[0]["lr"]
        self.b_sched.step()
        self.counters.belief_updates += 1
        return {**parts, "belief_loss": float(loss.detach()), "belief_lr": lr, "belief_episodes": len(episodes)}

    # ---- weights and state -------------------------------------------------------------------
    def publish(self) -> tuple[dict[str, Tensor], int]:
        """Snapshot the current weights as a new version: (a copy of the state_dict, its sequence number)."""
        self.counters.version += 1
        self._published = {k: v.detach().clone() for k, v in self.net.state_dict().items()}
        return self._published, self.counters.version

    def get_weights(self, have_version: int) -> tuple[dict[str, Tensor], int] | None:
        """The latest published weights if newer than `have_version` (actors pull only when newer)."""
        if self.counters.version <= have_version or self._published is None:
            return None
        return self._published, self.counters.version

    def save(self, path: Path, extra: dict[str, Any] | None = None) -> Path:
        """Weights, optimizers, schedulers, replay, counters and RNG state (plus a caller's extra state)."""
        state = {"learner": self.state_dict(), "variant": self.variant.name, **(extra or {})}
        save_checkpoint(
            path,
            Checkpoint(self.cfg, self.net.state_dict(), None, state, {"stage": "online"}),
            self.counters.transitions,
        )
        return path

    def save_weights(self, path: Path, env_steps: int) -> Path:
        """Config and weights only (what evaluation reads, as `learner.export` writes it), at the
        run's clock `env_steps`."""
        meta = {"stage": "online", "env_steps": env_steps}
        save_checkpoint(path, Checkpoint(self.cfg, self.net.state_dict(), None, {"variant": self.variant.name}, meta))
        return path

    def restore(self, path: Path) -> dict[str, Any]:
        """Load what `save` wrote; returns the caller's extra state."""
        ck = load_checkpoint(path, expect=self.cfg)
        if ck.state.get("variant") != self.variant.name:
            raise ValueError(f"{path} was written by variant '{ck.state.get('variant')}', not '{self.variant.name}'")
        self.net.load_state_dict(ck.model)
        self.load_state_dict(ck.state["learner"])
        self._published = {k: v.clone() for k, v in ck.model.items()}
        return ck.state

    def state_dict(self) -> dict[str, Any]:
        return {
            "q_opt": self.q_opt.state_dict(),
            "q_sched": self.q_sched.state_dict(),
            "b_opt": self.b_opt.state_dict(),
            "b_sched": self.b_sched.state_dict(),
            "replay": self.replay.state_dict(),
            "episodes": self.episodes.state_dict(),
            "rng": self.rng.bit_generator.state,
            "counters": vars(self.counters).copy(),
            "pending": self._pending,
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.q_opt.load_state_dict(state["q_opt"])
        self.q_sched.load_state_dict(state["q_sched"])
        self.b_opt.load_state_dict(state["b_opt"])
        self.b_sched.load_state_dict(state["b_sched"])
        self.replay.load_state_dict(state["replay"])
        self.episodes.load_state_dict(state["episodes"])
        self.rng.bit_generator.state = state["rng"]
        self.counters = LearnerCounters(**state["counters"])
        self._pending = float(state["pending"])
