# @package _global_
# Table III row: hybrid_rl trained for 300 episodes, evaluated on 1,000 (V-A).
#   python experiments/train.py +experiment=hybrid_rl_300 seed=0
defaults:
  - override /agent: hybrid_rl
train:
  episodes: 300
