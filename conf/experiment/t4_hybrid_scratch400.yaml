# @package _global_
# Table IV (sim) row: Hybrid RL trained from scratch for 400 balls in the perturbed world,
# with the small-budget TD3 setting of hybrid_rl_300 (actor_reg 10.0, chosen on validation
# balls of the nominal world; not tuned here).
#   python experiments/train.py +experiment=t4_hybrid_scratch400 seed=0
defaults:
  - hybrid_rl_300
  - override /env: perturbed
  - _self_
train:
  episodes: 400
  env_batch: 10
