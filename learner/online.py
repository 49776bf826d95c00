"""The online learner of Algorithm 2: replay + clipped double Q-learning, and hindsight belief learning.

f_theta stays frozen (transitions carry its ego token). The Q update is CleanRL-style: twin q1/q2,
target y = r + gamma (1 - done) min(q1_target, q2_target)(z', a*), a* = argmax_a q1(z', a), both
heads regressed on y, targets Polyak-averaged. The belief update re-runs f_rho over each received
episode with the current weights and applies the GMM loss at every step whose future is known, plus
`training.belief_consistency_weight` times the paper's consistency between consecutive steps.
"""

from __future__ import annotations

from dataclasses import dataclass, fields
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
from learner.losses import consistency_loss, gmm_loss
from learner.models.belief import BeliefTable, held_prediction, step_beliefs
from learner.models.decoder import GMMOutput
from learner.models.lane_refine import Lanes
from learner.models.networks import Networks


class ReplayBuffer:
    """A ring buffer of transitions (latent states), columnar; saved and restored whole."""

    FIELDS = ("z", "action", "reward", "z_next", "done", "version")

    def __init__(self, capacity: int, dim: int) -> None:
        self.capacity = capacity
        self.z = np.zeros((capacity, dim), np.float32)
        self.z_next = np.zeros((capacity, dim), np.float32)
        self.action = np.zeros(capacity, np.int64)
        self.reward = np.zeros(capacity, np.float32)
        self.done = np.zeros(capacity, np.bool_)
        self.version = np.zeros(capacity, np.int64)
        self.ptr = 0
        self.size = 0

    def __len__(self) -> int:
        return self.size

    def add(self, t: Transitions) -> None:
        n = len(t)
        if n > self.capacity:
            t = Transitions(*(getattr(t, f)[-self.capacity :] for f in self.FIELDS))
            n = self.capacity
        idx = (self.ptr + np.arange(n)) % self.capacity
        for f in self.FIELDS:
            getattr(self, f)[idx] = getattr(t, f)
        self.ptr = int((self.ptr + n) % self.capacity)
        self.size = min(self.size + n, self.capacity)

    def sample(self, batch: int, rng: np.random.Generator) -> dict[str, Tensor]:
        idx = rng.integers(self.size, size=batch)
        return {f: torch.from_numpy(getattr(self, f)[idx]) for f in self.FIELDS}

    def state_dict(self) -> dict[str, Any]:
        arrays = {f: torch.from_numpy(getattr(self, f)[: self.size].copy()) for f in self.FIELDS}
        return {"arrays": arrays, "ptr": self.ptr, "size": self.size, "capacity": self.capacity}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        if state["capacity"] != self.capacity:
            raise ValueError(f"replay capacity {state['capacity']} in the checkpoint, {self.capacity} in the config")
        for f in self.FIELDS:
            getattr(self, f)[: state["size"]] = state["arrays"][f].numpy()
        self.ptr, self.size = int(state["ptr"]), int(state["size"])


class EpisodeReplay:
    """The most recent episode prediction buffers, replayed beside each new one in the belief update."""

    def __init__(self, capacity: int) -> None:
        self.capacity = capacity
        self.items: list[EpisodeBuffer] = []

    def __len__(self) -> int:
        return len(self.items)

    def add(self, ep: EpisodeBuffer) -> None:
        if self.capacity > 0:
            self.items = [*self.items, ep][-self.capacity :]

    def sample(self, n: int, rng: np.random.Generator) -> list[EpisodeBuffer]:
        """Up to n distinct stored episodes."""
        k = min(n, len(self.items))
        return [self.items[i] for i in rng.choice(len(self.items), size=k, replace=False)] if k > 0 else []

    def state_dict(self) -> dict[str, Any]:
        return {"capacity": self.capacity, "items": [episode_state(ep) for ep in self.items]}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.items = [episode_from_state(s) for s in state["items"]][-self.capacity :] if self.capacity else []


def episode_state(ep: EpisodeBuffer) -> dict[str, Any]:
    """An episode buffer as tensors and plain values (what a weights-only checkpoint may hold)."""
    out: dict[str, Any] = {}
    for f in fields(ep):
        v = getattr(ep, f.name)
        out[f.name] = torch.from_numpy(v.copy()) if isinstance(v, np.ndarray) else v
    return out


EPISODE_FIELDS_ADDED = {
    "pose": "the agents' poses",
    "anchor": "the agents' anchor points instead of their speeds",
    "lanes": "each step's lanes, for the lane refinement",
    "lanes_valid": "each step's lanes, for the lane refinement",
}
"""Episode buffer fields older releases did not save, and what they hold, for the message that refuses them."""


