"""Racket contact physics against a hand computation: a racket held still facing +x (the
home pose), a ball thrown at it; the rebound must be eq. (2), the contact instant where the
ball touches the disc (face or rim) by an independent scipy integration of eq. (1)."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from hypothesis import example, given, settings
from hypothesis import strategies as st
from scipy.integrate import solve_ivp

from ttrl.envs.config import EnvConfig
from ttrl.envs.launch import Launch
from ttrl.envs.outcome import Termination
from ttrl.physics import solve_bvp

CFG = EnvConfig()
MODEL = CFG.ball_model()
# Lateral offsets of the aim point from the racket centre [m]: centre, inside the face,
# on the rim (R = 7.5 cm < 9 cm < R + r = 9.5 cm) and a clear miss.
OFFSETS = [0.0, 0.05, 0.09, 0.11]


def _sim(backend: str, arm):
    if backend == "torch":
        from ttrl.envs.torch_sim import TorchSimulator

        return TorchSimulator(arm, MODEL, CFG)
    from ttrl.envs.pybullet_sim import PyBulletSimulator

    return PyBulletSimulator(arm, MODEL, EnvConfig(backend="pybullet"))


def _throw(arm, n_rows: int):
    centre, rot = arm.fk_world(arm.home.unsqueeze(0))
    centre, rot = centre[0], rot[0]
    assert torch.allclose(rot[:, 2], torch.tensor([1.0, 0.0, 0.0], dtype=torch.float64), atol=1e-9)
    # Aim points beside the centre along the racket's in-plane y (world y), 0.06 s flights.
    aim = centre + torch.tensor([[0.0, o, 0.0] for o in OFFSETS], dtype=torch.float64)
    start = aim + torch.tensor([0.45, 0.0, 0.05], dtype=torch.float64)
    vel, ok = solve_bvp(start, aim, torch.full((len(OFFSETS),), 0.08, dtype=torch.float64), MODEL)
    assert bool(ok.all())
    return (
        centre,
        rot,
        Launch(start, vel, aim, torch.full((len(OFFSETS),), 0.08, dtype=torch.float64)),
    )


def _hand_contact(p0, v0, centre, offset: float, arm):
    """Contact instant and ball state by scipy: the first time the ball centre comes within
    one ball radius of the disc (normal = world x; face, rim or corner by cases)."""
    r, ht, rad = MODEL.radius, 0.5 * arm.racket_thickness, arm.racket_radius
    if abs(offset) >= rad + r:
        return None
    g, cd = MODEL.gravity, MODEL.drag

    def rhs(_t, s):
        v = s[3:]
        return np.concatenate([v, np.array([0, 0, -g]) - cd * np.linalg.norm(v) * v])

    def ev(_t, s):
        axial = abs(s[0] - centre[0])
        radial = math.hypot(s[1] - centre[1], s[2] - centre[2])
        if radial <= rad:
            d = axial - ht  # facing the disc
        elif axial <= ht:
            d = radial - rad  # beside the rim
        else:
            d = math.hypot(radial - rad, axial - ht)  # off the edge circle
        return d - r

    ev.terminal, ev.direction = True, -1
    sol = solve_ivp(
        rhs, (0, 1.0), np.concatenate([p0, v0]), events=ev, rtol=1e-11, atol=1e-12, max_step=1e-4
    )
    return sol.t_events[0][0], sol.y_events[0][0]


@pytest.mark.parametrize("backend", ["torch", "pybullet"])
def test_still_racket_rebound_is_eq2(arm, resting, backend: str) -> None:
    centre, rot, launch = _throw(arm, len(OFFSETS))
    motion = resting(arm, len(OFFSETS))
    sim = _sim(backend, arm)
    try:
        out = sim.run(launch, motion, torch.ones(len(OFFSETS), dtype=torch.bool))
    finally:
        sim.close()
    kn = MODEL.k_racket[2]
    # Torch: continuous collision on 1 ms chords of the relative path (curvature a h^2 / 8 ~
    # 1e-6 m); PyBullet: contacts on its 1 ms steps, the instant interpolated.
    tol_t, tol_p = (2e-6, 5e-6) if backend == "torch" else (3e-4, 2e-3)
    for i, off in enumerate(OFFSETS):
        hand = _hand_contact(launch.pos[i].numpy(), launch.vel[i].numpy(), centre.numpy(), off, arm)
        if hand is None:
            assert not bool(out.hit[i])
            assert int(out.termination[i]) == int(Termination.MISSED)
            continue
        t_c, state = hand
        assert bool(out.hit[i])
        assert abs(float(out.hit_time[i]) - t_c) < tol_t
        assert np.allclose(out.hit_pos[i].numpy(), state[:3], atol=tol_p)
        v_in = out.ball_vel_in[i].numpy()
        assert np.allclose(v_in, state[3:], atol=20 * tol_p)
        # Eq. (2) by hand for a still racket with normal +x: only v_x changes, by k_z.
        expected = np.array([kn * v_in[0], v_in[1], v_in[2]])
        assert np.allclose(
            out.ball_vel_out[i].numpy(), expected, atol=1e-6 if backend == "torch" else 1e-4
        )
        assert np.allclose(out.racket_vel[i].numpy(), 0.0, atol=1e-6)
        # The ball flies back towards the opponent: it went forward and the episode ended.
        assert float(out.ball_vel_out[i, 0]) > 0
        assert int(out.termination[i]) != int(Termination.MISSED)


def test_engine_mode_restitution(arm, resting) -> None:
    """PyBullet's own response (contact: engine): the configured normal restitution holds
    for the racket (pybullet.md: contactERP = 0, restitution = product, ball 1)."""
    from ttrl.envs.pybullet_sim import PyBulletSimulator

    _, _, launch = _throw(arm, len(OFFSETS))
    sim = PyBulletSimulator(arm, MODEL, EnvConfig(backend="pybullet", contact="engine"))
    try:
        out = sim.run(
            launch.index(slice(0, 1)), resting(arm, 1), torch.ones(1, dtype=torch.bool), record=True
        )
        path = sim.paths[0]
    finally:
        sim.close()
    assert bool(out.hit[0])
    # Normal (x) velocity just before and a few steps after the contact, from the path.
    t = path[:, 0]
    k = int(np.searchsorted(t, float(out.hit_time[0])))
    v_before = (path[k - 2, 1] - path[k - 3, 1]) / (t[k - 2] - t[k - 3])
    v_after = (path[k + 4, 1] - path[k + 3, 1]) / (t[k + 4] - t[k + 3])
    assert v_after / v_before == pytest.approx(MODEL.k_racket[2], abs=0.03)


@pytest.mark.parametrize("xp_name", ["numpy", "torch"])
def test_segment_searches_match_dense_sampling(xp_name: str) -> None:
    """The contact searches (segment minimum, lower bound, first touching instant) on random
    segments near the racket disc against the distance sampled every 1e-5 of the segment,
    on both the CPU (numba kernels, numpy) and the torch implementation."""
    from ttrl.envs import contact as ts
    from ttrl.envs.geometry import disc_distance

    radius, half_t, r = 0.08, 0.005, 0.02
    gen = torch.Generator().manual_seed(5)
    a = (torch.rand(300, 3, generator=gen, dtype=torch.float64) - 0.5) * 0.4
    b = (torch.rand(300, 3, generator=gen, dtype=torch.float64) - 0.5) * 0.4
    s = torch.linspace(0.0, 1.0, 100_001, dtype=torch.float64)
    d = disc_distance(a[:, None] + s[None, :, None] * (b - a)[:, None], radius, half_t)
    d_min = d.amin(1)
    inside = d <= r
    s_first = torch.where(inside.any(1), s[inside.long().argmax(1)], torch.tensor(math.inf))
    if xp_name == "numpy":
        s_min, f_min = ts._segment_min(a, b, radius, half_t)
        low = ts._distance_lower_bound(a, b, radius, half_t)
        first = ts._first_touch(a, b, radius, half_t, r)
    else:  # the torch implementation, as on an accelerator
        s_min, f_min = ts._segment_min_x(a, b, radius, half_t, torch)
        # Inputs that need grad take the torch branch.
        low = ts._distance_lower_bound(a.requires_grad_(), b.requires_grad_(), radius, half_t)
        a, b, low = a.detach(), b.detach(), low.detach()
        s_m, f_m = ts._segment_min_x(a, b, radius, half_t, torch)
        first = torch.where(
            f_m <= r, ts._bisect_touch_x(a, b, radius, half_t, r, s_m, torch), math.inf
        )
    seg = (b - a).norm(dim=-1)
    assert torch.allclose(f_min, d_min, atol=1e-9 + 1e-5 * float(seg.max()))
    # A lower bound on max(0, distance), equal to the hypot of the radial and axial excesses
    # each minimised over the dense samples on its own.
    assert bool((low <= d_min.clamp_min(0.0) + 1e-12).all())
    p = a[:, None] + s[None, :, None] * (b - a)[:, None]
    rho_min = p[..., :2].norm(dim=-1).amin(1)
    z_min = p[..., 2].abs().amin(1)
    ref = torch.hypot((rho_min - radius).clamp_min(0.0), (z_min - half_t).clamp_min(0.0))
    assert torch.allclose(low, ref, atol=1e-9 + 1e-5 * float(seg.max()))
    assert bool((low > r).sum() > 20) and bool((low == 0.0).sum() > 5)
    assert torch.equal(torch.isfinite(first), torch.isfinite(s_first))
    fin = torch.isfinite(first)
    assert bool(fin.sum() > 20) and bool((~fin).sum() > 20)
    assert torch.allclose(first[fin], s_first[fin], atol=2e-5)


_coord = st.floats(-0.3, 0.3, allow_nan=False)


@settings(max_examples=200, deadline=None)
@given(st.lists(_coord, min_size=6, max_size=6), st.sampled_from([0.0, 1.0]))
@example([0.05, 0.0, 0.01, 0.05, 0.0, 0.01], 1.0)  # degenerate: a point segment
@example([0.2, 0.0, 0.0, -0.2, 0.0, 0.0], 1.0)  # through the disc along its plane
def test_distance_lower_bound_never_exceeds_the_distance(xyz: list[float], move: float) -> None:
    """The broad phase's filter: the bound on max(0, distance) from a segment to the disc
    never exceeds the distance sampled densely along it (else a contact could be missed)."""
    from ttrl.envs import contact as ts
    from ttrl.envs.geometry import disc_distance

    radius, half_t = 0.08, 0.005
    a = torch.tensor([xyz[:3]], dtype=torch.float64)
    b = a + move * (torch.tensor([xyz[3:]], dtype=torch.float64) - a)
    s = torch.linspace(0.0, 1.0, 20_001, dtype=torch.float64)
    d = disc_distance(a[:, None] + s[None, :, None] * (b - a)[:, None], radius, half_t)
    low = ts._distance_lower_bound(a, b, radius, half_t)
    assert float(low[0]) <= max(float(d.amin()), 0.0) + 1e-12


def test_chord_and_narrow_kernels_match_hand_formulas() -> None:
    """The CPU kernels of the broad phase's chord test and of the narrow phase's geometry
    against the formulas written out in numpy (and torch's disc_distance), with non-finite
    chord ends (poses not computed) rejected."""
    from ttrl.envs import contact as ts
    from ttrl.envs.geometry import disc_distance

    rng = np.random.default_rng(11)
    d0, d1 = rng.normal(0.0, 0.4, (50, 7, 3)), rng.normal(0.0, 0.4, (50, 7, 3))
    d1[:, 3] = d0[:, 3]  # point chords
    d0[4, 2, 1], d1[5, 6, 0] = np.inf, np.nan
    limit = rng.uniform(0.05, 0.5, 50)
    seg = d1 - d0
    with np.errstate(invalid="ignore"):
        u = -(d0 * seg).sum(-1) / np.maximum((seg * seg).sum(-1), 1e-18)
        u = np.nan_to_num(np.clip(u, 0.0, 1.0), nan=0.0)
        dist = np.linalg.norm(d0 + u[..., None] * seg, axis=-1)
    ref = (dist <= limit[:, None]) & np.isfinite(d0).all(-1) & np.isfinite(d1).all(-1)
    got = ts._chord_near_cpu(torch.from_numpy(d0), torch.from_numpy(d1), torch.from_numpy(limit))
    assert np.array_equal(got.numpy(), ref)
    assert 0 < ref.sum() < ref.size

    # Narrow phase: ball positions in the racket frames, distances, the Lipschitz filter.
    pos = torch.from_numpy(rng.normal(0.0, 0.1, (40, 11, 3)))
    c_pos = torch.from_numpy(rng.normal(0.0, 0.1, (40, 11, 3)))
    rot = torch.from_numpy(np.linalg.qr(rng.normal(size=(40, 11, 3, 3)))[0])
    radius, half_t, r = 0.075, 0.005, 0.02
    rel, f, maybe = ts._narrow_geometry_cpu(pos, c_pos, rot, radius, half_t, r)
    rel_ref = np.einsum("cmji,cmj->cmi", rot.numpy(), (pos - c_pos).numpy())
    assert np.allclose(rel.numpy(), rel_ref, rtol=0.0, atol=1e-15)
    f_ref = disc_distance(torch.from_numpy(rel_ref), radius, half_t).numpy()
    assert np.allclose(f.numpy(), f_ref, rtol=0.0, atol=1e-15)
    seg_len = np.linalg.norm(np.diff(rel_ref, axis=1), axis=-1)
    maybe_ref = np.minimum(f_ref[:, :-1], f_ref[:, 1:]) - 0.5 * seg_len <= r
    assert np.array_equal(maybe.numpy(), maybe_ref)
    assert 0 < maybe_ref.sum() < maybe_ref.size
