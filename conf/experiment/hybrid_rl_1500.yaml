# @package _global_
# Table III row: hybrid_rl trained for 1500 episodes, evaluated on 1,000 (V-A).
#   python experiments/train.py +experiment=hybrid_rl_1500 seed=0
defaults:
  - override /agent: hybrid_rl
train:
  episodes: 1500
agent:
  td3:
    # Hindsight target relabelling (td3.relabel_targets; beyond the paper's TD3), chosen on
    # validation balls (training seeds 100-102, the 1,000 validation balls of seed 7;
    # RESULTS.md, session 7): return 84.1 % [86.1, 82.2, 84.1] with 4 relabelled copies per
    # ball against 82.4 % [82.8, 80.9, 83.5] without (at 300 balls it measured worse, 73.5
    # against 75.1 %: hybrid_rl_300 keeps none).
    relabel_targets: 4
    # Histogram critics (td3.critic_head: hl_gauss, HL-Gauss cross-entropy; beyond the paper's
    # TD3), chosen on validation balls (training seeds 100-104, RESULTS.md, session 8):
    # return 84.8 % [84.9, 82.9, 86.8, 84.7, 84.6] at 29.0 cm against 83.2 % [86.1, 82.2,
    # 84.1, 83.6, 80.2] at 32.2 cm with the scalar critics (at 300 balls it measured worse,
    # 70.4 against 75.1 %; Pure RL 4k no better, 71.3 against 73.6 %, RESULTS.md session 10).
    critic_head: hl_gauss
