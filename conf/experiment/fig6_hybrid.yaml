# @package _global_
# Fig. 6 row: the nominal Hybrid RL agent (Table III's hybrid_rl_1500) evaluated as it is.
job:
  kind: finetune
  parent: hybrid_rl_1500
  episodes: 0
