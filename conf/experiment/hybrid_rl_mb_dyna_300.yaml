# @package _global_
# Beyond the paper, a Table III row: the model-based-prior Hybrid (hybrid_rl_mb_300: offsets
# on the whole timing-aware model-based action, its actor_reg 30) trained for 300 episodes
# with Dyna as hybrid_rl_dyna_300: 64 imagined actions per real ball in the agent's own
# simulation, 4 gradient steps per real ball. Evaluated on 1,000 balls (V-A).
#   python experiments/train.py +experiment=hybrid_rl_mb_dyna_300 seed=0
# Chosen on validation balls (training seeds 100-102, the 1,000 validation balls of seed 7;
# RESULTS.md, sessions 6-7): return 78.6 % [78.7, 78.4, 78.8] at 13.9 cm (TD3 alone,
# hybrid_rl_mb_300: 77.1 %); 32 rollouts with actor_reg 3 78.8 % [77.6, 79.1, 79.6].
defaults:
  - hybrid_rl_mb_300
  - _self_
agent:
  td3:
    model_rollouts: 64
    updates_per_episode: 4
    buffer_size: 100000   # (1 + 64) x 300 transitions fit: no real ball is evicted
