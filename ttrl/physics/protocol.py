"""The held-out protocol of issue 15: the ball model on real recorded balls.

For each shared recording file (``../shared/data/ball-recordings/``, or ``$TTRL_DATA_DIR``):
the frame transform and the model are fitted on the first half of the trajectories in h5
key order; on each trajectory of the second half the state is estimated from 7 samples at
~63 Hz (every sample at least 1/63 s after the last one kept, from the first sample on: the
ball as the robot first sees it), predicted with the fitted model, and compared with the
recorded position 30 ms and 100 ms after the recorded bounce (where the robot hits); the
predicted bounce time is compared with the recorded one. Queries the recording does not
cover (it ends, or a gap > 12 ms) are left out and counted.

``experiments/ball_data.py`` prints it; ``tests/physics/test_real_balls.py`` checks it.

Models (``--model``, fitted on the first half only):

- ``paper``: the paper's spinless model, ``fit_parameters(fit=("drag", "k_table_x",
  "k_table_z"))`` (``k_table_y`` is not determinable from these flights without spin), and
  its polynomial estimator (``estimate_state``, II-B-2);
- ``spinless``: the same model with the model-based estimator (``estimate_ball``, lift 0);
- ``spin``: Magnus lift fixed at Tebbe et al.'s (``LIFT_TEBBE``; in flight it is not
  separable from the spin's size), per-flight spins, C_d, k_x, k_z and the table friction
  of the contact bounce fitted (k_y as in ``paper``); ``estimate_ball`` with the fitted
  flights' mean spin (and their spread) as its prior.

Options of the other variants (:class:`Variant`, :data:`VARIANTS`; chosen by
:func:`cross_validate` inside the first half, RESULTS.md "Issue 15: real balls"):
``clock`` (the stamps on the tracker's 180 Hz frame clock), ``up="flight"`` (the
recording's up from its free flights, C_d fitted with it: the frame is tilted ~2.4 deg
against gravity), ``post_window`` (fit up to 0.12 s after the bounce: a spinless model
cannot follow the topspin the bounce gives), ``spin_prior="pre_bounce"`` (the spin prior
from the flights before their bounces) and ``state_prior`` (the launcher's spread of first
states, learned on the training half). Kept: ``spinless_up_win_clock`` (no prior beyond
the physics), ``spinless_up_win_clock_prior`` (with the launcher prior),
``spin_clock_pre`` (the spin model, both files).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
import torch

from ttrl.physics._checks import check_positive_int
from ttrl.physics.data import (
    FrameTransform,
    camera_period,
    find_bounce,
    fit_frame,
    load_recordings,
    recording_path,
    regular_times,
)
from ttrl.physics.estimation import estimate_ball, estimate_state
from ttrl.physics.fitting import ObservedTrajectory, apply_plane, fit_parameters
from ttrl.physics.flight import predict, predict_at
from ttrl.physics.model import LIFT_TEBBE, BallModel

# The paper's camera rate (IV-A) and estimator size (II-B-2).
RATE = 63.0
N_EST = 7
QUERIES = (0.03, 0.10)  # s after the recorded bounce
# The spin model's fitted shared parameters (lift fixed: see the module docstring).
SPIN_FIT = ("drag", "k_table_x", "k_table_z", "table_friction")
# The state prior's floor (pos [m], vel [m/s]): a fitted first state's own uncertainty.
PRIOR_FLOOR = (1e-3, 1e-3, 1e-3, 1e-2, 1e-2, 1e-2)
MAX_GAP = 0.012  # s: a query needs a recorded sample this close on each side


@dataclass
class FileResult:
    """The protocol's numbers for one file (errors in mm, times in ms)."""

    name: str
    model: str
    n_fit: int
    n_test: int
    errors: dict[str, list[float]] = field(default_factory=dict)
    bounce_time_error: list[float] = field(default_factory=list)
    left_out: dict[str, int] = field(default_factory=dict)
    fitted: dict[str, object] = field(default_factory=dict)
    fit_error: str | None = None
    diagnostics: dict[str, list] = field(default_factory=dict)
    # cross_validate: the folds whose fit was refused (fold index, message); the numbers
    # above are from the other folds.
    fold_errors: list[tuple[int, str]] = field(default_factory=list)
    folds: int = 0

    def summary(self) -> dict[str, object]:
        out: dict[str, object] = {"file": self.name, "model": self.model}
        for key, e in self.errors.items():
            a = np.asarray(e)
            out[key] = (
                {"median_mm": float(np.median(a)), "p90_mm": float(np.percentile(a, 90)),
                 "n": len(a)} if len(a) else {"n": 0}
            )  # fmt: skip
        b = np.abs(np.asarray(self.bounce_time_error))
        out["bounce_time"] = (
            {"median_ms": float(np.median(b)), "p90_ms": float(np.percentile(b, 90)), "n": len(b)}
            if len(b)
            else {"n": 0}
        )
        out["left_out"] = self.left_out
        if self.fit_error:
            out["fit_error"] = self.fit_error
        if self.fold_errors:
            out["fold_errors"] = [list(e) for e in self.fold_errors]
            out["note"] = (
                f"fit refused in fold(s) {[f for f, _ in self.fold_errors]} of {self.folds}:"
                f" the numbers are from the other {self.folds - len(self.fold_errors)}"
            )
        return out


