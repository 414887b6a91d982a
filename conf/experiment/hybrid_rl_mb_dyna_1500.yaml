# @package _global_
# Beyond the paper, a Table III row: the model-based-prior Hybrid (hybrid_rl_mb_1500: offsets
# on the whole timing-aware model-based action, that action and its timing outcome in the
# state) trained for 1,500 episodes with Dyna as hybrid_rl_dyna_1500: 64
# imagined actions per real ball in the agent's own simulation, 4 gradient steps per real
# ball. Evaluated on 1,000 balls (V-A).
#   python experiments/train.py +experiment=hybrid_rl_mb_dyna_1500 seed=0
# Chosen on validation balls (training seeds 100-102, the 1,000 validation balls of seed 7;
# RESULTS.md, session 7): return 86.0 % [84.8, 86.9, 86.4] at 24.4 cm with actor_reg 3,
# 83.4 % [83.4, 83.0, 83.7] at 19.0 cm with the row's actor_reg 10 (TD3 alone,
# hybrid_rl_mb_1500: 80.3 %). Chosen by return, as every setting here. With the histogram
# critics (td3.critic_head: hl_gauss, session 8) 86.7 % [86.6, 86.6, 87.0] at 14.7 cm: kept
# (without Dyna, hybrid_rl_mb_1500, they measured 78.3 against 80.3 %; at 300 balls with
# Dyna 77.4 against 78.6 %: those rows keep the scalar critics).
defaults:
  - hybrid_rl_mb_1500
  - _self_
agent:
  td3:
    model_rollouts: 64
    updates_per_episode: 4
    actor_reg: 3.0
    critic_head: hl_gauss
    buffer_size: 100000   # (1 + 64) x 1,500 = 97,500 transitions: no real ball is evicted
