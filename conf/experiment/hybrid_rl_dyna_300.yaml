# @package _global_
# Beyond the paper, a Table III row: the Hybrid RL agent (hybrid_rl, the paper's state and
# action) trained for 300 episodes with Dyna (td3.model_rollouts; ttrl/training/td3.py):
# after each batch, 64 other actions per real ball (the played one plus Gaussian noise) are
# played in the agent's own simulation of that ball (its identified world model, the ball
# launched from its own state estimate) and their predicted rewards join the replay
# buffer; 4 gradient steps per real ball. Evaluated on 1,000 balls (V-A).
#   python experiments/train.py +experiment=hybrid_rl_dyna_300 seed=0
# Chosen on validation balls (training seeds 100-102, the 1,000 validation balls of seed 7;
# RESULTS.md, session 6): return 84.8 % [85.5, 82.8, 86.1] (TD3 alone, hybrid_rl_300:
# 75.1 %); 32 rollouts 81.8 % (8 steps per ball 82.9 %, actor_reg 0.3 83.3 %), 128 rollouts
# 84.6 %; actor_reg 10 (hybrid_rl_300's) with 32 rollouts and 1 step 76.7 %.
defaults:
  - override /agent: hybrid_rl
train:
  episodes: 300
agent:
  td3:
    model_rollouts: 64
    updates_per_episode: 4
    # actor_reg: the TD3 default, 1.0 (hybrid_rl_300 sets 10)
    buffer_size: 100000   # (1 + 64) x 300 transitions fit: no real ball is evicted
