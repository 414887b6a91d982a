# @package _global_
# Hybrid RL with the paper's literal Delta T_h range [50, 150] ms (III-C-2) instead of our
# centred window (see conf/agent/hybrid_rl.yaml).
#   python experiments/train.py +experiment=hybrid_rl_paper_dt
defaults:
  - override /agent: hybrid_rl
agent:
  action:
    dtime_range: [0.05, 0.15]
