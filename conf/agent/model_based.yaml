# Model-based agent (section III-B; ttrl.agents.model_based):
#   estimated ball state -> trajectory over T_pred (prediction.horizon) -> hitting point
#   closest to the racket at q_init among the safe post-bounce samples -> phi_bvp: outgoing
#   velocity reaching the target in T_tgt -> racket velocity and orientation by eq. (3).
# Timing-aware (beyond the paper, the Table III row): the agent knows the safe planner will
# stretch a swing beyond the joint speed limits by sigma and arrive sigma * T_h late, so it
# plans several hitting points along the predicted trajectory, runs the planner on them and
# takes the closest one whose swing needs no time scaling. The paper's agent:
# agent=model_based_paper.
# Angles in deg, speeds in m/s, times in s.
defaults:
  - /world_model@world_model: identified   # the agent's ball model (below); null: none
  - _self_

name: model_based
kind: model_based
description: physics prediction + BVP + eq. (3) + timing-aware hit choice, no learning

target_flight_time: 0.6   # s, T_tgt of phi_bvp (the paper gives none): 0.55-0.65 return most
                          # balls on the paper arm (0.45 and 0.75 clearly fewer)
# Blade spins about the normal tried after eq. (3) (beyond the paper): eq. (3) cannot see the
# spin of a frictionless racket, the agent keeps the one needing the shortest swing.
spin_candidates_deg: [-90, -75, -60, -45, -30, -15, 0, 15, 30, 45, 60, 75, 90]
# The agent's internal ball model (prediction, phi_bvp, K_r): identified from observed
# simulated balls by experiments/identify.py (conf/world_model/identified.yaml: C_d, K_table
# from noisy vision samples, K_r from simulated hits, standard gravity), not the simulator's
# constants; `world_model: null` (or agent.world_model=null): the env's predictor (the
# simulator's own ball, an idealised agent). Composed by Hydra from conf/world_model/.
ball_model: null          # BallModel overrides on top of the world model
prediction:               # the agent's hitting-point search (III-B)
  horizon: 1.5            # s, T_pred
  dt: 0.005               # s, sample period: the resolution of T_h
timing:                   # ttrl.agents.model_based.TimingConfig (chosen on validation balls, seed 7)
  aware: true             # false: the paper's agent (closest point whatever the time scaling)
  candidates: 1           # hitting times planned per ball (more: no gain on validation) ...
  window: [0.0, 0.0]      # ... over this range of the paper's T_h (fraction)
  flight_times: [0.6, 0.5, 0.4]  # s, T_tgt tried per hitting time, the preferred first
  aim_offsets: [[0.0, 0.0], [0.0, 0.3], [0.0, -0.3]]  # m, landing points tried (target first)
  tangential_speed: 2.0   # m/s, largest racket velocity along the face added to eq. (3)'s
  tangential_levels: 4    # refinements of its 5 x 5 grid search
  bisect_steps: 14        # resolution of a shortened T_h: T_h / 2^14 (~0.03 ms)
racket:                   # eq. (3) (the paper's bounds are not published; ours)
  # Orientation as facing angles (elevation, azimuth, spin) relative to R_face
  # (ttrl/agents/racket.py); `home`: the arm's home racket frame (normal towards +x).
  face_rpy_deg: home
  angle_low_deg: [-30.0, -60.0, -30.0]   # phi_m: elevation, azimuth, spin
  angle_high_deg: [60.0, 60.0, 30.0]     # phi_M
  vel_low: [-1.0, -1.5, -1.0]            # v_m, world frame
  vel_high: [3.0, 1.5, 2.0]              # v_M
  vel_reg: 1.0e-4   # weight of |v|^2: the slowest racket among eq. (3)'s equal minimisers
  spin_reg: 1.0e-4  # weight of spin^2 (rad^2)
  max_iter: 30      # Levenberg-Marquardt iterations
env_overrides: {}   # merged into the env config for this agent
