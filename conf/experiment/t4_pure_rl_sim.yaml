# @package _global_
# Table IV (sim) row: Pure RL trained 8,000 balls in the nominal world (Table III's
# pure_rl_8k), evaluated in the perturbed world without fine-tuning (V-B, footnote 4).
defaults:
  - override /agent: pure_rl   # the parent's (the job fine-tunes the parent's own agent)
  - override /env: perturbed
job:
  kind: finetune
  parent: pure_rl_8k
  episodes: 0
