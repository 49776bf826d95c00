# The reactive-traffic run (docs/RESULTS.md, second part), kept to rebuild its tables from the
# committed raw reports in docs/results/reactive/raw.
# Table II: the full method's checkpoints (trained with option length 20) planning with other
# option lengths at test time; the horizon stays 80 steps, so the tree depth is 80 / length.
config: configs/experiments/reactive/results.yaml
seeds: [0, 1, 2]
rows:
  - {row: "1", policy: mcts-dqn-online-ego, set: [planner.option_length=1]}
  - {row: "5", policy: mcts-dqn-online-ego, set: [planner.option_length=5]}
  - {row: "10", policy: mcts-dqn-online-ego, set: [planner.option_length=10]}
  - {row: "20", policy: mcts-dqn-online-ego}
  - {row: "40", policy: mcts-dqn-online-ego, set: [planner.option_length=40]}
paper:
  "1": {success_rate: 0.59, episode_reward: 21.47, log_divergence: 14.34, decision_ms_median: 834.8}
  "5": {success_rate: 0.62, episode_reward: 25.90, log_divergence: 13.58, decision_ms_median: 376.5}
  "10": {success_rate: 0.88, episode_reward: 37.12, log_divergence: 12.08, decision_ms_median: 196.4}
  "20": {success_rate: 0.98, episode_reward: 46.62, log_divergence: 10.27, decision_ms_median: 126.5}
  "40": {success_rate: 0.98, episode_reward: 42.25, log_divergence: 10.53, decision_ms_median: 92.4}
