"""Offline estimation of the ball model parameters from observed trajectories (II-B-3).

One nonlinear least-squares fit (scipy) of whole observed flights, bounces included: every
flight's initial state (and spin) and the shared parameters asked for (gravity, C_d, lift,
K_table, table friction, spin decay, the table plane) are fitted together so that
:func:`ttrl.physics.flight.predict_at` (eq. 1 and eq. 2, the same code the simulators and
agents run) meets the measured positions at their own time stamps. A bounce needs no
samples of its own: the model finds it where its flight meets the table. The racket's K
cannot be seen in table bounces and is kept from the given model.
"""

from __future__ import annotations

import copy
import dataclasses
import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import torch
from scipy.optimize import least_squares
from scipy.sparse import csr_matrix
from threadpoolctl import threadpool_limits

from ttrl.physics._checks import (
    check_increasing,
    check_model,
    check_positive,
    check_positive_int,
    check_tensor,
)
from ttrl.physics.bvp import solve_bvp
from ttrl.physics.flight import MAX_QUERY_TIME, predict, predict_at
from ttrl.physics.model import LIFT_TEBBE, BallModel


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
    spin: torch.Tensor | None = None,
) -> list[ObservedTrajectory]:
    """``n`` noisy observed flights simulated with ``model`` (for tests of :func:`fit_parameters`).

    Each ball is launched from the opponent's end (x in [1.3, 1.7] m) so that it bounces
    once on the robot's half after 0.4-0.6 s (the paper's training launches, V-A), and is
    observed at ``rate`` Hz (63 positions/s, IV-A) until 0.25-0.4 s after the bounce, with
    i.i.d. Gaussian position noise of std ``noise`` [m] per axis. float64, CPU.
    ``spin [n, 3]`` [rad/s] launches the balls spinning (aimed by the spinless BVP, so they
    land near, not at, the drawn targets).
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
    if spin is not None:
        spin = check_tensor("spin", torch.as_tensor(spin, dtype=f64), (n, 3))
    traj = predict(start, vel, float(duration.max()), 1.0 / rate, model, spin=spin)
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
    span = float(t_t[-1] - t_t[0])
    if span > MAX_QUERY_TIME:
        raise ValueError(
            f"{name}.t: spans {span:.4g}, more than {MAX_QUERY_TIME} s of flight (times in "
            "milliseconds? seconds expected)"
        )
    return t_t.numpy(), p_t.numpy()


# Shared parameters fit_parameters can fit (``fit=``); "k_table" is three (or name one:
# "k_table_x"), "plane" is the table plane in the data: a tilt about x and y [rad] and a
# height offset [m].
FITTABLE = (
    "gravity", "drag", "lift", "k_table", "k_table_x", "k_table_y", "k_table_z",
    "table_friction", "spin_decay", "plane",
)  # fmt: skip


@dataclass(frozen=True)
class BallFit:
    """What :func:`fit_parameters` found, and how well it is determined.

    Attributes:
        model: the fitted :class:`BallModel`.
        values, std: each fitted scalar (``k_table`` as ``k_table_x/y/z``, the plane as
            ``tilt_x``, ``tilt_y`` [rad], ``height`` [m], ``table_friction`` as its inverse
            ``table_friction_inv``) and its 1-sigma uncertainty (Gauss-Newton covariance at
            the optimum, scaled by the residual variance).
        residuals: per flight, the distance of each measured sample from the fitted flight
            [m] (the same order as the input).
        rms: root mean square of all those distances [m].
        n_flights, n_samples: flights and positions used.
        n_bounces: flights whose fitted flight bounces within their observed span with
            samples after the bounce (the bounce parameters rest on these).
        states: per flight the fitted state at its first sample ``[F, 9]`` (position,
            velocity, spin; spin 0 when not fitted).
        plane: the fitted table-plane correction applied to the data, ``(tilt_x, tilt_y,
            height)`` (zeros when not fitted); :func:`apply_plane` maps data with it.
    """

    model: BallModel
    values: dict[str, float]
    std: dict[str, float]
    residuals: list[np.ndarray]
    rms: float
    n_flights: int
    n_samples: int
    n_bounces: int
    states: np.ndarray
    plane: tuple[float, float, float]


def apply_plane(pos: torch.Tensor, plane: Sequence[float]) -> torch.Tensor:
    """Positions ``[..., 3]`` corrected by a fitted plane ``(tilt_x, tilt_y, height)``:
    rotated by ``tilt_x`` about x, then ``tilt_y`` about y (through the origin, small
    angles), then raised by ``height``."""
    ax, ay, dz = (float(v) for v in plane)
    cx, sx, cy, sy = math.cos(ax), math.sin(ax), math.cos(ay), math.sin(ay)
    rx = torch.tensor([[1, 0, 0], [0, cx, -sx], [0, sx, cx]], dtype=pos.dtype)
    ry = torch.tensor([[cy, 0, sy], [0, 1, 0], [-sy, 0, cy]], dtype=pos.dtype)
    return pos @ (ry @ rx).T + torch.tensor([0.0, 0.0, dz], dtype=pos.dtype)


def _initial_state(t: np.ndarray, pos: np.ndarray, window: float) -> np.ndarray:
    """Position and velocity at ``t[0]`` [6] from a quadratic fit of the samples within
    ``window`` s of the start, before the lowest sample (a drag-free guess)."""
    low = int(np.argmin(pos[:, 2]))
    use = (t - t[0] <= window) & (np.arange(len(t)) < max(low, 3))
    if use.sum() < 3:
        use = np.arange(len(t)) < 3
    c = np.polyfit(t[use] - t[0], pos[use], 2)
    return np.concatenate([c[2], c[1]])


def _names(fit: Sequence[str]) -> list[str]:
    """The scalar parameter names of the shared parameters ``fit``."""
    out: list[str] = []
    for f in fit:
        if f == "k_table":
            out += ["k_table_x", "k_table_y", "k_table_z"]
        elif f == "plane":
            out += ["tilt_x", "tilt_y", "height"]
        elif f == "table_friction":
            out.append("table_friction_inv")
        else:
            out.append(f)
    return out


def _model_of(base: BallModel, names: list[str], x: np.ndarray, checked: bool = True) -> BallModel:
    """``base`` with the shared scalars ``x`` (named ``names``) put in; ``checked=False``
    skips BallModel's validation (inside the fit, where K_table may pass 1 on its way)."""
    kw: dict[str, object] = {}
    k = list(base.k_table)
    for name, v in zip(names, x, strict=True):
        if name.startswith("k_table_"):
            k["xyz".index(name[-1])] = float(v)
        elif name == "table_friction_inv":
            kw["table_friction"] = math.inf if v <= 0 else 1.0 / float(v)
        elif name in ("tilt_x", "tilt_y", "height"):
            continue
        else:
            kw[name] = float(v)
    kw["k_table"] = tuple(k)
    if checked:
        return dataclasses.replace(base, **kw)
    out = copy.copy(base)
    for key, v in kw.items():
        object.__setattr__(out, key, v)
    return out


