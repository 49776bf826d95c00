# The first run of the results (docs/RESULTS.md, "In reactive traffic"), kept so its tables can be
# rebuilt from their raw reports: 10,000 online steps per training run, no greedy probes (Fig. 4
# from the training episodes) and 50 test scenarios per evaluation, in highway-env's traffic that
# yields to the ego. Every key and its meaning: common/config.py.
seed: 0
scenario:
  traffic: reactive   # highway-env's traffic, which yields to the ego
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
  online_steps: 10000
  probe_every_steps: 0
evaluation:
  suite: test
  episodes: 50
