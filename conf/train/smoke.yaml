# A tiny budget for CI smoke runs and tests: python experiments/train.py train=smoke
# (threads and anything not set here come from default.yaml)
defaults:
  - default
  - _self_
episodes: 40
env_batch: 10
checkpoint_every: 20
keep_checkpoints: false
log_every: 20
eval_episodes: 20
eval_batch: 10
eval_seed: 2024
val_every: 0
val_episodes: 20
val_seed: 7
progress: false
