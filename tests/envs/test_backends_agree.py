"""The torch and PyBullet backends play the same episodes (same seed, analytic contact).

The issue asks for >= 95 % equal hit/return outcomes over 1,000 episodes; the benchmark
(benchmarks/bench_envs.py) runs those, here 100 keep the suite fast. Both envs get the same
actions (from the torch env's observation) so that only the simulators differ.
"""

from __future__ import annotations

import pytest
import torch
from _predicting import predicting

from ttrl.agents.scripted import scripted_action
from ttrl.envs.launch import Launch

N = 100
LANDING_TOL = 0.01  # m, stated tolerance on landing points of balls both backends return


@pytest.fixture(scope="module")
def played():
    envs = {
        b: predicting({"backend": b, "target": "center"}, batch_size=N, seed=21)
        for b in ("torch", "pybullet")
    }
    tds = {b: e.reset() for b, e in envs.items()}
    action = scripted_action(tds["torch"], envs["torch"].arm, envs["torch"].ball_model)
    out = {}
    for b, e in envs.items():
        td = tds[b].clone()
        td["action"] = action
        out[b] = (tds[b], e.step(td)["next", "info"], e.last_step.outcome)
        e.close()
    return out


def test_same_launches_and_observations(played) -> None:
    t, p = played["torch"][0], played["pybullet"][0]
    assert torch.equal(t["target"], p["target"])
    # Observed positions differ only by the two integrators (PyBullet read as leapfrog).
    assert float((t["ball_obs"] - p["ball_obs"]).abs().max()) < 1e-4


def test_outcomes_agree(played) -> None:
    it, ip = played["torch"][1], played["pybullet"][1]
    hit_t, hit_p = it["hit"].squeeze(-1), ip["hit"].squeeze(-1)
    ret_t, ret_p = it["returned"].squeeze(-1), ip["returned"].squeeze(-1)
    assert float(hit_t.float().mean()) > 0.5 and float(ret_t.float().mean()) > 0.2  # non-trivial
    same = (hit_t == hit_p) & (ret_t == ret_p)
    assert float(same.float().mean()) >= 0.95
    both = ret_t & ret_p
    d = (it["landing_pos"][both] - ip["landing_pos"][both]).norm(dim=-1)
    assert float((d <= LANDING_TOL).float().mean()) >= 0.95


def test_contact_states_agree(played) -> None:
    ot, op = played["torch"][2], played["pybullet"][2]
    h = ot.hit & op.hit
    assert float((ot.hit_time - op.hit_time)[h].abs().max()) < 2e-3
    assert float((ot.hit_pos - op.hit_pos)[h].norm(dim=-1).median()) < 3e-3
    # Racket velocity at the contact: torch's Jacobian vs PyBullet's link velocity.
    assert float((ot.racket_vel - op.racket_vel)[h].norm(dim=-1).median()) < 0.02
    assert float((ot.ball_vel_out - op.ball_vel_out)[h].norm(dim=-1).median()) < 0.05


def test_pybullet_free_flight_matches_physics(arm) -> None:
    from ttrl.envs.config import EnvConfig
    from ttrl.envs.pybullet_sim import PyBulletSimulator
    from ttrl.physics import predict

    cfg = EnvConfig(backend="pybullet")
    model = cfg.ball_model()
    sim = PyBulletSimulator(arm, model, cfg)
    p0 = torch.tensor([[1.4, 0.1, 1.0], [1.2, -0.3, 0.95]], dtype=torch.float64)
    v0 = torch.tensor([[-5.0, 0.2, 1.5], [-4.0, 0.5, 2.0]], dtype=torch.float64)
    launch = Launch(p0, v0, p0, torch.ones(2, dtype=torch.float64))
    t = torch.tensor([[0.1, 0.2, 0.3, 0.4]] * 2, dtype=torch.float64)
    try:
        pos = sim.observe(launch, t)
    finally:
        sim.close()
    ref = predict(p0, v0, 0.4, 0.1, model).pos[:, 1:]
    # Plain semi-implicit Euler is 3.5 mm off after 0.5 s (pybullet.md); read as leapfrog
    # the flight is second order.
    assert float((pos - ref).norm(dim=-1).max()) < 1e-5
