# Hybrid RL agent (section III-C-2; ttrl.agents.hybrid_rl), trained with TD3.
# State: the model-based prediction (p_h [m], T_h [s], bdot_h [m/s]) and, when training with
# random targets (env.target: random), the target b_tgt [m]: R^9 (R^7 without the target).
# Action: policy output in [-1, 1]^10 = [Delta p_h (3), |phi_h| (3), v_h (3), Delta T_h (1)],
# mapped to the world HitAction [p_h + Delta p_h, phi_h, v_h, T_h + Delta T_h].
name: hybrid_rl
kind: hybrid_rl
description: learned offsets on the model-based hit, learned racket velocity and orientation

observation:   # (x - center) / scale; mean and spread of 500 launches of conf/env/default.yaml
  #        p_h x   y     z     T_h   bdot_h x  y    z     b_tgt x  y
  center: [-1.05, 0.0,  1.0,  0.57, -2.3,  0.0,  0.5,  0.69, 0.0]
  scale:  [0.06,  0.35, 0.05, 0.10,  0.35, 0.45, 0.63, 0.23, 0.32]
action:
  dpos_limit: [0.10, 0.10, 0.10]   # m, Delta p_h in +-10 cm per axis (III-C-2)
  # s, Delta T_h. The paper writes "[50, 150] ms"; taken literally (always 50-150 ms late) the
  # racket would reach the predicted point after the ball has passed it in our simulator,
  # where the predicted T_h is already the time the ball is there, so the default is a
  # window of the same 100 ms width centred on the prediction. [0.05, 0.15] is the literal
  # paper range (+experiment=hybrid_rl_paper_dt).
  dtime_range: [-0.05, 0.05]
  vel_low: [0.0, -1.0, -0.5]    # m/s, v_h box, world frame (model-based hits: x 1.0-1.9,
  vel_high: [2.5, 1.0, 1.5]     # |y| < 0.6, z 0.2-1.5)
  orientation:   # facing angles relative to R_face (ttrl/agents/racket.py), magnitudes learned
    face_rpy_deg: home
    magnitude_low_deg: [0.0, 0.0, 0.0]     # elevation, azimuth, spin
    magnitude_high_deg: [40.0, 30.0, 45.0]
    signs: [positive, target_y, -target_y]  # III-C-1: signs forced to face the target

td3: {}   # ttrl.training.td3.TD3Config holds every default (chosen for this agent on validation
          # runs, experiments/tune_rl.py); list here only what this agent overrides. Keys not
          # listed are set from the command line with ++agent.td3.<key>=<value>.
env_overrides: {}
