# @package _global_
# Beyond the paper, a Table III row: the Hybrid RL agent (hybrid_rl) trained for 1,500
# episodes with Dyna, as conf/experiment/hybrid_rl_dyna_300.yaml: 64 imagined actions per
# real ball in the agent's own simulation, 4 gradient steps per real ball. Evaluated on
# 1,000 balls (V-A).
#   python experiments/train.py +experiment=hybrid_rl_dyna_1500 seed=0
# Chosen on validation balls (training seeds 100-102, the 1,000 validation balls of seed 7;
# RESULTS.md, sessions 6-7): return 89.4 % [89.3, 88.3, 90.5] (TD3 alone, hybrid_rl_1500:
# 82.4 %); 32 rollouts 87.5 % [87.4, 87.5, 87.6], 128 rollouts 89.1 % [91.1, 86.4, 89.7], 8
# steps per ball 86.4 % (seed 100); with one hindsight copy of every real and imagined
# transition (td3.relabel_targets) 90.6 % [90.5, 91.4, 90.0] at 36.1 cm: kept; with the
# histogram critics too (td3.critic_head: hl_gauss, session 8) 91.9 % [91.9, 91.9, 92.0] at
# 15.0 cm: kept (at 300 balls they measured worse: hybrid_rl_dyna_300 keeps the scalar ones).
defaults:
  - override /agent: hybrid_rl
train:
  episodes: 1500
agent:
  td3:
    model_rollouts: 64
    updates_per_episode: 4
    # actor_reg: the TD3 default, 1.0 (hybrid_rl_300 sets 10)
    relabel_targets: 1
    critic_head: hl_gauss
    buffer_size: 200000   # (1 + 64) x 1,500 = 97,500 transitions and their kept copies
