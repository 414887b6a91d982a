# experiments/train.py: train an agent with TD3, evaluate it, write TensorBoard logs, a
# checkpoint and the results JSON into the Hydra run directory.
#   python experiments/train.py                                  # hybrid RL, 1,500 episodes
#   python experiments/train.py agent=pure_rl train.episodes=8000 seed=1
#   python experiments/train.py resume=outputs/train/hybrid_rl/<run>   # continue a killed run
#   python experiments/train.py -m agent=hybrid_rl,pure_rl seed=0,1,2  # sweep (sequential)
defaults:
  - agent: hybrid_rl
  - env: default
  - robot: paper_arm     # conf/robot/; robot.velocity_scale=0.8 etc.
  - train: default
  - _self_
  - override hydra/job_logging: ttrl   # stdout + <run dir>/train.log

seed: 0          # network init, exploration, training balls (CPU runs are reproducible)
device: cpu      # env and policy device
resume: null     # a run directory (or its checkpoint.pt) to continue exactly

hydra:
  run:
    dir: outputs/train/${agent.name}/${now:%Y-%m-%d_%H-%M-%S}_seed${seed}
  sweep:
    dir: outputs/multirun/${now:%Y-%m-%d_%H-%M-%S}   # under outputs/ as single runs: one --logdir
    subdir: ${hydra.job.num}_${agent.name}_seed${seed}
  job:
    chdir: false