def episode_from_state(state: dict[str, Any]) -> EpisodeBuffer:
    missing = {f.name for f in fields(EpisodeBuffer)} - set(state)
    if missing:
        why = "; ".join(f"{k}: {EPISODE_FIELDS_ADDED.get(k, 'a field this code needs')}" for k in sorted(missing))
        raise ValueError(
            f"a replayed episode lacks {sorted(missing)} ({why}): the run was saved by an older release; "
            "start a new run instead of resuming this one"
        )
    values: dict[str, Any] = {k: v.numpy() if isinstance(v, Tensor) else v for k, v in state.items()}
    return EpisodeBuffer(**values)


def episode_beliefs(
    net: Networks, ep: EpisodeBuffer, use_ego: bool, bptt_steps: int = 0
) -> tuple[list[Tensor], list[Tensor]]:
    """The beliefs and frames of a recorded episode under the current f_rho, per step for its
    filled slots (slots are filled from the first): `episodes_beliefs` of one episode, split by step."""
    counts = (ep.ids >= 0).sum(-1).tolist()
    beliefs, frames = episodes_beliefs(net, [ep], use_ego, bptt_steps)
    return list(torch.split(beliefs, counts)), list(torch.split(frames, counts))


def filled_rows(episodes: list[EpisodeBuffer], name: str) -> Tensor:
    """One field of the episodes at every filled (episode, step, slot), in that order: the rows
    `episodes_beliefs` and `consecutive_pairs` number."""
    return torch.cat([torch.from_numpy(getattr(ep, name))[torch.from_numpy(ep.ids >= 0)] for ep in episodes])


def filled_steps(episodes: list[EpisodeBuffer], name: str) -> Tensor:
    """A per-step field (T, ...) of the episodes at every filled (episode, step, slot): the step's
    value repeated for each of its filled slots, in `filled_rows`' order."""
    steps = [torch.from_numpy(getattr(ep, name))[torch.nonzero(torch.from_numpy(ep.ids >= 0))[:, 0]] for ep in episodes]
    return torch.cat(steps)


def episodes_beliefs(
    net: Networks, episodes: list[EpisodeBuffer], use_ego: bool, bptt_steps: int = 0
) -> tuple[Tensor, Tensor]:
    """The beliefs (latents and frames) of recorded episodes under the current f_rho, one row per
    filled (episode, step, slot) in that order: the actor's recurrence (`step_beliefs`) replayed,
    by agent id, for all episodes side by side (their step t at once). Gradients flow back at most
    `bptt_steps` steps (0: through the whole episode)."""
    filled = [torch.from_numpy(ep.ids >= 0) for ep in episodes]
    z = filled_rows(episodes, "z")
    heading = filled_rows(episodes, "pose")[:, 2]
    x = net.belief.ego_input(z, filled_rows(episodes, "ego_plan") if use_ego else None)  # all steps in one batch
    # each episode's agents get table rows of their own, by id
    rows, step_of, offset = [], [], 0
    for ep, f in zip(episodes, filled, strict=True):
        uniq, inverse = np.unique(ep.ids[f.numpy()], return_inverse=True)
        rows.append(torch.from_numpy(inverse + offset))
        step_of.append(torch.nonzero(f)[:, 0])
        offset += len(uniq)
    row, step = torch.cat(rows), torch.cat(step_of)
    # step-major order: step t of every episode is one contiguous slice
    order = torch.sort(step, stable=True).indices
    # permuted once and split into views: indexing x per step would make its backward fill a
    # zero gradient of every row once per step
    counts = torch.bincount(step).tolist()
    per_step = zip(*(torch.split(v[order], counts) for v in (row, z, x, heading)), strict=True)
    table = BeliefTable.empty(offset, z.shape[-1])
    out: list[Tensor] = []
    out_frame: list[Tensor] = []
    for t, (row_t, z_t, x_t, heading_t) in enumerate(per_step):
        if bptt_steps and t % bptt_steps == 0:
            table = table.detached()
        b, phi, table = step_beliefs(net.belief.cell, table, row_t, z_t, x_t, heading_t)
        out.append(b)
        out_frame.append(phi)
    back = torch.argsort(order)  # to (episode, step, slot) order
    if not out:
        return z[:0], z.new_zeros(0)
    return torch.cat(out)[back], torch.cat(out_frame)[back]


def consecutive_pairs(episodes: list[EpisodeBuffer]) -> Tensor:
    """(P, 2) row indices (current, previous) of one agent at consecutive steps, rows numbering the
    filled (episode, step, slot) entries of the episodes as `episodes_beliefs` returns them."""
    pairs, base = [], 0
    for ep in episodes:
        filled = ep.ids >= 0
        row = np.cumsum(filled.ravel()).reshape(filled.shape) - 1 + base
        same = (ep.ids[1:, :, None] == ep.ids[:-1, None, :]) & filled[1:, :, None]
        t, now, before = np.nonzero(same)
        pairs.append(np.stack([row[t + 1, now], row[t, before]], -1))
        base += int(filled.sum())
    return torch.from_numpy(np.concatenate(pairs)) if pairs else torch.zeros((0, 2), dtype=torch.long)


