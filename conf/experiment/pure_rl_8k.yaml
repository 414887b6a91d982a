# @package _global_
# Table III row: pure_rl trained for 8000 episodes, evaluated on 1,000 (V-A).
#   python experiments/train.py +experiment=pure_rl_8k seed=0
defaults:
  - override /agent: pure_rl
train:
  episodes: 8000
