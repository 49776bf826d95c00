# Tests and quick checks: everything tiny so a run takes seconds. Not meant to learn anything.
seed: 0
scenario:
  traffic: replay   # the paper's setting; 'reactive' = highway-env's traffic that yields to the ego
  max_steps: 60
  intersection_vehicles: 6
  highway_vehicles: 8
  highway_route_m: 100
observation:
  num_agents: 8
  history_steps: 5
  num_polylines: 16
  waypoints: 10
  num_tracked: 4
  future_steps: 20
model:
  hidden_dim: 32
  attention_layers: 1
  attention_heads: 2
  ffn_dim: 64
  modes: 3
  ego_plan_steps: 5
planner:
  option_length: 5
  horizon: 20
  iterations: 20
training:
  init: null   # the shipped models are of other sizes
  offline_episodes: 4
  offline_epochs: 1
  offline_batch_size: 16
  belief_pretrain_episodes: 2
  belief_pretrain_epochs: 1
  online_scenarios: 4
  online_steps: 50
  replay_capacity: 1000
  batch_size: 16
distributed:
  num_actors: 2
  chunk_size: 8
evaluation:
  suite: test
  episodes: 2
