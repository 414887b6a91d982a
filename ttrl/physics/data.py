"""Recorded balls: loaders for the shared real data sets and the frame transform into ours.

- :func:`load_recordings`: ball-launcher trajectories (h5py; MPI-IS ``ball-recordings``),
  each an :class:`ObservedTrajectory` in the recording's own frame.
- :func:`load_ball_states`: measured ball states with spin (DeepMind ``serves.json``),
  converted to our world frame (:mod:`ttrl.frames`).
- :class:`FrameTransform` and :func:`fit_frame`: a rigid transform from a data set's frame to
  ours, fitted from the recordings themselves when the table's placement is unknown.
- :func:`find_bounce`: a recorded flight's table bounce (time, position) from the two
  quadratic fits that meet there.
- :func:`camera_period` and :func:`regular_times`: a tracker's frame clock from its time
  stamps, and stamps put back on it (the shared recordings' stamps jitter by ~0.3 ms about
  a 180 Hz grid, and a ball at 4 m/s moves 1.2 mm in that time).

The shared data is found as ``../shared/data`` beside the repository root, or in
``$TTRL_DATA_DIR`` (:func:`data_dir`).
"""

from __future__ import annotations

import json
import math
import os
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from ttrl.physics._checks import check_positive
from ttrl.physics.fitting import ObservedTrajectory
from ttrl.physics.model import BallModel

# Recording files of ``ball-recordings/`` (shared/data/README.md).
RECORDINGS = ("no_spin_robot_simple", "mn5008_topspin")


def data_dir() -> Path:
    """The shared data folder: ``$TTRL_DATA_DIR``, else ``../shared/data`` from the repo root.

    Raises:
        FileNotFoundError: naming both places when neither exists.
    """
    env = os.environ.get("TTRL_DATA_DIR")
    repo = Path(__file__).resolve().parents[2]
    for cand in ([Path(env)] if env else []) + [repo.parent / "shared" / "data"]:
        if cand.is_dir():
            return cand
    raise FileNotFoundError(
        f"shared data not found: set TTRL_DATA_DIR or place it at {repo.parent / 'shared/data'}"
    )


def recording_path(name: str) -> Path:
    """Path of the recording ``name`` (one of :data:`RECORDINGS`) in :func:`data_dir`."""
    if name not in RECORDINGS:
        raise ValueError(f"name: expected one of {RECORDINGS}, got {name!r}")
    return data_dir() / "ball-recordings" / f"{name}.hdf5"


def load_recordings(path: str | Path) -> list[ObservedTrajectory]:
    """The trajectories of one recording file, in h5 key order (h5py's listing).

    Each is an :class:`ObservedTrajectory` (float64, the recording's frame and clock
    shifted to start at 0 s); samples whose time does not increase are dropped.

    Args:
        path: an HDF5 file with group ``originals/<key>/{time_stamps [N], positions [N, 3]}``.

    Raises:
        ValueError: naming ``path`` when the layout differs.
    """
    import h5py  # the loader's own dependency; the rest of ttrl.physics does without it

    out = []
    with h5py.File(path, "r") as f:
        if "originals" not in f:
            raise ValueError(f"path: {path} has no group 'originals'")
        for key in f["originals"]:
            g = f["originals"][key]
            if "time_stamps" not in g or "positions" not in g:
                raise ValueError(f"path: originals/{key} lacks time_stamps or positions")
            t = np.asarray(g["time_stamps"], dtype=np.float64)
            p = np.asarray(g["positions"], dtype=np.float64)
            if p.shape != (len(t), 3):
                raise ValueError(f"path: originals/{key} positions shape {p.shape}")
            keep = np.concatenate([[True], np.diff(t) > 0])
            keep &= np.isfinite(t) & np.isfinite(p).all(1)
            t, p = t[keep], p[keep]
            out.append(ObservedTrajectory(torch.as_tensor(t - t[0]), torch.as_tensor(p)))
    return out


@dataclass(frozen=True)
class BallStates:
    """Measured ball states, world frame (:mod:`ttrl.frames`), float64.

    Attributes:
        pos: ball centre positions [N, 3] [m].
        vel: velocities [N, 3] [m/s].
        spin: angular velocities [N, 3] [rad/s].
        ids: the records' ids [N].
    """

    pos: torch.Tensor
    vel: torch.Tensor
    spin: torch.Tensor
    ids: torch.Tensor


