"""Arm kinematics: one DH table (Table II) -> URDF, pytorch-kinematics chain, FK, Jacobian
(:mod:`.arm`, with one fast path in :mod:`._fast`), IK (:mod:`.ik`).

Frames: the arm's base frame is DH frame 0 (z along joint 1); :attr:`Arm.base_pose`
places it in the world frame of :mod:`ttrl.frames`. The racket frame sits at the racket
centre with z along the racket normal.
"""

from __future__ import annotations

from ttrl.kinematics.arm import Arm
from ttrl.kinematics.dh import DHRow, dh_lever_bounds, so3_log
from ttrl.numerics import reference_path

__all__ = ["Arm", "DHRow", "dh_lever_bounds", "reference_path", "so3_log"]
