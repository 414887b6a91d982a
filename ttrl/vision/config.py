"""Settings of the vision pipeline (section IV-A): cameras, detector, renderer, tracker.

:class:`StereoConfig` is the ``stereo`` section of the env schema (``ttrl.envs.EnvConfig``,
used when ``env.observation = vision``); alone it is built with
``ttrl.config.structured(StereoConfig, mapping, "stereo")``. Pixel quantities are in px,
times in s, lengths in m.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from ttrl.config.checks import integer as _int
from ttrl.config.checks import number as _num
from ttrl.config.checks import vector as _vec

# HSV thresholds (OpenCV ranges: H 0-179, S and V 0-255) of the two ITTF ball colours; the
# paper tuned its thresholds by hand (IV-A). Orange: hue 5-25 (BGR (0, 128, 255) is H 15);
# white: any hue, low saturation, bright.
HSV_PRESETS: dict[str, tuple[tuple[int, int, int], tuple[int, int, int]]] = {
    "orange": ((5, 120, 120), (25, 255, 255)),
    "white": ((0, 0, 170), (179, 60, 255)),
}
# Ball colours of the renderer (BGR), matching the presets.
BALL_BGR: dict[str, tuple[int, int, int]] = {"orange": (0, 128, 255), "white": (235, 235, 235)}
BACKGROUNDS = ("static", "mog2", "none")


@dataclass
class CameraSpec:
    """One simulated ceiling camera, built by :meth:`ttrl.vision.Camera.look_at`.

    The paper gives the resolution (1280x800) and that the cameras hang from the ceiling
    covering the whole table (IV-A), not their poses or lenses. Assumed: 3.0 m above the
    floor, 1.1 m to either side of the table's centre line, aimed at the table centre, and a
    focal length of 800 px (a 74 x 53 deg field of view) so that the table and the launch
    region (x up to 1.6 m, 0.5 m above the table) fit the image.

    Attributes:
        name: identifier.
        position: optical centre, world frame [m].
        target: point on the optical axis [m].
        focal_px: focal length [px].
        size: (width, height) [px].
        dist: OpenCV distortion (k1, k2, p1, p2, k3) of the rendered images.
    """

    name: str = "left"
    position: tuple[float, float, float] = (0.0, -1.1, 3.0)
    target: tuple[float, float, float] = (0.0, 0.0, 0.76)
    focal_px: float = 800.0
    size: tuple[int, int] = (1280, 800)
    dist: tuple[float, float, float, float, float] = (0.0, 0.0, 0.0, 0.0, 0.0)

    def __post_init__(self) -> None:
        p = f"cameras.{self.name}"
        self.position = _vec(f"{p}.position", self.position, 3)  # type: ignore[assignment]
        self.target = _vec(f"{p}.target", self.target, 3)  # type: ignore[assignment]
        self.focal_px = _num(f"{p}.focal_px", self.focal_px, lo=0.0, strict=True)
        w, h = _vec(f"{p}.size", self.size, 2)
        if w < 16 or h < 16 or w != int(w) or h != int(h):
            raise ValueError(f"{p}.size: expected integer (width, height) >= 16, got {self.size!r}")
        self.size = (int(w), int(h))
        self.dist = _vec(f"{p}.dist", self.dist, 5)  # type: ignore[assignment]


@dataclass
class BoardConfig:
    """The ChArUco calibration board (``cv2.aruco.CharucoBoard``): a chessboard whose white
    squares hold ArUco markers, so every corner is identified even when the board is seen
    partly or from opposite sides (a plain chessboard's corner order flips between the two
    facing ceiling cameras). Default: 7 x 5 squares of 12 cm (an 84 x 60 cm print, about
    40 px a square from 2 m at 800 px focal length). Its printed side is the board frame's
    -z side (OpenCV's convention): lying face up on the table, the frame's z points down.

    Attributes:
        squares: (columns, rows) of squares.
        square: side of a square [m].
        marker: side of a marker [m].
        dictionary: ArUco dictionary name (``cv2.aruco.DICT_*``).
    """

    squares: tuple[int, int] = (7, 5)
    square: float = 0.12
    marker: float = 0.09
    dictionary: str = "DICT_4X4_100"

    def __post_init__(self) -> None:
        c, r = _vec("board.squares", self.squares, 2)
        if c < 3 or r < 3 or c != int(c) or r != int(r):
            raise ValueError(f"board.squares: expected integers >= 3, got {self.squares!r}")
        self.squares = (int(c), int(r))
        self.square = _num("board.square", self.square, lo=0.0, strict=True)
        self.marker = _num("board.marker", self.marker, lo=0.0, strict=True)
        if self.marker >= self.square:
            raise ValueError(f"board.marker: must be smaller than board.square, got {self.marker}")
        if not str(self.dictionary).startswith("DICT_"):
            raise ValueError(
                f"board.dictionary: expected a cv2.aruco DICT_* name, got {self.dictionary!r}"
            )


def _default_cameras() -> list[CameraSpec]:
    return [CameraSpec("left", (0.0, -1.1, 3.0)), CameraSpec("right", (0.0, 1.1, 3.0))]


@dataclass
class DetectorConfig:
    """Per-camera ball detection (IV-A): HSV thresholds, background subtraction, contour
    filters, region of interest.

    Attributes:
        ball: HSV preset, ``orange`` or ``white`` (:data:`HSV_PRESETS`).
        hsv_low, hsv_high: thresholds overriding the preset (H 0-179, S, V 0-255).
        ball_bgr: the ball's colour as imaged (BGR), for the sub-pixel centre's coverage
            model; null: the preset's (:data:`BALL_BGR`).
        estimate_colour: estimate the ball's colour per blob instead (the median of its
            interior; biased for a blurred ball over a changing background).
        background: ``static`` (subtract a frame without the ball, :meth:`set_background`),
            ``mog2`` (``cv2.createBackgroundSubtractorMOG2``, learnt from the frames) or
            ``none`` (colour only).
        fg_threshold: grey-level difference from the static background that counts as
            foreground.
        mog2_history, mog2_var_threshold: MOG2's ``history`` and ``varThreshold``.
        min_area, max_area: blob area range [px^2].
        min_circularity: lowest ``4 pi A / P^2`` (1 for a disc; a ball blurred over three
            radii is about 0.6).
        radius: (min, max) ball radius [px].
        radius_tolerance: relative tolerance on the radius when an expected one is given.
        roi_half: half size of the square searched around a predicted position [px].
        max_saturated: fraction of saturated pixels in the searched region above which the
            frame counts as over-exposed (no ball).
    """

    ball: str = "orange"
    hsv_low: tuple[int, int, int] | None = None
    hsv_high: tuple[int, int, int] | None = None
    ball_bgr: tuple[int, int, int] | None = None
    estimate_colour: bool = False
    background: str = "static"
    fg_threshold: float = 25.0
    mog2_history: int = 100
    mog2_var_threshold: float = 16.0
    min_area: float = 6.0
    max_area: float = 5000.0
    min_circularity: float = 0.4
    radius: tuple[float, float] = (1.5, 40.0)
    radius_tolerance: float = 0.6
    roi_half: int = 56
    max_saturated: float = 0.5

    def __post_init__(self) -> None:
        if self.ball not in HSV_PRESETS:
            raise ValueError(
                f"detector.ball: expected one of {list(HSV_PRESETS)}, got {self.ball!r}"
            )
        for name in ("hsv_low", "hsv_high", "ball_bgr"):
            v = getattr(self, name)
            if v is not None:
                setattr(self, name, tuple(int(x) for x in _vec(f"detector.{name}", v, 3)))
        if self.background not in BACKGROUNDS:
            raise ValueError(
                f"detector.background: expected one of {list(BACKGROUNDS)}, got {self.background!r}"
            )
        self.fg_threshold = _num("detector.fg_threshold", self.fg_threshold, lo=0.0, strict=True)
        self.mog2_history = _int("detector.mog2_history", self.mog2_history, 1)
        self.mog2_var_threshold = _num(
            "detector.mog2_var_threshold", self.mog2_var_threshold, lo=0.0, strict=True
        )
        self.min_area = _num("detector.min_area", self.min_area, lo=0.0)
        self.max_area = _num("detector.max_area", self.max_area, lo=self.min_area, strict=True)
        self.min_circularity = _num("detector.min_circularity", self.min_circularity, lo=0.0)
        r0, r1 = _vec("detector.radius", self.radius, 2)
        if not 0 < r0 < r1:
            raise ValueError(f"detector.radius: expected 0 < min < max, got {self.radius!r}")
        self.radius = (r0, r1)
        self.radius_tolerance = _num(
            "detector.radius_tolerance", self.radius_tolerance, lo=0.0, strict=True
        )
        self.roi_half = _int("detector.roi_half", self.roi_half, 4)
        self.max_saturated = _num("detector.max_saturated", self.max_saturated, lo=0.0)

    @property
    def hsv_range(self) -> tuple[tuple[int, int, int], tuple[int, int, int]]:
        """(low, high) HSV thresholds: the overrides, else the preset's."""
        lo, hi = HSV_PRESETS[self.ball]
        return self.hsv_low or lo, self.hsv_high or hi  # type: ignore[return-value]

    @property
    def colour(self) -> tuple[int, int, int] | None:
        """The ball colour (BGR) of the coverage model; None: estimated per blob."""
        if self.estimate_colour:
            return None
        return self.ball_bgr or BALL_BGR[self.ball]  # type: ignore[return-value]


