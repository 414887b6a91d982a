# @package _global_
# Table III row: hybrid_rl trained for 300 episodes, evaluated on 1,000 (V-A).
#   python experiments/train.py +experiment=hybrid_rl_300 seed=0
defaults:
  - override /agent: hybrid_rl
train:
  episodes: 300
agent:
  td3:
    # A stronger pull towards the model-based action for the smallest budget, chosen on
    # validation balls (training seeds 100-102, the 1,000 validation balls of seed 7) at the
    # rest pose (0, 10, 45, 0, 35, 0): return 73.2 % with 10.0 against 67.7 % with 3.0,
    # 61.7 % with the default 1.0 and 68.5 % with 30.0 (RESULTS.md, "Training the learning
    # agents" in the README).
    actor_reg: 10.0
