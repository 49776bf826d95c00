# The paper's hyperparameters (Implementation Details), all of them. Scale of data: the paper used
# 20,000 offline / 2,000 online / 200 test WOMD scenarios; here these are highway-env suite sizes.
seed: 0
scenario:
  traffic: replay             # log replay; agents react only to avoid rear-ending the ego
  dt: 0.1                     # 10 Hz
  min_expert_travel_m: 20.0   # static scenarios excluded
  collision_reward: -10.0     # r_col
  expert_weight: 0.01         # r = r_col + r_prog - 0.01 r_expert
observation:
  num_agents: 16              # N_a
  history_steps: 20           # T_h
  num_polylines: 50           # N_m
  waypoints: 20               # N_w
  num_tracked: 8              # N
  future_steps: 80            # T_f (8 s)
model:
  hidden_dim: 256             # D
  attention_layers: 3
  modes: 6                    # M
  num_actions: 11
  ego_plan_steps: 20          # T_o of the ego's relative planned trajectory
planner:
  option_length: 20           # T_o
  horizon: 80                 # T_f -> depth T_d = 4
  iterations: 100
  gamma: 0.8
  c_p: 100.0
  p_threshold: 0.15
  prior: q                    # softmax of Q at the root, uniform below
training:
  offline_episodes: 20000
  offline_epochs: 40
  offline_lr: 0.0002
  offline_lr_halving_epochs: 5
  offline_batch_size: 256
  online_scenarios: 2000
  online_steps: 300000        # N_t
  lr: 0.0003
  lr_decay: 0.7               # cut 30% ...
  lr_decay_steps: 50000       # ... every 50,000 steps
  epsilon_start: 0.8
  epsilon_end: 0.05
  epsilon_decay_fraction: 0.5 # decays to 0.05 in the middle of training
  gamma: 0.99
  replay_capacity: 100000
  batch_size: 128
evaluation:
  suite: test
  episodes: 200
