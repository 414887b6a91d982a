# @package _global_
# Table III row: hybrid_rl trained for 1500 episodes, evaluated on 1,000 (V-A).
#   python experiments/train.py +experiment=hybrid_rl_1500 seed=0
defaults:
  - override /agent: hybrid_rl
train:
  episodes: 1500
