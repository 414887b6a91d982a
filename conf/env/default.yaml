# TableTennisEnv's default world (ttrl.envs, section V-A), the `env` config group's default.
# Every key, its default, unit and documentation: ttrl/envs/config.py (EnvConfig, registered
# as env/base_env); this file selects it unchanged. Another world: a file that selects
# `default` and overrides what differs (conf/env/ideal.yaml); one key from the command line:
#   python experiments/train.py env.vision.noise_std=0.004 env.backend=pybullet
defaults:
  - base_env
  - _self_
