# The paper's custom-built 6-DoF arm (Sec. IV-B, Fig. 3, Table II), read by
# ttrl.kinematics.Arm.default(). Lengths in m, angles in deg, speeds in deg/s.
name: paper_arm

# Standard DH, Table II: T_i = Rz(q_i + theta_offset_i) Tz(d_i) Tx(a_i) Rx(alpha_i).
# Each row: [d (m), theta_offset (deg), a (m), alpha (deg)].
dh:
  - [0.18,   0.0, 0.00, -90.0]  # 1 base yaw (vertical axis)
  - [0.00, -90.0, 0.50,   0.0]  # 2 shoulder pitch; q2 = 0: upper arm vertical
  - [0.00,   0.0, 0.07, -90.0]  # 3 elbow pitch; q3 = 0: forearm at 90 deg to the upper arm
  - [0.50,   0.0, 0.00,  90.0]  # 4 forearm roll
  - [0.08, -90.0, 0.00, -90.0]  # 5 wrist pitch; q5 = 0: flange at 90 deg to the forearm
  - [0.20,   0.0, 0.00,   0.0]  # 6 flange roll (about the racket normal by default)

# Motor speed limits, Sec. IV-B (Eyoubot motors), symmetric +-.
velocity_limits_deg_s: [180.0, 180.0, 220.0, 220.0, 200.0, 200.0]

# Joint position limits [lower, upper] (deg). The paper gives none; these are our choice
# for an arm of this build (hand-made aluminium links, cables through the joints) that
# still covers the hitting workspace below (tests/kinematics check coverage):
position_limits_deg:
  # 1 base yaw: the table half facing the robot spans about +-75 deg from the base;
  #   +-150 leaves room for back-swings and keeps the cable wrap under one turn.
  - [-150.0, 150.0]
  # 2 shoulder: from upper arm horizontal backwards to horizontal forwards; at +90 the
  #   elbow is 0.18 m above the table top (base at table height), so no table contact.
  - [-90.0, 90.0]
  # 3 elbow: the arm is straight at q3 = -82 deg (atan(0.07/0.5) elbow offset) and folded
  #   flat at +98; +75 keeps ~23 deg between the links (housings clear), -135 allows
  #   bending past straight for over-the-head poses.
  - [-135.0, 75.0]
  # 4 forearm roll: +-170, a hollow-shaft motor with cables, no continuous rotation.
  - [-170.0, 170.0]
  # 5 wrist pitch: the flange lies along the forearm at +90 (straight) and folds back on it
  #   at -90; [-60, 150] = straight +-120 deg less 30 deg of clearance on the folding side.
  - [-60.0, 150.0]
  # 6 flange roll: +-170, as joint 4.
  - [-170.0, 170.0]

# Rest configuration between strokes (deg). Upper arm leaning back 5 deg, forearm 60 deg
# below horizontal, flange horizontal: racket centre at world (-1.11, 0.08, 1.05), i.e.
# 0.26 m over the robot's end of the table (x = -1.37) and 0.29 m above the table top,
# racket normal = world +x (towards the opponent). Every joint is >= 40 deg from its
# limits; the elbow is 57 deg from straight and the wrist 60 deg from the q5 = 90
# (flange along forearm) configuration, so the Jacobian is well conditioned.
home_deg: [0.0, -5.0, 65.0, 0.0, 30.0, 0.0]

# Base frame (DH frame 0) in the world frame (ttrl.frames): behind the robot's table end
# (x = -1.37), at table-top height on a stand; x along world +x, z up.
base:
  position: [-1.60, 0.0, 0.76]
  rpy_deg: [0.0, 0.0, 0.0]

# Racket frame in DH frame 6: origin = racket centre, z = racket normal.
racket_offset:
  position: [0.0, 0.0, 0.0]
  rpy_deg: [0.0, 0.0, 0.0]

racket:
  radius: 0.075    # m, blade ~15 cm across
  thickness: 0.01  # m

link_radius: 0.04  # m, URDF collision/visual cylinders

# Hitting workspace the limits are chosen to cover (racket centre, world frame):
# Sec. III-D safety checks (>= 0.15 m above the table, <= 0.95 m from the base) over the
# robot's half of the table, racket normal within 45 deg of +x.
workspace:
  max_radius: 0.95          # m from the base origin, III-D
  min_height_above_table: 0.15  # m, III-D
  x_range: [-1.37, -0.80]   # m, world; robot's table end to ~0.57 m in
  y_range: [-0.60, 0.60]    # m, world
  z_max: 1.40               # m, world
