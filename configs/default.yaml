# A 2-core laptop: the paper's observation and planner sizes; a narrower model (D = 128 instead of
# 256) and far less data. configs/paper.yaml has the paper's sizes and budgets; both run the same
# method: every key and its meaning is in common/config.py, and a key not listed takes its default.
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
planner:
  option_length: 20
  horizon: 80
  iterations: 100
training:
  offline_episodes: 400
  offline_epochs: 10
  online_scenarios: 500
  online_steps: 20000
  probe_every_steps: 4000   # greedy probe on 10 fixed held-out scenarios: the learning curve
  probe_episodes: 10
evaluation:
  suite: test
  episodes: 20
