"""ttrl: safe table-tennis swing strokes for a low-cost 6-DoF arm.

The pipeline, one sub-package per stage (imports point down this list only):
``physics`` (ball) -> ``kinematics`` (arm) -> ``planning`` (safe swing)
-> ``agents`` -> ``envs`` -> ``vision``. ``robot/`` (outside this package)
deploys the same pipeline on hardware.

The world frame used everywhere is documented in :mod:`ttrl.frames`.
"""

from __future__ import annotations

__version__ = "0.1.0"