def estimation_samples(t: np.ndarray, rate: float = RATE, n: int = N_EST) -> np.ndarray:
    """Indices of ``n`` samples at most ``rate`` Hz from the first one (greedy)."""
    keep = [0]
    for i in range(1, len(t)):
        if t[i] - t[keep[-1]] >= 1.0 / rate - 1e-4:
            keep.append(i)
            if len(keep) == n:
                break
    return np.asarray(keep)


def recorded_at(t: np.ndarray, pos: np.ndarray, tq: float) -> np.ndarray | None:
    """The recorded position at ``tq`` (linear between the two samples around it; their
    spacing is ~5.5 ms, so the curvature error is below 0.1 mm), or None if not covered."""
    j = int(np.searchsorted(t, tq))
    if j == 0 or j >= len(t) or t[j] - tq > MAX_GAP or tq - t[j - 1] > MAX_GAP:
        return None
    w = (tq - t[j - 1]) / (t[j] - t[j - 1])
    return (1 - w) * pos[j - 1] + w * pos[j]


@dataclass(frozen=True)
class Variant:
    """One model + estimator of the protocol (:data:`VARIANTS`).

    Attributes:
        fit: the shared parameters :func:`fit_parameters` fits on the training flights.
        lift: the model's Magnus lift (0: spinless; > 0 fixed, per-flight spins fitted).
        estimator: "polynomial" (:func:`estimate_state`, the paper's) or "model"
            (:func:`estimate_ball`).
        clock: put every time stamp the fit and the estimator see on the tracker's frame
            clock (:func:`ttrl.physics.data.regular_times`, the period from the training
            flights' stamps, :func:`ttrl.physics.data.camera_period`); the recorded truth
            and bounce keep their stamps.
        post_window: fit the training flights only up to this long [s] after their
            recorded bounce (None: whole flights).
        up: the recording frame's up: "data" (its +z, as the data's README states) or
            "flight" (gravity's direction from a fit of the training flights before their
            bounces, C_d fitted with it: :func:`flight_up`); the table plane goes through
            the bounce points with that normal (:func:`ttrl.physics.data.fit_frame`).
        spin_prior: the spin-aware estimator's spin prior: the mean and spread of the spins
            the training fit gives its flights ("flights"; they also carry what the bounce
            and the flight after it need), or of spins fitted to the flights before their
            bounces only, with the fitted model ("pre_bounce": what the 7 samples see).
        state_prior: the estimator's prior on the state at the first sample: the mean and
            covariance of the training flights' fitted first states (:data:`PRIOR_FLOOR`
            added to the variances): the launcher's spread, learned on the training half.
    """

    fit: tuple[str, ...]
    lift: float = 0.0
    estimator: str = "model"
    clock: bool = False
    post_window: float | None = None
    up: str = "data"
    state_prior: bool = False
    spin_prior: str = "flights"


