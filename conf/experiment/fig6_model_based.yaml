# @package _global_
# Fig. 6 row: the model-based agent (conf/agent/model_based.yaml), evaluation only.
defaults:
  - override /agent: model_based
