"""The model-based agent's world model identified from observed simulated balls
(ttrl.training.identification), against the simulator's constants and hand-built contacts."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from scipy.spatial.transform import Rotation

from ttrl.envs import TableTennisEnv
from ttrl.physics import BallModel
from ttrl.training.identification import (
    ObservedHits,
    fit_racket,
    identify_ball,
    observe_flights,
    observe_hits,
)
from ttrl.training.store import load_config


def test_racket_fit_recovers_a_known_restitution() -> None:
    """Contacts built by hand with eq. (2) in random racket frames (scipy rotations)."""
    g = np.random.default_rng(1)
    m, k = 300, np.array([0.9, 0.9, -0.75])
    rot = Rotation.random(m, random_state=2).as_matrix()
    b_in = g.normal(0, 3, (m, 3))
    v = g.normal(0, 1, (m, 3))
    rel = np.einsum("mji,mj->mi", rot, b_in - v)
    b_out = v + np.einsum("mij,mj->mi", rot, k * rel)
    noisy = lambda x: x + g.normal(0, 0.02, x.shape)  # noqa: E731
    hits = ObservedHits(*(torch.tensor(x) for x in (noisy(b_in), noisy(b_out), v, rot)))
    fit, resid = fit_racket(hits)
    np.testing.assert_allclose(fit, k, atol=0.01)
    assert fit[0] == fit[1]  # one tangential coefficient
    assert (resid < 0.1).all()


def test_ball_identified_from_noisy_vision_is_near_the_simulator() -> None:
    """40 whole incoming flights through the env's vision noise (2 mm): C_d and K_table
    near the torch simulator's constants, from a prior far from them."""
    env = TableTennisEnv(load_config("env", "default"), batch_size=1, seed=0)
    flights = observe_flights(env, 40, after_bounce=0.3, seed=5)
    assert all(len(f.t) >= 30 for f in flights)
    truth = env.ball_model
    # The observations are the true flight plus noise of the configured size.
    prior = BallModel(gravity=truth.gravity, drag=0.05, k_table=(0.9, 0.9, -0.7))
    fit = identify_ball(flights, prior)
    assert fit.drag == pytest.approx(truth.drag, rel=0.05)
    np.testing.assert_allclose(fit.k_table, truth.k_table, atol=0.03)
    assert fit.k_racket == prior.k_racket and fit.gravity == prior.gravity
    assert math.isfinite(fit.drag)
    with pytest.raises(ValueError, match="n"):
        observe_flights(env, 0)


def test_agent_uses_the_identified_world_model() -> None:
    from ttrl.training.problem import TableTennisProblem

    world = load_config("world_model", "identified")["ball"]
    p = TableTennisProblem(load_config("agent", "model_based"), load_config("env", "default"))
    agent = p.make_model_based(p.make_env(1, 0, evaluation=True))
    assert agent.model.drag == pytest.approx(world["drag"])
    assert agent.model.k_table == pytest.approx(tuple(world["k_table"]))
    assert agent.model.k_racket == pytest.approx(tuple(world["k_racket"]))
    assert agent.model.gravity == pytest.approx(world["gravity"])
    # ... which is not the simulator's ball.
    assert agent.model != p.make_env(1, 0).ball_model


def test_a_hybrid_agent_with_a_world_model_predicts_with_it() -> None:
    # agent.world_model on a hit-point agent: its pred_* prediction uses the identified ball;
    # without one (the default) the env's predictor, the simulator's ball.
    from ttrl.agents import HitPointTransform
    from ttrl.training.problem import TableTennisProblem

    world = load_config("world_model", "identified")
    env_cfg = load_config("env", "default")
    for given in (None, world):
        cfg = {**load_config("agent", "hybrid_rl"), "world_model": given}
        env = TableTennisProblem(cfg, env_cfg).make_env(1, 0, evaluation=True)
        (hp,) = [t for t in env.transform if isinstance(t, HitPointTransform)]
        if given is None:
            assert hp.model == env.base_env.predictor_model
        else:
            assert hp.model.drag == pytest.approx(world["ball"]["drag"])
            assert hp.model.k_table == pytest.approx(tuple(world["ball"]["k_table"]))
            assert hp.model != env.base_env.ball_model


@pytest.mark.parametrize("batches", [0, 1001, 2.0])
def test_observe_hits_refuses_a_bad_batch_count(batches: object) -> None:
    """At most 1000 steps: step b is seeded seed * 1000 + b, so more would replay seed + 1's."""
    with pytest.raises(ValueError, match="batches"):
        observe_hits(None, None, batches, seed=0)  # type: ignore[arg-type]
