# The paper's claims that `python -m distributed.results` tests on the tables' numbers, one entry
# a claim: `better` beats `worse` (rows of `table`) in `metric` by more than 2 standard errors
# (paired per scenario for task metrics, over the seeds' means for prediction metrics).
#   higher_is_better: false  a lower `metric` is better (consistency, decision time)
#   alike: true              the claim is that the two rows perform alike (within 2 s.e.)
#   against: METRIC          compare `metric` with this metric of the same evaluations (`better`
#                            and `worse` name one row): the belief beside its offline model
# A claim whose rows are not in its table is reported as not tested.
findings:
- claim: (1) the DQN agent is weaker than the IDM agent
  table: table1
  better: IDM Agent
  worse: DQN Agent
  metric: success_rate
- claim: (1) the DQN agent is weaker than DIPP
  table: table1
  better: DIPP
  worse: DQN Agent
  metric: success_rate
- claim: (1) the DQN agent is weaker than MCTS + DQN
  table: table1
  better: MCTS + DQN + Offline model
  worse: DQN Agent
  metric: success_rate
- claim: (1) MCTS + DQN with MTR performs like ours offline
  table: table1
  better: MCTS + DQN + MTR
  worse: MCTS + DQN + Offline model
  metric: success_rate
  alike: true
- claim: (1) MCTS + DQN with MTR performs like ours offline
  table: table1
  better: MCTS + DQN + MTR
  worse: MCTS + DQN + Offline model
  metric: episode_reward
  alike: true
- claim: (1) MCTS + DQN with GameFormer performs like ours offline
  table: table1
  better: MCTS + DQN + GameFormer
  worse: MCTS + DQN + Offline model
  metric: success_rate
  alike: true
- claim: (1) MCTS + DQN with GameFormer performs like ours offline
  table: table1
  better: MCTS + DQN + GameFormer
  worse: MCTS + DQN + Offline model
  metric: episode_reward
  alike: true
- claim: (1) the online model plans better than MTR
  table: table1
  better: MCTS + DQN + Online update
  worse: MCTS + DQN + MTR
  metric: success_rate
- claim: (1) the online model plans better than MTR
  table: table1
  better: MCTS + DQN + Online update
  worse: MCTS + DQN + MTR
  metric: episode_reward
- claim: (1) the online model plans better than GameFormer
  table: table1
  better: MCTS + DQN + Online update
  worse: MCTS + DQN + GameFormer
  metric: success_rate
- claim: (1) the online model plans better than GameFormer
  table: table1
  better: MCTS + DQN + Online update
  worse: MCTS + DQN + GameFormer
  metric: episode_reward
- claim: (2) DQN prior beats uniform prior (offline model)
  table: table1
  better: MCTS + DQN + Offline model
  worse: MCTS + Offline model
  metric: success_rate
- claim: (2) DQN prior beats uniform prior (offline model)
  table: table1
  better: MCTS + DQN + Offline model
  worse: MCTS + Offline model
  metric: episode_reward
- claim: (2) DQN prior beats IL prior (offline model)
  table: table1
  better: MCTS + DQN + Offline model
  worse: MCTS + IL + Offline model
  metric: success_rate
- claim: (2) DQN prior beats IL prior (offline model)
  table: table1
  better: MCTS + DQN + Offline model
  worse: MCTS + IL + Offline model
  metric: episode_reward
- claim: (2) DQN prior beats uniform prior (online model)
  table: table1
  better: MCTS + DQN + Online update
  worse: MCTS + Online update
  metric: success_rate
- claim: (2) DQN prior beats uniform prior (online model)
  table: table1
  better: MCTS + DQN + Online update
  worse: MCTS + Online update
  metric: episode_reward
- claim: (2) DQN prior beats IL prior (online model)
  table: table1
  better: MCTS + DQN + Online update
  worse: MCTS + IL + Online update
  metric: success_rate
- claim: (2) DQN prior beats IL prior (online model)
  table: table1
  better: MCTS + DQN + Online update
  worse: MCTS + IL + Online update
  metric: episode_reward
- claim: (3) online belief is more consistent than offline (uniform prior)
  table: table1
  better: MCTS + Online update
  worse: MCTS + Offline model
  metric: consistency
  higher_is_better: false
