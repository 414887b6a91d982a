"""Property test of the safety supervisor: random and adversarial command streams at 1 kHz,
1e5 commands in all; not one command beyond a limit or a clearance reaches the driver.

The verdict is independent of the supervisor: joint limits and steps in numpy, geometry from
pytorch-kinematics (``ttrl.numerics.reference_path``: the chain, not the supervisor's FK
kernel) at points every 1 cm along the links, for every received command and at joint-space
points in between consecutive ones (the motion the motors interpolate).
"""

from __future__ import annotations

import math

import numpy as np
import torch
from _fakes import Clock, RecordingDriver
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from robot.config import SupervisorConfig
from robot.supervisor import SafetySupervisor
from ttrl.frames import Table
from ttrl.kinematics import Arm
from ttrl.numerics import reference_path

ARM = Arm.default()
CFG = SupervisorConfig(rate=1000.0)  # the stream's 1 kHz
TABLE = Table()
LIM = ARM.position_limits.double().numpy()
VLIM = ARM.velocity_limits.double().numpy()
MARGIN = math.radians(CFG.position_margin_deg)
STEP = VLIM * CFG.step_factor / CFG.rate
HOME = ARM.home.double().numpy()
N_STREAM = 1000  # commands per example; 100 examples = 1e5 commands
EXAMPLES = 100