def load_ball_states(
    path: str | Path, table_height: float | None = None, frame: str = "deepmind"
) -> BallStates:
    """Ball states of a DeepMind ``serves.json``-style file, converted to our world frame.

    Their frame (``frame="deepmind"``): origin at the table top's centre, x across, y along
    the table (their robot at -y), z up from the table top. Ours: ``X = y``, ``Y = -x``,
    ``Z = z + height`` (a rotation about z, so spin turns the same way as velocity), with
    the table top at ``table_height`` (default :data:`ttrl.frames.TABLE_HEIGHT`).
    ``frame="world"``: the records are in our frame already (no conversion).

    Raises:
        ValueError: naming ``path`` for a missing or unreadable file, a record lacking a
            field or with a non-finite value; naming ``frame`` for an unknown frame.
    """
    from ttrl.frames import TABLE_HEIGHT

    if frame not in ("deepmind", "world"):
        raise ValueError(f"frame: expected 'deepmind' or 'world', got {frame!r}")
    height = TABLE_HEIGHT if table_height is None else float(table_height)
    try:
        with open(path) as f:
            records = json.load(f)
    except (OSError, json.JSONDecodeError) as err:
        raise ValueError(f"path: cannot read ball states from {path}: {err}") from err
    if not isinstance(records, list) or not records:
        raise ValueError(f"path: {path} is not a non-empty JSON list of records")
    keys = ("pos_x", "pos_y", "pos_z", "vel_x", "vel_y", "vel_z", "w_vel_x", "w_vel_y", "w_vel_z")
    rows = []
    for i, r in enumerate(records):
        try:
            rows.append([float(r[k]) for k in keys])
        except (KeyError, TypeError, ValueError) as err:
            raise ValueError(f"path: record {i} of {path}: {err!r}") from err
    a = np.asarray(rows)
    if not np.isfinite(a).all():
        raise ValueError(f"path: {path} has non-finite values")
    if frame == "world":
        rot = FrameTransform.about_z(0.0)
    else:
        rot = FrameTransform.about_z(-math.pi / 2, (0.0, 0.0, height))
    ids = torch.as_tensor([int(r.get("id", i)) for i, r in enumerate(records)])
    t = torch.as_tensor(a)
    return BallStates(rot.point(t[:, 0:3]), rot.vector(t[:, 3:6]), rot.vector(t[:, 6:9]), ids)


@dataclass(frozen=True)
class FrameTransform:
    """A rigid transform ``x_ours = rot @ x_data + offset``.

    Attributes:
        rot: rotation [3, 3] (data frame -> ours), float64.
        offset: translation [3] [m], float64.
    """

    rot: torch.Tensor
    offset: torch.Tensor

    @staticmethod
    def about_z(angle: float, offset: Sequence[float] = (0.0, 0.0, 0.0)) -> FrameTransform:
        """A rotation by ``angle`` [rad] about z, then the translation ``offset`` [m]."""
        c, s = math.cos(angle), math.sin(angle)
        rot = torch.tensor([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]], dtype=torch.float64)
        return FrameTransform(rot, torch.tensor(offset, dtype=torch.float64))

    def point(self, x: torch.Tensor) -> torch.Tensor:
        """Points ``[..., 3]`` in the data frame -> ours."""
        x = torch.as_tensor(x, dtype=torch.float64)
        return x @ self.rot.T + self.offset

    def vector(self, v: torch.Tensor) -> torch.Tensor:
        """Velocities or spins ``[..., 3]`` (a proper rotation turns both alike) -> ours."""
        return torch.as_tensor(v, dtype=torch.float64) @ self.rot.T

    def trajectory(self, tr: ObservedTrajectory) -> ObservedTrajectory:
        """An observed flight in the data frame -> ours (same times)."""
        return ObservedTrajectory(tr.t, self.point(tr.pos))

    def compose(self, inner: FrameTransform) -> FrameTransform:
        """``self`` after ``inner``."""
        return FrameTransform(self.rot @ inner.rot, inner.offset @ self.rot.T + self.offset)


@dataclass(frozen=True)
class Bounce:
    """A recorded flight's table bounce.

    Attributes:
        index: first sample after the bounce.
        t: bounce time [s] (where the fits before and after meet).
        pos: ball centre there [3] [m].
    """

    index: int
    t: float
    pos: np.ndarray


