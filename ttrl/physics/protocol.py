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
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import torch

from ttrl.physics.data import find_bounce, fit_frame, load_recordings, recording_path
from ttrl.physics.estimation import estimate_ball, estimate_state
from ttrl.physics.fitting import apply_plane, fit_parameters
from ttrl.physics.flight import predict, predict_at
from ttrl.physics.model import LIFT_TEBBE, BallModel

# The paper's camera rate (IV-A) and estimator size (II-B-2).
RATE = 63.0
N_EST = 7
MODELS = ("paper", "spinless", "spin")
QUERIES = (0.03, 0.10)  # s after the recorded bounce
# The spin model's fitted shared parameters (lift fixed: see the module docstring).
SPIN_FIT = ("drag", "k_table_x", "k_table_z", "table_friction")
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


def run_file(name: str, model_kind: str) -> FileResult:
    """The held-out protocol on recording ``name`` (see the module docstring) with the model
    ``model_kind``: "paper", "spinless" or "spin"."""
    if model_kind not in MODELS:
        raise ValueError(f"model_kind: expected one of {MODELS}, got {model_kind!r}")
    raw = load_recordings(recording_path(name))
    half = len(raw) // 2
    frame = fit_frame(raw[:half])
    train = [frame.trajectory(tr) for tr in raw[:half]]
    test = [frame.trajectory(tr) for tr in raw[half:]]
    try:
        if model_kind == "spin":
            fit = fit_parameters(train, BallModel(lift=LIFT_TEBBE), fit=SPIN_FIT)
            spins = fit.states[:, 6:9]
            prior = (torch.as_tensor(spins.mean(0)), float(max(10.0, spins.std(0).max())))
        else:
            # Lateral speeds are ~0.1 m/s and change at the bounce by more than their size
            # (spin): k_table_y is not determinable without spin, kept at the default.
            fit = fit_parameters(train, fit=("drag", "k_table_x", "k_table_z"))
            prior = None
    except ValueError as err:  # the fit refuses (e.g. an energy-creating bounce): say so
        res = FileResult(name, model_kind, len(train), len(test), fit_error=str(err))
        return res
    model = fit.model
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
    }
    res.errors = {f"{int(q * 1000)}ms_after_bounce": [] for q in QUERIES}
    res.left_out = {"no_recorded_bounce": 0} | {k: 0 for k in res.errors}
    for tr in test:
        t, p = tr.t.numpy(), tr.pos.numpy()
        b = find_bounce(t, p)
        if b is None:
            res.left_out["no_recorded_bounce"] += 1
            continue
        sel = estimation_samples(t)
        t_est = torch.as_tensor(t[sel])[None]
        p_est = torch.as_tensor(p[sel])[None]
        w0 = None
        if model_kind == "paper":
            p0, v0 = estimate_state(t_est, p_est)
        else:
            mean, std = prior if prior is not None else (None, 100.0)
            est = estimate_ball(t_est, p_est, model, spin_mean=mean, spin_std=std)
            p0, v0, w0 = est.pos, est.vel, (est.spin if model.lift > 0 else None)
        t0 = float(t[sel[-1]])
        qs = torch.tensor([[b.t + q - t0 for q in QUERIES]], dtype=torch.float64)
        pred = predict_at(p0, v0, qs, model, spin=w0).pos[0].numpy()
        for k, (key, q) in enumerate(zip(res.errors, QUERIES, strict=True)):
            truth = recorded_at(t, p, b.t + q)
            if truth is None:
                res.left_out[key] += 1
            else:
                res.errors[key].append(1000.0 * float(np.linalg.norm(pred[k] - truth)))
        fine = predict(p0, v0, b.t - t0 + 0.2, 5e-4, model, spin=w0)
        hits = fine.bounce[0].nonzero()
        if len(hits):
            t_pred = t0 + float(fine.t[int(hits[0, 0])]) - 2.5e-4
            res.bounce_time_error.append(1000.0 * (t_pred - b.t))
    return res
