# A 2-core laptop: the paper's observation and planner sizes; a narrower model (D = 128 instead of
# 256: training costs 17 instead of 48 ms per sample here) and far less data. configs/paper.yaml has
# the paper's numbers.
# Every key and its meaning: common/config.py. Values not listed take the defaults there.
seed: 0
scenario:
  traffic: replay   # the paper's setting; 'reactive' = highway-env's traffic that yields to the ego
  max_steps: 200
observation:
  num_agents: 16
  history_steps: 20
  num_polylines: 50
  waypoints: 20
  num_tracked: 8
  future_steps: 80
model:
  hidden_dim: 128
  attention_layers: 3
  attention_heads: 4
  ffn_dim: 512
  modes: 6
  lane_refinement: 2   # each mode moved and rescored by the lanes near its own points (README, "Configuration")
  offroad_prior: 1.0   # nats off a mode's score per unit of its share off the lanes; nothing learns it
planner:
  option_length: 20
  horizon: 80
  iterations: 100
training:
  offline_episodes: 400
  offline_epochs: 10
  offline_lr: 0.0005
  offline_batch_size: 64
  online_scenarios: 500
  online_steps: 20000
  probe_every_steps: 4000   # greedy probe on 10 fixed held-out scenarios: the learning curve
  probe_episodes: 10
  belief_pretrain_driver: planner          # f_rho pre-trained on MCTS's own episodes, as it is used online
  belief_pretrain_consistency_weight: 0.3  # holding less in pre-training: the belief's minADE ratio 1.13 -> 1.04
evaluation:
  suite: test
  episodes: 20
