# Table III budgets are set per agent with train.episodes; this file only changes what
# differs from default for long runs: more frequent checkpoints, all of them kept.
defaults:
  - default
  - _self_
checkpoint_every: 250
keep_checkpoints: true
