# TableTennisEnv (ttrl.envs, section V-A), read by ttrl.envs.EnvConfig.default() and composed
# by Hydra as the `env` group. SI units (m, s, m/s); angles in deg only where a key says _deg.
# Every field is documented in ttrl/envs/config.py; tests check this file equals those defaults.

backend: torch          # torch (batched, beyond the paper) | pybullet (reference simulator)
contact: analytic       # analytic: eq. (2) at the contact event | engine: PyBullet's response (pybullet only)
target: random          # random (training, V-A-1) | center (evaluation, V-A-2)
miss_if_infeasible: true  # an infeasible plan leaves the arm at rest: recorded as a miss

ball: {}                # BallModel overrides for the simulated ball (gravity, drag, k_table, k_racket, radius, mass)
predictor_ball: null    # BallModel overrides for the pred_* observation (null: the true ball)
planner: {}             # PlannerConfig overrides (min_hit_height, max_reach, safe, ...)
hit_point:              # select_hit_point for pred_*: horizon T_pred (III-B) and sample period [s]
  horizon: 1.5
  dt: 0.005

launch:                 # V-A-1; these ranges give launch speeds of mean 5.3 m/s, range ~[4.1, 7.2]
  start_x: [1.2, 1.6]   # m, opponent's side (table end at 1.37)
  start_y: [-0.4, 0.4]
  start_height: [0.1, 0.3]   # m above the table top
  bounce_x: [-0.8, -0.4]     # first bounce on the robot's half
  bounce_y: [-0.5, 0.5]
  bounce_time: [0.4, 0.6]    # s from launch, the paper's [400, 600] ms
  net_clearance: 0.02        # m, the incoming ball's bottom over the net top
  max_tries: 20

vision:                 # IV-A, II-B-2
  rate: 63.0            # Hz
  n_obs: 7
  noise_std: 0.002      # m, Gaussian, per coordinate
  # s, last frame -> stroke start, measured, not assumed: the camera pipeline after the
  # frame's mid-exposure (IV-A: half the 6.5 ms exposure + 12 ms grab + 3.5 ms detection =
  # 18.75 ms) plus one ball's decision time (7 positions -> estimate, hit point, action,
  # plan_swing at B = 1), p50 19.35 ms CPU time on one core (p99 30.3 ms;
  # benchmarks/bench_decision.py, 300 balls): 38.1 ms. conf/env/ideal.yaml: 0.
  latency: 0.0381
  dropout: 0.0          # probability a frame is lost
  first_frame: [0.0, 0.015873015873015872]  # s after launch (camera phase, one period)
  order: [1, 1, 2]      # estimate_state polynomial orders x, y, z

tracking:               # IV-B: 200 Hz interpolation mode
  waypoint_rate: 200.0  # Hz
  interpolation: cubic  # cubic (Hermite, positions + velocities) | linear
  delay: 0.0            # s, dead time before the first waypoint
  time_constant: 0.005  # s, first-order lag of the joints (0: exact tracking)
  saturate_speed: true  # closed-form model only (actuator off): a speed limiter on the stream

actuator:               # the motors' limits on the executed motion (ttrl/envs/actuator.py)
  enabled: true         # false: the closed-form lag above (conf/env/ideal.yaml)
  # Hz, integration of each joint: 2 substeps of the 200 Hz stream (within the limits the
  # joints follow the exact lag to 3e-6 rad at 400 Hz, 5e-7 at 1 kHz, 1.4e-5 at 200 Hz)
  rate: 400.0
  # s from rest to the speed limit at full acceleration: A_i = V_i / accel_time (V_i: the
  # robot's velocity_limits_deg_s, IV-B). The paper gives no torques or accelerations for its
  # motors. Assumption: 50 ms, i.e. A = 63-77 rad/s^2. Reasoning: the paper's safe planner
  # scales its swings for joint speed only and they ran on the real arm, so the motors must
  # deliver the accelerations of speed-limited swings; the safe model-based swings here need
  # at most 9.1 V/s (p50 6.8; 110 ms to full speed), so 50 ms leaves them a factor ~2, the
  # usual margin of a servo sized for its load. Not tuned to any table: the sweep over
  # 25 / 50 / 100 / 200 ms (and the ideal world) is in the README (Execution section).
  accel_time: 0.05
  stop_at_limits: true  # brake at the acceleration limit to stop on the position limits
  velocity_scale: 1.0   # the motors' real speed / the robot's limits (< 1: derated, unknown
                        # to the planner; conf/env/perturbed.yaml)

crash:                  # a stroke touching the table ends the episode as CRASH (ttrl/envs/crash.py)
  enabled: true
  link_radius: null     # m, links' radius around their centre lines (null: the robot's link_radius)
  check_rate: 1000.0    # Hz, finest samples near the table (coarser where no point can reach it)

reward:                 # III-C-3; weights are ours (the paper gives none)
  w_hit: 1.0
  w_net: 1.0
  w_height: 0.5
  w_land: 2.0
  w_distance: 2.0
  height_band: [0.05, 0.40]   # m, ball-centre clearance over the net top that earns +1
  height_tolerance: 0.20      # m outside the band where the term reaches -1
  distance_scale: 0.20        # m, d0 of d0 / (d0 + distance)

target_region:
  x: [0.3, 1.1]         # m, random targets on the opponent's half
  y: [-0.55, 0.55]
  center: [0.685, 0.0]  # evaluation target: middle of the opponent's half

action:                 # the env's Bounded action box, [p_h, phi_h, v_h, T_h], world frame
  pos_low: [-2.1, -1.0, 0.76]
  pos_high: [-0.5, 1.0, 1.8]
  rpy_limit_deg: [180.0, 180.0, 180.0]
  vel_limit: [6.0, 6.0, 6.0]  # m/s per axis
  time: [0.05, 1.5]           # s
  out_of_spec: reject         # reject (miss, arm stays) | clip; NaN/inf is always rejected
  tolerance: 1.0e-05

sim:
  dt: 0.001             # s, PyBullet step / torch continuous-collision resolution
  coarse_dt: 0.01       # s, torch ball samples and broad phase
  horizon: 1.6          # s from launch, longest incoming play
  post_hit_horizon: 1.5 # s, longest flight after the hit
  net_overhang: 0.1525  # m, net beyond each table side (ITTF)
  net_thickness: 0.004  # m, the net plate along x

pybullet:
  gui: false
  table_friction: 0.25  # engine contact mode only
  racket_friction: 0.3
  solver_iterations: 50
  camera:               # ttrl.envs.render.record_video
    width: 480
    height: 320
    fps: 100            # frames per simulated second
    distance: 2.4
    yaw_deg: -50.0
    pitch_deg: -22.0
    target: [-0.9, 0.0, 0.9]
