"""Two-camera geometry: triangulation with its reprojection error and error model, and
matching of unsynchronised frames by timestamp (section IV-A: "the 3D ball position is
obtained by triangulating the 2D results from the two cameras")."""

from __future__ import annotations

import cv2
import numpy as np

from ttrl.vision.camera import Camera


def _points(name: str, uv: np.ndarray) -> np.ndarray:
    p = np.asarray(uv, dtype=np.float64)
    if p.ndim == 1:
        p = p[None]
    if p.ndim != 2 or p.shape[1] != 2:
        raise ValueError(f"{name}: expected pixels [N, 2], got shape {list(p.shape)}")
    return p


def triangulate(
    cam_a: Camera, cam_b: Camera, uv_a: np.ndarray, uv_b: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """World points seen at ``uv_a [N, 2]`` in ``cam_a`` and ``uv_b [N, 2]`` in ``cam_b``.

    The measured pixels are undistorted, triangulated linearly (``cv2.triangulatePoints``,
    DLT) and reprojected through the full camera models.

    Returns:
        ``(X [N, 3] [m], err [N] [px])``: world points and the RMS over both cameras of the
        distance between the reprojected and the measured pixels (large: the two pixels do
        not see one point, e.g. a wrong detection in one camera).

    Raises:
        ValueError: naming ``uv_a`` / ``uv_b`` for wrong shapes or unequal lengths.
    """
    a, b = _points("uv_a", uv_a), _points("uv_b", uv_b)
    if len(a) != len(b):
        raise ValueError(f"uv_b: expected {len(a)} points as uv_a, got {len(b)}")
    if len(a) == 0:
        return np.zeros((0, 3)), np.zeros(0)
    xh = cv2.triangulatePoints(
        cam_a.projection_matrix(), cam_b.projection_matrix(), cam_a.undistort(a).T,
        cam_b.undistort(b).T,
    )  # fmt: skip
    x = (xh[:3] / xh[3]).T
    ea = np.sum((cam_a.project(x) - a) ** 2, -1)
    eb = np.sum((cam_b.project(x) - b) ** 2, -1)
    return x, np.sqrt(0.5 * (ea + eb))


def triangulation_covariance(
    cam_a: Camera, cam_b: Camera, points: np.ndarray, pixel_std: float
) -> np.ndarray:
    """``[N, 3, 3]`` covariance [m^2] of points triangulated from pixels with independent
    errors of std ``pixel_std`` [px] per coordinate: to first order
    ``pixel_std^2 (J^T J)^-1``, ``J [4, 3]`` the two cameras' projection Jacobians
    (:meth:`Camera.project_jacobian`). The error grows along the direction the two rays
    share (depth)."""
    x = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    _, ja = cam_a.project_jacobian(x)
    _, jb = cam_b.project_jacobian(x)
    j = np.concatenate([ja, jb], 1)  # [N, 4, 3]
    return pixel_std**2 * np.linalg.inv(np.einsum("nki,nkj->nij", j, j))


def interpolate_track(
    t_query: np.ndarray, t: np.ndarray, uv: np.ndarray, valid: np.ndarray, max_gap: float
) -> tuple[np.ndarray, np.ndarray]:
    """One camera's detections at another camera's frame times (unsynchronised cameras).

    Each query time between two valid detections at most ``max_gap`` apart gets the linear
    interpolation of their pixels; the ball's image moves on a smooth curve, so over one
    frame period (16 ms) the error is under ``|a| dt^2 / 8`` (0.3 mm for gravity, 0.01 px).

    Args:
        t_query: ``[N]`` times to interpolate at [s].
        t: ``[M]`` frame times of this camera [s], increasing.
        uv: ``[M, 2]`` detected pixels (anything where not valid).
        valid: ``[M]`` bool, a detection in frame ``j``.
        max_gap: longest interval between two detections that is interpolated [s].

    Returns:
        ``(uv_q [N, 2], ok [N])``; rows without two bracketing detections are NaN, not ok.
    """
    tq = np.asarray(t_query, dtype=np.float64).reshape(-1)
    tt = np.asarray(t, dtype=np.float64).reshape(-1)
    pts = _points("uv", uv)
    ok_in = np.asarray(valid, dtype=bool).reshape(-1)
    if len(tt) != len(pts) or len(ok_in) != len(tt):
        raise ValueError(f"uv, valid: expected {len(tt)} rows as t, got {len(pts)}, {len(ok_in)}")
    if np.any(np.diff(tt) <= 0):
        raise ValueError("t: expected strictly increasing frame times")
    out = np.full((len(tq), 2), np.nan)
    ok = np.zeros(len(tq), dtype=bool)
    tv, pv = tt[ok_in], pts[ok_in]
    if len(tv) == 0:
        return out, ok
    j = np.searchsorted(tv, tq, side="left")  # tv[j - 1] < tq <= tv[j]
    exact = (j < len(tv)) & (tv[np.minimum(j, len(tv) - 1)] == tq)
    out[exact] = pv[j[exact]]
    ok[exact] = True
    inner = ~exact & (j > 0) & (j < len(tv))
    lo, hi = j[inner] - 1, j[inner]
    gap = tv[hi] - tv[lo]
    use = gap <= max_gap
    s = ((tq[inner] - tv[lo]) / gap)[:, None]
    vals = pv[lo] + s * (pv[hi] - pv[lo])
    idx = np.flatnonzero(inner)[use]
    out[idx] = vals[use]
    ok[idx] = True
    return out, ok
