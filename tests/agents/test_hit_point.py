"""select_hit_point (section III-B) against a hand computation on drag-free parabolas."""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import pytest
import torch

from ttrl.agents.hit_point import hit_candidates
from ttrl.agents.model_based import select_hit_point
from ttrl.kinematics import Arm
from ttrl.physics import BallModel
from ttrl.planning import PlannerConfig

G = 9.81
K_TABLE = (0.7, 0.75, -0.9)


@pytest.fixture(scope="module")
def arm() -> Arm:
    return Arm.default()


def _model() -> BallModel:
    return BallModel(gravity=G, drag=0.0, k_table=K_TABLE)


def _hand_states(p0: np.ndarray, v0: np.ndarray, t: np.ndarray, model: BallModel):
    """Closed-form drag-free flight with table bounces: (pos [T, 3], vel [T, 3], bounces [T]).

    Piecewise parabolas: each downward crossing of z = contact height inside the table
    footprint multiplies the velocity by diag(k_table).
    """
    zc = model.contact_height
    pieces = []  # (start time, start pos, start vel, bounces so far)
    ts, ps, vs, nb = 0.0, np.array(p0, float), np.array(v0, float), 0
    while ts < t[-1] + 1.0:
        pieces.append((ts, ps, vs, nb))
        a, b, c = -0.5 * G, vs[2], ps[2] - zc
        disc = b * b - 4 * a * c
        if c < -1e-12 or disc < 0:
            break  # below the table plane: no more bounces
        tc = (-b - math.sqrt(disc)) / (2 * a)
        if tc <= 1e-12:
            break
        pc = ps + vs * tc + np.array([0, 0, -0.5 * G * tc * tc])
        vc = vs + np.array([0, 0, -G * tc])
        if not (abs(pc[0]) <= model.table.half_length and abs(pc[1]) <= model.table.half_width):
            break  # passes the plane outside the footprint: free flight from here on
        ts, ps, vs, nb = ts + tc, pc, vc * np.array(K_TABLE), nb + 1
    pos, vel, nbs = [], [], []
    for ti in t:
        t0, q0, w0, n0 = [pc for pc in pieces if pc[0] <= ti][-1]
        s = ti - t0
        pos.append(q0 + w0 * s + np.array([0, 0, -0.5 * G * s * s]))
        vel.append(w0 + np.array([0, 0, -G * s]))
        nbs.append(n0)
    return np.array(pos), np.array(vel), np.array(nbs)


def _hand_select(p0, v0, racket, base, cfg: PlannerConfig, model, horizon, dt):
    t = np.arange(math.floor(horizon / dt + 1e-9) + 1) * dt
    pos, vel, nb = _hand_states(p0, v0, t, model)
    best, best_d = None, math.inf
    for i in range(len(t)):
        p = pos[i]
        ok = nb[i] == 1 and p[0] < 0 and cfg.min_hit_time <= t[i] <= cfg.max_hit_time
        if cfg.safe:
            ok = ok and p[2] >= cfg.table.height + cfg.min_hit_height
            ok = ok and np.linalg.norm(p - base) <= cfg.max_reach
        d = np.linalg.norm(p - racket)
        if ok and d < best_d:
            best, best_d = i, d
    if best is None:
        return None
    return pos[best], t[best], vel[best]


BALLS = [
    # (position, velocity) launched from the opponent's side towards the robot.
    ((1.3, 0.1, 1.05), (-5.0, -0.1, 0.6)),
    ((1.2, -0.2, 1.00), (-4.2, 0.25, 1.2)),
    ((1.4, 0.0, 1.10), (-6.0, 0.05, 0.0)),
    ((0.9, 0.3, 0.95), (-3.5, -0.3, 1.5)),
    # Passes through the racket at q_init 0.3 s in, BEFORE bouncing: must not be chosen.
    ((-0.833, 0.08, 1.198), (-1.0, 0.0, 0.943)),
    # Bounces on the opponent's half and bounces again before crossing the net: no hit.
    ((0.8, 0.0, 1.0), (-1.0, 0.0, 0.0)),
]


def _case(arm: Arm, safe: bool) -> tuple[Any, ...]:
    """The hand-computation cases: model, planner settings, horizon, dt, the BALLS states,
    q = home, the racket centre and base origin (numpy)."""
    q = arm.home.to(torch.float64)
    return (
        _model(),
        PlannerConfig(safe=safe),
        1.5,
        0.005,
        torch.tensor([b[0] for b in BALLS], dtype=torch.float64),
        torch.tensor([b[1] for b in BALLS], dtype=torch.float64),
        q,
        arm.fk_world(q)[0].numpy(),
        arm.base_pose[0].numpy(),
    )


