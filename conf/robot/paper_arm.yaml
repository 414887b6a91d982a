# The paper's custom-built 6-DoF arm (Sec. IV-B, Fig. 3, Table II): the `robot` config group
# of conf/config.yaml and conf/evaluate.yaml (override keys as robot.<key>=...), and
# ttrl.kinematics.Arm.default(). Lengths in m, angles in deg, speeds in deg/s.
name: paper_arm

# Standard DH, Table II: T_i = Rz(q_i + theta_offset_i) Tz(d_i) Tx(a_i) Rx(alpha_i).
# Each row: [d (m), theta_offset (deg), a (m), alpha (deg)].
dh:
  - [0.18,   0.0, 0.00, -90.0]  # 1 base yaw (vertical axis)
  - [0.00, -90.0, 0.50,   0.0]  # 2 shoulder pitch; q2 = 0: upper arm vertical
  - [0.00,   0.0, 0.07, -90.0]  # 3 elbow pitch; q3 = 0: forearm at 90 deg to the upper arm
  - [0.50,   0.0, 0.00,  90.0]  # 4 forearm roll
  - [0.08, -90.0, 0.00, -90.0]  # 5 wrist pitch; q5 = 90: flange along the forearm
  - [0.20,   0.0, 0.00,   0.0]  # 6 flange roll, about the racket normal (racket on the flange plate)

# Motor speed limits, Sec. IV-B (Eyoubot motors), symmetric +-.
velocity_limits_deg_s: [180.0, 180.0, 220.0, 220.0, 200.0, 200.0]
# Multiplier on every velocity limit above (> 0; 1 = the paper's motors). A study knob, not
# hardware: `python experiments/train.py robot.velocity_scale=0.8` (the Fig. 6 sweep).
velocity_scale: 1.0

# Joint position limits [lower, upper] (deg). The paper gives none; these are our choice
# for an arm of this build (hand-made aluminium links, cables through the joints) that
# covers the hitting workspace below (tests/kinematics/test_workspace.py checks it):
position_limits_deg:
  # 1 base yaw: the robot's half of the table spans about +-75 deg seen from the base;
  #   +-150 leaves room for back-swings and keeps the cable wrap under one turn.
  - [-150.0, 150.0]
  # 2 shoulder: upper arm from horizontal backwards to horizontal forwards; at +90 the
  #   elbow is 0.18 m above the table top (base at table height), so no table contact.
  - [-90.0, 90.0]
  # 3 elbow: the forearm is in line with the upper arm at q3 = -90 and folded back
  #   alongside it at +90 (0.07 m elbow offset); +75 keeps the two links' housings apart,
  #   -135 bends 45 deg past straight for over-the-head poses.
  - [-135.0, 75.0]
  # 4 forearm roll: +-170, a hollow-shaft motor with cables, no continuous rotation.
  - [-170.0, 170.0]
  # 5 wrist pitch: the flange is in line with the forearm at +90 and folded back onto it
  #   at -90; [-60, 150] allows 150 deg one way and 60 deg the other from straight,
  #   stopping 30 deg short of folding the racket onto the forearm.
  - [-60.0, 150.0]
  # 6 flange roll: one full turn. The joint only turns the racket about its normal, and
  #   the disc is symmetric, so every roll the planner may ask for must be reachable.
  - [-180.0, 180.0]

# Rest configuration between strokes (deg): upper arm vertical, forearm 45 deg below the
# horizontal, flange horizontal and pointing at the opponent. Racket centre at world
# (-0.997, 0.080, 1.136): 0.37 m in from the robot's end of the table (x = -1.37) and
# 0.38 m above the table top; racket normal = world +x, racket y axis = world +z
# (world rpy = (90, 0, 90) deg). Every joint is >= 30 deg from its limits (the elbow is
# the closest) and the wrist is 45 deg from its q5 = 90 singularity. An elbow 15 deg from
# its limit (the earlier home, q3 = 60) made ~22 % of model-based swings overshoot it
# (JOINT_LIMIT); with q3 = 45 the model-based agent's hit / return rates went from
# 78 / 40 % to 96 / 51 % (experiments/evaluate.py agent=model_based).
home_deg: [0.0, 0.0, 45.0, 0.0, 45.0, 0.0]

# Base frame (DH frame 0) in the world frame (ttrl.frames): behind the robot's table end
# (x = -1.37), at table-top height on a stand; x along world +x, z up.
base:
  position: [-1.60, 0.0, 0.76]
  rpy_deg: [0.0, 0.0, 0.0]

# Racket frame in DH frame 6: origin = racket centre (d6 = 0.2 m reaches it), z = racket
# normal = z6 (the blade's back is screwed onto the flange plate); the -90 deg turn about
# z puts the racket's y axis along DH x6, i.e. up at home, so the usual hitting
# orientations are far from the rpy singularity at pitch = +-90 deg.
racket_offset:
  position: [0.0, 0.0, 0.0]
  rpy_deg: [0.0, 0.0, -90.0]

racket:
  radius: 0.075    # m, blade ~15 cm across
  thickness: 0.01  # m

link_radius: 0.04  # m, URDF collision/visual cylinders

# Hitting workspace the limits are chosen to cover (racket centre, world frame), from the
# Sec. III-D safety checks: over the robot's half of the table, 0.15-0.6 m above the table
# top, <= 0.95 m from the base origin, racket normal within 45 deg of +x.
# tests/kinematics/test_arm_workspace.py checks IK from home on a grid of such poses:
# >= 0.45 m out from joint 1's axis, every pose facing +x and >= 99 % of the tilted ones are
# reachable (the misses: normals tilted 30-45 deg down, high over the table's centre line,
# where the 0.08 m wrist offset d5 leaves no solution); 0.35-0.45 m out >= 93 %, as the arm
# has to fold over its own base there. Within 0.35 m the racket would sit over the base.
workspace:
  max_radius: 0.95               # m from the base origin, III-D
  min_height_above_table: 0.15   # m, III-D
  max_height_above_table: 0.60   # m
  min_axis_distance: 0.35        # m, horizontal distance from joint 1's axis
  full_axis_distance: 0.45       # m, beyond it every pose facing +x is reachable
  max_normal_angle_deg: 45.0     # racket normal vs world +x
