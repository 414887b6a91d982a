"""The robot config (schema of the ``robot`` config group): the paper's custom-built 6-DoF
arm (Sec. IV-B, Fig. 3, Table II) is the default. ``conf/robot/paper_arm.yaml`` selects it;
another arm's file overrides what differs (``python experiments/train.py
robot.velocity_scale=0.8`` overrides one key). Lengths in m, angles in deg, speeds in deg/s.
:meth:`ttrl.kinematics.Arm.from_config` turns it into an :class:`~ttrl.kinematics.Arm`.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

# Standard DH, Table II: T_i = Rz(q_i + theta_offset_i) Tz(d_i) Tx(a_i) Rx(alpha_i).
# Each row: [d (m), theta_offset (deg), a (m), alpha (deg)].
PAPER_DH = (
    (0.18, 0.0, 0.00, -90.0),  # 1 base yaw (vertical axis)
    (0.00, -90.0, 0.50, 0.0),  # 2 shoulder pitch; q2 = 0: upper arm vertical
    (0.00, 0.0, 0.07, -90.0),  # 3 elbow pitch; q3 = 0: forearm at 90 deg to the upper arm
    (0.50, 0.0, 0.00, 90.0),  # 4 forearm roll
    (0.08, -90.0, 0.00, -90.0),  # 5 wrist pitch; q5 = 90: flange along the forearm
    (0.20, 0.0, 0.00, 0.0),  # 6 flange roll, about the racket normal (racket on the flange plate)
)

# Motor speed limits, Sec. IV-B (Eyoubot motors), symmetric +-.
PAPER_VELOCITY_LIMITS_DEG_S = (180.0, 180.0, 220.0, 220.0, 200.0, 200.0)

# Joint position limits [lower, upper] (deg). The paper gives none; these are our choice for
# an arm of this build (hand-made aluminium links, cables through the joints) that covers the
# hitting workspace below (tests/kinematics/test_arm_workspace.py checks it):
PAPER_POSITION_LIMITS_DEG = (
    # 1 base yaw: the robot's half of the table spans about +-75 deg seen from the base;
    #   +-150 leaves room for back-swings and keeps the cable wrap under one turn.
    (-150.0, 150.0),
    # 2 shoulder: upper arm from horizontal backwards to horizontal forwards; at +90 the
    #   elbow is 0.18 m above the table top (base at table height), so no table contact.
    (-90.0, 90.0),
    # 3 elbow: the forearm is in line with the upper arm at q3 = -90 and folded back
    #   alongside it at +90 (0.07 m elbow offset); +75 keeps the two links' housings apart,
    #   -135 bends 45 deg past straight for over-the-head poses.
    (-135.0, 75.0),
    # 4 forearm roll: +-170, a hollow-shaft motor with cables, no continuous rotation.
    (-170.0, 170.0),
    # 5 wrist pitch: the flange is in line with the forearm at +90 and folded back onto it
    #   at -90; [-60, 150] allows 150 deg one way and 60 deg the other from straight,
    #   stopping 30 deg short of folding the racket onto the forearm.
    (-60.0, 150.0),
    # 6 flange roll: one full turn. The joint only turns the racket about its normal, and
    #   the disc is symmetric, so every roll the planner may ask for must be reachable.
    (-180.0, 180.0),
)

# Rest configuration between strokes (deg; the paper does not give one). Every swing starts
# here at rest, so it sets how far each joint must travel to the hit within the joint speed
# limits. Chosen on training balls by experiments/rest_pose.py (the model-based agent,
# 1,000 balls of training seed 100; results/rest_pose/): among poses that keep the racket
# face of the model-based agent at rest (normal world +x, flange horizontal: q5 = 90 - q2 -
# q3), shoulder 10 deg forward and wrist at 35 deg returned 74.0 % of balls against 62.7 %
# for the earlier (0, 0, 45, 0, 45, 0) (validation balls, seed 7: 73.3 vs 63.3 %): the
# wrist waited 45 deg from where the hits need it (median q5 at the hit ~2 deg), which made
# it the joint that limited 75 % of on-time swings, and the shoulder 29 deg. Racket centre
# at world (-0.969, 0.080, 1.063): 0.40 m in from the robot's end of the table (x = -1.37)
# and 0.30 m above the table top; racket normal = world +x, racket y axis = world +z. Every
# joint is >= 30 deg from its limits (the elbow is the closest) and the wrist is 55 deg from
# its q5 = 90 singularity. The earlier pose: robot.home_deg=[0,0,45,0,45,0]. (Before it, an
# elbow 15 deg from its limit, q3 = 60, made ~22 % of model-based swings overshoot it.)
REST_POSE_DEG = (0.0, 10.0, 45.0, 0.0, 35.0, 0.0)


@dataclass
class PoseConfig:
    """A frame: ``position`` [m] and ``rpy_deg`` (R = Rz Ry Rx) [deg] in its parent."""

    position: list[float] = field(default_factory=lambda: [0.0, 0.0, 0.0])
    rpy_deg: list[float] = field(default_factory=lambda: [0.0, 0.0, 0.0])


@dataclass
class RacketDiscConfig:
    """The racket blade as a disc."""

    radius: float = 0.075  # m, blade ~15 cm across
    thickness: float = 0.01  # m


@dataclass
class WorkspaceConfig:
    """The hitting workspace the position limits are chosen to cover (racket centre, world
    frame), from the Sec. III-D safety checks: over the robot's half of the table, 0.15-0.6 m
    above the table top, <= 0.95 m from the base origin, racket normal within 45 deg of +x.
    Documentation of the limits, checked by tests/kinematics/test_arm_workspace.py: IK from
    home on a grid of such poses reaches every pose facing +x and >= 99 % of the tilted ones
    >= 0.45 m out from joint 1's axis (the misses: normals tilted 30-45 deg down, high over
    the table's centre line, where the 0.08 m wrist offset d5 leaves no solution); 0.35-0.45 m
    out >= 93 %, as the arm has to fold over its own base there. Within 0.35 m the racket
    would sit over the base. Not used by the arm or the planner (``ttrl.planning``'s
    ``PlannerConfig`` holds the checks)."""

    max_radius: float = 0.95  # m from the base origin, III-D
    min_height_above_table: float = 0.15  # m, III-D
    max_height_above_table: float = 0.60  # m
    min_axis_distance: float = 0.35  # m, horizontal distance from joint 1's axis
    full_axis_distance: float = 0.45  # m, beyond it every pose facing +x is reachable
    max_normal_angle_deg: float = 45.0  # racket normal vs world +x


@dataclass
class RobotConfig:
    """An arm as the ``robot`` config group describes it; the defaults are the paper's arm.

    Attributes:
        name: the robot's name (the URDF's).
        dh: standard DH rows ``[d m, theta_offset deg, a m, alpha deg]`` (Table II).
        velocity_limits_deg_s: ``[n]`` joint speed limits, symmetric +- [deg/s] (IV-B).
        velocity_scale: multiplier (> 0) on every velocity limit; 1 = the paper's motors. A
            study knob, not hardware (Fig. 6's sweep: ``robot.velocity_scale=0.8``).
        acceleration_limits_deg_s2: ``[n]`` the motors' acceleration limits [deg/s^2], from
            their data (a datasheet's peak torque over the joint's reflected inertia, or the
            slope of a measured full-speed step response), times ``velocity_scale`` (the
            same time to full speed); None: unknown (the paper gives none). Set, the safe
            planner time-scales its swings for them as for the speeds, and the simulated
            motors follow them (instead of ``env.actuator.accel_time``'s assumption).
        position_limits_deg: ``[n, 2]`` joint limits [deg] (ours, the paper gives none).
        home_deg: ``[n]`` rest configuration between strokes [deg].
        base: DH frame 0 in the world frame (:mod:`ttrl.frames`): behind the robot's table
            end (x = -1.37), at table-top height on a stand; x along world +x, z up.
        racket_offset: the racket frame in DH frame n: origin = racket centre (d6 = 0.2 m
            reaches it), z = racket normal = z6 (the blade's back is screwed onto the flange
            plate); the -90 deg turn about z puts the racket's y axis along DH x6, i.e. up at
            home, so the usual hitting orientations are far from the rpy singularity at pitch
            = +-90 deg.
        racket: the blade disc.
        link_radius: radius of the links' URDF collision/visual cylinders [m].
        joint_names: ``[n]`` names (None: ``joint_1 .. joint_n``).
        workspace: the hitting workspace the limits are chosen for (documentation).
    """

    name: str = "paper_arm"
    dh: list[Any] = field(default_factory=lambda: [list(r) for r in PAPER_DH])
    velocity_limits_deg_s: list[float] = field(
        default_factory=lambda: list(PAPER_VELOCITY_LIMITS_DEG_S)
    )
    velocity_scale: float = 1.0
    acceleration_limits_deg_s2: list[float] | None = None
    position_limits_deg: list[Any] = field(
        default_factory=lambda: [list(r) for r in PAPER_POSITION_LIMITS_DEG]
    )
    home_deg: list[float] = field(default_factory=lambda: list(REST_POSE_DEG))
    base: PoseConfig = field(
        default_factory=lambda: PoseConfig(position=[-1.60, 0.0, 0.76], rpy_deg=[0.0, 0.0, 0.0])
    )
    racket_offset: PoseConfig = field(
        default_factory=lambda: PoseConfig(position=[0.0, 0.0, 0.0], rpy_deg=[0.0, 0.0, -90.0])
    )
    racket: RacketDiscConfig = field(default_factory=RacketDiscConfig)
    link_radius: float = 0.04
    joint_names: list[str] | None = None
    workspace: WorkspaceConfig = field(default_factory=WorkspaceConfig)
