"""Independent numpy reference for the paper's arm, written straight from Table II.

Nothing here imports ttrl: the standard-DH product, the racket frame as documented in
conf/robot/paper_arm.yaml, and small rotation helpers.
"""

from __future__ import annotations

import numpy as np

# Table II (d [m], theta offset [deg], a [m], alpha [deg]); theta_i = q_i + offset.
TABLE_II = [
    (0.18, 0.0, 0.0, -90.0),
    (0.0, -90.0, 0.50, 0.0),
    (0.0, 0.0, 0.07, -90.0),
    (0.50, 0.0, 0.0, 90.0),
    (0.08, -90.0, 0.0, -90.0),
    (0.2, 0.0, 0.0, 0.0),
]
# Racket frame in DH frame 6 (paper_arm.yaml): same origin, z = z6, y = x6 (Rz(-90 deg)).
RACKET_IN_6 = np.array(
    [[0.0, 1.0, 0.0, 0.0], [-1.0, 0.0, 0.0, 0.0], [0.0, 0.0, 1.0, 0.0], [0, 0, 0, 1.0]]
)
BASE_IN_WORLD = np.array([-1.60, 0.0, 0.76])


def dh_matrix(theta: float, d: float, a: float, alpha: float) -> np.ndarray:
    """Standard DH: Rz(theta) Tz(d) Tx(a) Rx(alpha), written out (Craig/Spong form)."""
    ct, st, ca, sa = np.cos(theta), np.sin(theta), np.cos(alpha), np.sin(alpha)
    return np.array(
        [
            [ct, -st * ca, st * sa, a * ct],
            [st, ct * ca, -ct * sa, a * st],
            [0.0, sa, ca, d],
            [0.0, 0.0, 0.0, 1.0],
        ]
    )


def frames(q: np.ndarray) -> list[np.ndarray]:
    """``q [6]`` [rad] -> the 6 transforms base -> DH frame i (i = 1..6)."""
    out, t = [], np.eye(4)
    for qi, (d, off, a, alpha) in zip(q, TABLE_II, strict=True):
        t = t @ dh_matrix(qi + np.radians(off), d, a, np.radians(alpha))
        out.append(t)
    return out


def racket_pose(q: np.ndarray) -> np.ndarray:
    """``q [6]`` -> ``[4, 4]`` racket frame in the base frame."""
    return frames(q)[-1] @ RACKET_IN_6


def rot_log(r: np.ndarray) -> np.ndarray:
    """Rotation vector of ``r [3, 3]`` (angles well below pi)."""
    cos = np.clip((np.trace(r) - 1.0) / 2.0, -1.0, 1.0)
    angle = np.arccos(cos)
    vee = np.array([r[2, 1] - r[1, 2], r[0, 2] - r[2, 0], r[1, 0] - r[0, 1]]) / 2.0
    if angle < 1e-12:
        return vee
    return vee * angle / np.sin(angle)


def rpy_matrix(rpy: np.ndarray) -> np.ndarray:
    """R = Rz(yaw) Ry(pitch) Rx(roll)."""
    r, p, y = rpy
    rx = np.array([[1, 0, 0], [0, np.cos(r), -np.sin(r)], [0, np.sin(r), np.cos(r)]])
    ry = np.array([[np.cos(p), 0, np.sin(p)], [0, 1, 0], [-np.sin(p), 0, np.cos(p)]])
    rz = np.array([[np.cos(y), -np.sin(y), 0], [np.sin(y), np.cos(y), 0], [0, 0, 1]])
    return rz @ ry @ rx