@dataclass
class RenderConfig:
    """Synthetic camera frames (:class:`ttrl.vision.FrameRenderer`).

    Attributes:
        ball: ball colour, ``orange`` or ``white``.
        exposure: exposure time [s] (IV-A: 6.5 ms): the ball is blurred along its path over
            it; 0 for a sharp ball.
        blur_samples: ball positions averaged over the exposure.
        noise_std: Gaussian sensor noise [grey levels].
        gain: exposure brightness factor (> 1 brightens and saturates).
        clutter: random static shapes on the floor around the table (a cluttered room).
        seed: seed of the clutter layout and the sensor noise.
    """

    ball: str = "orange"
    exposure: float = 0.0065
    blur_samples: int = 7
    noise_std: float = 2.0
    gain: float = 1.0
    clutter: int = 12
    seed: int = 0

    def __post_init__(self) -> None:
        if self.ball not in BALL_BGR:
            raise ValueError(f"render.ball: expected one of {list(BALL_BGR)}, got {self.ball!r}")
        self.exposure = _num("render.exposure", self.exposure, lo=0.0)
        self.blur_samples = _int("render.blur_samples", self.blur_samples, 1)
        self.noise_std = _num("render.noise_std", self.noise_std, lo=0.0)
        self.gain = _num("render.gain", self.gain, lo=0.0, strict=True)
        self.clutter = _int("render.clutter", self.clutter, 0)
        self.seed = _int("render.seed", self.seed, 0)


