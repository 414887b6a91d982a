# @package _global_
# Table III row: the model-based agent (nothing to train), evaluated on 1,000 balls (V-A).
#   python experiments/train.py +experiment=model_based
defaults:
  - override /agent: model_based
