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
