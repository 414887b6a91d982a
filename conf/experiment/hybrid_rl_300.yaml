# @package _global_
# Table III row: hybrid_rl trained for 300 episodes, evaluated on 1,000 (V-A).
#   python experiments/train.py +experiment=hybrid_rl_300 seed=0
defaults:
  - override /agent: hybrid_rl
train:
  episodes: 300
agent:
  td3:
    # A stronger pull towards the model-based action for the smallest budget: validation
    # return (seeds 100-102, 1,000 validation balls, exec's execution model) 58.3 % with
    # 3.0 against 47.3 % with the default 1.0 (README "Training the learning agents").
    actor_reg: 3.0
