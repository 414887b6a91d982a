# A second world for Table IV in simulation (+experiment=table4_sim): the nominal world
# (conf/env/default.yaml) with what a real table, a real camera pair, a real arm and a
# human opponent change, each value with its source. Agents trained in the nominal world
# keep their nominal ball model (predictor_ball below; the model-based agent its
# conf/world_model/identified.yaml), as the paper's simulation-trained agents did on the
# real robot (V-B). python experiments/finetune.py checkpoint=<run> env=perturbed.
defaults:
  - default
  - _self_

ball:                   # the simulated (true) ball: the real balls' values
  # The 48 no-spin launcher balls of ../shared/data/ball-recordings/no_spin_robot_simple.hdf5
  # (MPI-IS, BSD-3) fitted with the spinless model in the recording's gravity frame
  # (ttrl.physics.fit_parameters; experiments/ball_data.py, the physics-only variant
  # `spinless_up_win_clock`, results/ball_data/spinless_up_win_clock.json: 24 fitting
  # flights, 24 bounces, 4.0 mm rms): C_d 0.1148 1/m (nominal 0.1414, Koc et al.; C_D = 0.47
  # gives 0.131), K_table x 0.597 (nominal 0.68), z -0.866 (nominal -0.88). The recording's
  # frame is tilted 2.4 deg against gravity; fitted in its own +z (results/ball_data/
  # spinless.json) the tilt read as a low drag, C_d 0.0872, K_table (0.548, -0.901), the
  # values this world used before 2026-12-21. y: the balls barely move across the table, so
  # they do not inform it: the nominal 0.72.
  drag: 0.1148
  k_table: [0.597, 0.72, -0.866]
predictor_ball:         # the pred_* observation keeps the nominal world's ball (default.yaml)
  drag: 0.1414
  k_table: [0.68, 0.72, -0.88]

launch:                 # a human's balls (V-B: "about 4 m/s during training and testing")
  # Hit from just behind the opponent's end line (x 1.37) rather than a launcher's fixed
  # spread, bouncing nearer the net and arriving later: launch speed mean 4.1 m/s, p5-p95
  # 3.7-4.6, range 3.4-5.1 (2,000 launches with this world's ball; nominal: 5.3, 4.1-7.2).
  start_x: [0.9, 1.3]
  bounce_x: [-0.7, -0.3]
  bounce_time: [0.5, 0.7]

vision:                 # two 1280x800 cameras on the ceiling (IV-A), seen from 2.5 m
  # m per coordinate. Assumption from the pinhole geometry: the table (3 m) across 1280 px
  # from ~2.5 m is 2.3 mm per pixel (focal length ~1070 px); a ball moving 5 m/s blurs
  # over 3.3 cm (14 px) in the 6.5 ms exposure, so its centroid is good to ~1 px, and
  # triangulating two views with a ~2 m baseline gives Z^2 / (b f) = 2.9 mm per pixel of
  # disparity along the viewing axis: 5 mm (nominal 2 mm, the lateral figure alone).
  noise_std: 0.005
  # Probability a frame has no detection (motion blur, the ball over a white line or in a
  # hand's shadow); assumption: 1 frame in 20.
  dropout: 0.05
  # s, last frame -> stroke start: the camera pipeline (IV-A: 18.75 ms after mid-exposure)
  # plus the decision's p99 instead of its p50 (30.3 ms, benchmarks/bench_decision.py; the
  # nominal 38.1 ms uses the median): a real stroke waits for the slow decisions too.
  latency: 0.049

tracking:               # the arm's PID tracking of the 200 Hz stream (IV-B)
  # s, dead time: one 200 Hz control period (the waypoint crosses the bus and the motor
  # driver's cycle before it acts); assumption, nominal 0.
  delay: 0.005
  # s, first-order lag with the racket's inertia on the wrist: twice the nominal 5 ms
  # (assumption; the paper gives no step response).
  time_constant: 0.010

actuator:
  # The motors reach 90 % of their rated speeds (IV-B's 180-220 deg/s) without the planner
  # knowing: a DC servo's speed is proportional to its supply voltage, and a 24 V supply
  # sagging by 10 % under a swing's current is common on a hobby-grade build; assumption.
  velocity_scale: 0.9