@dataclass
class TrackerConfig:
    """The Kalman tracker (:class:`ttrl.vision.BallTracker`).

    Attributes:
        pixel_std: detection error per image coordinate [px], propagated through the
            triangulation into the measurement covariance (``experiments/calibrate_vision.py``
            measures it on rendered frames).
        accel_std: white-noise acceleration of the process model [m/s^2] (what the drag
            and gravity model leaves out: spin, model error).
        gate: Mahalanobis gate (chi-square, 3 dof) on the innovation; 16.27 = 99.9 %.
        max_coast: frames the tracker predicts without a measurement before it gives up.
        init_vel_std: prior velocity uncertainty of a new track [m/s].
    """

    pixel_std: float = 0.3
    accel_std: float = 3.0
    gate: float = 16.27
    max_coast: int = 6
    init_vel_std: float = 10.0

    def __post_init__(self) -> None:
        self.pixel_std = _num("tracker.pixel_std", self.pixel_std, lo=0.0, strict=True)
        self.accel_std = _num("tracker.accel_std", self.accel_std, lo=0.0, strict=True)
        self.gate = _num("tracker.gate", self.gate, lo=0.0, strict=True)
        self.max_coast = _int("tracker.max_coast", self.max_coast, 0)
        self.init_vel_std = _num("tracker.init_vel_std", self.init_vel_std, lo=0.0, strict=True)


@dataclass
class StereoConfig:
    """The two-camera pipeline of ``env.observation = vision``.

    Attributes:
        cameras: the two cameras (:class:`CameraSpec`), rendered and triangulated.
        calibration: a calibration YAML (``experiments/calibrate_cameras.py``) whose
            cameras the pipeline triangulates with instead of the true ones (null: the true
            cameras, perfect calibration).
        phase: range of the right camera's frame offset after the left one's [s]; the
            cameras are not synchronised, drawn per episode (one period: any phase).
        max_gap: longest time between two right-camera frames that are interpolated to a
            left-camera time [s].
        extra_frames: frames rendered beyond ``vision.n_obs`` to replace lost detections.
        min_confidence: detections below this confidence are not triangulated.
        max_reprojection: triangulations whose RMS reprojection error exceeds this are
            rejected (the two detections are not one ball) [px].
        detector, render, tracker: the stages' settings.
    """

    cameras: list[CameraSpec] = field(default_factory=_default_cameras)
    calibration: str | None = None
    phase: tuple[float, float] = (0.0, 1.0 / 63.0)
    max_gap: float = 0.035
    extra_frames: int = 6
    min_confidence: float = 0.2
    max_reprojection: float = 3.0
    detector: DetectorConfig = field(default_factory=DetectorConfig)
    render: RenderConfig = field(default_factory=RenderConfig)
    tracker: TrackerConfig = field(default_factory=TrackerConfig)

    def __post_init__(self) -> None:
        if len(self.cameras) != 2:
            raise ValueError(f"stereo.cameras: expected 2 cameras, got {len(self.cameras)}")
        lo, hi = _vec("stereo.phase", self.phase, 2)
        if not 0.0 <= lo <= hi:
            raise ValueError(f"stereo.phase: expected 0 <= low <= high, got {self.phase!r}")
        self.phase = (lo, hi)
        self.max_gap = _num("stereo.max_gap", self.max_gap, lo=0.0, strict=True)
        self.extra_frames = _int("stereo.extra_frames", self.extra_frames, 0)
        self.min_confidence = _num("stereo.min_confidence", self.min_confidence, lo=0.0)
        self.max_reprojection = _num(
            "stereo.max_reprojection", self.max_reprojection, lo=0.0, strict=True
        )
        if self.calibration is not None and not isinstance(self.calibration, str):
            raise ValueError(
                f"stereo.calibration: expected a path or null, got {self.calibration!r}"
            )
