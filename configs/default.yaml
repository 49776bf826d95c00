# A 2-core laptop: the paper's model and planner sizes, with data and training scaled down.
# Every key and its meaning: common/config.py. Values not listed take the defaults there.
seed: 0
scenario:
  max_steps: 200
observation:
  num_agents: 16
  history_steps: 20
  num_polylines: 50
  waypoints: 20
  num_tracked: 8
  future_steps: 80
planner:
  option_length: 20
  horizon: 80
  iterations: 100
training:
  offline_episodes: 400
  offline_epochs: 10
  online_scenarios: 500
  online_steps: 20000
evaluation:
  suite: test
  episodes: 20
