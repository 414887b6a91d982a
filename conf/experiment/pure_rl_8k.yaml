# @package _global_
# Table III row: pure_rl trained for 8000 episodes, evaluated on 1,000 (V-A).
#   python experiments/train.py +experiment=pure_rl_8k seed=0
defaults:
  - override /agent: pure_rl
train:
  episodes: 8000
agent:
  td3:
    relabel_targets: 4    # as pure_rl_4k (validated there, not at 8,000 balls)
    buffer_size: 50000    # 8,000 balls and their ~2 kept copies each: none is evicted
    # Histogram critics (td3.critic_head: hl_gauss, HL-Gauss cross-entropy; beyond the paper's
    # TD3), chosen on validation balls (training seeds 100-102, RESULTS.md, sessions 8-9):
    # return 85.4 % [85.1, 88.6, 82.6] at 29.4 cm against 80.9 % [81.1, 80.7, 80.9] at
    # 36.9 cm with the scalar critics (at 4,000 balls no better, 71.3 against 73.6 % on seeds
    # 100-104, RESULTS.md session 10: pure_rl_4k keeps none).
    critic_head: hl_gauss
