# The reactive-traffic run (docs/RESULTS.md, second part), kept to rebuild its tables from the
# committed raw reports in docs/results/reactive/raw.
# Table III: the full method's checkpoints with other collision-risk thresholds p_th at test time,
# and with each agent's most likely mode only (the paper's p_max row).
config: configs/experiments/reactive/results.yaml
seeds: [0, 1, 2]
rows:
  - {row: "0", policy: mcts-dqn-online-ego, set: [planner.p_threshold=0.0]}
  - {row: "0.15", policy: mcts-dqn-online-ego}
  - {row: p_max, policy: mcts-dqn-online-ego, set: [planner.most_likely_only=true]}
paper:
  "0": {success_rate: 0.98, episode_reward: 44.85, log_divergence: 10.49}
  "0.15": {success_rate: 0.98, episode_reward: 46.62, log_divergence: 10.27}
  p_max: {success_rate: 0.94, episode_reward: 44.28, log_divergence: 10.39}
