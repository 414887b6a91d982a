# Pure RL agent (section III-C-1; ttrl.agents.pure_rl), trained with TD3.
# State: b_init [m], bdot_init [m/s] (estimated from the 7 observations), b_tgt [m]: R^8.
# Action: policy output in [-1, 1]^10 = [p_h (3), |phi_h| (3), v_h (3), T_h (1)], each mapped
# affinely onto its box below, the Euler angles as magnitudes with forced signs.
name: pure_rl
kind: pure_rl
description: model-free TD3 on the estimated ball state

observation:   # (x - center) / scale; mean and spread of 500 launches of conf/env/default.yaml
  #        b_init x  y    z     bdot_init x  y    z     b_tgt x  y
  center: [0.93,  0.0,  1.12, -4.5,  0.0,  1.0,  0.69, 0.0]
  scale:  [0.10,  0.20, 0.06,  0.65, 0.85, 0.40, 0.23, 0.32]
action:
  pos_low: [-1.30, -0.75, 0.92]   # m, p_h box (world); covers the predicted hits of the
  pos_high: [-0.80, 0.75, 1.20]   # launch distribution, >= 15 cm above the table (III-D)
  time_range: [0.35, 0.95]        # s, T_h (predicted hits: 0.39-0.89)
  vel_low: [0.0, -1.0, -0.5]      # m/s, v_h box, world frame
  vel_high: [2.5, 1.0, 1.5]
  orientation:
    face_rpy_deg: home
    magnitude_low_deg: [0.0, 0.0, 0.0]     # elevation, azimuth, spin
    magnitude_high_deg: [40.0, 30.0, 45.0]
    signs: [positive, target_y, -target_y]  # III-C-1: signs forced to face the target

td3:   # overrides of ttrl.training.td3.TD3Config (the defaults); others: ++agent.td3.<key>=<value>
  # Pure RL keeps its earlier settings: the box centre is no prior here (a = 0 returns 7 %),
  # and the defaults chosen for the hybrid agent measured worse on validation balls (4k,
  # seed 100: 31.4 % return; README "Training the learning agents").
  actor_final_init: null          # torch's default initialisation of the output layer
  actor_reg: 0.0
  init_random_episodes: 200       # uniformly random warm-up balls
  learning_starts: 256            # first update once the buffer holds one batch
  explore_anneal_episodes: 4000   # noise scale 1.0 -> 0.5 over the Pure RL 4k budget
env_overrides: {}
