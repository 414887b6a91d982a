"""A calibrated camera: pinhole intrinsics, OpenCV distortion and its pose in the world frame.

Conventions (OpenCV's): a world point ``X`` is at ``x_cam = R X + t`` in the camera frame
(z forward along the optical axis, x right, y down in the image); pixel ``(u, v)`` has
``u`` along the image width, ``v`` along the height, origin at the top-left pixel's centre.
World frame: :mod:`ttrl.frames`.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import cv2
import numpy as np


def _matrix(name: str, value: object, shape: tuple[int, ...]) -> np.ndarray:
    """``value`` as a finite float64 array of ``shape``, else ValueError naming ``name``."""
    try:
        arr = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError) as err:
        raise ValueError(f"{name}: expected numbers of shape {list(shape)}") from err
    if arr.shape != shape:
        raise ValueError(f"{name}: expected shape {list(shape)}, got {list(arr.shape)}")
    if not np.isfinite(arr).all():
        raise ValueError(f"{name}: contains NaN or inf")
    return arr


@dataclass(frozen=True)
class Camera:
    """One calibrated camera.

    Attributes:
        name: identifier (e.g. ``left``).
        K: ``[3, 3]`` intrinsic matrix [px].
        dist: ``[5]`` OpenCV distortion ``(k1, k2, p1, p2, k3)``.
        R: ``[3, 3]`` rotation world -> camera.
        t: ``[3]`` translation world -> camera [m].
        size: ``(width, height)`` of the image [px].
    """

    name: str
    K: np.ndarray
    dist: np.ndarray
    R: np.ndarray
    t: np.ndarray
    size: tuple[int, int]

    def __post_init__(self) -> None:
        object.__setattr__(self, "K", _matrix(f"{self.name}.K", self.K, (3, 3)))
        object.__setattr__(self, "dist", _matrix(f"{self.name}.dist", np.ravel(self.dist), (5,)))
        object.__setattr__(self, "R", _matrix(f"{self.name}.R", self.R, (3, 3)))
        object.__setattr__(self, "t", _matrix(f"{self.name}.t", np.ravel(self.t), (3,)))
        if not np.allclose(self.R @ self.R.T, np.eye(3), atol=1e-6) or np.linalg.det(self.R) < 0:
            raise ValueError(f"{self.name}.R: not a rotation matrix")
        try:
            w, h = (int(v) for v in self.size)
        except (TypeError, ValueError) as err:
            raise ValueError(f"{self.name}.size: expected (width, height)") from err
        if w < 1 or h < 1:
            raise ValueError(
                f"{self.name}.size: expected positive (width, height), got {self.size}"
            )
        object.__setattr__(self, "size", (w, h))
        k = self.K
        if (
            k[0, 0] <= 0
            or k[1, 1] <= 0
            or not np.allclose(k[[1, 2, 2], [0, 0, 1]], 0)
            or k[2, 2] != 1
        ):
            raise ValueError(
                f"{self.name}.K: expected [[fx, s, cx], [0, fy, cy], [0, 0, 1]], fx, fy > 0"
            )
        if not (0 <= k[0, 2] <= w and 0 <= k[1, 2] <= h):
            raise ValueError(
                f"{self.name}.K: principal point ({k[0, 2]:.1f}, {k[1, 2]:.1f}) outside the "
                f"{w}x{h} image"
            )

    @classmethod
    def look_at(
        cls,
        name: str,
        position: Sequence[float],
        target: Sequence[float],
        focal_px: float,
        size: tuple[int, int],
        dist: Sequence[float] = (0.0, 0.0, 0.0, 0.0, 0.0),
        up: Sequence[float] = (0.0, 0.0, 1.0),
    ) -> Camera:
        """A camera at ``position`` [m] looking at ``target`` [m], principal point at the
        image centre, square pixels of focal length ``focal_px``; the image's up direction
        (-v) is world ``up`` projected onto the image plane (default: world z)."""
        c = _matrix("position", position, (3,))
        z = _matrix("target", target, (3,)) - c
        if np.linalg.norm(z) < 1e-9:
            raise ValueError("target: must differ from position")
        z /= np.linalg.norm(z)
        u = _matrix("up", up, (3,))
        y = -(u - (u @ z) * z)  # image y points down: opposite the projected up
        if np.linalg.norm(y) < 1e-9:
            raise ValueError("up: must not be parallel to the viewing direction")
        y /= np.linalg.norm(y)
        x = np.cross(y, z)
        rot = np.stack([x, y, z])  # rows: camera axes in world coordinates
        w, h = size
        k = np.array([[focal_px, 0.0, (w - 1) / 2.0], [0.0, focal_px, (h - 1) / 2.0], [0, 0, 1]])
        return cls(name, k, np.asarray(dist, dtype=np.float64), rot, -rot @ c, (w, h))

    @property
    def center(self) -> np.ndarray:
        """``[3]`` optical centre in the world frame [m]."""
        return -self.R.T @ self.t

    @property
    def rvec(self) -> np.ndarray:
        """``[3]`` Rodrigues vector of ``R`` (OpenCV's pose form)."""
        return cv2.Rodrigues(self.R)[0].ravel()

    def projection_matrix(self) -> np.ndarray:
        """``[3, 4]`` ``K [R | t]`` (no distortion: for undistorted pixel coordinates)."""
        return self.K @ np.hstack([self.R, self.t[:, None]])

    def depth(self, pts: np.ndarray) -> np.ndarray:
        """``[N]`` z in the camera frame of world points ``pts [N, 3]`` [m] (> 0: in front)."""
        return np.asarray(pts, dtype=np.float64).reshape(-1, 3) @ self.R[2] + self.t[2]

    def project(self, pts: np.ndarray) -> np.ndarray:
        """``[N, 2]`` pixels of world points ``pts [N, 3]`` (with distortion), float64."""
        p = np.asarray(pts, dtype=np.float64).reshape(-1, 3)
        uv, _ = cv2.projectPoints(p, self.rvec, self.t, self.K, self.dist)
        return uv.reshape(-1, 2)

    def project_jacobian(self, pts: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``(uv [N, 2], J [N, 2, 3])``: pixels and their derivative with respect to the world
        point, from OpenCV's projection Jacobian (``d uv / d X = d uv / d t  R``)."""
        p = np.asarray(pts, dtype=np.float64).reshape(-1, 3)
        uv, jac = cv2.projectPoints(p, self.rvec, self.t, self.K, self.dist)
        d_t = jac[:, 3:6].reshape(-1, 2, 3)  # rows: u0, v0, u1, v1, ...
        return uv.reshape(-1, 2), d_t @ self.R

    def undistort(self, uv: np.ndarray) -> np.ndarray:
        """``[N, 2]`` ideal (distortion-free) pixels of measured pixels ``uv [N, 2]``."""
        p = np.asarray(uv, dtype=np.float64).reshape(-1, 1, 2)
        if not self.dist.any():
            return p.reshape(-1, 2).copy()
        # The iterative inversion to 1e-12 (cv2.undistortPoints' default stops near 1e-4 px).
        crit = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 100, 1e-12)
        return cv2.undistortPoints(p, self.K, self.dist, None, None, self.K, crit).reshape(-1, 2)

    def in_image(self, uv: np.ndarray, margin: float = 0.0) -> np.ndarray:
        """bool ``[N]``: pixel ``uv [N, 2]`` lies at least ``margin`` px inside the image."""
        w, h = self.size
        u, v = np.asarray(uv, dtype=np.float64).reshape(-1, 2).T
        return (u >= margin) & (u <= w - 1 - margin) & (v >= margin) & (v <= h - 1 - margin)
