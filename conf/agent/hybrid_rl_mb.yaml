# Hybrid RL on the whole model-based action (beyond the paper; ttrl.agents.hybrid_rl): the
# state as hybrid_rl's, every part of the action an offset on what the model-based agent
# (conf/agent/model_based.yaml, timing-aware) would play, so the untrained policy plays it:
# p_h +- dpos_limit, T_h + dtime_range (as hybrid_rl), v_h +- vel_offset, world rpy
# +- rpy_offset_deg. The paper learns v_h and the orientation from scratch (hybrid_rl).
# `agent.observation.prior=true` also puts the model-based action (rpy, v_h, T_h minus the
# predicted T_h) and its swing's timing outcome in the state (R^20; residual policy learning
# conditions the residual on the base action); conf/experiment/hybrid_rl_mb_1500.yaml does.
#   python experiments/train.py agent=hybrid_rl_mb train.episodes=300
defaults:
  - hybrid_rl
  - /agent@action.prior.agent: model_based   # the prior's settings
  - _self_
name: hybrid_rl_mb
description: learned offsets on the whole model-based action (beyond the paper)
action:
  prior:
    kind: model_based
    vel_offset: [0.5, 0.5, 0.5]          # m/s, half-widths of the v_h offset
    rpy_offset_deg: [15.0, 15.0, 15.0]   # deg, half-widths of the roll-pitch-yaw offset