SPINLESS_FIT = ("drag", "k_table_x", "k_table_z")
VARIANTS: dict[str, Variant] = {
    "paper": Variant(SPINLESS_FIT, estimator="polynomial"),
    "spinless": Variant(SPINLESS_FIT),
    "spin": Variant(SPIN_FIT, lift=LIFT_TEBBE),
    # candidates (chosen by cross_validate on the first half)
    "spinless_clock": Variant(SPINLESS_FIT, clock=True),
    "spinless_plane": Variant((*SPINLESS_FIT, "plane")),
    "spinless_plane_win": Variant((*SPINLESS_FIT, "plane"), post_window=0.12),
    "spinless_plane_clock": Variant((*SPINLESS_FIT, "plane"), clock=True),
    "spinless_plane_win_clock": Variant((*SPINLESS_FIT, "plane"), clock=True, post_window=0.12),
    "spinless_up_win_clock": Variant(SPINLESS_FIT, clock=True, post_window=0.12, up="flight"),
    "spinless_up_clock": Variant(SPINLESS_FIT, clock=True, up="flight"),
    "spin_up_clock": Variant(SPIN_FIT, lift=LIFT_TEBBE, clock=True, up="flight"),
    "spinless_up_win_clock_prior": Variant(
        SPINLESS_FIT, clock=True, post_window=0.12, up="flight", state_prior=True
    ),
    "spinless_clock_prior": Variant(SPINLESS_FIT, clock=True, state_prior=True),
    "spinless_prior": Variant(SPINLESS_FIT, state_prior=True),
    "spin_up_clock_pre": Variant(
        SPIN_FIT, lift=LIFT_TEBBE, clock=True, up="flight", spin_prior="pre_bounce"
    ),
    "spin_up_win_clock_pre": Variant(
        SPIN_FIT,
        lift=LIFT_TEBBE,
        clock=True,
        up="flight",
        post_window=0.12,
        spin_prior="pre_bounce",
    ),
    "spin_pre": Variant(SPIN_FIT, lift=LIFT_TEBBE, spin_prior="pre_bounce"),
    "spin_clock": Variant(SPIN_FIT, lift=LIFT_TEBBE, clock=True),
    "spin_clock_pre": Variant(SPIN_FIT, lift=LIFT_TEBBE, clock=True, spin_prior="pre_bounce"),
    "spin_plane": Variant((*SPIN_FIT, "plane"), lift=LIFT_TEBBE),
    "spin_plane_clock": Variant((*SPIN_FIT, "plane"), lift=LIFT_TEBBE, clock=True),
}
MODELS = tuple(VARIANTS)


def run_file(name: str, model_kind: str, *, diagnose: bool = False) -> FileResult:
    """The held-out protocol on recording ``name`` (see the module docstring) with the model
    ``model_kind`` (a key of :data:`VARIANTS`); ``diagnose``: see :func:`run_split`."""
    if model_kind not in VARIANTS:
        raise ValueError(f"model_kind: expected one of {MODELS}, got {model_kind!r}")
    raw = load_recordings(recording_path(name))
    half = len(raw) // 2
    return run_split(name, raw[:half], raw[half:], model_kind, diagnose=diagnose)


