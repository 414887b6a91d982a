# @package _global_
# Table IV (sim) row beyond the paper: the paper's Hybrid agent trained with Dyna for 1,500
# balls in the nominal world (Table III's hybrid_rl_dyna_1500), evaluated in the perturbed
# world as it is.
defaults:
  - override /agent: hybrid_rl   # the parent's (the job fine-tunes the parent's own agent)
  - override /env: perturbed
job:
  kind: finetune
  parent: hybrid_rl_dyna_1500
  episodes: 0
