"""Settings of the robot package (``conf/robot/*.yaml``'s ``supervisor``, ``controller``,
``driver`` and ``camera`` blocks), as dataclasses with the checks of their values.

Units: SI (m, s, rad/s) in code; a key ending in ``_deg`` / ``_deg_s`` is in degrees.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, ClassVar, TypeVar

from ttrl.config import structured
from ttrl.config.checks import choice, integer, number, numbers

T = TypeVar("T")


class _Section:
    """A config section (its key ``section`` in ``conf/robot/hardware/*.yaml``)."""

    section: ClassVar[str]

    @classmethod
    def from_mapping(cls: type[T], cfg: Any) -> T:
        """``cls`` from a (partial) mapping, merged onto its defaults
        (``ttrl.config.structured``: a typo or a wrong type is an error naming
        ``section.key``)."""
        return structured(cls, cfg, cls.section)  # type: ignore[attr-defined]


class _Rated(_Section):
    """A section with a ``rate`` [Hz]."""

    rate: float

    @property
    def period(self) -> float:
        """Command period [s]."""
        return 1.0 / self.rate


@dataclass
class SupervisorConfig(_Rated):
    """What :class:`robot.supervisor.SafetySupervisor` lets through to the motors.

    The supervisor is the backstop, not the planner: its limits are those of physical
    contact and of the motors, a little looser than the planner's comfortable margins
    (``ttrl.planning.PlannerConfig``: 10 cm racket / 5 cm link table clearance), so a plan the
    planner accepts passes and a command that would touch something does not.

    Attributes:
        rate: command rate the step limit refers to [Hz] (the controller's 200 Hz).
        position_margin_deg: every joint stays this far inside the arm's position limits
            (``conf/robot/paper_arm.yaml``) [deg]; plans reaching closer are refused before
            they start, so the margin costs a missed ball, never an e-stop mid-swing.
        velocity_factor: the velocity feed-forward may reach this fraction of the joint
            speed limits (1: the motors' rated speeds, which time scaling keeps to).
        step_factor: largest change of a joint's command between two commands, as a
            fraction of its speed limit times the command period (1.1: the limit plus 10 %
            for the waypoints' sampling).
        max_tracking_error_deg: largest |measured - commanded| joint angle [deg]: a joint
            that lags or sticks trips it (the motors' 5 ms lag gives < 2 deg at full speed).
        max_measured_speed_factor: a measured joint speed above this times its limit stops
            the arm (a runaway joint or a corrupted reading).
        racket_table_clearance: racket centre above the table top while within the
            footprint grown by the racket radius [m]; the racket radius (7.5 cm), so the disc's
            rim cannot reach the table whatever its tilt.
        link_table_clearance: the same for every point of the links' centre lines [m]
            (checked every 2.5 cm, each widened by half that).
        floor_clearance: every checked point above the floor [m].
        base_radius: keep-out cylinder around joint 1's axis for the racket (plus the racket
            radius) and the forearm and wrist [m] (the shoulder and upper arm sit on it).
        base_height: its top above the base origin [m].
        max_reach: racket centre at most this far from the base origin [m]; the planner's
            95 cm hit-point limit plus the follow-through after the hit (III-D).
        vision_timeout: during a stroke, the longest time without a ball sample arriving [s]
            (50 ms: three frames of the paper's 63 Hz vision).
        feedback_timeout: the longest time without a joint-state reply while enabled [s].
        heartbeat_timeout: the longest gap between two supervisor ticks (the control loop
            is alive) [s]; the motor side has its own watchdog (``driver.watchdog``).
    """

    section: ClassVar[str] = "supervisor"

    rate: float = 200.0
    position_margin_deg: float = 1.0
    velocity_factor: float = 1.0
    step_factor: float = 1.1
    max_tracking_error_deg: float = 15.0
    max_measured_speed_factor: float = 1.25
    racket_table_clearance: float = 0.075
    link_table_clearance: float = 0.035
    floor_clearance: float = 0.05
    base_radius: float = 0.10
    base_height: float = 0.30
    max_reach: float = 1.15
    vision_timeout: float = 0.05
    feedback_timeout: float = 0.015
    heartbeat_timeout: float = 0.05

    def __post_init__(self) -> None:
        numbers(
            self,
            "supervisor",
            (
                "position_margin_deg",
                "racket_table_clearance",
                "link_table_clearance",
                "floor_clearance",
                "base_radius",
                "base_height",
            ),
            lo=0.0,
        )
        numbers(
            self,
            "supervisor",
            (
                "rate",
                "velocity_factor",
                "step_factor",
                "max_tracking_error_deg",
                "max_measured_speed_factor",
                "max_reach",
                "vision_timeout",
                "feedback_timeout",
                "heartbeat_timeout",
            ),
            lo=0.0,
            strict=True,
        )


@dataclass
class ControllerConfig(_Rated):
    """The 200 Hz waypoint streamer (section IV-B).

    Attributes:
        rate: control and waypoint rate [Hz] (the paper's 200 Hz interpolation mode).
        dry_run: plan and check every stroke but never enable the motors.
        start_tolerance_deg: a plan must start within this of the measured joint angles.
        overrun_factor: a loop iteration longer than this times the period is an overrun.
        settle_time: hold the rest pose at least this long after a stroke [s].
    """

    section: ClassVar[str] = "controller"

    rate: float = 200.0
    dry_run: bool = False
    start_tolerance_deg: float = 2.0
    overrun_factor: float = 1.5
    settle_time: float = 0.05

    def __post_init__(self) -> None:
        numbers(self, "controller", ("rate", "start_tolerance_deg"), lo=0.0, strict=True)
        self.overrun_factor = number("controller.overrun_factor", self.overrun_factor, lo=1.0)
        self.settle_time = number("controller.settle_time", self.settle_time, lo=0.0)
        if not isinstance(self.dry_run, bool):
            raise ValueError(f"controller.dry_run: expected a bool, got {self.dry_run!r}")


@dataclass
class DriverConfig(_Section):
    """The joint-motor bus (``robot.drivers.serial_arm``).

    Attributes:
        kind: ``serial`` (pyserial, the motors' bus) | ``loopback`` (the simulated bus of
            the tests) | ``twin`` (the PyBullet twin's bus).
        port: serial device or pyserial URL (``/dev/ttyUSB0``, ``COM3``, ``rfc2217://...``).
        baudrate: bits per second.
        timeout: longest wait for a reply frame [s].
        watchdog: the motor side stops when no frame arrived for this long [s]
            (sent to the motors on enable; the host's heartbeat keeps it fed).
        position_scale: joint angle units per rad on the wire (``protocol.py``).
        velocity_scale: joint speed units per rad/s on the wire.
    """

    section: ClassVar[str] = "driver"

    kind: str = "serial"
    port: str = "/dev/ttyUSB0"
    baudrate: int = 1_000_000
    timeout: float = 0.003
    watchdog: float = 0.05
    position_scale: float = 1.0e5
    velocity_scale: float = 1.0e4

    def __post_init__(self) -> None:
        choice("driver.kind", self.kind, ("serial", "loopback", "twin"))
        numbers(
            self,
            "driver",
            ("timeout", "watchdog", "position_scale", "velocity_scale"),
            lo=0.0,
            strict=True,
        )
        integer("driver.baudrate", self.baudrate, 1)


@dataclass
class CameraConfig(_Section):
    """One camera (``robot.drivers.camera``).

    Attributes:
        kind: ``opencv`` (``cv2.VideoCapture``: USB / V4L2 / a stream URL) | ``genicam``
            (an industrial camera through ``harvesters``, the optional extra
            ``pip install -e .[genicam]``) | ``replay`` (a recorded video) | ``twin``.
        source: device index (opencv), the GenTL producer ``.cti`` file (genicam) or the
            video file (replay).
        serial: GenICam camera serial number (empty: the first camera found).
        width, height: frame size [px] (the paper's 1280 x 800).
        fps: frame rate [Hz] (the paper's 83); a replay's timestamps without a sidecar file.
        exposure_us: exposure time [us] (the paper's 6.5 ms); 0 leaves the camera's own.
    """

    section: ClassVar[str] = "camera"

    kind: str = "opencv"
    source: str = "0"
    serial: str = ""
    width: int = 1280
    height: int = 800
    fps: float = 83.0
    exposure_us: float = 6500.0

    def __post_init__(self) -> None:
        choice("camera.kind", self.kind, ("opencv", "genicam", "replay", "twin"))
        self.fps = number("camera.fps", self.fps, lo=0.0, strict=True)
        self.exposure_us = number("camera.exposure_us", self.exposure_us, lo=0.0)
        integer("camera.width", self.width, 1)
        integer("camera.height", self.height, 1)
        self.source = str(self.source)


@dataclass
class TwinConfig(_Section):
    """The digital twin's cameras (``robot.twin``; ``driver.kind: twin``).

    Attributes:
        vision: ``render``: the two cameras of ``env.stereo`` render the PyBullet ball's frames
            (``ttrl.vision.FrameRenderer``: motion blur, sensor noise, a cluttered room) and
            they go through :class:`robot.vision.StereoSampler`, the real cameras' path;
            ``noise``: the ball's true positions with the vision noise model
            (``ttrl.envs.vision_model.observe``), several times faster.
    """

    section: ClassVar[str] = "twin"

    vision: str = "noise"

    def __post_init__(self) -> None:
        choice("twin.vision", self.vision, ("render", "noise"))


@dataclass
class HardwareConfig(_Section):
    """Everything of the hardware besides the arm's description (``conf/robot/*.yaml``,
    ``ttrl.kinematics``): the ``robot/hardware`` config group (``conf/robot/hardware/``)."""

    section: ClassVar[str] = "hardware"

    name: str = "serial"
    supervisor: SupervisorConfig = field(default_factory=SupervisorConfig)
    controller: ControllerConfig = field(default_factory=ControllerConfig)
    driver: DriverConfig = field(default_factory=DriverConfig)
    cameras: list[CameraConfig] = field(default_factory=list)
    twin: TwinConfig = field(default_factory=TwinConfig)


def register() -> None:
    """Store :class:`HardwareConfig` as ``robot/hardware/base_hardware`` in Hydra's
    ConfigStore (the files of ``conf/robot/hardware/`` select it), after ttrl's schemas
    (:func:`ttrl.training.store.register`); the robot entry points call it (ttrl's own store
    never imports robot)."""
    from hydra.core.config_store import ConfigStore
    from omegaconf import OmegaConf

    from ttrl.training.store import register as register_ttrl

    register_ttrl()

    node = OmegaConf.structured(HardwareConfig)
    ConfigStore.instance().store(group="robot/hardware", name="base_hardware", node=node)