def find_bounce(
    t: np.ndarray, pos: np.ndarray, up: np.ndarray | None = None, window: float = 0.06
) -> Bounce | None:
    """The bounce of a recorded flight: the lowest sample (along ``up``, default +z) with
    the height falling before and rising after, refined to where quadratic fits of the
    height over ``window`` s on each side meet (no table geometry needed).

    Returns None when there is no such minimum, or fewer than 3 samples lie within
    ``window`` on either side.
    """
    window = check_positive("window", window)
    up = np.array([0.0, 0.0, 1.0]) if up is None else np.asarray(up, dtype=np.float64)
    h = pos @ up
    i = int(np.argmin(h))
    pre = (t <= t[i]) & (t >= t[i] - window)
    post = (t > t[i]) & (t <= t[i] + window)
    if i == 0 or i == len(t) - 1 or pre.sum() < 3 or post.sum() < 3:
        return None
    # The lowest sample may lie on either side of the contact: try both splits.
    best = None
    for split in (i, i + 1):
        a = (t < t[split]) & (t >= t[split] - window)
        b = (t >= t[split]) & (t <= t[split] + window)
        if a.sum() < 3 or b.sum() < 3:
            continue
        ca = np.polyfit(t[a] - t[i], h[a], 2)
        cb = np.polyfit(t[b] - t[i], h[b], 2)
        if ca[1] >= 0 or cb[1] <= 0:  # falling before, rising after
            continue
        roots = np.roots(ca - cb)
        roots = roots[np.isreal(roots)].real
        lo, hi = t[split - 1] - t[i], t[split] - t[i]
        roots = roots[(roots >= lo - 1e-9) & (roots <= hi + 1e-9)]
        if len(roots) == 0:
            continue
        tb = float(roots[0])
        res = np.abs(np.polyval(ca, t[a] - t[i]) - h[a]).mean()
        res += np.abs(np.polyval(cb, t[b] - t[i]) - h[b]).mean()
        if best is None or res < best[0]:
            best = (res, split, tb)
    if best is None:
        return None
    _, split, tb = best
    # Position at the bounce: each axis' quadratic fit of the samples before it.
    a = (t < t[split]) & (t >= t[split] - window)
    coef = np.polyfit(t[a] - t[i], pos[a], 2)
    p = np.array([np.polyval(coef[:, k], tb) for k in range(3)])
    return Bounce(index=split, t=tb + float(t[i]), pos=p)


