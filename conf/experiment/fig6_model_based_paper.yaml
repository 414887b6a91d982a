# @package _global_
# Fig. 6 row: the paper's model-based agent (conf/agent/model_based_paper.yaml: the closest
# hitting point whatever its swing needs, not timing-aware), evaluation only.
defaults:
  - override /agent: model_based_paper