@pytest.mark.parametrize("safe", [True, False])
def test_matches_hand_computation(arm: Arm, safe: bool) -> None:
    model, cfg, horizon, dt, p, v, q, racket, base = _case(arm, safe)
    hp = select_hit_point(p, v, arm, q, model, cfg, horizon=horizon, dt=dt)
    n_valid = 0
    for i in range(len(BALLS)):
        ref = _hand_select(p[i].numpy(), v[i].numpy(), racket, base, cfg, model, horizon, dt)
        if ref is None:
            assert not bool(hp.valid[i])
            continue
        n_valid += 1
        assert bool(hp.valid[i])
        np.testing.assert_allclose(hp.pos[i].numpy(), ref[0], atol=1e-6)
        assert float(hp.time[i]) == pytest.approx(ref[1], abs=1e-9)
        np.testing.assert_allclose(hp.ball_vel[i].numpy(), ref[2], atol=1e-6)
    assert n_valid >= 3  # the cases exercise real selections, not only placeholders


def test_checks_hold_and_no_candidate_placeholder(arm: Arm) -> None:
    model = _model()
    cfg = PlannerConfig()
    # Row 0 a normal ball; row 1 flies away from the robot (never bounces on its side);
    # row 2 is NaN. Batch of float32.
    p = torch.tensor([[1.3, 0.1, 1.05], [0.5, 0.0, 1.0], [float("nan"), 0.0, 1.0]])
    v = torch.tensor([[-5.0, -0.1, 0.6], [3.0, 0.0, 1.0], [-5.0, 0.0, 0.0]])
    hp = select_hit_point(p, v, arm, arm.home.float().expand(3, 6), model, cfg)
    assert hp.valid.tolist() == [True, False, False]
    racket = arm.fk_world(arm.home.float())[0]
    for i in (1, 2):
        torch.testing.assert_close(hp.pos[i], racket)
        assert float(hp.time[i]) == pytest.approx(0.3)
        assert hp.ball_vel[i].abs().max() == 0
    hit = hp.pos[0].double()
    assert hit[2] >= cfg.table.height + cfg.min_hit_height
    assert (hit - arm.base_pose[0]).norm() <= cfg.max_reach + 1e-6
    assert hit[0] < 0
    assert hp.pos.dtype == torch.float32 and torch.isfinite(hp.pos).all()


def test_bad_shapes_raise(arm: Arm) -> None:
    model = _model()
    with pytest.raises(ValueError, match="ball_pos"):
        select_hit_point(torch.zeros(3), torch.zeros(3), arm, arm.home, model)
    with pytest.raises(ValueError, match="ball_vel"):
        select_hit_point(torch.zeros(2, 3), torch.zeros(3, 3), arm, arm.home.float(), model)
    with pytest.raises(ValueError, match="q_init"):
        select_hit_point(torch.zeros(2, 3), torch.zeros(2, 3), arm, torch.zeros(3, 6), model)
    with pytest.raises(ValueError, match="horizon"):
        select_hit_point(
            torch.zeros(1, 3), torch.zeros(1, 3), arm, arm.home.float(), model, horizon=0.0
        )


@pytest.mark.parametrize("safe", [True, False])
def test_candidates_match_hand_computation(arm: Arm, safe: bool) -> None:
    """Every sample of hit_candidates against the closed-form parabolas and the hand rules;
    its closest candidate is select_hit_point's hitting point."""
    model, cfg, horizon, dt, p, v, q, racket, base = _case(arm, safe)
    hc = hit_candidates(p, v, arm, q, model, cfg, horizon=horizon, dt=dt)
    t = np.arange(math.floor(horizon / dt + 1e-9) + 1) * dt
    np.testing.assert_allclose(hc.time.numpy(), t, atol=1e-12)
    n_ok = 0
    for i in range(len(BALLS)):
        pos, vel, nb = _hand_states(p[i].numpy(), v[i].numpy(), t, model)
        ok = (nb == 1) & (pos[:, 0] < 0) & (t >= cfg.min_hit_time) & (t <= cfg.max_hit_time)
        if safe:
            ok &= pos[:, 2] >= cfg.table.height + cfg.min_hit_height
            ok &= np.linalg.norm(pos - base, axis=-1) <= cfg.max_reach
        # Samples within 1e-6 m of a rule's boundary may fall either way (integration error).
        edge = np.abs(pos[:, 2] - (cfg.table.height + cfg.min_hit_height)) < 1e-6
        got = hc.ok[i].numpy()
        assert (got == ok)[~edge].all()
        n_ok += int(ok.sum())
        sel = got & ok
        np.testing.assert_allclose(hc.pos[i].numpy()[sel], pos[sel], atol=1e-6)
        np.testing.assert_allclose(hc.ball_vel[i].numpy()[sel], vel[sel], atol=1e-6)
        d = np.where(got, np.linalg.norm(hc.pos[i].numpy() - racket, axis=-1), np.inf)
        np.testing.assert_allclose(hc.dist[i].numpy(), d, atol=1e-9)
    assert n_ok >= 20
    hp = select_hit_point(p, v, arm, q, model, cfg, horizon=horizon, dt=dt)
    at = hc.at(hc.closest)
    assert at.valid.tolist() == hp.valid.tolist()
    torch.testing.assert_close(at.pos, hp.pos, atol=0, rtol=0)
    torch.testing.assert_close(at.time, hp.time, atol=0, rtol=0)
    torch.testing.assert_close(at.ball_vel, hp.ball_vel, atol=0, rtol=0)
