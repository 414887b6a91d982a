# experiments/finetune.py: fine-tune a trained agent in another world (section V-B,
# Table IV) with TD3, continuing from its checkpoint (actor, critics, optimisers, noise
# scale; replay buffer with keep_replay), then evaluate it there by the paper's protocol.
#   python experiments/finetune.py checkpoint=outputs/train/hybrid_rl/<run> env=perturbed episodes=200
#   python experiments/finetune.py checkpoint=<run> env=perturbed episodes=0   # evaluate it there
#   python experiments/finetune.py resume=outputs/finetune/<run>                # continue a stopped one
# Writes into the run directory: checkpoint.pt (the parent recorded in its config),
# tensorboard/ (its own run; the parent as text and HParams), eval_*.json/.txt/.episodes.csv.
defaults:
  - env: default       # the world to fine-tune in: env=perturbed (conf/env/perturbed.yaml)
  - robot: paper_arm   # conf/robot/; the arm the planner knows
  - train: default     # checkpoints, evaluation, threads; the budget is `episodes` below
  - _self_
  - override hydra/job_logging: ttrl   # stdout + <run dir>/train.log

checkpoint: null   # the parent: a training (or fine-tune) run directory or its checkpoint.pt
episodes: 200      # fine-tuning balls (Table IV: 100, 200); 0: evaluate the parent as it is
seed: 0            # exploration, replay sampling and the fine-tuning balls
keep_replay: false # start from the parent's replay buffer (balls of the parent's world)
device: cpu
resume: null       # a fine-tune run directory to continue exactly
# Overrides of the parent's TD3 settings (ttrl.training.td3.TD3Config fields); the
# fine-tune always starts without random warm-up and updates from the first ball
# (ttrl.training.finetune.FINETUNE_TD3), e.g. +td3.actor_lr=3e-4 (a key the
# empty node below does not have yet: +, or ++ to add or replace).
td3: {}

train:
  episodes: ${episodes}
  env_batch: 10          # balls per update round (the real arm plays 1: env_batch=1)
  checkpoint_every: 1000 # the final one (and every checkpoint_minutes)
  log_every: 10

hydra:
  run:
    dir: outputs/finetune/${now:%Y-%m-%d_%H-%M-%S}_seed${seed}
  job:
    chdir: false
