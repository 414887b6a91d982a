# @package _global_
# Beyond the paper, a Table III row: hybrid_rl_mb (offsets on the whole timing-aware
# model-based action) trained for 300 episodes, evaluated on 1,000 (V-A).
#   python experiments/train.py +experiment=hybrid_rl_mb_300 seed=0
defaults:
  - override /agent: hybrid_rl_mb
train:
  episodes: 300
agent:
  td3:
    # Validation return (training seeds 100-102, 1,000 validation balls of seed 7;
    # RESULTS.md): 77.1 % [76.5, 79.2, 75.6] with 30 against 75.9 % [74.4, 77.4, 75.8] with
    # 10 at the current rest pose (session 6; 30 with the prior in the state: 75.9 %); at the
    # earlier pose 67.4 % with 10 against 48.7 % with 3.
    actor_reg: 30.0
