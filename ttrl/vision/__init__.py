"""How the ball is seen (section IV-A): per-camera detection, calibration, stereo
triangulation, tracking, and synthetic frames for the simulator.

The same code runs on live frames (``robot/`` camera backends), recorded video and frames
rendered by :class:`FrameRenderer`. Images are ``[H, W, 3]`` uint8 BGR (OpenCV's order);
pixels ``(u, v)``; world frame :mod:`ttrl.frames`; SI units.
"""

from __future__ import annotations

from ttrl.vision.calibration import load_calibration, save_calibration
from ttrl.vision.camera import Camera
from ttrl.vision.config import (
    HSV_PRESETS,
    BoardConfig,
    CameraSpec,
    DetectorConfig,
    RenderConfig,
    StereoConfig,
    TrackerConfig,
)
from ttrl.vision.detect import NO_BALL, BallDetector, Detection
from ttrl.vision.pipeline import BallSequence, StereoPipeline
from ttrl.vision.render import (
    FrameRenderer,
    calibration_views,
    render_board,
    scene_background,
)
from ttrl.vision.stereo import interpolate_track, triangulate, triangulation_covariance
from ttrl.vision.tracking import BallTracker, TrackStep

__all__ = [
    "HSV_PRESETS",
    "NO_BALL",
    "BallDetector",
    "BallSequence",
    "BallTracker",
    "BoardConfig",
    "Camera",
    "CameraSpec",
    "Detection",
    "DetectorConfig",
    "FrameRenderer",
    "RenderConfig",
    "StereoConfig",
    "StereoPipeline",
    "TrackStep",
    "TrackerConfig",
    "calibration_views",
    "interpolate_track",
    "load_calibration",
    "render_board",
    "save_calibration",
    "scene_background",
    "triangulate",
    "triangulation_covariance",
]
