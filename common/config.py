"""Typed configuration: one dataclass per concern, loaded from YAML with `--set` overrides.

Every field has a type, a default (the `default.yaml` laptop scale unless noted) and, where it
matters, an allowed range. `common.loading` reads YAML and overrides into it and fails on unknown keys,
wrong types and out-of-range values with a message naming the key and the file.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
from dataclasses import dataclass, field
from typing import Any, Literal


class ConfigError(ValueError):
    """A configuration file or override is invalid; the message names the key and the source."""


def bounded(default: Any, lo: float | None = None, hi: float | None = None) -> Any:
    """A dataclass field whose value (or every element of a tuple value) must lie in [lo, hi]."""
    return field(default=default, metadata={"range": (lo, hi)})


@dataclass(frozen=True)
class ScenarioConfig:
    traffic: Literal["replay", "reactive"] = "replay"
    """How other vehicles treat the ego. 'replay' (the paper's log replay): they do not perceive it,
    except that one whose leader in its own lane is the ego follows it, so it does not rear-end it;
    their ego-free roll-out is the scenario's log. 'reactive': highway-env's IDM/MOBIL and
    right-of-way rules count the ego like any vehicle, so traffic yields to it."""
    dt: float = bounded(0.1, 0.01, 1.0)
    """Simulation and decision interval in seconds (the paper: 0.1 s, 10 Hz)."""
    max_steps: int = bounded(200, 10, 10_000)
    """Episode time limit in steps; reaching it without arriving is a failure ('timeout')."""
    min_expert_travel_m: float = bounded(20.0, 0.0, None)
    """Static-scenario filter: a scenario enters a suite only if the expert travels at least this far."""
    collision_reward: float = bounded(-10.0, None, 0.0)
    """r_col, added once on collision."""
    expert_weight: float = bounded(0.01, 0.0, None)
    """Weight of r_expert (distance to the expert's state at the same time) in the reward."""
    intersection_vehicles: int = bounded(10, 1, 40)
    """Initial vehicle count of intersection-v2."""
    intersection_spawn_probability: float = bounded(0.6, 0.0, 1.0)
    """Per-step spawn probability of new vehicles in intersection-v2."""
    highway_vehicles: int = bounded(20, 1, 100)
    """Vehicle count of the highway template."""
    highway_lanes: int = bounded(3, 2, 6)
    """Lane count of the highway template."""
    highway_route_m: float = bounded(300.0, 50.0, 5000.0)
    """Route length of the highway template (arrival = travelling this far)."""
    desired_speed_factor: tuple[float, float] = bounded((0.8, 1.15), 0.1, 2.0)
    """Hidden intention: desired speed as a factor of the lane speed limit, uniform in this range."""
    time_headway_s: tuple[float, float] = bounded((0.8, 2.2), 0.1, 5.0)
    """Hidden intention: IDM time headway in seconds, uniform in this range."""
    politeness: tuple[float, float] = bounded((0.0, 1.0), 0.0, 1.0)
    """Hidden intention: MOBIL politeness, uniform in this range."""
    cache_dir: str = "runs/cache"
    """Where expert trajectories are cached (one small file per scenario)."""


@dataclass(frozen=True)
class ObservationConfig:
    num_agents: int = bounded(16, 2, 64)
    """N_a: closest agents observed, ego first."""
    history_steps: int = bounded(20, 1, 100)
    """T_h: history steps per agent, current step included."""
    num_polylines: int = bounded(50, 1, 256)
    """N_m: closest lane-centreline polylines."""
    waypoints: int = bounded(20, 2, 100)
    """N_w: waypoints per polyline."""
    waypoint_spacing_m: float = bounded(1.0, 0.1, 10.0)
    """Spacing of polyline waypoints along the lane."""
    num_tracked: int = bounded(8, 1, 63)
    """N: agents (besides the ego) that get beliefs: the nearest valid ones."""
    future_steps: int = bounded(80, 1, 400)
    """T_f: ground-truth future length (and prediction horizon)."""
    radius_m: float = bounded(100.0, 5.0, 1000.0)
    """Agents and polylines farther than this from the ego are not observed."""


PredictorName = Literal["gmm", "mtr", "gameformer"]
InferenceRuntime = Literal["onnx", "torch"]
ATTENTION_PREDICTORS = ("mtr", "gameformer")
"""model.predictor values whose f_phi is an attention decoder (the MTR- and GameFormer-style baselines)."""


@dataclass(frozen=True)
class ModelConfig:
    hidden_dim: int = bounded(256, 8, 4096)
    """D: token width."""
    attention_layers: int = bounded(3, 1, 24)
    """Query-centric attention layers in the encoder."""
    attention_heads: int = bounded(8, 1, 64)
    """Heads per attention layer."""
    ffn_dim: int = bounded(1024, 8, 16384)
    """Feed-forward width inside each attention layer."""
    modes: int = bounded(6, 1, 64)
    """M: trajectory modes of the GMM decoder."""
    num_actions: int = bounded(11, 1, 64)
    """Q-network outputs: one value per macro-action, so it must equal the size of the option set
    (`common.layout.OPTIONS`, the paper's 11)."""
    ego_plan_steps: int = bounded(20, 1, 400)
    """T_o of the belief update's ego input: planned steps relative to each agent."""
    predictor: PredictorName = "gmm"
    """f_phi: the paper's MLP GMM decoder, or an MTR-style / GameFormer-style attention decoder."""
    decoder_layers: int = bounded(3, 1, 12)
    """MTR-style refinement layers, or GameFormer-style levels (level 0 to decoder_layers - 1)."""
    frame_gate: bool = False
    """f_rho also holds each agent's frame: a learned gate keeps part of the heading its
    predictions were made in, so they stop turning with every change of the agent's heading
    (`learner.models.belief`; the straight model's f_rho has it); off, as the paper's f_rho:
    predictions in the agent's current frame."""
    lane_refinement: int = bounded(2, 0, 4)
    """Stages that move and rescore every decoded mode by the observed lanes near its own points
    (`learner.models.lane_refine`), trained with f_phi offline and frozen online; 0: the decoder's
    modes as they are (the straight model, `checkpoints/offline_straight.pt`)."""
    offroad_prior: float = bounded(1.0, 0.0, None)
    """Nats a mode's score loses per unit of the share of its points off the observed lanes: a map
    likelihood on the mode probabilities wherever predictions are used (actors, validation), not in
    training, so any checkpoint takes any value (`learner.drivable.map_prior`); 0: none."""
    prior_temperature: float = bounded(1.0, 1e-3, 1e6)
    """tau of the root's DQN prior softmax(Q / tau) (paper Eq. 9 has tau = 1): chosen after training
    on held-out `online` scenarios (`python -m distributed.tune_prior`) and stored with the model,
    since Q's scale, and so the prior's sharpness, is the reward's; nothing learns it."""
    inference: InferenceRuntime = "onnx"
    """What runs the frozen networks on one observation without gradients (actors, evaluation):
    ONNX Runtime, the weights refilled per version (`learner.models.frozen_graph`: f_theta, f_rho's
    step, the GMM decoders), or eager torch; any checkpoint runs under either."""


@dataclass(frozen=True)
class PlannerConfig:
    option_length: int = bounded(20, 1, 400)
    """T_o: steps per macro-action."""
    horizon: int = bounded(80, 1, 400)
    """Planning horizon in steps (T_f); depth T_d = horizon / option_length."""
    iterations: int = bounded(100, 1, 100_000)
    """MCTS iterations per decision."""
    time_budget_ms: float | None = None
    """Optional wall-clock budget per decision (anytime search); None = iterations only."""
    gamma: float = bounded(0.8, 0.0, 1.0)
    """Per-second discount inside the tree: gamma ** (n * T_o * dt)."""
    c_p: float = bounded(100.0, 0.0, None)
    """Exploration temperature C_p of the selection rule."""
    p_threshold: float = bounded(0.15, 0.0, 1.0)
    """p_th: modes below this probability are ignored in collision risk."""
    most_likely_only: bool = False
    """Use only each agent's most likely mode in collision risk (Table III's p_max row)."""
    prior: Literal["uniform", "q", "il"] = "q"
    """Root prior: uniform, softmax of Q values, or imitation-learning prior."""
    full_horizon: bool = True
    """Judge every branch over the whole horizon (beyond the paper): a newly reached leaf adds the
    return of the better of holding and hard braking to the horizon (both are options), and a
    node's Q~ is the best return found below it rather than the mean. False: the paper's leaf
    reward and mean backup, under which every reward is <= 0 and a branch explored deeper looks
    worse for being deeper."""
    collision_ends: bool = True
    """A predicted contact counts from its first step to the node's end (beyond the paper, whose
    Eq. (7) counts the steps in contact): a collision ends an episode, so a graze or a prediction
    that passes through the ego costs what a crash does."""
    clearance_m: float = bounded(0.5, 0.0, 5.0)
    """Added to every predicted agent's covering circles (beyond the paper): highway-env crashes a
    contact it foresees one step ahead, and three circles leave about 0.3 m at the sides and none
    at the corners of a vehicle, so a plan that grazes the prediction collides."""
    time_gap_s: float = bounded(0.5, 0.0, 3.0)
    """Each predicted mode of an agent that crosses the route (not heading along it) also counts
    this much sooner and later along its own path (beyond the paper; `world_rules.with_time_gaps`):
    a gap in crossing traffic that the mean arrival leaves open is refused unless it holds against
    that error; 0 adds nothing. Chosen on `online` (docs/MEASUREMENTS.md, Planner)."""
    lane_ends_merge: bool = True
    """Keep a predicted agent that drives along the ego's route on the road where it narrows
    (beyond the paper: a lane that ends forces its vehicles into the lanes that go on, whatever
    a prediction says; `world_rules.merged_at_lane_ends`)."""
    cut_in_probability: float = bounded(0.2, 0.0, 1.0)
    """Weight of an extra mode for each vehicle beside the ego, ahead or alongside in the next lane,
    that changes into the ego's lane (beyond the paper: `replay` vehicles change lanes without
    checking for the ego; `world_rules.with_cut_ins`); 0 adds none."""
    followers_keep_distance: bool = True
    """Leave out of the collision risk every mode of an agent that follows the ego in its lane
    (beyond the paper: such a vehicle has the ego as its leader and keeps its distance, in both
    traffic modes, so a prediction that drives it into the ego is not one to flee)."""
    emergency_brake: float = bounded(6.0, 0.0, 8.0)
    """Deceleration (m/s^2) executed instead of the searched option when every option predicts a
    contact within its first T_o steps and braking this hard predicts less (beyond the paper: a
    fallback as in PDM-Closed and Predictive-Decision); 0 never brakes beyond the options."""
    w_collision: float = bounded(500.0, 0.0, None)
    """Weight of collision risk. The weights are balanced so that a sure collision in a node costs more
    than standing still for a whole horizon (w_speed * limit^2 per node)."""
    w_acceleration: float = bounded(0.2, 0.0, None)
    """Weight of squared acceleration."""
    w_jerk: float = bounded(0.02, 0.0, None)
    """Weight of squared jerk."""
    w_lateral_acceleration: float = bounded(0.2, 0.0, None)
    """Weight of squared lateral acceleration."""
    w_offroad: float = bounded(200.0, 0.0, None)
    """Weight of the fraction of steps whose centre is outside the road's lateral bounds."""
    w_route: float = bounded(0.5, 0.0, None)
    """Weight of squared lateral deviation from the route."""
    w_speed: float = bounded(0.1, 0.0, None)
    """Weight of squared difference between speed and speed limit."""
    dipp_horizon: int = bounded(50, 2, 400)
    """DIPP-style planner (`--policy dipp`): steps of the optimised ego control sequence."""
    dipp_iterations: int = bounded(20, 1, 1000)
    """DIPP-style planner: L-BFGS iterations per decision."""


@dataclass(frozen=True)
class TrainingConfig:
    init: str | None = "checkpoints/offline_default.pt"
    """The offline checkpoint a new online run starts from (relative to the working directory, or
    else to the project root), whose model and observation keys the run takes where its config
    leaves them unset; null: random weights (`--init F` on the launcher sets it)."""
    offline_episodes: int = bounded(400, 1, 10_000_000)
    """Episodes of the offline suite logged for offline training (the paper: 20,000 scenarios)."""
    offline_stride: int = bounded(5, 1, 1000)
    """Every k-th step of an offline episode becomes a training sample (neighbours are near-duplicates)."""
    offline_val_fraction: float = bounded(0.1, 0.0, 0.9)
    """Fraction of offline episodes held out for validation."""
    offline_epochs: int = bounded(10, 1, 10_000)
    """Offline training epochs (the paper: 40)."""
    offline_lr: float = bounded(5e-4, 0.0, 1.0)
    """AdamW learning rate of offline training, halved every `offline_lr_halving_epochs`."""
    offline_lr_halving_epochs: int = bounded(5, 1, 10_000)
    """Epochs between halvings of the offline learning rate."""
    offline_batch_size: int = bounded(64, 1, 65_536)
    """Offline batch size."""
    online_scenarios: int = bounded(2_000, 1, 10_000_000)
    """Online training draws from the first this-many `online` suite candidates that the expert filter
    admits (the paper: 2,000 scenarios)."""
    online_steps: int = bounded(20_000, 1, 100_000_000)
    """N_t: online environment steps (the paper: 300,000)."""
    lr: float = bounded(3e-4, 0.0, 1.0)
    """Adam learning rate of online learning."""
    belief_lr: float | None = None
    """Adam learning rate of the belief update (f_rho, and f_phi when fine-tuned); None: `lr`."""
    belief_lr_decay_steps: int = bounded(100, 1, None)
    """Belief updates (one per episode) between cuts of the belief learning rate by `lr_decay`."""
    belief_replay_episodes: int = bounded(16, 0, 100_000)
    """Recent episode buffers the learner keeps for the belief update (0: only the new episode)."""
    belief_batch_episodes: int = bounded(4, 1, 1_000)
    """Episodes per belief update: the new one and up to this many minus one from the replay."""
    belief_bptt_steps: int = bounded(20, 0, 100_000)
    """Truncated back-propagation through time: steps the belief loss's gradient flows back (0: all)."""
    belief_consistency_weight: float = bounded(0.3, 0.0, None)
    """Weight of the paper's consistency metric (squared metres between consecutive steps' predictions
    of an agent, every mode) added to the belief's hindsight GMM loss online (0: the GMM loss
    alone)."""
    belief_pretrain_consistency_weight: float = bounded(0.1, 0.0, None)
    """The same weight in f_rho's offline pre-training (lower than online's: docs/DESIGN.md says why)."""
    belief_pretrain_episodes: int = bounded(100, 0, 1_000_000)
    """Offline pre-training of f_rho: episodes of the `offline` suite (driven as
    `belief_pretrain_driver` says) whose consecutive frames it learns from before any online step
    (0: off, f_rho starts untrained)."""
    belief_pretrain_driver: Literal["expert", "planner"] = "planner"
    """Who drives those episodes: MCTS on the frozen offline model's predictions (uniform prior),
    with its previous plan as the ego's plan input, as the online actors drive; or the expert, with
    its own poses from the current step on as that input (the straight model's f_rho)."""
    belief_pretrain_epochs: int = bounded(30, 1, 10_000)
    """Passes of f_rho's offline pre-training over those episodes."""
    belief_pretrain_lr: float = bounded(1e-3, 0.0, 1.0)
    """Adam learning rate of f_rho's offline pre-training (a few hundred updates must open the keep
    gate from its shut initialisation)."""
    finetune_decoder: bool = False
    """Fine-tune f_phi online along with f_rho (the paper's Algorithm 2); false trains f_rho alone,
    as its offline pre-training does (with f_phi free the consistency term collapses the modes)."""
    lr_decay: float = bounded(0.7, 0.0, 1.0)
    """Multiplier applied to the online learning rate every `lr_decay_steps` (the paper: cut 30%)."""
    lr_decay_steps: int = bounded(50_000, 1, None)
    """Learner steps between learning-rate cuts."""
    epsilon_start: float = bounded(0.8, 0.0, 1.0)
    """Initial exploration rate lambda."""
    epsilon_end: float = bounded(0.05, 0.0, 1.0)
    """Final exploration rate."""
    epsilon_decay_fraction: float = bounded(0.5, 0.0, 1.0)
    """Fraction of training over which lambda decays linearly (the paper: the middle)."""
    gamma: float = bounded(0.99, 0.0, 1.0)
    """Discount of Q-learning."""
    replay_capacity: int = bounded(100_000, 1, None)
    """Replay buffer capacity."""
    batch_size: int = bounded(128, 1, 65_536)
    """Q-learning batch size."""
    update_to_data: float = bounded(1.0, 0.0, 1000.0)
    """Learner updates per environment step received."""
    reward_scale: float = bounded(1.0, 0.0, None)
    """Multiplier on the environment's reward in the transitions Q learns from (reports keep the
    unscaled reward): our episode reward is ~4x the paper's over similar task times, and 0.25 puts
    Q on its scale. The root prior's sharpness is `model.prior_temperature`'s to set."""
    target_tau: float = bounded(0.005, 0.0, 1.0)
    """Polyak factor of the target Q networks."""
    probe_every_steps: int = bounded(0, 0, None)
    """Env steps between greedy probes of the current weights on fixed held-out scenarios (0: off)."""
    probe_episodes: int = bounded(10, 1, 10_000)
    """Held-out `online` scenarios per probe (the candidates after the first `online_scenarios`)."""
    keep_steps: tuple[int, ...] = bounded((0, 10_000, 30_000, 100_000, 300_000), 0, None)
    """Env steps at which a run keeps its weights, checkpoints/step-N.pt (config and weights only),
    the first time its clock reaches N: the paired series `python -m distributed.series` evaluates."""


@dataclass(frozen=True)
class DistributedConfig:
    num_actors: int = bounded(2, 1, 10_000)
    """Rollout actors."""
    actor_num_cpus: float = bounded(1.0, 0.0, 256.0)
    """CPUs reserved by each rollout actor."""
    max_in_flight: int = bounded(4, 1, 1024)
    """Unacknowledged sends per actor before it waits (backpressure)."""
    chunk_size: int = bounded(64, 1, 100_000)
    """Transitions per wire chunk."""
    max_staleness: int = bounded(10, 0, None)
    """Data produced by weights older than this many versions is dropped."""
    checkpoint_every_s: float = bounded(300.0, 1.0, None)
    """Seconds between periodic learner checkpoints."""
    max_restarts: int = bounded(5, 0, 1000)
    """Ray restarts of a rollout actor before the run gives up on it."""
    publish_every_episodes: int = bounded(1, 1, None)
    """The learner publishes a new weight version after this many committed episodes (from any actor)."""
    learner_num_cpus: float = bounded(0.0, 0.0, 256.0)
    """CPUs the learner reserves (0 lets it share with the actors on a small machine)."""
    learner_threads: int = bounded(1, 1, 256)
    """Intra-op threads of the learner's updates (1 suits 2 cores shared with 2 actors)."""
    stats_every_s: float = bounded(2.0, 0.1, None)
    """Seconds between the launcher's progress / TensorBoard updates."""
    max_message_mb: float = bounded(64.0, 0.001, 4096.0)
    """Largest wire message the learner decodes (MiB)."""
    max_array_mb: float = bounded(32.0, 0.001, 4096.0)
    """Largest single array in a wire message (MiB)."""
    max_rows: int = bounded(100_000, 1, None)
    """Most rows (transitions, or steps of an episode) in one wire message."""


@dataclass(frozen=True)
class EvaluationConfig:
    suite: str = "test"
    """Suite name (configs/suites/NAME.yaml) or a path to a suite YAML."""
    episodes: int = bounded(20, 1, 100_000)
    """Episodes per evaluation."""


@dataclass(frozen=True)
class Config:
    seed: int = bounded(0, 0, None)
    """Master seed of training (scenario seeds come from the suites)."""
    scenario: ScenarioConfig = field(default_factory=ScenarioConfig)
    observation: ObservationConfig = field(default_factory=ObservationConfig)
    model: ModelConfig = field(default_factory=ModelConfig)
    planner: PlannerConfig = field(default_factory=PlannerConfig)
    training: TrainingConfig = field(default_factory=TrainingConfig)
    distributed: DistributedConfig = field(default_factory=DistributedConfig)
    evaluation: EvaluationConfig = field(default_factory=EvaluationConfig)

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    def digest(self, *sections: str) -> str:
        """Short stable hash of the named sections (all when none): keys caches and checkpoints."""
        data = self.to_dict()
        picked = {k: data[k] for k in sections} if sections else data
        blob = json.dumps(picked, sort_keys=True, default=list).encode()
        return hashlib.sha256(blob).hexdigest()[:16]
