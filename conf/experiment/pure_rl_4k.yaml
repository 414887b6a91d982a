# @package _global_
# Table III row: pure_rl trained for 4000 episodes, evaluated on 1,000 (V-A).
#   python experiments/train.py +experiment=pure_rl_4k seed=0
defaults:
  - override /agent: pure_rl
train:
  episodes: 4000
agent:
  td3:
    # Hindsight target relabelling (td3.relabel_targets; beyond the paper's TD3), chosen on
    # validation balls (training seeds 100-102, the 1,000 validation balls of seed 7;
    # RESULTS.md, session 7): return 75.1 % [76.4, 76.4, 72.4] with 4 relabelled copies per
    # ball against 61.9 % [71.2, 65.2, 49.4] without. Re-measured on the code of session 9's
    # Table III (RESULTS.md, session 10): 71.2 % [72.1, 76.0, 65.6] with them (seeds 100-104:
    # 73.6 %), without them the same 61.9 %.
    relabel_targets: 4
