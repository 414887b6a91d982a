# @package _global_
# Beyond the paper, a Table III row: hybrid_rl_mb (offsets on the whole timing-aware
# model-based action) trained for 1,500 episodes, evaluated on 1,000 (V-A).
#   python experiments/train.py +experiment=hybrid_rl_mb_1500 seed=0
defaults:
  - override /agent: hybrid_rl_mb
train:
  episodes: 1500
agent:
  # Chosen on validation balls (training seeds 100-102, the 1,000 validation balls of seed
  # 7; RESULTS.md, session 6): return 80.3 % [79.9, 80.5, 80.5] with the model-based action
  # and its timing outcome in the state and actor_reg 10, 78.9 % [78.5, 79.2, 79.0] with
  # actor_reg 10 alone, 77.8 % [78.2, 78.1, 77.1] with the earlier actor_reg 3. At 300 balls
  # the prior in the state measured no better (75.3 against 75.9 %): hybrid_rl_mb_300 keeps
  # the paper's state.
  observation:
    prior: true
  td3:
    actor_reg: 10.0
