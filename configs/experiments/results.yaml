# The results at 2-core scale in the paper's setting (docs/RESULTS.md): configs/default.yaml with
# 30,000 online steps per training run (the paper: 300,000), a greedy probe on 10 fixed held-out
# scenarios every 3,000 steps (Fig. 4), and the first 100 test scenarios per evaluation. Every key
# and its meaning: common/config.py.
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
  offline_lr: 0.0005
  offline_batch_size: 64
  online_scenarios: 500
  online_steps: 30000
  probe_every_steps: 3000
  probe_episodes: 10
evaluation:
  suite: test
  episodes: 100