def cross_validate(
    name: str, model_kind: str, folds: int = 2, *, diagnose: bool = False
) -> FileResult:
    """The protocol inside the FIRST half of recording ``name`` only (the half the held-out
    run fits on): its flights in h5 key order are cut into ``folds`` contiguous parts, each
    is tested with the model fitted on the others, and the errors are pooled. Choices
    (variants, estimator settings) are made on these numbers, never on the second half.

    A fold whose fit is refused adds nothing (not to ``n_fit``/``n_test`` either) and is
    listed in ``fold_errors`` (index from 0, message); when every fold is refused,
    ``fit_error`` joins their messages."""
    if model_kind not in VARIANTS:
        raise ValueError(f"model_kind: expected one of {MODELS}, got {model_kind!r}")
    folds = check_positive_int("folds", folds)
    raw = load_recordings(recording_path(name))
    first = raw[: len(raw) // 2]
    if not 2 <= folds <= len(first):
        raise ValueError(f"folds: expected 2..{len(first)}, got {folds}")
    cuts = np.linspace(0, len(first), folds + 1).round().astype(int)
    pooled = FileResult(name, f"{model_kind} (cv {folds} folds, first half)", 0, 0, folds=folds)
    pooled.fitted = {"folds": []}
    for i, (a, b) in enumerate(zip(cuts[:-1], cuts[1:], strict=True)):
        part = run_split(name, first[:a] + first[b:], first[a:b], model_kind, diagnose=diagnose)
        if part.fit_error is not None:  # this fold has no numbers: leave it out, say so
            pooled.fold_errors.append((i, part.fit_error))
            continue
        pooled.n_fit += part.n_fit
        pooled.n_test += part.n_test
        for key, e in part.errors.items():
            pooled.errors.setdefault(key, []).extend(e)
        pooled.bounce_time_error += part.bounce_time_error
        for key, d in part.diagnostics.items():
            pooled.diagnostics.setdefault(key, []).extend(d)
        for key, n in part.left_out.items():
            pooled.left_out[key] = pooled.left_out.get(key, 0) + n
        pooled.fitted["folds"].append({"fold": i} | part.fitted)  # type: ignore[union-attr]
    if len(pooled.fold_errors) == folds:
        pooled.fit_error = "; ".join(f"fold {i}: {e}" for i, e in pooled.fold_errors)
    return pooled


def run_split(
    name: str,
    train_raw: Sequence[ObservedTrajectory],
    test_raw: Sequence[ObservedTrajectory],
    model_kind: str,
    *,
    diagnose: bool = False,
) -> FileResult:
    """The protocol with the frame and model fitted on ``train_raw`` and tested on each
    flight of ``test_raw`` (both in the recording's frame).

    ``diagnose``: also split each 30 ms error (``FileResult.diagnostics``, mm): the same
    model from a reference state (:func:`estimate_ball` on all samples up to
    :data:`REF_BEFORE` before the recorded bounce) against the recording ("ref_30ms": the
    flight's last bit and the bounce model), the 7-sample prediction against the
    reference's ("state_30ms": the estimate's error carried to there), and the 7-sample
    prediction against the recording just before the bounce ("pre_bounce")."""
    spec = VARIANTS[model_kind]
    no_bounce: dict[str, int] = {}  # training flights a pre-bounce fit left out
    try:  # refusals (no stamps for the clock, too few bounces to place the table): say so
        period = camera_period(train_raw) if spec.clock else None
        frame = fit_frame(train_raw)
        if spec.up == "flight":
            up, no_bounce["up_fit_no_bounce"] = flight_up(train_raw, frame, period)
            frame = fit_frame(train_raw, up=up)
    except ValueError as err:
        n_fit, n_test = len(train_raw), len(test_raw)
        return FileResult(name, model_kind, n_fit, n_test, left_out=no_bounce, fit_error=str(err))
    train = [frame.trajectory(tr) for tr in train_raw]
    test = [frame.trajectory(tr) for tr in test_raw]
    if spec.post_window is not None:  # a flight without a recorded bounce: all of it
        train = [_until(tr, spec.post_window) or tr for tr in train]
    if period is not None:
        train = [ObservedTrajectory(_times(tr.t.numpy(), period), tr.pos) for tr in train]
    try:
        if spec.lift > 0:
            fit = fit_parameters(train, BallModel(lift=spec.lift), fit=spec.fit)
            spins = fit.states[:, 6:9]
            if spec.spin_prior == "pre_bounce":
                pre, no_bounce["spin_prior_no_bounce"] = _pre_bounce(train)
                pre = [type(tr)(tr.t, apply_plane(tr.pos, fit.plane)) for tr in pre]
                spins = fit_parameters(pre, fit.model, fit=()).states[:, 6:9]
            prior = (torch.as_tensor(spins.mean(0)), float(max(10.0, spins.std(0).max())))
        else:
            # Lateral speeds are ~0.1 m/s and change at the bounce by more than their size
            # (spin): k_table_y is not determinable without spin, kept at the default.
            fit = fit_parameters(train, fit=spec.fit)
            prior = None
    except ValueError as err:  # the fit refuses (e.g. an energy-creating bounce): say so
        n_fit, n_test = len(train), len(test)
        return FileResult(name, model_kind, n_fit, n_test, left_out=no_bounce, fit_error=str(err))
    model = fit.model
    s_prior = None
    if spec.state_prior:
        first = fit.states[:, :6]
        cov = np.cov(first.T) + np.diag(PRIOR_FLOOR) ** 2
        s_prior = (torch.as_tensor(first.mean(0)), torch.as_tensor(cov))
    # The fitted plane correction applies to every flight of this frame (test ones too).
    test = [type(tr)(tr.t, apply_plane(tr.pos, fit.plane)) for tr in test]
    res = FileResult(name, model_kind, len(train), len(test))
    res.fitted = {
        "values": fit.values,
        "std": fit.std,
        "rms_mm": 1000 * fit.rms,
        "n_flights": fit.n_flights,
        "n_bounces": fit.n_bounces,
        "spin_prior": None if prior is None else [prior[0].tolist(), prior[1]],
        "frame_offset_m": frame.offset.tolist(),
        "camera_period_ms": None if period is None else 1000 * period,
    }
    res.errors = {f"{int(q * 1000)}ms_after_bounce": [] for q in QUERIES}
    res.left_out = {"no_recorded_bounce": 0} | {k: 0 for k in res.errors} | no_bounce
    for tr in test:
        t, p = tr.t.numpy(), tr.pos.numpy()
        b = find_bounce(t, p)
        if b is None:
            res.left_out["no_recorded_bounce"] += 1
            continue
        sel = estimation_samples(t)
        t_est = _times(t[sel], period)[None]
        p_est = torch.as_tensor(p[sel])[None]
        w0 = None
        if spec.estimator == "polynomial":
            p0, v0 = estimate_state(t_est, p_est)
        else:
            mean, std = prior if prior is not None else (None, 100.0)
            est = estimate_ball(
                t_est, p_est, model, spin_mean=mean, spin_std=std, state_prior=s_prior
            )
            p0, v0, w0 = est.pos, est.vel, (est.spin if model.lift > 0 else None)
        t0 = float(t_est[0, -1])
        qs = torch.tensor([[b.t + q - t0 for q in QUERIES]], dtype=torch.float64)
        pred = predict_at(p0, v0, qs, model, spin=w0).pos[0].numpy()
        for k, (key, q) in enumerate(zip(res.errors, QUERIES, strict=True)):
            truth = recorded_at(t, p, b.t + q)
            if truth is None:
                res.left_out[key] += 1
            else:
                res.errors[key].append(1000.0 * float(np.linalg.norm(pred[k] - truth)))
        if diagnose:
            _diagnose(res, t, p, b.t, t0, pred[0], (p0, v0, w0), model, prior, period)
        fine = predict(p0, v0, b.t - t0 + 0.2, 5e-4, model, spin=w0)
        hits = fine.bounce[0].nonzero()
        if len(hits):
            t_pred = t0 + float(fine.t[int(hits[0, 0])]) - 2.5e-4
            res.bounce_time_error.append(1000.0 * (t_pred - b.t))
    return res


def flight_up(
    trajectories: Sequence[ObservedTrajectory], frame: FrameTransform, period: float | None
) -> tuple[np.ndarray, int]:
    """Gravity's up [3] in the recording's frame, from its flights before their bounces
    (up to :data:`REF_BEFORE` before the recorded one, :func:`_pre_bounce`):
    :func:`fit_parameters` with C_d and the ``plane`` tilt fitted on the flights mapped by
    ``frame`` (their stamps on the frame clock when ``period`` is given), the fitted tilt
    turned back into the data frame; and how many flights were left out for having no
    recorded bounce.

    Raises:
        ValueError: naming ``trajectories`` when none has a recorded bounce.
    """
    pre, left_out = _pre_bounce([frame.trajectory(tr) for tr in trajectories])
    pre = [ObservedTrajectory(_times(tr.t.numpy(), period), tr.pos) for tr in pre]
    fit = fit_parameters(pre, fit=("drag", "plane"))
    # apply_plane's rotation R maps ours to gravity's frame: up there is R^T e_z.
    eye = torch.eye(3, dtype=torch.float64)
    rot = apply_plane(eye, (*fit.plane[:2], 0.0))  # rows: R e_i, i.e. R^T
    up_ours = rot[:, 2].numpy()
    return frame.rot.numpy().T @ up_ours, left_out


def _times(t: np.ndarray, period: float | None) -> torch.Tensor:
    """Stamps as a tensor, put on the frame clock when ``period`` is given."""
    return torch.as_tensor(t if period is None else regular_times(t, period))


def _until(tr: ObservedTrajectory, after: float) -> ObservedTrajectory | None:
    """``tr`` up to ``after`` s past its recorded bounce (negative: before it); None without
    one (the caller decides: all of it may hold post-bounce samples)."""
    b = find_bounce(tr.t.numpy(), tr.pos.numpy())
    if b is None:
        return None
    keep = tr.t <= b.t + after
    return ObservedTrajectory(tr.t[keep], tr.pos[keep])


def _pre_bounce(
    trajectories: Sequence[ObservedTrajectory],
) -> tuple[list[ObservedTrajectory], int]:
    """The flights up to :data:`REF_BEFORE` before their recorded bounce, for the free-flight
    fits; a flight without one (:func:`find_bounce` None: it may end at the table, or have
    its bounce in a gap) is left out, as it might hold post-bounce samples; and that count.

    Raises:
        ValueError: naming ``trajectories`` when none has a recorded bounce.
    """
    cut = [_until(tr, -REF_BEFORE) for tr in trajectories]
    kept = [tr for tr in cut if tr is not None]
    if not kept:
        raise ValueError("trajectories: no flight has a recorded bounce to fit before")
    return kept, len(cut) - len(kept)


REF_BEFORE = 0.015  # s: the reference state's samples end this long before the bounce


def _diagnose(
    res: FileResult,
    t: np.ndarray,
    p: np.ndarray,
    t_bounce: float,
    t0: float,
    pred30: np.ndarray,
    state: tuple[torch.Tensor, torch.Tensor, torch.Tensor | None],
    model: BallModel,
    prior: tuple[torch.Tensor, float] | None,
    period: float | None,
) -> None:
    """One test flight's error split (see :func:`run_split`), appended to ``res``."""
    use = t <= t_bounce - REF_BEFORE
    mean, std = prior if prior is not None else (None, 100.0)
    t_use = _times(t[use], period)
    ref = estimate_ball(
        t_use[None], torch.as_tensor(p[use])[None], model, spin_mean=mean, spin_std=std
    )
    t_ref = float(t_use[-1])
    w_ref = ref.spin if model.lift > 0 else None
    q = torch.tensor([[t_bounce + QUERIES[0] - t_ref]], dtype=torch.float64)
    ref30 = predict_at(ref.pos, ref.vel, q, model, spin=w_ref).pos[0, 0].numpy()
    truth = recorded_at(t, p, t_bounce + QUERIES[0])
    p0, v0, w0 = state
    q_pre = torch.tensor([[t_ref - t0]], dtype=torch.float64)
    pre = predict_at(p0, v0, q_pre, model, spin=w0).pos[0, 0].numpy()
    d = res.diagnostics
    if truth is not None:
        d.setdefault("ref_30ms", []).append(1000.0 * float(np.linalg.norm(ref30 - truth)))
        d.setdefault("ref_30ms_xyz", []).append((1000.0 * (ref30 - truth)).tolist())
        d.setdefault("est_30ms_xyz", []).append((1000.0 * (pred30 - truth)).tolist())
    d.setdefault("state_30ms", []).append(1000.0 * float(np.linalg.norm(pred30 - ref30)))
    d.setdefault("pre_bounce", []).append(1000.0 * float(np.linalg.norm(pre - p[use][-1])))
    d.setdefault("pre_bounce_xyz", []).append((1000.0 * (pre - p[use][-1])).tolist())
    d.setdefault("ref_rms", []).append(1000.0 * float(ref.rms[0]))
