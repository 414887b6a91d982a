"""Offline estimation of the ball model parameters from observed trajectories (II-B-3).

K_table comes from a linear least-squares fit of the velocities just after the table
bounces against those just before; C_d from a nonlinear least-squares fit of the
free-flight IVP (eq. 1) to the measured positions. The racket's K cannot be seen in
table bounces and is kept from the given model. This is offline code: numpy/scipy.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import torch
from scipy.ndimage import gaussian_filter1d
from scipy.optimize import least_squares
from scipy.sparse import lil_matrix

from ttrl.physics._checks import (
    check_increasing,
    check_model,
    check_positive,
    check_positive_int,
    check_tensor,
)
from ttrl.physics.bvp import solve_bvp
from ttrl.physics.flight import _free_flight_at, predict
from ttrl.physics.model import BallModel


@dataclass(frozen=True)
class ObservedTrajectory:
    """One measured ball flight (world frame).

    Attributes:
        t: sample times [T] [s], strictly increasing.
        pos: measured ball centre positions [T, 3] [m].
    """

    t: torch.Tensor
    pos: torch.Tensor


def synthetic_trajectories(
    n: int,
    model: BallModel,
    rate: float = 63.0,
    noise: float = 1e-3,
    seed: int = 0,
) -> list[ObservedTrajectory]:
    """``n`` noisy observed flights simulated with ``model`` (for tests of :func:`fit_parameters`).

    Each ball is launched from the opponent's end (x in [1.3, 1.7] m) so that it bounces
    once on the robot's half after 0.4-0.6 s (the paper's training launches, V-A), and is
    observed at ``rate`` Hz (63 positions/s, IV-A) until 0.25-0.4 s after the bounce, with
    i.i.d. Gaussian position noise of std ``noise`` [m] per axis. float64, CPU.
    """
    n = check_positive_int("n", n)
    model = check_model(model)
    rate = check_positive("rate", rate)
    noise = check_positive("noise", noise, allow_zero=True)
    rng = np.random.default_rng(seed)
    f64 = torch.float64
    start = torch.tensor(
        np.stack(
            [rng.uniform(1.3, 1.7, n), rng.uniform(-0.6, 0.6, n), rng.uniform(0.95, 1.15, n)], 1
        ),
        dtype=f64,
    )
    target = torch.tensor(
        np.stack(
            [
                rng.uniform(-1.1, -0.4, n),
                rng.uniform(-0.6, 0.6, n),
                np.full(n, model.contact_height),
            ],
            1,
        ),
        dtype=f64,
    )
    t_bounce = torch.tensor(rng.uniform(0.4, 0.6, n), dtype=f64)
    duration = t_bounce.numpy() + rng.uniform(0.25, 0.4, n)
    vel, ok = solve_bvp(start, target, t_bounce, model)
    if not bool(ok.all()):
        raise RuntimeError("synthetic_trajectories: a launch BVP did not converge")
    traj = predict(start, vel, float(duration.max()), 1.0 / rate, model)
    if not bool(traj.bounce.any(1).all()):
        raise RuntimeError("synthetic_trajectories: a launch missed the table")
    out = []
    for i in range(n):
        keep = traj.t <= duration[i]
        pos = traj.pos[i, keep] + torch.tensor(
            rng.normal(0.0, noise, (int(keep.sum()), 3)), dtype=f64
        )
        out.append(ObservedTrajectory(t=traj.t[keep].clone(), pos=pos))
    return out


def _as_arrays(i: int, tr: object) -> tuple[np.ndarray, np.ndarray]:
    """Trajectory ``i`` (ObservedTrajectory or ``(t, pos)``) as float64 arrays, checked."""
    name = f"trajectories[{i}]"
    if isinstance(tr, ObservedTrajectory):
        t, pos = tr.t, tr.pos
    elif isinstance(tr, tuple | list) and len(tr) == 2:
        t, pos = tr
    else:
        raise ValueError(
            f"{name}: expected ObservedTrajectory or (t, pos), got {type(tr).__name__}"
        )
    t_t = check_tensor(f"{name}.t", torch.as_tensor(np.asarray(t, dtype=np.float64)), (None,))
    p_t = check_tensor(
        f"{name}.pos", torch.as_tensor(np.asarray(pos, dtype=np.float64)), (t_t.shape[0], 3)
    )
    if t_t.shape[0] < 4:
        raise ValueError(f"{name}: need at least 4 samples, got {t_t.shape[0]}")
    check_increasing(f"{name}.t", t_t)
    return t_t.numpy(), p_t.numpy()


def _find_bounce(t: np.ndarray, pos: np.ndarray, model: BallModel, side: int) -> int | None:
    """Index of the lowest sample if it is a table bounce (z minimum near the table top,
    inside the footprint, z falling before and rising after), else None."""
    i = int(np.argmin(pos[:, 2]))
    if i < side or i > len(t) - 1 - side:
        return None
    near = pos[i, 2] < model.contact_height + 0.1  # at 63 Hz the nearest sample is <= ~5 cm off
    inside = abs(pos[i, 0]) <= model.table.half_length and abs(pos[i, 1]) <= model.table.half_width
    falls = pos[i - side, 2] > pos[i - 1, 2] and pos[i + side, 2] > pos[i + 1, 2]
    return i if near and inside and falls else None


def _smoothed_velocity(t: np.ndarray, x: np.ndarray, sigma: float) -> np.ndarray:
    """Finite-difference velocities [T, 3] of Gaussian-smoothed positions ``x [T, 3]``.

    ``sigma`` is in samples (the camera rate is taken as uniform over the segment).

    The segment is padded at both ends by cubic extrapolation (fitted to the end samples)
    before smoothing, so the kernel does not bend the ends: with quadratic padding the
    drag's jerk biased the end velocities by ~2 cm/s and K_table by ~2 %. The derivative is
    second-order accurate at the ends too (``edge_order=2``).
    """
    pad = int(4.0 * sigma + 0.5)  # gaussian_filter1d's kernel radius (truncate=4)
    dt = float(np.mean(np.diff(t)))
    nfit = min(len(t), max(2 * pad, 5))
    deg = min(3, nfit - 2)  # keep the end fits over-determined on short segments
    head = np.polyfit(t[:nfit] - t[0], x[:nfit], deg)
    tail = np.polyfit(t[-nfit:] - t[-1], x[-nfit:], deg)
    th = -dt * np.arange(pad, 0, -1)
    tt = dt * np.arange(1, pad + 1)
    padded = np.concatenate(
        [
            np.stack([np.polyval(head[:, a], th) for a in range(3)], 1),
            x,
            np.stack([np.polyval(tail[:, a], tt) for a in range(3)], 1),
        ]
    )
    smooth = gaussian_filter1d(padded, sigma, axis=0, mode="nearest")[pad : pad + len(t)]
    return np.gradient(smooth, t, axis=0, edge_order=2)


def _bounce_time(t: np.ndarray, z: np.ndarray, zc: float, lo: float, hi: float) -> float | None:
    """Time in [lo, hi] where a quadratic fit of ``z(t)`` meets ``zc``, or None."""
    c = np.polyfit(t - t[-1], z, 2)
    c[-1] -= zc
    roots = np.roots(c)
    roots = roots[np.isreal(roots)].real + t[-1]
    roots = roots[(roots >= lo) & (roots <= hi)]
    return float(roots[np.argmin(np.abs(roots - 0.5 * (lo + hi)))]) if len(roots) else None


def _bounce_velocities(
    t: np.ndarray, pos: np.ndarray, i: int, model: BallModel, sigma: float, window: int
) -> tuple[np.ndarray, np.ndarray]:
    """Velocities [3] just before and just after the bounce near sample ``i``.

    Smoothed velocities of each side are extrapolated linearly over the last (first)
    ``window`` samples to the bounce instant (gravity changes vz by ~0.16 m/s per sample).
    """
    zc = model.contact_height
    pre, post = slice(0, i), slice(i + 1, None)
    lo, hi = t[i - 1], t[i + 1]
    w = slice(-window, None)
    tb_all = [
        _bounce_time(t[pre][w], pos[pre][w, 2], zc, lo, hi),
        _bounce_time(t[post][:window], pos[post][:window, 2], zc, lo, hi),
    ]
    found = [x for x in tb_all if x is not None]
    tb = float(np.mean(found)) if found else float(t[i])
    v_pre = _smoothed_velocity(t[pre], pos[pre], sigma)
    v_post = _smoothed_velocity(t[post], pos[post], sigma)
    before = np.array([np.polyval(np.polyfit(t[pre][w], v_pre[w, a], 1), tb) for a in range(3)])
    after = np.array(
        [np.polyval(np.polyfit(t[post][:window], v_post[:window, a], 1), tb) for a in range(3)]
    )
    return before, after


def _fit_drag(
    segments: list[tuple[np.ndarray, np.ndarray]], model: BallModel, substeps: int
) -> float:
    """C_d by nonlinear least squares of IVP positions vs measurements, each segment's
    initial state fitted too (1 + 6 S parameters; the Jacobian is sparse by segment)."""
    s = len(segments)
    k = max(len(t) for t, _ in segments)
    steps = np.zeros((s, k - 1))
    meas = np.zeros((s, k, 3))
    mask = np.zeros((s, k), dtype=bool)
    p0 = [model.drag]
    for j, (t, p) in enumerate(segments):
        steps[j, : len(t) - 1] = np.diff(t)
        meas[j, : len(t)] = p
        mask[j, : len(t)] = True
        c = np.polyfit(t - t[0], p, 2)  # drag-free guess of the initial state at t[0]
        p0.extend([*c[2], *c[1]])
    steps_t = torch.as_tensor(steps)
    rows = np.repeat(np.arange(s)[:, None], k, 1)[mask]  # segment of each residual sample

    def residual(params: np.ndarray) -> np.ndarray:
        st = torch.as_tensor(params[1:].reshape(s, 6))
        pred = _free_flight_at(st[:, :3], st[:, 3:], steps_t, model, float(params[0]), substeps)
        return (pred.numpy() - meas)[mask].ravel()

    n_res = 3 * int(mask.sum())
    sparsity = lil_matrix((n_res, 1 + 6 * s), dtype=int)
    sparsity[:, 0] = 1
    for r, seg in enumerate(np.repeat(rows, 3)):
        sparsity[r, 1 + 6 * seg : 7 + 6 * seg] = 1
    lower = np.full(1 + 6 * s, -np.inf)
    lower[0] = 0.0
    sol = least_squares(
        residual,
        np.asarray(p0),
        jac_sparsity=sparsity,
        bounds=(lower, np.inf),
        x_scale="jac",
        method="trf",
    )
    return float(sol.x[0])


def fit_parameters(
    trajectories: Sequence[ObservedTrajectory | tuple[torch.Tensor, torch.Tensor]],
    model: BallModel | None = None,
    *,
    sigma: float = 2.5,
    window: int = 6,
    substeps: int = 4,
) -> BallModel:
    """Fit C_d (eq. 1) and K_table (eq. 2) to observed ball trajectories (II-B-3).

    Args:
        trajectories: observed flights, each an :class:`ObservedTrajectory` or ``(t [T],
            pos [T, 3])`` (world frame, SI), of any lengths; each holds at most one table
            bounce (the lowest sample decides) and no racket hit.
        model: starting point and fixed values (gravity, radius, table, k_racket);
            default :class:`BallModel`.
        sigma: std of the Gaussian smoothing of positions before finite differences [samples].
        window: samples on each side of a bounce used to extrapolate to the bounce instant.
        substeps: RK4 steps between consecutive samples in the C_d fit.

    Returns:
        ``model`` with ``drag`` and ``k_table`` replaced by the fit; ``k_table`` is kept
        when no trajectory shows a bounce. ``k_racket`` is always kept: table bounces do
        not inform it.
    """
    model = BallModel() if model is None else check_model(model)
    if isinstance(trajectories, ObservedTrajectory | tuple) or len(trajectories) == 0:
        raise ValueError("trajectories: expected a non-empty list of trajectories")
    sigma = check_positive("sigma", sigma)
    window = check_positive_int("window", window, minimum=3)
    substeps = check_positive_int("substeps", substeps)

    segments: list[tuple[np.ndarray, np.ndarray]] = []
    before, after = [], []
    for i, tr in enumerate(trajectories):
        t, pos = _as_arrays(i, tr)
        b = _find_bounce(t, pos, model, window)
        if b is None:
            segments.append((t, pos))
            continue
        vb, va = _bounce_velocities(t, pos, b, model, sigma, window)
        before.append(vb)
        after.append(va)
        segments.extend([(t[:b], pos[:b]), (t[b + 1 :], pos[b + 1 :])])
    segments = [sg for sg in segments if len(sg[0]) >= 4]
    if not segments:
        raise ValueError("trajectories: no free-flight segment with >= 4 samples")

    k_table = model.k_table
    if before:
        vb_arr, va_arr = np.stack(before), np.stack(after)
        k = (vb_arr * va_arr).sum(0) / (vb_arr * vb_arr).sum(0)  # LS through the origin per axis
        k_table = (float(k[0]), float(k[1]), float(k[2]))
    drag = _fit_drag(segments, model, substeps)
    if not math.isfinite(drag):
        raise ValueError("trajectories: the C_d fit did not converge")
    return dataclasses.replace(model, drag=drag, k_table=k_table)
