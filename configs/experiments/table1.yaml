# Table I: every decision-making approach on the test scenarios. `paper:` holds the paper's numbers
# beside ours. The MTR and GameFormer rows plan with those predictors' own offline models
# (checkpoints/offline_mtr.pt, offline_gameformer.pt) and learn their Q on top, as MCTS + DQN does.
config: configs/experiments/results.yaml
seeds: [0, 1, 2]
rows:
  - {row: IDM Agent, policy: idm}
  - {row: DIPP, policy: dipp}
  - {row: DQN Agent, policy: dqn}
  - {row: MCTS + Offline model, policy: mcts-offline}
  - {row: MCTS + IL + Offline model, policy: mcts-il-offline}
  - {row: MCTS + Online update, policy: mcts-online}
  - {row: MCTS + IL + Online update, policy: mcts-il-online}
  - {row: MCTS + DQN + Offline model, policy: mcts-dqn-offline}
  - {row: MCTS + DQN + MTR, policy: mcts-dqn-offline, predictor: mtr}
  - {row: MCTS + DQN + GameFormer, policy: mcts-dqn-offline, predictor: gameformer}
  - {row: MCTS + DQN + Online update, policy: mcts-dqn-online}
  - {row: MCTS + DQN + Online update (w/ ego), policy: mcts-dqn-online-ego}
  # The Q prior's sharpness: softmax(Q) has no temperature, and our episode reward is about four
  # times the paper's per step, so our prior's logits are too. These rows learn Q on the reward
  # scaled by 0.25 (the paper's per-step magnitude; reports keep the unscaled reward).
  - {row: MCTS + DQN + Offline model (reward x 0.25), policy: mcts-dqn-offline, train_set: [training.reward_scale=0.25]}
  - {row: MCTS + DQN + Online update (w/ ego) (reward x 0.25), policy: mcts-dqn-online-ego, train_set: [training.reward_scale=0.25]}
# Also trained, for Fig. 4 only: MCTS with the offline model under the same exploration schedule,
# learning nothing. Its curve is what exploration decay and the scenario order alone do.
curves: [mcts-offline]
# What learning changes, measured on the same scenarios: the weights these runs kept at
# training.keep_steps, each evaluated and paired with the run's start and with the control row.
# These three runs train for 100,000 env steps (the others for the config's 30,000), without
# probes: their series are Fig. 4. Tables II and III evaluate the same full-method runs.
series:
  rows: [MCTS + DQN + Online update (w/ ego), MCTS + DQN + Offline model, MCTS + Online update]
  control: MCTS + Offline model
  steps: 100000
paper:
  IDM Agent: {success_rate: 0.91, task_time: 132.18, log_divergence: 11.80, episode_reward: 38.59}
  DIPP: {success_rate: 0.94, task_time: 125.65, log_divergence: 10.35, episode_reward: 43.88, minADE: 0.902, consistency: 1.631, score_accuracy: 0.260}
  DQN Agent: {success_rate: 0.53, task_time: 62.32, log_divergence: 11.87, episode_reward: 30.08}
  MCTS + Offline model: {success_rate: 0.78, task_time: 174.20, log_divergence: 10.43, episode_reward: 17.86, minADE: 1.025, consistency: 1.652, score_accuracy: 0.261}
  MCTS + IL + Offline model: {success_rate: 0.72, task_time: 175.83, log_divergence: 10.89, episode_reward: 16.84, minADE: 1.019, consistency: 1.674, score_accuracy: 0.264}
  MCTS + Online update: {success_rate: 0.82, task_time: 168.29, log_divergence: 10.59, episode_reward: 21.28, minADE: 1.047, consistency: 0.574, score_accuracy: 0.314}
  MCTS + IL + Online update: {success_rate: 0.87, task_time: 141.06, log_divergence: 10.57, episode_reward: 31.86, minADE: 0.984, consistency: 0.573, score_accuracy: 0.315}
  MCTS + DQN + Offline model: {success_rate: 0.94, task_time: 119.58, log_divergence: 10.43, episode_reward: 45.31, minADE: 0.847, consistency: 1.712, score_accuracy: 0.266}
  MCTS + DQN + MTR: {success_rate: 0.94, task_time: 120.15, log_divergence: 10.48, episode_reward: 45.55, minADE: 0.841, consistency: 1.405, score_accuracy: 0.281}
  MCTS + DQN + GameFormer: {success_rate: 0.94, task_time: 119.85, log_divergence: 10.47, episode_reward: 45.68, minADE: 0.833, consistency: 1.682, score_accuracy: 0.265}
  MCTS + DQN + Online update: {success_rate: 0.98, task_time: 122.24, log_divergence: 10.35, episode_reward: 46.21, minADE: 0.829, consistency: 0.570, score_accuracy: 0.320}
  MCTS + DQN + Online update (w/ ego): {success_rate: 0.98, task_time: 119.50, log_divergence: 10.27, episode_reward: 46.62, minADE: 0.878, consistency: 0.562, score_accuracy: 0.323}
  # the paper's own rows, whose reward is at the per-step magnitude the scaled rows learn on
  MCTS + DQN + Offline model (reward x 0.25): {success_rate: 0.94, task_time: 119.58, log_divergence: 10.43, episode_reward: 45.31, minADE: 0.847, consistency: 1.712, score_accuracy: 0.266}
  MCTS + DQN + Online update (w/ ego) (reward x 0.25): {success_rate: 0.98, task_time: 119.50, log_divergence: 10.27, episode_reward: 46.62, minADE: 0.878, consistency: 0.562, score_accuracy: 0.323}