def fit_frame(
    trajectories: Sequence[ObservedTrajectory],
    model: BallModel | None = None,
    *,
    up: Sequence[float] | None = (0.0, 0.0, 1.0),
    launch_x: float | None = None,
) -> FrameTransform:
    """A rigid transform from a recording's frame to ours, fitted from its flights.

    - up: given (default the data's +z, as the shared recordings state), or with
      ``up=None`` against the mean free-flight acceleration less ``model``'s drag
      (quadratic fits of each flight's first quarter; a drag error tilts it by ~3 deg per
      20 % of C_d);
    - the table top: the plane through the bounce points (ball centre at the bounce less
      the radius along up), normal = up; it maps to ``z = model.table.height``;
    - x: the balls come towards the robot (our -x): the mean horizontal launch direction
      maps to -x; y: the bounce points' mean lateral offset maps to 0;
    - along x, which the flights cannot show (where the table ends is not recorded): the
      mean first sample maps to ``launch_x`` (default the opponent's table edge,
      ``+model.table.half_length``; the shared recordings start at the launcher there).

    Raises:
        ValueError: naming ``trajectories`` when fewer than 2 flights show a bounce.
    """
    model = BallModel() if model is None else model
    acc, bounces, firsts, dirs = [], [], [], []
    for tr in trajectories:
        t, p = tr.t.numpy(), tr.pos.numpy()
        n = max(5, len(t) // 4)
        c = np.polyfit(t[:n] - t[n // 2], p[:n], 2)  # velocity at the middle sample
        acc.append(2.0 * c[0] + model.drag * np.linalg.norm(c[1]) * c[1])
        dirs.append(c[1])
        firsts.append(p[0])
    if up is None:
        u = -np.mean(acc, 0)
    else:
        u = np.asarray(up, dtype=np.float64)
        if u.shape != (3,) or not np.isfinite(u).all() or np.linalg.norm(u) == 0:
            raise ValueError(f"up: expected 3 finite numbers, not all 0, got {up!r}")
    up_v = u / np.linalg.norm(u)
    for tr in trajectories:
        b = find_bounce(tr.t.numpy(), tr.pos.numpy(), up_v)
        if b is not None:
            bounces.append(b.pos)
    if len(bounces) < 2:
        raise ValueError(
            f"trajectories: {len(bounces)} of {len(trajectories)} flights show a bounce "
            "(need 2 to place the table)"
        )
    # Our -x: the launch direction without its component along up.
    d = np.mean(dirs, 0)
    d -= (d @ up_v) * up_v
    ex = -d / np.linalg.norm(d)
    ez = up_v
    ey = np.cross(ez, ex)
    rot = np.stack([ex, ey, ez])  # rows: our axes in data coordinates
    bp = np.stack(bounces) @ rot.T
    first = np.stack(firsts) @ rot.T
    lx = model.table.half_length if launch_x is None else float(launch_x)
    offset = np.array(
        [
            lx - first[:, 0].mean(),
            -bp[:, 1].mean(),
            model.table.height + model.radius - bp[:, 2].mean(),
        ]
    )
    return FrameTransform(torch.as_tensor(rot), torch.as_tensor(offset))


def _frame_index(t: np.ndarray, period: float, *, per_gap: bool = False) -> np.ndarray:
    """Integer frame numbers of stamps ``t`` on a clock of ``period`` s, from 0 at the first
    stamp (a dropped frame is a step of 2). ``per_gap``: each gap rounded to whole frames
    (robust to a rough ``period``, but one stamp late by over half a frame slips the count
    after it); else each stamp rounded on the clock through the stamps' mean offset (needs
    ``period`` accurate to a fraction of a frame over the span; a late stamp moves only
    itself, and of two stamps rounded into one frame the further goes to its side's
    neighbour)."""
    if per_gap:
        return np.concatenate([[0.0], np.cumsum(np.round(np.diff(t) / period))])
    k = np.round((t - t[0]) / period)
    frac = (t - np.mean(t - period * k)) / period
    k = np.round(frac)
    # Two stamps rounded into one frame: the one further from it (a stamp ~half a frame
    # late or early) goes to the neighbouring frame on its side.
    for i in np.nonzero(np.diff(k) == 0)[0]:
        j = i if abs(frac[i] - k[i]) > abs(frac[i + 1] - k[i + 1]) else i + 1
        k[j] += np.sign(frac[j] - k[j])
    return k - k[0]


def camera_period(trajectories: Sequence[ObservedTrajectory], *, iterations: int = 3) -> float:
    """The tracker's frame period [s] from the time stamps of its flights: per flight the
    least-squares line through (frame number, stamp), the frame numbers first counted from
    the gaps with the median gap as the period, then (``iterations - 1`` times) from each
    stamp on the fitted clock (:func:`_frame_index`); the median over flights.

    Raises:
        ValueError: naming ``trajectories`` when none has 3 stamps, or ``iterations``.
    """
    from ttrl.physics._checks import check_positive_int

    iterations = check_positive_int("iterations", iterations)
    periods = []
    for tr in trajectories:
        t = np.asarray(tr.t, dtype=np.float64)
        if len(t) < 3:
            continue
        period = float(np.median(np.diff(t)))
        for i in range(iterations):
            period = float(np.polyfit(_frame_index(t, period, per_gap=i == 0), t, 1)[0])
        periods.append(period)
    if not periods:
        raise ValueError("trajectories: no flight has 3 time stamps to find the frame period")
    return float(np.median(periods))


def regular_times(t: np.ndarray | torch.Tensor, period: float) -> np.ndarray:
    """Time stamps ``t [N]`` [s] put on a frame clock of ``period`` s: ``t0 + period * k``
    with ``k`` the frame numbers (:func:`_frame_index`) and ``t0`` the least-squares offset
    (the stamps' mean less ``period`` times the mean frame number), so the stamps' jitter is
    gone and their mean is kept. Each stamp is rounded on that clock, not gap by gap: needs
    each stamp within about half a frame of the fitted clock, so ``period`` accurate to a
    fraction of a frame over the span (:func:`_frame_index`).

    Raises:
        ValueError: naming ``t`` (not 1-D, not increasing, two stamps left in one frame, or
            a stamp over 3/4 of a frame off the fitted clock: they do not fit it) or
            ``period`` (not > 0).
    """
    period = check_positive("period", period)
    a = np.asarray(t, dtype=np.float64)
    if a.ndim != 1 or not np.isfinite(a).all():
        raise ValueError(f"t: expected finite stamps [N], got shape {a.shape}")
    if len(a) > 1 and not (np.diff(a) > 0).all():
        raise ValueError("t: stamps must be strictly increasing")
    k = _frame_index(a, period)
    out = float(np.mean(a - period * k)) + period * k
    if len(a) > 1 and not (np.diff(k) > 0).all():
        raise ValueError(f"t: two stamps fall in one frame of period {period} s")
    off = np.abs(a - out) / period
    if len(a) > 1 and off.max() > 0.75:
        i = int(np.argmax(off))
        raise ValueError(
            f"t: stamp {i} is {off[i]:.2f} frames off the clock of period {period} s fitted"
            " to the stamps (over 0.75): they do not fit a clock of that period"
        )
    return out
