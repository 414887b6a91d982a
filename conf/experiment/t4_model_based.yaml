# @package _global_
# Table IV (sim) row: the model-based agent in the perturbed world (evaluation only; its
# ball model is the nominal world's identified one).
#   python experiments/train.py +experiment=t4_model_based
defaults:
  - override /agent: model_based
  - override /env: perturbed
