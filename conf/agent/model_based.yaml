# Model-based agent (section III-B; ttrl.agents.model_based):
#   estimated ball state -> trajectory over T_pred (prediction.horizon) -> hitting point
#   closest to the racket at q_init among the safe post-bounce samples -> phi_bvp: outgoing
#   velocity reaching the target in T_tgt -> racket velocity and orientation by eq. (3).
# Timing-aware (beyond the paper, the Table III row): the agent knows the safe planner will
# stretch a swing beyond the joint speed limits by sigma and arrive sigma * T_h late, so it
# plans several hitting points along the predicted trajectory, runs the planner on them and
# takes the closest one whose swing needs no time scaling. The paper's agent:
# agent=model_based_paper.
# Every key, its default and documentation: ttrl/agents/config.py (ModelBasedSettings,
# registered as agent/base_model_based); e.g. agent.timing.aware=false, agent.racket.max_iter=50.
defaults:
  - base_model_based
  # The agent's internal ball model (prediction, phi_bvp, K_r): identified from observed
  # simulated balls by experiments/identify.py (conf/world_model/identified.yaml: C_d, K_table
  # from noisy vision samples, K_r from simulated hits, standard gravity), not the simulator's
  # constants; `world_model: null` (or agent.world_model=null): the env's predictor (the
  # simulator's own ball, an idealised agent).
  - /world_model@world_model: identified
  - _self_

name: model_based
description: physics prediction + BVP + eq. (3) + timing-aware hit choice, no learning
