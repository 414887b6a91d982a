# @package _global_
# Beyond the paper, a Table III row: hybrid_rl_mb (offsets on the whole timing-aware
# model-based action) trained for 1,500 episodes, evaluated on 1,000 (V-A).
#   python experiments/train.py +experiment=hybrid_rl_mb_1500 seed=0
defaults:
  - override /agent: hybrid_rl_mb
train:
  episodes: 1500
agent:
  td3:
    # Validation return (training seeds 100-102, 1,000 validation balls of seed 7): 67.9 %
    # with 3, at the earlier rest pose (RESULTS.md); 10 was not tried at this budget.
    actor_reg: 3.0