- claim: (3) online belief is more consistent than offline (DQN prior)
  table: table1
  better: MCTS + DQN + Online update
  worse: MCTS + DQN + Offline model
  metric: consistency
  higher_is_better: false
- claim: (3) online belief is more consistent than offline (MTR model)
  table: table1
  better: MCTS + DQN + Online update
  worse: MCTS + DQN + MTR
  metric: consistency
  higher_is_better: false
- claim: (3) online belief is more consistent than offline (GameFormer model)
  table: table1
  better: MCTS + DQN + Online update
  worse: MCTS + DQN + GameFormer
  metric: consistency
  higher_is_better: false
- claim: (2) with the reward at the paper's scale, DQN prior beats uniform prior
  table: table1
  better: MCTS + DQN + Offline model (reward x 0.25)
  worse: MCTS + Offline model
  metric: success_rate
- claim: (2) with the reward at the paper's scale, DQN prior beats uniform prior
  table: table1
  better: MCTS + DQN + Offline model (reward x 0.25)
  worse: MCTS + Offline model
  metric: episode_reward
- claim: (2) with the reward at the paper's scale, DQN prior beats IL prior
  table: table1
  better: MCTS + DQN + Offline model (reward x 0.25)
  worse: MCTS + IL + Offline model
  metric: success_rate
- claim: (2) with the reward at the paper's scale, DQN prior beats IL prior
  table: table1
  better: MCTS + DQN + Offline model (reward x 0.25)
  worse: MCTS + IL + Offline model
  metric: episode_reward
- claim: (3) on the same scenes, the belief is more consistent than its offline model (uniform prior)
  table: table1
  better: MCTS + Online update
  worse: MCTS + Online update
  metric: consistency
  higher_is_better: false
  against: offline_consistency
- claim: (3) on the same scenes, the belief is more accurate in its scores than its offline model (uniform prior)
  table: table1
  better: MCTS + Online update
  worse: MCTS + Online update
  metric: score_accuracy
  against: offline_score_accuracy
- claim: (3) on the same scenes, the belief is more consistent than its offline model (DQN prior)
  table: table1
  better: MCTS + DQN + Online update
  worse: MCTS + DQN + Online update
  metric: consistency
  higher_is_better: false
  against: offline_consistency
- claim: (3) on the same scenes, the belief is more accurate in its scores than its offline model (DQN prior)
  table: table1
  better: MCTS + DQN + Online update
  worse: MCTS + DQN + Online update
  metric: score_accuracy
  against: offline_score_accuracy
- claim: (3) on the same scenes, the belief is more consistent than its offline model (full method)
  table: table1
  better: MCTS + DQN + Online update (w/ ego)
  worse: MCTS + DQN + Online update (w/ ego)
  metric: consistency
  higher_is_better: false
  against: offline_consistency
- claim: (3) on the same scenes, the belief is more accurate in its scores than its offline model (full method)
  table: table1
  better: MCTS + DQN + Online update (w/ ego)
  worse: MCTS + DQN + Online update (w/ ego)
  metric: score_accuracy
  against: offline_score_accuracy
- claim: (3) online belief estimates intention probabilities better (DQN prior)
  table: table1
  better: MCTS + DQN + Online update
  worse: MCTS + DQN + Offline model
  metric: score_accuracy
- claim: (4) the ego's plan in the belief update raises episode reward
  table: table1
  better: MCTS + DQN + Online update (w/ ego)
  worse: MCTS + DQN + Online update
  metric: episode_reward
- claim: option length 20 beats 1 (success)
  table: table2
  better: '20'
  worse: '1'
  metric: success_rate
- claim: option length 20 beats 1 (reward)
  table: table2
  better: '20'
  worse: '1'
  metric: episode_reward
- claim: option length 20 decides faster than 1
  table: table2
  better: '20'
  worse: '1'
  metric: decision_ms_median
  higher_is_better: false
- claim: p_th 0.15 beats p_th 0 (reward)
  table: table3
  better: '0.15'
  worse: '0'
  metric: episode_reward
- claim: p_th 0.15 beats the most likely mode only (success)
  table: table3
  better: '0.15'
  worse: p_max
  metric: success_rate
- claim: p_th 0.15 beats the most likely mode only (reward)
  table: table3
  better: '0.15'
  worse: p_max
  metric: episode_reward
