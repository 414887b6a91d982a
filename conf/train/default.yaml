# Training run settings: every key, its default and documentation in
# ttrl/training/trainer.py (TrainSettings, registered as train/base_train); this file selects
# them unchanged. python experiments/train.py train.episodes=300 train.env_batch=10 ...
defaults:
  - base_train
  - _self_
