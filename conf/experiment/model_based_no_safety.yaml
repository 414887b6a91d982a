# @package _global_
# Table III row: the model-based agent with the planner's safety off (evaluation only).
#   python experiments/train.py +experiment=model_based_no_safety
defaults:
  - override /agent: model_based_no_safety
