"""Settings of the table-tennis environment (section V-A): the schema of the ``env`` config
group (``env/base_env``, which ``conf/env/default.yaml`` selects), holding every default.

Every field is in SI units (m, s, m/s) and radians, except fields whose name ends in
``_deg``. :func:`EnvConfig.from_mapping` builds a config from a (possibly partial) dict or
Hydra ``DictConfig`` on top of the defaults (:func:`ttrl.config.structured`) and rejects
unknown keys and bad values by name.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import torch

from ttrl.config import structured
from ttrl.physics import BallModel
from ttrl.planning import PlannerConfig
from ttrl.vision.config import StereoConfig

Range = tuple[float, float]

BACKENDS = ("torch", "pybullet")
CONTACTS = ("analytic", "engine")
TARGETS = ("random", "center")
OUT_OF_SPEC = ("reject", "clip")
INTERPOLATIONS = ("cubic", "linear")
OBSERVATIONS = ("noise", "vision")
LAUNCH_SOURCES = ("bvp", "file")
FILE_FRAMES = ("deepmind", "world")


def _range(name: str, value: Any, *, lo: float = -math.inf, strict: bool = False) -> Range:
    """A finite ``(low, high)`` pair, ``low <= high`` (``<`` if strict) and ``low >= lo``."""
    try:
        a, b = (float(v) for v in value)
    except (TypeError, ValueError) as err:
        raise ValueError(f"{name}: expected [low, high], got {value!r}") from err
    if not (math.isfinite(a) and math.isfinite(b)) or a > b or (strict and a == b) or a < lo:
        raise ValueError(f"{name}: expected finite low <= high (low >= {lo}), got {value!r}")
    return a, b


def _positive(name: str, value: Any, *, allow_zero: bool = False) -> float:
    try:
        v = float(value)
    except (TypeError, ValueError) as err:
        raise ValueError(f"{name}: expected a number, got {value!r}") from err
    if not math.isfinite(v) or v < 0 or (v == 0 and not allow_zero):
        raise ValueError(
            f"{name}: expected a finite number {'>=' if allow_zero else '>'} 0, got {value!r}"
        )
    return v


def _choice(name: str, value: Any, choices: tuple[str, ...]) -> str:
    if value not in choices:
        raise ValueError(f"{name}: expected one of {list(choices)}, got {value!r}")
    return str(value)


@dataclass
class LaunchConfig:
    """Ball launch of section V-A-1: a random start on the opponent's side and the initial
    velocity (``ttrl.physics.solve_bvp``) that makes the first bounce land on the robot's
    half after a random time. The ranges reproduce the paper's evaluation speeds (mean
    5.3 m/s, range [4.0, 7.1]); benchmarks/bench_envs.py prints the distribution.

    Attributes:
        start_x, start_y: launch position ranges, world frame [m] (x > 0: opponent's side).
        start_height: launch height above the table top [m].
        bounce_x, bounce_y: first-bounce point ranges on the robot's half [m].
        bounce_time: time from launch to the first bounce [s]; the paper's [0.4, 0.6].
        net_clearance: the incoming ball's bottom passes at least this far over the net [m];
            launches that would touch the net are drawn again.
        max_tries: redraws of launches that fail the BVP or the net check.
        spin_top, spin_side: the launch spin (beyond the paper), uniform in these ranges
            [rad/s]: topspin about the horizontal axis across the launch velocity (> 0: the
            ball's top turns forwards; < 0 backspin) and sidespin about +z. (0, 0) both (the
            default) launch spinless balls exactly as before. A spinning ball flies by
            ``env.ball``'s ``lift`` (Magnus) and bounces by its friction contact; the aim
            (first bounce point and time) holds for the spinning flight too.
        source: ``bvp`` (section V-A-1, the ranges above) or ``file``: balls drawn (with
            replacement) from measured states in ``file``, launched as measured (position,
            velocity, spin where the human's racket left them; the spin ranges unused).
        file: the measured states (``source: file``): a JSON list of records with
            ``pos_x/y/z`` [m], ``vel_x/y/z`` [m/s], ``w_vel_x/y/z`` [rad/s]; a relative path
            is looked up in the shared data folder (``$TTRL_DATA_DIR`` or
            ``../shared/data``), e.g. ``human-ball-states/serves.json``.
        file_frame: the records' frame: ``deepmind`` (serves.json's: origin at the table
            top's centre, y along the table towards the server; converted by
            :func:`ttrl.physics.data.load_ball_states`) or ``world`` (ours).
        file_rows: the fraction of the file's records drawn from, in file order (e.g.
            ``[0, 0.5]`` to train and ``[0.5, 1]`` to evaluate on different serves).
    """

    start_x: Range = (1.2, 1.6)
    start_y: Range = (-0.4, 0.4)
    start_height: Range = (0.1, 0.3)
    bounce_x: Range = (-0.8, -0.4)
    bounce_y: Range = (-0.5, 0.5)
    bounce_time: Range = (0.4, 0.6)
    net_clearance: float = 0.02
    max_tries: int = 20
    spin_top: Range = (0.0, 0.0)
    spin_side: Range = (0.0, 0.0)
    source: str = "bvp"
    file: str | None = None
    file_frame: str = "deepmind"
    file_rows: Range = (0.0, 1.0)

    @property
    def spinning(self) -> bool:
        """True when launches may carry a spin (a spin range or the file source)."""
        return self.source == "file" or self.spin_top != (0.0, 0.0) or self.spin_side != (0.0, 0.0)

    def __post_init__(self) -> None:
        self.spin_top = _range("launch.spin_top", self.spin_top)
        self.spin_side = _range("launch.spin_side", self.spin_side)
        self.source = _choice("launch.source", self.source, LAUNCH_SOURCES)
        self.file_frame = _choice("launch.file_frame", self.file_frame, FILE_FRAMES)
        self.file_rows = _range("launch.file_rows", self.file_rows, lo=0.0, strict=True)
        if self.file_rows[1] > 1.0:
            raise ValueError(f"launch.file_rows: fractions in [0, 1], got {self.file_rows!r}")
        if self.source == "file" and not self.file:
            raise ValueError("launch.file: source 'file' needs a file of measured ball states")
        if self.file is not None and not isinstance(self.file, str):
            raise ValueError(f"launch.file: expected a path or null, got {self.file!r}")
        for name in ("start_x", "start_y", "bounce_x", "bounce_y"):
            setattr(self, name, _range(f"launch.{name}", getattr(self, name)))
        self.start_height = _range("launch.start_height", self.start_height, lo=0.0)
        self.bounce_time = _range("launch.bounce_time", self.bounce_time, lo=0.0)
        if self.bounce_time[0] <= 0:
            raise ValueError("launch.bounce_time: must be > 0")
        if self.start_x[0] <= 0:
            raise ValueError("launch.start_x: the ball starts on the opponent's side (x > 0)")
        if self.bounce_x[1] >= 0:
            raise ValueError("launch.bounce_x: the first bounce is on the robot's half (x < 0)")
        self.net_clearance = _positive("launch.net_clearance", self.net_clearance, allow_zero=True)
        if not isinstance(self.max_tries, int) or self.max_tries < 1:
            raise ValueError(f"launch.max_tries: expected an int >= 1, got {self.max_tries!r}")


@dataclass
class VisionConfig:
    """The observation model of the vision system (section IV-A, II-B-2).

    Attributes:
        rate: ball positions per second (63 Hz: 12 ms grab + 3.5 ms detection) [Hz].
        n_obs: positions fed to ``estimate_state`` (the paper's 7).
        noise_std: Gaussian noise on each coordinate of each position [m].
        latency: time from the last frame to the start of the stroke [s]: the camera
            pipeline after the exposure and the decision (estimate, hit point, plan); the
            value and its measurement are in the field's comment below. ``pred_hit_time``
            and the action's ``T_h`` count from the stroke start (last frame + latency).
        dropout: probability that a frame has no detection; the first ``n_obs`` detected
            frames are used, so the window gets longer.
        first_frame: time of the first frame after the launch, drawn uniformly [s]
            (the camera's phase relative to the launch).
        order: polynomial orders (x, y, z) of the state estimate (II-B-2: 1, 1, 2).
        noise_std_xyz: per-axis noise (x, y, z) [m] replacing ``noise_std`` when set: the
            stereo pipeline's errors are larger along the cameras' depth (null: isotropic
            ``noise_std``; ``conf/env/vision_noise.yaml`` holds the measured values).
    """

    rate: float = 63.0  # Hz
    n_obs: int = 7
    noise_std: float = 0.002  # m, Gaussian, per coordinate
    # s, last frame -> stroke start, measured, not assumed: the camera pipeline after the
    # frame's mid-exposure (IV-A: half the 6.5 ms exposure + 12 ms grab + 3.5 ms detection =
    # 18.75 ms) plus one ball's decision time (7 positions -> estimate, hit point, action,
    # plan_swing at B = 1), p50 19.35 ms CPU time on one core (p99 30.3 ms;
    # benchmarks/bench_decision.py, 300 balls): 38.1 ms. conf/env/ideal.yaml: 0.
    latency: float = 0.0381
    dropout: float = 0.0
    first_frame: Range = (0.0, 1.0 / 63.0)
    order: tuple[int, int, int] = (1, 1, 2)
    noise_std_xyz: tuple[float, float, float] | None = None

    def __post_init__(self) -> None:
        self.rate = _positive("vision.rate", self.rate)
        if self.noise_std_xyz is not None:
            try:
                xyz = tuple(float(v) for v in self.noise_std_xyz)
            except (TypeError, ValueError) as err:
                raise ValueError("vision.noise_std_xyz: expected 3 numbers or null") from err
            if len(xyz) != 3 or not all(math.isfinite(v) and v >= 0 for v in xyz):
                raise ValueError(
                    "vision.noise_std_xyz: expected 3 finite numbers >= 0, got "
                    f"{self.noise_std_xyz!r}"
                )
            self.noise_std_xyz = xyz  # type: ignore[assignment]
        if not isinstance(self.n_obs, int) or self.n_obs < 3:
            raise ValueError(f"vision.n_obs: expected an int >= 3, got {self.n_obs!r}")
        self.noise_std = _positive("vision.noise_std", self.noise_std, allow_zero=True)
        self.latency = _positive("vision.latency", self.latency, allow_zero=True)
        d = float(self.dropout)
        if not 0.0 <= d < 1.0:
            raise ValueError(
                f"vision.dropout: expected a probability in [0, 1), got {self.dropout!r}"
            )
        self.dropout = d
        self.first_frame = _range("vision.first_frame", self.first_frame, lo=0.0)
        order = tuple(int(o) for o in self.order)
        if len(order) != 3 or min(order) < 1 or self.n_obs <= max(order):
            raise ValueError(f"vision.order: expected 3 ints >= 1 below n_obs, got {self.order!r}")
        self.order = order  # type: ignore[assignment]


@dataclass
class TrackingConfig:
    """How the arm follows the planned waypoint stream (section IV-B: 200 Hz interpolation
    mode). The reference is the ``SwingPlan`` sampled at ``waypoint_rate`` and interpolated
    between waypoints, delayed by ``delay``; the joints follow it through a first-order lag
    ``tau qd = r - q`` (``time_constant`` 0: perfect tracking of the interpolated reference).

    Attributes:
        waypoint_rate: controller rate [Hz].
        interpolation: ``cubic`` (Hermite on waypoint positions and velocities, the
            controller's feed-forward) or ``linear`` (positions only).
        delay: dead time from the plan start to the first waypoint being executed [s].
        time_constant: first-order tracking lag tau [s].
        saturate_speed: the motors cannot turn faster than the arm's velocity limits: the
            waypoint stream is rate-limited to them (a plan within the limits, every plan
            of the safe planner, is unchanged; plans of ``planner.safe: false`` fall behind,
            as on the real arm).
    """

    waypoint_rate: float = 200.0
    interpolation: str = "cubic"
    delay: float = 0.0
    time_constant: float = 0.005
    saturate_speed: bool = True

    def __post_init__(self) -> None:
        self.waypoint_rate = _positive("tracking.waypoint_rate", self.waypoint_rate)
        self.interpolation = _choice("tracking.interpolation", self.interpolation, INTERPOLATIONS)
        self.delay = _positive("tracking.delay", self.delay, allow_zero=True)
        self.time_constant = _positive(
            "tracking.time_constant", self.time_constant, allow_zero=True
        )
        if not isinstance(self.saturate_speed, bool):
            raise ValueError(
                f"tracking.saturate_speed: expected true or false, got {self.saturate_speed!r}"
            )


@dataclass
class ActuatorConfig:
    """The motors' limits on the executed motion (:mod:`ttrl.envs.actuator`): what a real
    joint does with a command it cannot follow. Off (``enabled: false``, the idealised world
    of ``conf/env/ideal.yaml``), the joints follow the 200 Hz reference through the exact
    first-order lag of :class:`TrackingConfig` (and its speed limiter).

    On, each joint is integrated at ``rate`` with piecewise-constant acceleration: the
    first-order lag's velocity command (``tracking.time_constant``) clipped to the joint's
    speed limit (the robot's ``velocity_limits_deg_s``, IV-B), reached at most at the joint's
    acceleration limit ``A_i = V_i / accel_time``, and braked so that the joint stops on its
    position limit instead of passing it. A lagging joint catches up only as fast as these
    limits allow.

    Attributes:
        enabled: apply the motor model (False: the closed-form lag of ``tracking``).
        rate: integration rate [Hz], a multiple of ``tracking.waypoint_rate``.
        accel_time: time a joint takes from rest to its speed limit at full acceleration
            [s]; the acceleration limits are ``V_i / accel_time``. The paper gives no motor
            torques or accelerations; the assumption and its sensitivity sweep are in
            the field's comment below and the README. An arm whose motors' limits are known
            (``robot.acceleration_limits_deg_s2``) uses those instead.
        stop_at_limits: brake (at the acceleration limit) so that no joint passes its
            position limit; False: position limits are not enforced by the motor model.
        velocity_scale: the speed the motors really reach, as a fraction of the robot's
            limits (1: as rated). Below 1 the world's motors are slower than the planner
            believes (a derated arm: a worn or hot motor, a lower supply voltage); the
            acceleration limits scale with it. ``robot.velocity_scale`` instead changes
            the limits the planner knows as well.
    """

    enabled: bool = True
    # Hz, integration of each joint: 2 substeps of the 200 Hz stream (within the limits the
    # joints follow the exact lag to 3e-6 rad at 400 Hz, 5e-7 at 1 kHz, 1.4e-5 at 200 Hz)
    rate: float = 400.0
    # s from rest to the speed limit at full acceleration: A_i = V_i / accel_time (V_i: the
    # robot's velocity_limits_deg_s, IV-B). The paper gives no torques or accelerations for its
    # motors. Assumption: 50 ms, i.e. A = 63-77 rad/s^2. Reasoning: the paper's safe planner
    # scales its swings for joint speed only and they ran on the real arm, so the motors must
    # deliver the accelerations of speed-limited swings; the safe model-based swings here need
    # at most 9.1 V/s (p50 6.8; 110 ms to full speed), so 50 ms leaves them a factor ~2, the
    # usual margin of a servo sized for its load. Not tuned to any table: the sweep over
    # 25 / 50 / 100 / 200 ms (and the ideal world) is in the README (Execution section).
    accel_time: float = 0.05
    stop_at_limits: bool = True
    # the motors' real speed / the robot's rated limits (< 1: a derated arm that the planner
    # does not know about; conf/env/perturbed.yaml)
    velocity_scale: float = 1.0

    def __post_init__(self) -> None:
        for name in ("enabled", "stop_at_limits"):
            if not isinstance(getattr(self, name), bool):
                raise ValueError(
                    f"actuator.{name}: expected true or false, got {getattr(self, name)!r}"
                )
        self.rate = _positive("actuator.rate", self.rate)
        self.accel_time = _positive("actuator.accel_time", self.accel_time)
        self.velocity_scale = _positive("actuator.velocity_scale", self.velocity_scale)


@dataclass
class CrashConfig:
    """A stroke that touches the table crashes (:mod:`ttrl.envs.crash`): the episode ends as
    ``Termination.CRASH``, never a hit.

    Attributes:
        enabled: check the executed motion against the table (False: the arm passes through).
        link_radius: radius of the arm's links around their centre lines [m]; null: the
            robot's ``link_radius`` (its URDF cylinders). A link point over the table
            footprint closer than this to the table top touches it. The racket touches when
            its disc's lowest point is below the top over the footprint.
        check_rate: rate of the finest crash samples [Hz] (1 kHz: the PyBullet step),
            where a point may be within reach of the table (coarser elsewhere).
    """

    enabled: bool = True
    link_radius: float | None = None
    check_rate: float = 1000.0

    def __post_init__(self) -> None:
        if not isinstance(self.enabled, bool):
            raise ValueError(f"crash.enabled: expected true or false, got {self.enabled!r}")
        if self.link_radius is not None:
            self.link_radius = _positive("crash.link_radius", self.link_radius, allow_zero=True)
        self.check_rate = _positive("crash.check_rate", self.check_rate)


@dataclass
class RewardConfig:
    """The five reward terms of section III-C-3; the paper gives no weights, these are ours.

    ``r = w_hit hit + w_net passed_net + w_height h(net_height) + w_land returned
    + w_distance returned d0 / (d0 + distance)``, where ``h`` is 1 inside
    ``height_band`` and falls linearly to -1 at ``height_tolerance`` outside it.

    Attributes:
        w_hit, w_net, w_height, w_land, w_distance: term weights.
        height_band: good clearance of the ball centre over the net top [m].
        height_tolerance: distance outside the band at which the height term reaches -1 [m].
        distance_scale: d0 of the inverse-distance term [m] (the term is 0.5 at d = d0).
    """

    w_hit: float = 1.0
    w_net: float = 1.0
    w_height: float = 0.5
    w_land: float = 2.0
    w_distance: float = 2.0
    height_band: Range = (0.05, 0.40)
    height_tolerance: float = 0.20
    distance_scale: float = 0.20

    def __post_init__(self) -> None:
        for name in ("w_hit", "w_net", "w_height", "w_land", "w_distance"):
            v = float(getattr(self, name))
            if not math.isfinite(v):
                raise ValueError(f"reward.{name}: expected a finite number, got {v!r}")
            setattr(self, name, v)
        self.height_band = _range("reward.height_band", self.height_band)
        self.height_tolerance = _positive("reward.height_tolerance", self.height_tolerance)
        self.distance_scale = _positive("reward.distance_scale", self.distance_scale)


@dataclass
class TargetConfig:
    """Landing target b_tgt on the opponent's half (V-A).

    Attributes:
        x, y: ranges of the random (training) target, world frame [m].
        center: the fixed evaluation target, the middle of the opponent's half [m].
    """

    x: Range = (0.3, 1.1)
    y: Range = (-0.55, 0.55)
    center: tuple[float, float] = (0.685, 0.0)

    def __post_init__(self) -> None:
        self.x = _range("target_region.x", self.x)
        self.y = _range("target_region.y", self.y)
        try:
            c = tuple(float(v) for v in self.center)
        except (TypeError, ValueError) as err:
            raise ValueError(f"target_region.center: expected [x, y], got {self.center!r}") from err
        if len(c) != 2 or not all(math.isfinite(v) for v in c):
            raise ValueError(
                f"target_region.center: expected 2 finite numbers, got {self.center!r}"
            )
        self.center = c  # type: ignore[assignment]

    def sample(self, n: int, generator: torch.Generator) -> torch.Tensor:
        """``[n, 2]`` float64 random (training) targets, uniform over ``x`` x ``y``."""
        u = torch.rand(n, 2, generator=generator, dtype=torch.float64)
        (x0, x1), (y0, y1) = self.x, self.y
        return torch.stack([x0 + (x1 - x0) * u[:, 0], y0 + (y1 - y0) * u[:, 1]], -1)


@dataclass
class ActionConfig:
    """The env-level action box: ``[p_h (3), phi_h (3), v_h (3), T_h (1)]``, world frame.

    Attributes:
        pos_low, pos_high: hitting position box [m].
        rpy_limit_deg: |roll|, |pitch|, |yaw| bounds [deg].
        vel_limit: |v_h| bound per axis [m/s].
        time: hitting time range [s].
        out_of_spec: ``reject`` (the episode is a miss, the arm stays) or ``clip`` (clipped
            into the box and executed); either way ``info/invalid_action`` is set. Non-finite
            actions are always rejected.
        tolerance: slack on the bounds before an action counts as out of spec (float32
            rounding of policies that saturate at the bounds).
    """

    pos_low: tuple[float, float, float] = (-2.1, -1.0, 0.76)
    pos_high: tuple[float, float, float] = (-0.5, 1.0, 1.8)
    rpy_limit_deg: tuple[float, float, float] = (180.0, 180.0, 180.0)
    vel_limit: tuple[float, float, float] = (6.0, 6.0, 6.0)
    time: Range = (0.05, 1.5)
    out_of_spec: str = "reject"
    tolerance: float = 1e-5

    def __post_init__(self) -> None:
        for name in ("pos_low", "pos_high", "rpy_limit_deg", "vel_limit"):
            try:
                v = tuple(float(x) for x in getattr(self, name))
            except (TypeError, ValueError) as err:
                raise ValueError(f"action.{name}: expected 3 numbers") from err
            if len(v) != 3 or not all(math.isfinite(x) for x in v):
                raise ValueError(f"action.{name}: expected 3 finite numbers, got {v!r}")
            setattr(self, name, v)
        if any(lo >= hi for lo, hi in zip(self.pos_low, self.pos_high, strict=True)):
            raise ValueError("action.pos_low must be below action.pos_high")
        if any(v <= 0 for v in (*self.rpy_limit_deg, *self.vel_limit)):
            raise ValueError("action.rpy_limit_deg and action.vel_limit must be > 0")
        self.time = _range("action.time", self.time, lo=0.0, strict=True)
        self.out_of_spec = _choice("action.out_of_spec", self.out_of_spec, OUT_OF_SPEC)
        self.tolerance = _positive("action.tolerance", self.tolerance, allow_zero=True)

    def bounds(self) -> tuple[list[float], list[float]]:
        """(low [10], high [10]) in SI units and radians."""
        rpy = [math.radians(v) for v in self.rpy_limit_deg]
        low = [*self.pos_low, *(-v for v in rpy), *(-v for v in self.vel_limit), self.time[0]]
        high = [*self.pos_high, *rpy, *self.vel_limit, self.time[1]]
        return low, high


@dataclass
class SimConfig:
    """Time resolution and length of a simulated episode.

    Attributes:
        dt: fine step [s]: PyBullet's physics step and the torch backend's continuous
            collision resolution (1 ms holds a 20 m/s racket-ball contact, pybullet.md).
        coarse_dt: the torch backend's ball and broad-phase sample period [s].
        horizon: longest time from launch to the end of the incoming ball's play [s].
        post_hit_horizon: longest flight after the hit before the episode times out [s].
        net_overhang: how far the net extends beyond each side of the table [m] (ITTF:
            15.25 cm); a ball passing outside it does not touch the net.
        net_thickness: the net's extent along x [m] (a thin plate at x = 0).
    """

    dt: float = 0.001
    coarse_dt: float = 0.01
    horizon: float = 1.6
    post_hit_horizon: float = 1.5
    net_overhang: float = 0.1525
    net_thickness: float = 0.004

    def __post_init__(self) -> None:
        self.net_overhang = _positive("sim.net_overhang", self.net_overhang, allow_zero=True)
        self.net_thickness = _positive("sim.net_thickness", self.net_thickness)
        for name in ("dt", "coarse_dt", "horizon", "post_hit_horizon"):
            setattr(self, name, _positive(f"sim.{name}", getattr(self, name)))
        ratio = self.coarse_dt / self.dt
        if ratio < 1 or abs(ratio - round(ratio)) > 1e-6:
            raise ValueError("sim.coarse_dt must be an integer multiple of sim.dt")


# Video camera of the PyBullet world: the robot's half seen from its right-hand side.
_CAMERA: dict[str, Any] = {
    "width": 480,
    "height": 320,
    "fps": 100,
    "distance": 2.4,
    "yaw_deg": -50.0,
    "pitch_deg": -22.0,
    "target": [-0.9, 0.0, 0.9],
}


@dataclass
class PyBulletConfig:
    """PyBullet world settings (backend ``pybullet``), see shared/reference/pybullet.md.

    Attributes:
        gui: open the GUI (one per process) instead of DIRECT.
        table_friction, racket_friction: Coulomb friction in ``engine`` contact mode.
        solver_iterations: PyBullet's numSolverIterations.
        camera: video settings for :func:`ttrl.envs.render.record_video`: ``width``,
            ``height`` [px], ``fps`` (frames per simulated second), ``distance`` [m],
            ``yaw_deg``, ``pitch_deg``, ``target`` [m].
    """

    gui: bool = False
    table_friction: float = 0.25
    racket_friction: float = 0.3
    solver_iterations: int = 50
    camera: dict[str, Any] = field(default_factory=lambda: dict(_CAMERA))

    def __post_init__(self) -> None:
        self.gui = bool(self.gui)
        for name in ("table_friction", "racket_friction"):
            setattr(self, name, _positive(f"pybullet.{name}", getattr(self, name), allow_zero=True))
        if not isinstance(self.solver_iterations, int) or self.solver_iterations < 1:
            raise ValueError("pybullet.solver_iterations: expected an int >= 1")
        if not isinstance(self.camera, Mapping) or set(self.camera) - set(_CAMERA):
            raise ValueError(f"pybullet.camera: expected a mapping with keys {sorted(_CAMERA)}")
        self.camera = {**_CAMERA, **dict(self.camera)}


@dataclass
class EnvConfig:
    """All settings of :class:`ttrl.envs.TableTennisEnv`.

    Attributes:
        backend: ``torch`` (batched, default) or ``pybullet`` (the reference simulator).
        contact: ``analytic`` (eq. 2 at the contact event, both backends) or ``engine``
            (PyBullet's own contact response; pybullet backend only).
        target: ``random`` (training) or ``center`` (evaluation) landing target.
        miss_if_infeasible: an infeasible plan leaves the arm at rest and the episode is
            recorded as a miss (no credit for a ball that bounces off the resting racket).
        ball: overrides of :class:`ttrl.physics.BallModel` for the simulated (true) ball.
        predictor_ball: overrides for the model behind the ``pred_*`` observation
            (``None``: the true model; set it to study model mismatch).
        planner: overrides of :class:`ttrl.planning.PlannerConfig`.
        hit_point: ``horizon`` and ``dt`` [s] of ``select_hit_point`` for ``pred_*``.
        observation: how the ball is observed: ``noise`` (default; Gaussian noise on the true
            positions, :mod:`ttrl.envs.vision_model`) or ``vision`` (the frames are rendered and
            go through the stereo pipeline of :mod:`ttrl.vision`: detect, triangulate, track).
        stereo: the pipeline of ``observation: vision`` (:class:`ttrl.vision.StereoConfig`).
    """

    backend: str = "torch"
    contact: str = "analytic"
    target: str = "random"
    miss_if_infeasible: bool = True
    ball: dict[str, Any] = field(default_factory=dict)
    predictor_ball: dict[str, Any] | None = None
    planner: dict[str, Any] = field(default_factory=dict)
    hit_point: dict[str, float] = field(default_factory=lambda: {"horizon": 1.5, "dt": 0.005})
    launch: LaunchConfig = field(default_factory=LaunchConfig)
    vision: VisionConfig = field(default_factory=VisionConfig)
    tracking: TrackingConfig = field(default_factory=TrackingConfig)
    actuator: ActuatorConfig = field(default_factory=ActuatorConfig)
    crash: CrashConfig = field(default_factory=CrashConfig)
    reward: RewardConfig = field(default_factory=RewardConfig)
    target_region: TargetConfig = field(default_factory=TargetConfig)
    action: ActionConfig = field(default_factory=ActionConfig)
    sim: SimConfig = field(default_factory=SimConfig)
    pybullet: PyBulletConfig = field(default_factory=PyBulletConfig)
    observation: str = "noise"
    stereo: StereoConfig = field(default_factory=StereoConfig)

    def __post_init__(self) -> None:
        self.backend = _choice("backend", self.backend, BACKENDS)
        self.observation = _choice("observation", self.observation, OBSERVATIONS)
        self.contact = _choice("contact", self.contact, CONTACTS)
        self.target = _choice("target", self.target, TARGETS)
        if self.contact == "engine" and self.backend != "pybullet":
            raise ValueError(
                "contact: 'engine' needs backend 'pybullet' (the torch backend is analytic)"
            )
        self.miss_if_infeasible = bool(self.miss_if_infeasible)
        if set(self.hit_point) - {"horizon", "dt"}:
            raise ValueError(f"hit_point: known keys are horizon, dt; got {sorted(self.hit_point)}")
        self.hit_point = {
            "horizon": 1.5,
            "dt": 0.005,
            **{k: float(v) for k, v in self.hit_point.items()},
        }
        if self.actuator.enabled:
            sub = self.actuator.rate / self.tracking.waypoint_rate
            if sub < 1 or abs(sub - round(sub)) > 1e-6:
                raise ValueError(
                    "actuator.rate: expected an integer multiple of tracking.waypoint_rate "
                    f"({self.tracking.waypoint_rate} Hz), got {self.actuator.rate}"
                )
            if self.tracking.time_constant < 1.0 / self.actuator.rate:
                raise ValueError(
                    "tracking.time_constant: the motor model (actuator.enabled) integrates the "
                    f"lag at actuator.rate and needs it >= 1 / rate = {1.0 / self.actuator.rate} s,"
                    f" got {self.tracking.time_constant}"
                )
            if self.actuator.accel_time < 2.0 / self.actuator.rate:
                raise ValueError(
                    "actuator.accel_time: expected >= 2 / actuator.rate (a joint may not reach "
                    f"full speed within one step), got {self.actuator.accel_time}"
                )
        # Build the models once here so a bad override fails at construction, by name.
        self.ball_model()
        self.predictor_model()
        self.planner_config()

    # ------------------------------------------------------------------ derived objects
    def ball_model(self) -> BallModel:
        """The simulated (true) ball."""
        return _ball_model("ball", self.ball)

    def predictor_model(self) -> BallModel:
        """The ball model of the ``pred_*`` observation."""
        if self.predictor_ball is None:
            return self.ball_model()
        return _ball_model("predictor_ball", {**self.ball, **self.predictor_ball})

    def planner_config(self) -> PlannerConfig:
        """The planner settings of the episode's swings and of ``pred_*``."""
        known = {f.name for f in dataclasses.fields(PlannerConfig)} - {"table"}
        unknown = set(self.planner) - known
        if unknown:
            raise ValueError(f"planner: unknown fields {sorted(unknown)}; known: {sorted(known)}")
        kwargs = dict(self.planner)
        if "weights" in kwargs:
            kwargs["weights"] = tuple(float(w) for w in kwargs["weights"])
        try:
            return PlannerConfig(**kwargs)
        except (TypeError, ValueError) as err:
            raise ValueError(f"planner: {err}") from err

    # ------------------------------------------------------------------ construction
    @classmethod
    def from_mapping(cls, cfg: Mapping[str, Any] | None = None) -> EnvConfig:
        """An :class:`EnvConfig` from a (partial) mapping on top of the defaults.

        Accepts plain dicts and OmegaConf/Hydra ``DictConfig`` (resolved). Unknown keys
        raise ValueError naming the key.
        """
        return structured(cls, cfg, "env")

    @classmethod
    def default(cls) -> EnvConfig:
        """The default world (``conf/env/default.yaml`` selects it unchanged)."""
        return cls()

    def to_dict(self) -> dict[str, Any]:
        """A plain dict (YAML-able) of every field."""
        return dataclasses.asdict(self)


def _ball_model(name: str, overrides: Mapping[str, Any]) -> BallModel:
    known = {f.name for f in dataclasses.fields(BallModel)} - {"table"}
    if not isinstance(overrides, Mapping):
        raise ValueError(f"{name}: expected a mapping of BallModel fields")
    unknown = set(overrides) - known
    if unknown:
        raise ValueError(
            f"{name}: unknown BallModel fields {sorted(unknown)}; known: {sorted(known)}"
        )
    kwargs = {k: tuple(v) if isinstance(v, list | tuple) else v for k, v in overrides.items()}
    try:
        return BallModel(**kwargs)
    except (TypeError, ValueError) as err:
        raise ValueError(f"{name}: {err}") from err