@dataclass
class Hindsight:
    """Predictions for every filled (episode, step, slot) row of some episodes, with what is known
    of them after the episode."""

    pred: GMMOutput  # (R, M, T_f, ...)
    futures: Tensor  # (R, T_f, 2) in each row's agent frame
    valid: Tensor  # (R, T_f)
    pose: Tensor  # (R, 3) each row's agent frame
    pairs: Tensor  # (P, 2) consecutive rows of one agent (`consecutive_pairs`)

    def supervised(self) -> tuple[GMMOutput, Tensor, Tensor]:
        """The rows whose future is known: (predictions, futures, validity)."""
        k = self.valid.any(-1)
        return GMMOutput(self.pred.mean[k], self.pred.sigma[k], self.pred.logits[k]), self.futures[k], self.valid[k]


def hindsight_predictions(
    net: Networks, episodes: list[EpisodeBuffer], use_ego: bool, bptt_steps: int = 0, recurrent: bool = True
) -> Hindsight:
    """f_phi's predictions from the beliefs of every (step, agent) of the episodes, re-run with the
    current f_rho (from the latents themselves without `recurrent`: the offline model). The
    recurrence is sequential in time, the decoder is not: everything is decoded in one batch."""
    anchor, z = filled_rows(episodes, "anchor"), filled_rows(episodes, "z")
    if recurrent:
        latent, frame = episodes_beliefs(net, episodes, use_ego, bptt_steps)
        pred = held_prediction(net.decoder(latent, anchor), frame)
    else:
        pred = net.decoder(z, anchor)
        latent = z
    futures, valid, pose = (filled_rows(episodes, k) for k in ("futures", "future_valid", "pose"))
    pred = refined_in_hindsight(net, pred, latent, episodes, pose)
    return Hindsight(pred, futures, valid, pose, consecutive_pairs(episodes))


REFINE_ROWS = 1024
"""Rows refined at once in hindsight: bounds the lane lookup's memory (about 0.1 GB a chunk)."""


def refined_in_hindsight(
    net: Networks, pred: GMMOutput, latent: Tensor, episodes: list[EpisodeBuffer], pose: Tensor
) -> GMMOutput:
    """`pred` (R, M, T_f, ...) of the filled rows, decoded from `latent` (R, D), refined on the
    lanes their agents were seen with, as the actor refined its modes (`Networks.with_map`; not
    its map prior, which is never trained through: `learner.drivable.map_prior`). The refinement
    is frozen online; the loss's gradient reaches the beliefs through its residual's latent input
    and through the modes it moves (the lookup at the modes' points carries none)."""
    if net.refine is None or not len(latent):
        return pred
    if any(ep.lanes.shape[1] == 0 for ep in episodes):
        raise ValueError(
            "an episode buffer carries no lanes (recorded by a model with model.lane_refinement=0), so the "
            "lane refinement cannot be re-run in hindsight: train a refined model's belief on its own episodes"
        )
    lanes, lanes_valid = filled_steps(episodes, "lanes"), filled_steps(episodes, "lanes_valid")
    means, logits = [], []
    for rows in torch.split(torch.arange(len(latent)), REFINE_ROWS):
        p = GMMOutput(pred.mean[rows, None], pred.sigma[rows, None], pred.logits[rows, None])
        out = net.refine(p, latent[rows, None], Lanes.of_world(lanes[rows], lanes_valid[rows], pose[rows]))[-1]
        means.append(out.mean[:, 0])
        logits.append(out.logits[:, 0])
    return GMMOutput(torch.cat(means), pred.sigma, torch.cat(logits))


def hindsight_belief_loss(
    net: Networks, episodes: list[EpisodeBuffer], use_ego: bool, bptt_steps: int, consistency_weight: float
) -> tuple[Tensor, dict[str, float]]:
    """Algorithm 2's hindsight loss, the GMM loss of the re-run beliefs' predictions averaged over
    every supervised (step, agent) of the episodes, plus `consistency_weight` times their
    consistency (`learner.losses.consistency_loss`); returns (loss, its parts)."""
    h = hindsight_predictions(net, episodes, use_ego, bptt_steps)
    pred, target, valid = h.supervised()
    zero = torch.zeros(())  # no gradient: nothing to learn from
    gmm = gmm_loss(pred, target, valid)[0] if len(target) else zero
    cons = consistency_loss(h.pred.mean, h.pose, h.pairs) if len(h.pairs) else zero
    loss = gmm + consistency_weight * cons if consistency_weight else gmm
    return loss, {"gmm_loss": float(gmm.detach()), "consistency_loss": float(cons.detach())}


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