def _segment(kind: int, n: int, start: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """``n`` commands ``[n, 6]`` of one kind, continuing from ``start``."""
    span = LIM[:, 1] - LIM[:, 0]
    if kind == 0:  # a smooth random walk at up to full speed
        v = rng.uniform(-1, 1, size=(n, 6)) * VLIM / CFG.rate * 0.95
        return start + np.cumsum(v, 0)
    if kind == 1:  # uniform anywhere, and beyond the limits
        return LIM[:, 0] - 0.1 * span + rng.uniform(size=(n, 6)) * 1.2 * span
    if kind == 2:  # a straight, legal-speed drive towards a random pose (often the table)
        goal = LIM[:, 0] + rng.uniform(size=6) * span
        steps = np.ceil(np.abs(goal - start) / (0.95 * VLIM / CFG.rate)).max()
        s = np.clip(np.arange(1, n + 1) / max(steps, 1.0), 0.0, 1.0)[:, None]
        return start + s * (goal - start)
    if kind == 3:  # sitting on a limit and creeping past it
        j = rng.integers(6)
        out = np.repeat(start[None], n, 0)
        edge = LIM[j, 1] - MARGIN if rng.uniform() < 0.5 else LIM[j, 0] + MARGIN
        out[:, j] = edge + np.linspace(-2e-3, 2e-3, n) * np.sign(edge)
        return out
    if kind == 4:  # NaN / inf / huge values sprinkled into a walk
        out = start + np.cumsum(rng.uniform(-1, 1, size=(n, 6)) * VLIM / CFG.rate, 0)
        idx = rng.integers(n, size=max(1, n // 10))
        out[idx, rng.integers(6, size=idx.size)] = rng.choice([np.nan, np.inf, -np.inf, 1e9])
        return out
    # kind 5: single-step jumps just above and below the step limit
    f = rng.choice([0.9, 0.99, 1.01, 1.5], size=(n, 1))
    sign = rng.choice([-1.0, 1.0], size=(n, 6))
    return start + np.cumsum(sign * STEP * f, 0)


def _stream(seed: int, kinds: list[int]) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    parts, qd_parts, q = [], [], HOME.copy()
    lengths = rng.multinomial(N_STREAM - len(kinds), np.ones(len(kinds)) / len(kinds)) + 1
    for kind, n in zip(kinds, lengths, strict=True):
        seg = _segment(kind, int(n), q, rng)
        parts.append(seg)
        qd = np.gradient(seg, 1.0 / CFG.rate, axis=0) if n > 1 else np.zeros((1, 6))
        if rng.uniform() < 0.2:  # a feed-forward beyond the motors' speed
            qd = qd + rng.choice([0.0, 1.0], size=qd.shape) * 2.0 * VLIM
        qd_parts.append(np.nan_to_num(qd, nan=0.0, posinf=0.0, neginf=0.0))
        last = seg[-1]
        q = last if np.isfinite(last).all() and np.abs(last).max() < 10 else HOME.copy()
    return np.concatenate(parts), np.concatenate(qd_parts)


def _link_points_reference(q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """World points every 5 mm along the links ``[M, K, 3]`` and the racket centre ``[M, 3]``,
    by pytorch-kinematics; plus the base-frame points for the base column."""
    with reference_path():
        lp = ARM.link_points(torch.as_tensor(q, dtype=torch.float64)).numpy()  # [M, n + 1, 3]
    segs = []
    for k in range(lp.shape[1] - 1):
        length = np.linalg.norm(lp[0, k + 1] - lp[0, k])
        lam = np.linspace(0.0, 1.0, max(2, int(length / 0.01) + 1))[None, :, None]
        segs.append(lp[:, k : k + 1] * (1 - lam) + lp[:, k + 1 : k + 2] * lam)
    return np.concatenate(segs, 1), lp


def _violations(q: np.ndarray) -> np.ndarray:
    """Bool ``[M]``: the pose ``q [M, 6]`` breaks a joint limit or a clearance."""
    bad = ~np.isfinite(q).all(-1)
    q = np.where(bad[:, None], HOME, q)
    bad |= ((q < LIM[:, 0] + MARGIN - 1e-9) | (q > LIM[:, 1] - MARGIN + 1e-9)).any(-1)
    pts_b, lp = _link_points_reference(q)
    base_pos = ARM.base_pose[0].numpy()
    pts = pts_b + base_pos  # the paper's base is not rotated
    racket = lp[:, -1] + base_pos
    hl, hw, top = TABLE.half_length, TABLE.half_width, TABLE.height
    over = (np.abs(pts[..., 0]) <= hl + CFG.link_table_clearance) & (
        np.abs(pts[..., 1]) <= hw + CFG.link_table_clearance
    )
    bad |= (over & (pts[..., 2] < top + CFG.link_table_clearance - 1e-9)).any(-1)
    r = ARM.racket_radius
    over_r = (np.abs(racket[:, 0]) <= hl + r) & (np.abs(racket[:, 1]) <= hw + r)
    bad |= over_r & (racket[:, 2] < top + CFG.racket_table_clearance - 1e-9)
    bad |= (pts[..., 2] < CFG.floor_clearance - 1e-9).any(-1)
    bad |= np.linalg.norm(lp[:, -1], axis=-1) > CFG.max_reach + 1e-9
    # Base column: every point beyond the upper arm (after the elbow), and the racket centre
    # with the racket radius.
    n_upper = int(np.linalg.norm(lp[0, 1] - lp[0, 0]) / 0.01) + 1
    fore = pts_b[:, n_upper:]
    inside = (np.hypot(fore[..., 0], fore[..., 1]) < CFG.base_radius - 1e-9) & (
        fore[..., 2] < CFG.base_height - 1e-9
    )
    bad |= inside.any(-1)
    rc = lp[:, -1]
    bad |= (np.hypot(rc[:, 0], rc[:, 1]) < CFG.base_radius + r - 1e-9) & (
        rc[:, 2] < CFG.base_height - 1e-9
    )
    return bad


def _run(
    q: np.ndarray, qd: np.ndarray, rearm_after: int = 50
) -> tuple[list[np.ndarray], list[np.ndarray], int]:
    """Stream ``q, qd [N, 6]`` through a supervisor at 1 kHz; after a stop the stream goes on
    (refused: latched) until a person re-arms ``rearm_after`` commands later. Returns the
    runs of commands that reached the driver between re-arms (each starting with the pose
    it was armed at), their feed-forwards, and the number of stops."""
    clock = Clock()
    driver = RecordingDriver(clock, ARM.home)
    sup = SafetySupervisor(ARM, CFG, driver, clock)
    assert sup.enable()
    runs, ffs = [[driver.q.numpy().copy()]], [[np.zeros(6)]]
    i, stops, chunk = 0, 0, 64
    qt, qdt = torch.as_tensor(q), torch.as_tensor(qd)
    while i < len(q):
        n = sup.send(qt[i : i + chunk], qdt[i : i + chunk])
        assert n > 0 or not sup.armed  # progress: a command passes or one stops the arm
        for k in range(n):
            runs[-1].append(q[i + k])
            ffs[-1].append(qd[i + k])
        i += n
        clock.t = i / CFG.rate
        if not sup.armed:
            stops += 1
            sent = len(driver.sent)
            for k in range(i, min(i + rearm_after, len(q))):  # latched: nothing passes
                clock.t = k / CFG.rate
                sup.tick()
                assert sup.send(qt[k : k + 1], qdt[k : k + 1]) == 0
            assert len(driver.sent) == sent and not sup.enable()
            i += rearm_after
            clock.t = i / CFG.rate
            assert sup.rearm("test") and sup.enable()
            runs.append([driver.q.numpy().copy()])
            ffs.append([np.zeros(6)])
    n_sent = sum(len(r) - 1 for r in runs)
    assert n_sent == len(driver.sent)
    return [np.asarray(r) for r in runs], [np.asarray(f) for f in ffs], stops


def _check_received(runs: list[np.ndarray], ffs: list[np.ndarray]) -> None:
    poses, between = [], []
    for run, ff in zip(runs, ffs, strict=True):
        assert np.isfinite(run).all() and np.isfinite(ff).all()
        assert (np.abs(ff) <= VLIM * CFG.velocity_factor + 1e-12).all()
        step = np.abs(np.diff(run, axis=0))
        assert (step <= STEP + 1e-12).all(), step.max(0) / STEP
        poses.append(run)
        for s in (0.5,):  # the midpoint of the joint-space motion between two commands
            between.append(run[:-1] * (1 - s) + run[1:] * s)
    allq = np.concatenate(poses + between)
    assert not _violations(allq).any()


@settings(
    max_examples=EXAMPLES,
    deadline=None,
    derandomize=True,
    suppress_health_check=[HealthCheck.too_slow],
)
@given(
    seed=st.integers(0, 2**32 - 1),
    kinds=st.lists(st.integers(0, 5), min_size=1, max_size=8),
    rearm_after=st.integers(20, 300),
)
def test_no_violation_reaches_the_driver(seed: int, kinds: list[int], rearm_after: int) -> None:
    q, qd = _stream(seed, kinds)
    runs, ffs, _ = _run(q, qd, rearm_after)
    _check_received(runs, ffs)


def test_the_reference_sees_what_the_streams_attempt() -> None:
    # The verdict can fail: unsupervised, the same streams break limits and clearances, and
    # supervised they still move (most legal walk commands pass).
    q, _ = _stream(7, [1, 2, 2, 4])
    assert _violations(q).mean() > 0.3
    walk, walk_qd = _stream(3, [0])
    runs, ffs, stops = _run(walk, walk_qd)
    passed = sum(len(r) - 1 for r in runs)
    assert passed > 0.5 * len(walk), (passed, stops)
    _check_received(runs, ffs)
    drive, drive_qd = _stream(11, [2, 2, 2])
    runs, _, stops = _run(drive, drive_qd)
    assert stops >= 1 and sum(len(r) - 1 for r in runs) > 100
