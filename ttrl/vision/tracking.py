"""Kalman tracking of the triangulated ball (filterpy).

State ``(x, y, z, vx, vy, vz)``, world frame. The prediction integrates eq. (1) over the
frame interval with the acceleration (gravity and drag, :func:`ttrl.physics.dynamics.
acceleration`) at the current velocity estimate as the control input, and applies the
table's bounce map (eq. 2, :func:`ttrl.physics.dynamics.table_bounce`) when the predicted
ball passes the table top; unmodelled forces enter as white-noise acceleration
(``accel_std``). Each measurement's covariance comes from the triangulation's error model
(:func:`ttrl.vision.stereo.triangulation_covariance`); an innovation outside the chi-square
gate is rejected as an outlier and the track coasts (predicts without an update) for up to
``max_coast`` frames, then is dropped and the next measurement starts a new one.

The accepted measurements are kept: :meth:`BallTracker.samples` hands the latest ones to
:func:`ttrl.physics.estimate_state` (the paper's polynomial fit, II-B-2).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from filterpy.common import Q_discrete_white_noise
from filterpy.kalman import KalmanFilter

from ttrl.physics import BallModel, dynamics
from ttrl.vision.config import TrackerConfig

STATUSES = ("init", "updated", "rejected", "coasted", "lost")


@dataclass(frozen=True)
class TrackStep:
    """What one :meth:`BallTracker.step` did.

    Attributes:
        status: ``init`` (a new track from this measurement), ``updated``, ``rejected``
            (outside the gate: coasting), ``coasted`` (no measurement), ``lost`` (no track:
            coasted too long or never started).
        pos, vel: the state after the step [m], [m/s] (NaN when lost).
        nis: normalised innovation squared of the measurement (NaN without one).
    """

    status: str
    pos: np.ndarray
    vel: np.ndarray
    nis: float = float("nan")


class BallTracker:
    """Kalman filter over the ball's position and velocity.

    Args:
        cfg: noise, gate, coasting.
        model: ball model of the prediction (gravity, drag, table bounce).
    """

    def __init__(self, cfg: TrackerConfig | None = None, model: BallModel | None = None) -> None:
        self.cfg = TrackerConfig() if cfg is None else cfg
        self.model = BallModel() if model is None else model
        self.kf: KalmanFilter | None = None
        self.t: float = float("nan")
        self.coasted = 0
        self.updates = 0
        self.times: list[float] = []
        self.measurements: list[np.ndarray] = []

    @property
    def active(self) -> bool:
        """A track exists."""
        return self.kf is not None

    def reset(self) -> None:
        """Drop the track and its samples."""
        self.kf, self.t, self.coasted, self.updates = None, float("nan"), 0, 0
        self.times, self.measurements = [], []

    # ------------------------------------------------------------------ prediction
    def _propagate(self, x: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray, bool]:
        """State after ``dt`` (eq. 1, acceleration held at its start value; the table bounce
        when the ball passes the top inside the footprint); returns (x, F, bounced)."""
        m = self.model
        f = np.eye(6)
        f[:3, 3:] = dt * np.eye(3)
        acc = np.array(dynamics.acceleration(x[3], x[4], x[5], m.gravity, m.drag))
        out = f @ x
        out[:3] += 0.5 * dt * dt * acc
        out[3:] += dt * acc
        zc = m.contact_height
        tab = m.table
        over = abs(out[0]) <= tab.half_length and abs(out[1]) <= tab.half_width
        bounced = bool(over and out[2] < zc and out[5] < 0 and x[2] >= zc)
        if bounced:
            vx, vy, vz = dynamics.table_bounce(out[3], out[4], out[5], *m.k_table)
            out[2] = zc + (zc - out[2]) * abs(m.k_table[2])  # reflected, scaled like vz
            out[3], out[4], out[5] = vx, vy, vz
            f = np.diag([1.0, 1.0, m.k_table[2], *m.k_table]) @ f
        return out, f, bounced

    def predict(self, t: float) -> tuple[np.ndarray, np.ndarray] | None:
        """``(pos [3], pos covariance [3, 3])`` predicted at time ``t`` without changing the
        track (for the detectors' regions of interest), or None without a track."""
        if self.kf is None:
            return None
        x, f, _ = self._propagate(self.kf.x.ravel(), t - self.t)
        p = f @ self.kf.P @ f.T + self._q(t - self.t)
        return x[:3], p[:3, :3]

    def _q(self, dt: float) -> np.ndarray:
        dt = max(dt, 1e-6)
        q = Q_discrete_white_noise(
            dim=2, dt=dt, var=self.cfg.accel_std**2, block_size=3, order_by_dim=False
        )
        return q

    # ------------------------------------------------------------------ one frame
    def step(self, t: float, z: np.ndarray | None, cov: np.ndarray | None = None) -> TrackStep:
        """Advance the track to time ``t`` [s] with the triangulated position ``z [3]`` [m]
        of covariance ``cov [3, 3]`` [m^2] (None: no measurement in this frame)."""
        cfg = self.cfg
        nan3 = np.full(3, np.nan)
        if z is not None:
            z = np.asarray(z, dtype=np.float64).reshape(3)
            if not np.isfinite(z).all():
                z = None
        if z is not None:
            if cov is None:
                raise ValueError("cov: a measurement needs its covariance [3, 3]")
            cov = np.asarray(cov, dtype=np.float64).reshape(3, 3)
        if self.kf is None:
            if z is None:
                return TrackStep("lost", nan3, nan3)
            self._start(t, z, cov)
            return TrackStep("init", z.copy(), np.zeros(3))
        if not t > self.t:
            raise ValueError(f"t: expected a time after the last step ({self.t}), got {t}")
        kf = self.kf
        dt = t - self.t
        x, f, _ = self._propagate(kf.x.ravel(), dt)
        kf.x = x.reshape(6, 1)
        kf.P = f @ kf.P @ f.T + self._q(dt)
        self.t = t
        if z is None:
            return self._coast("coasted")
        kf.R = cov
        y = z - (kf.H @ kf.x).ravel()
        s = kf.H @ kf.P @ kf.H.T + cov
        nis = float(y @ np.linalg.solve(s, y))
        if nis > cfg.gate and self.updates >= 2:  # a young track has no velocity to gate on
            out = self._coast("rejected")
            return TrackStep(out.status, out.pos, out.vel, nis)
        kf.update(z.reshape(3, 1))
        self.coasted = 0
        self.updates += 1
        self.times.append(t)
        self.measurements.append(z.copy())
        return TrackStep("updated", kf.x[:3, 0].copy(), kf.x[3:, 0].copy(), nis)

    def _start(self, t: float, z: np.ndarray, cov: np.ndarray | None) -> None:
        kf = KalmanFilter(dim_x=6, dim_z=3)
        kf.x = np.concatenate([z, np.zeros(3)]).reshape(6, 1)
        kf.H = np.hstack([np.eye(3), np.zeros((3, 3))])
        p = np.zeros((6, 6))
        p[:3, :3] = cov if cov is not None else np.eye(3) * 1e-4
        p[3:, 3:] = np.eye(3) * self.cfg.init_vel_std**2
        kf.P = p
        self.kf, self.t, self.coasted, self.updates = kf, float(t), 0, 1
        self.times, self.measurements = [float(t)], [z.copy()]

    def _coast(self, status: str) -> TrackStep:
        assert self.kf is not None
        self.coasted += 1
        if self.coasted > self.cfg.max_coast:
            self.reset()
            nan3 = np.full(3, np.nan)
            return TrackStep("lost", nan3, nan3)
        return TrackStep(status, self.kf.x[:3, 0].copy(), self.kf.x[3:, 0].copy())

    # ------------------------------------------------------------------ outputs
    @property
    def state(self) -> tuple[np.ndarray, np.ndarray] | None:
        """``(pos [3], vel [3])`` of the track at its last step, or None."""
        if self.kf is None:
            return None
        return self.kf.x[:3, 0].copy(), self.kf.x[3:, 0].copy()

    def samples(self, n: int | None = None) -> tuple[np.ndarray, np.ndarray]:
        """``(t [K], pos [K, 3])``: the latest ``n`` (all if None) accepted measurements of the
        track, oldest first: the input of :func:`ttrl.physics.estimate_state`."""
        k = len(self.times) if n is None else min(n, len(self.times))
        t = np.asarray(self.times[len(self.times) - k :], dtype=np.float64)
        pos = np.asarray(self.measurements[len(self.measurements) - k :], dtype=np.float64)
        return t, pos.reshape(-1, 3)