# Up to this many unknowns the fit takes dense exact trust-region steps (fewer iterations);
# above, LSMR steps on the sparse Jacobian (hundreds of flights).
_DENSE_UNKNOWNS = 600

# Parameter bounds: wide; K_table may pass magnitude 1 inside the fit, and an optimum
# significantly beyond it (an energy-creating bounce) is reported, not returned.
_BOUNDS = {
    "gravity": (1.0, 20.0),
    "drag": (0.0, 5.0),
    "lift": (0.0, 0.05),
    "k_table_x": (0.0, 3.0),
    "k_table_y": (0.0, 3.0),
    "k_table_z": (-3.0, -1e-3),
    "table_friction_inv": (0.0, 1e3),
    "spin_decay": (0.0, 50.0),
    "tilt_x": (-0.3, 0.3),
    "tilt_y": (-0.3, 0.3),
    "height": (-0.5, 0.5),
}


def fit_parameters(
    trajectories: Sequence[ObservedTrajectory | tuple[torch.Tensor, torch.Tensor]],
    model: BallModel | None = None,
    *,
    fit: Sequence[str] = ("drag", "k_table"),
    spin: bool | None = None,
    noise: float = 2e-3,
    spin_std: float = 300.0,
    init_window: float = 0.1,
    max_step: float = 0.01,
    max_nfev: int = 200,
) -> BallFit:
    """Fit ball model parameters to observed flights, bounces included (II-B-3).

    Every flight's initial state at its first sample (position, velocity and, when
    spinning, spin) and the shared parameters ``fit`` are found together by nonlinear
    least squares (scipy ``least_squares``, trust region, Jacobian by finite differences
    on its sparsity): :func:`ttrl.physics.flight.predict_at` from each state must meet the
    measured positions at their own time stamps (any spacing). A flight may hold one or
    more table bounces or none; the model finds each where the flight meets the table, so
    a bounce with one sample after it still counts.

    Args:
        trajectories: observed flights, each an :class:`ObservedTrajectory` or ``(t [T] s,
            pos [T, 3] m)``, world frame (see :mod:`ttrl.physics.data` for recordings in
            another frame), no racket hit.
        model: starting point and fixed values; default :class:`BallModel`.
        fit: shared parameters to fit, from :data:`FITTABLE` (the others stay ``model``'s).
        spin: fit each flight's spin (default: when ``model.lift > 0`` or "lift" is fitted).
            Spin along the velocity moves a ball only through a bounce, so the spins carry
            a weak zero-mean prior of std ``spin_std`` [rad/s].
        noise: the position noise std [m] the spin prior is weighed against.
        init_window: the first seconds of each flight that give its starting guess.
        max_step: largest RK4 step [s].
        max_nfev: most trust-region iterations (``least_squares``'s ``max_nfev``).

    Returns:
        :class:`BallFit` (the model, each value with its uncertainty, residuals, counts).

    Raises:
        ValueError: naming the argument, for bad input (times in milliseconds included), an
            unknown ``fit`` entry, or a fitted table bounce that creates energy (an entry of
            ``k_table`` pushed to magnitude 1: the flights are in another frame, bounce
            twice, or are hit).
    """
    model = BallModel() if model is None else check_model(model)
    if isinstance(trajectories, ObservedTrajectory | tuple) or len(trajectories) == 0:
        raise ValueError("trajectories: expected a non-empty list of trajectories")
    if isinstance(fit, str):
        raise ValueError(f"fit: expected a sequence of names from {FITTABLE}, got {fit!r}")
    bad = [f for f in fit if f not in FITTABLE]
    if bad:
        raise ValueError(f"fit: unknown parameters {bad}; known: {FITTABLE}")
    noise = check_positive("noise", noise)
    spin_std = check_positive("spin_std", spin_std)
    init_window = check_positive("init_window", init_window)
    max_step = check_positive("max_step", max_step)
    max_nfev = check_positive_int("max_nfev", max_nfev)
    spinning = (model.lift > 0 or "lift" in fit) if spin is None else bool(spin)
    if "lift" in fit and model.lift == 0:
        model = dataclasses.replace(model, lift=LIFT_TEBBE)  # a start the fit can move

    data = [_as_arrays(i, tr) for i, tr in enumerate(trajectories)]
    n_f = len(data)
    k = max(len(t) for t, _ in data)
    times = np.zeros((n_f, k))
    meas = np.zeros((n_f, k, 3))
    mask = np.zeros((n_f, k), dtype=bool)
    for j, (t, p) in enumerate(data):
        times[j, : len(t)] = t - t[0]
        times[j, len(t) :] = t[-1] - t[0]  # padding repeats the last time, masked out
        meas[j, : len(t)] = p
        mask[j, : len(t)] = True
    times_t = torch.as_tensor(times)
    meas_t = torch.as_tensor(meas)
    names = _names(fit)
    n_g = len(names)
    per = 9 if spinning else 6
    x0 = [_start_value(model, n) for n in names]
    for t, p in data:
        x0.extend(_initial_state(t, p, init_window))
        if spinning:
            x0.extend([0.0, 0.0, 0.0])
    x0_arr = np.asarray(x0)
    lo = np.full(len(x0_arr), -np.inf)
    hi = np.full(len(x0_arr), np.inf)
    for i, n in enumerate(names):
        lo[i], hi[i] = _BOUNDS[n]
    inner = np.isfinite(lo)  # shared scalars: start strictly inside their bounds
    pad = 1e-6 * (hi[inner] - lo[inner])
    x0_arr[inner] = np.clip(x0_arr[inner], lo[inner] + pad, hi[inner] - pad)
    prior_w = noise / spin_std
    plane_idx = [names.index(n) if n in names else -1 for n in ("tilt_x", "tilt_y", "height")]

    def unpack(
        x: np.ndarray, checked: bool = False
    ) -> tuple[BallModel, torch.Tensor, tuple[float, float, float]]:
        m = _model_of(model, names, x[:n_g], checked)
        st = torch.as_tensor(x[n_g:].reshape(n_f, per))
        plane = tuple(float(x[i]) if i >= 0 else 0.0 for i in plane_idx)
        return m, st, plane  # type: ignore[return-value]

    def predicted(x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        m, st, plane = unpack(x)
        sp = st[:, 6:9] if spinning else None
        out = predict_at(st[:, :3], st[:, 3:6], times_t, m, spin=sp, max_step=max_step)
        target = apply_plane(meas_t, plane) if any(plane) else meas_t
        return out.pos.numpy(), target.numpy()

    def residual(x: np.ndarray) -> np.ndarray:
        pred, target = predicted(x)
        r = (pred - target)[mask].ravel()
        if spinning:
            r = np.concatenate([r, prior_w * x[n_g:].reshape(n_f, per)[:, 6:9].ravel()])
        return r

    rows = np.repeat(np.arange(n_f)[:, None], k, 1)[mask]
    # Residual rows of each flight (its samples, then its spin prior).
    own = np.concatenate([np.repeat(rows, 3), np.arange(n_f).repeat(3) if spinning else []])
    own = own.astype(int)
    n_res = len(own)

    dense = n_g + per * n_f <= _DENSE_UNKNOWNS

    def jacobian(x: np.ndarray) -> np.ndarray | csr_matrix:
        """Forward differences, one shared scalar at a time and each per-flight entry for
        all flights at once (flights do not see each other's states): n_g + 9 calls."""
        r0 = residual(x)
        shared = np.zeros((len(r0), n_g))
        for i in range(n_g):
            h = 1e-7 * max(1.0, abs(x[i]))
            h = -h if x[i] + h > hi[i] else h
            xp = x.copy()
            xp[i] += h
            shared[:, i] = (residual(xp) - r0) / h
        vals, cols_all = [], []
        for j in range(per):
            cols = n_g + per * np.arange(n_f) + j
            h = 1e-7 * np.maximum(1.0, np.abs(x[cols]))
            xp = x.copy()
            xp[cols] += h
            vals.append((residual(xp) - r0) / h[own])
            cols_all.append(cols[own])
        rows_all = np.tile(np.arange(len(r0)), per)
        own_part = csr_matrix(
            (np.concatenate(vals), (rows_all, np.concatenate(cols_all))), shape=(len(r0), len(x))
        )
        if dense:
            out = own_part.toarray()
            out[:, :n_g] = shared
            return out
        return (own_part + csr_matrix((shared.ravel(), (np.repeat(np.arange(len(r0)), n_g),
                np.tile(np.arange(n_g), len(r0)))), shape=(len(r0), len(x)))).tocsr()  # fmt: skip

    # One BLAS thread: the dense steps are small, and threads fighting over busy cores
    # made each SVD 50x slower.
    with threadpool_limits(1):
        sol = _solve(residual, jacobian, x0_arr, lo, hi, max_nfev, dense)
    x = sol.x.copy()

    if not np.isfinite(x).all():
        raise ValueError("trajectories: the fit did not converge")
    # Uncertainty: (J^T J)^-1 s^2 at the optimum (the shared block of the inverse).
    jac = sol.jac
    jtj = (jac.T @ jac).toarray() if hasattr(jac, "toarray") else jac.T @ jac
    dof = max(1, n_res - len(x))
    s2 = float(sol.fun @ sol.fun) / dof
    cov = np.linalg.pinv(jtj) * s2
    std = np.sqrt(np.clip(np.diag(cov), 0.0, None))
    fitted, st, plane = unpack(x)
    sp = st[:, 6:9] if spinning else None
    span = times_t.amax(1)
    n_b = 0
    traj = predict(st[:, :3], st[:, 3:6], float(span.max()) + 1e-3, 1e-3, fitted, spin=sp)
    for j in range(n_f):
        hits = traj.bounce[j].nonzero()
        if len(hits) and float(traj.t[int(hits[0, 0])]) < float(span[j]):
            n_b += 1
    if n_b == 0:  # no bounce seen: the bounce parameters stay the model's, undetermined
        for i, n in enumerate(names):
            if n.startswith("k_table") or n == "table_friction_inv":
                x[i], std[i] = _start_value(model, n), math.nan
    for i, n in enumerate(names):
        if n.startswith("k_table") and abs(x[i]) > 1.0:
            if abs(x[i]) - 1.0 > 2.0 * std[i]:
                raise ValueError(
                    f"trajectories: the fitted table bounce creates energy ({n} = "
                    f"{x[i]:.3f} +- {std[i]:.3f}, magnitude > 1): check the frame (table "
                    "height and footprint), that each flight bounces once on the table and "
                    "is not hit, and whether the balls spin (fit lift)"
                )
            x[i] = math.copysign(1.0, x[i])  # within 2 sigma of the limit: at the limit
    fitted, st, plane = unpack(x, checked=True)
    pred, target = predicted(x)
    dist = np.linalg.norm(pred - target, axis=-1)
    residuals = [dist[j][mask[j]] for j in range(n_f)]
    states = np.zeros((n_f, 9))
    states[:, :per] = st.numpy()
    all_d = np.concatenate(residuals)
    return BallFit(
        model=fitted,
        values={n: float(x[i]) for i, n in enumerate(names)},
        std={n: float(std[i]) for i, n in enumerate(names)},
        residuals=residuals,
        rms=float(np.sqrt(np.mean(all_d * all_d))),
        n_flights=n_f,
        n_samples=int(mask.sum()),
        n_bounces=n_b,
        states=states,
        plane=plane,
    )


def _solve(residual, jacobian, x0, lo, hi, max_nfev, dense):  # type: ignore[no-untyped-def]
    """scipy's trust-region least squares: dense exact steps up to ``_DENSE_UNKNOWNS``
    unknowns, else LSMR steps on the sparse Jacobian."""
    return least_squares(
        residual,
        x0,
        jac=jacobian,
        bounds=(lo, hi),
        x_scale="jac",
        method="trf",
        tr_solver="exact" if dense else "lsmr",
        ftol=1e-6,
        max_nfev=max_nfev,
    )


def _start_value(model: BallModel, name: str) -> float:
    """The starting value of the shared scalar ``name``: ``model``'s."""
    if name.startswith("k_table_"):
        return model.k_table["xyz".index(name[-1])]
    if name == "table_friction_inv":  # no cap is a flat start: begin at tt3d's mu = 0.3
        inv = model.friction_inv("table")
        return inv if inv > 0 else 1.0 / 0.3
    if name in ("tilt_x", "tilt_y", "height"):
        return 0.0
    return float(getattr(model, name))
