"""Pure RL and Hybrid RL observation/action mappings (section III-C) against hand formulas."""

from __future__ import annotations

import functools
import math

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation
from tensordict import TensorDict

from ttrl.agents import (
    HybridRLConfig,
    HybridRLMapping,
    LearnedOrientation,
    PureRLConfig,
    PureRLMapping,
)
from ttrl.frames import rpy_to_matrix
from ttrl.training.store import load_config

HOME_RPY = (math.pi / 2, 0.0, math.pi / 2)  # the paper arm's home racket frame (normal +x)
ENV_BOX = load_config("env", "default")["action"]


@functools.cache
def _pure() -> PureRLMapping:
    return PureRLMapping(PureRLConfig.from_mapping(load_config("agent", "pure_rl"), HOME_RPY))


@functools.cache
def _hybrid(include_target: bool = True) -> HybridRLMapping:
    cfg = HybridRLConfig.from_mapping(load_config("agent", "hybrid_rl"), include_target, HOME_RPY)
    return HybridRLMapping(cfg)


def _td(n: int, seed: int = 0) -> TensorDict:
    g = torch.Generator().manual_seed(seed)
    r = lambda *s: torch.rand(*s, generator=g)  # noqa: E731
    return TensorDict(
        {
            "ball_pos": torch.stack([0.9 + 0.1 * r(n), 0.4 * r(n) - 0.2, 1.1 + 0.05 * r(n)], -1),
            "ball_vel": torch.stack([-4.5 + r(n), r(n) - 0.5, 1.0 + 0.2 * r(n)], -1),
            "target": torch.stack([0.3 + 0.8 * r(n), 1.1 * r(n) - 0.55], -1),
            "pred_hit_pos": torch.stack(
                [-1.05 + 0.1 * r(n), 1.2 * r(n) - 0.6, 1.0 + 0.05 * r(n)], -1
            ),
            "pred_hit_time": 0.4 + 0.4 * r(n, 1),
            "pred_ball_vel": torch.stack([-2.3 + r(n), r(n) - 0.5, r(n)], -1),
        },
        batch_size=[n],
    )


def _normal_hand(elev: float, azim: float) -> np.ndarray:
    return np.array(
        [math.cos(azim) * math.cos(elev), math.sin(azim) * math.cos(elev), math.sin(elev)]
    )


def _facing_hand(angles: np.ndarray) -> np.ndarray:
    """R = Rz(a) Ry(-e) R_face Rz(s) with scipy (independent of ttrl)."""
    e, a, s = angles
    r = (
        Rotation.from_euler("z", a)
        * Rotation.from_euler("y", -e)
        * Rotation.from_euler("xyz", HOME_RPY)
        * Rotation.from_euler("z", s)
    )
    return r.as_matrix()


def test_pure_action_matches_hand_formula() -> None:
    m = _pure()
    raw = load_config("agent", "pure_rl")["action"]
    td = _td(6)
    g = torch.Generator().manual_seed(1)
    a = torch.rand(6, 10, generator=g) * 2 - 1
    out = m.action(a, td).numpy()
    an = a.numpy()
    u = (an + 1) / 2
    pos = np.array(raw["pos_low"]) + u[:, 0:3] * (
        np.array(raw["pos_high"]) - np.array(raw["pos_low"])
    )
    vel = np.array(raw["vel_low"]) + u[:, 6:9] * (
        np.array(raw["vel_high"]) - np.array(raw["vel_low"])
    )
    t0, t1 = raw["time_range"]
    np.testing.assert_allclose(out[:, 0:3], pos, atol=1e-6)
    np.testing.assert_allclose(out[:, 6:9], vel, atol=1e-6)
    np.testing.assert_allclose(out[:, 9], t0 + u[:, 9] * (t1 - t0), atol=1e-6)
    lo = np.radians(raw["orientation"]["magnitude_low_deg"])
    hi = np.radians(raw["orientation"]["magnitude_high_deg"])
    for i in range(6):
        mag = lo + u[i, 3:6] * (hi - lo)
        side = 1.0 if td["target"][i, 1] >= pos[i, 1] else -1.0
        angles = np.array([mag[0], side * mag[1], -side * mag[2]])  # positive, target_y, -target_y
        rot = rpy_to_matrix(torch.tensor(out[i, 3:6], dtype=torch.float64)).numpy()
        np.testing.assert_allclose(rot, _facing_hand(angles), atol=1e-5)


def test_sign_forcing_faces_the_target() -> None:
    """Azimuth turns the normal towards the target's side, elevation always up."""
    m = _pure()
    td = _td(2)
    td["target"] = torch.tensor([[0.7, 0.5], [0.7, -0.5]])
    a = torch.zeros(2, 10)
    a[:, 1] = 0.0  # p_h y = 0 (box centre): target sides +y and -y
    a[:, 3:6] = 0.5  # non-zero magnitudes
    out = m.action(a, td)
    rot = rpy_to_matrix(out[:, 3:6].double())
    normal = rot[..., :, 2]
    assert normal[0, 1] > 0.05 and normal[1, 1] < -0.05
    assert (normal[:, 2] > 0.05).all() and (normal[:, 0] > 0.5).all()


@settings(max_examples=60, deadline=None)
@given(st.lists(st.floats(-1.0, 1.0), min_size=10, max_size=10), st.integers(0, 1000))
def test_actions_stay_inside_bounds_and_env_box(a: list[float], seed: int) -> None:
    env_box = ENV_BOX
    for m in (_pure(), _hybrid()):
        td = _td(1, seed)
        out = m.action(torch.tensor([a]), td)[0].double()
        assert torch.isfinite(out).all()
        assert (out[0:3] >= torch.tensor(env_box["pos_low"]) - 1e-6).all()
        assert (out[0:3] <= torch.tensor(env_box["pos_high"]) + 1e-6).all()
        assert (out[3:6].abs() <= math.pi + 1e-6).all()
        assert (out[6:9].abs() <= torch.tensor(env_box["vel_limit"])).all()
        assert env_box["time"][0] <= float(out[9]) <= env_box["time"][1]
        # the normal always points to the opponent's side: elevation, azimuth < 90 deg
        normal = rpy_to_matrix(out[3:6])[:, 2]
        assert normal[0] > 0
    # Out-of-range policy outputs are clipped onto the boxes, not extrapolated.
    m = _pure()
    td = _td(1, seed)
    big = m.action(torch.full((1, 10), 5.0), td)
    one = m.action(torch.ones(1, 10), td)
    torch.testing.assert_close(big, one)


def test_hybrid_offsets_on_the_prediction() -> None:
    m = _hybrid()
    raw = load_config("agent", "hybrid_rl")["action"]
    td = _td(5)
    g = torch.Generator().manual_seed(2)
    a = torch.rand(5, 10, generator=g) * 2 - 1
    out = m.action(a, td)
    dp = torch.tensor(raw["dpos_limit"]) * a[:, 0:3]
    torch.testing.assert_close(out[:, 0:3], td["pred_hit_pos"] + dp)
    assert (out[:, 0:3] - td["pred_hit_pos"]).abs().max() <= max(raw["dpos_limit"]) + 1e-6
    t0, t1 = raw["dtime_range"]
    dt = t0 + (a[:, 9] + 1) / 2 * (t1 - t0)
    torch.testing.assert_close(out[:, 9], td["pred_hit_time"][:, 0] + dt)
    # a = 0 is the centre of every box: the prediction shifted by the window's middle
    zero = m.action(torch.zeros(5, 10), td)
    torch.testing.assert_close(zero[:, 0:3], td["pred_hit_pos"])
    torch.testing.assert_close(zero[:, 9], td["pred_hit_time"][:, 0] + 0.5 * (t0 + t1))


def test_observations_normalise_by_hand() -> None:
    td = _td(4)
    pure = _pure()
    raw = load_config("agent", "pure_rl")["observation"]
    x = torch.cat([td["ball_pos"], td["ball_vel"], td["target"]], -1)
    ref = (x - torch.tensor(raw["center"])) / torch.tensor(raw["scale"])
    torch.testing.assert_close(pure.observation(td), ref)
    for inc, dim in ((True, 9), (False, 7)):
        hyb = _hybrid(inc)
        assert hyb.obs_dim == dim
        rawh = load_config("agent", "hybrid_rl")["observation"]
        parts = [td["pred_hit_pos"], td["pred_hit_time"], td["pred_ball_vel"]] + (
            [td["target"]] if inc else []
        )
        xh = torch.cat(parts, -1)
        refh = (xh - torch.tensor(rawh["center"][:dim])) / torch.tensor(rawh["scale"][:dim])
        torch.testing.assert_close(hyb.observation(td), refh)


def test_bad_configs_name_the_field() -> None:
    raw = load_config("agent", "hybrid_rl")
    bad = {**raw, "action": {**raw["action"], "dtime_range": [0.2, 0.1]}}
    with pytest.raises(ValueError, match="dtime_range"):
        HybridRLConfig.from_mapping(bad, True, HOME_RPY)
    bad = {**raw, "action": {**raw["action"], "typo": 1}}
    with pytest.raises(ValueError, match="typo"):
        HybridRLConfig.from_mapping(bad, True, HOME_RPY)
    with pytest.raises(ValueError, match="magnitude_low"):
        LearnedOrientation((-0.1, 0, 0), (1, 1, 1))
    with pytest.raises(ValueError, match="signs"):
        LearnedOrientation((0, 0, 0), (1, 1, 1), signs=("up", "target_y", "positive"))
    rawp = load_config("agent", "pure_rl")
    bad = {**rawp, "action": {**rawp["action"], "pos_low": [0, 0]}}
    with pytest.raises(ValueError, match="pos_low"):
        PureRLConfig.from_mapping(bad, HOME_RPY)


def test_transforms_expose_the_agent_spaces() -> None:
    """On the real env: normalised action spec, 'observation' key, world action reaches the env."""
    from ttrl.training.problem import TableTennisProblem

    p = TableTennisProblem(load_config("agent", "hybrid_rl"), load_config("env", "default"))
    env = p.make_env(batch_size=3, seed=0)
    spec = env.action_spec
    assert spec.shape == (3, 10)
    assert float(spec.space.low.min()) == -1.0 and float(spec.space.high.max()) == 1.0
    td = env.reset()
    assert td["observation"].shape == (3, 9)
    td["action"] = torch.zeros(3, 10)
    out = env.step(td)
    assert out["action"].abs().max() == 0  # the outer TensorDict keeps the policy's action
    assert out["next", "observation"].shape == (3, 9)
    world = env.base_env.last_step.action  # what the env executed
    torch.testing.assert_close(world[:, 0:3].float(), td["pred_hit_pos"], atol=1e-6, rtol=0)


def _hybrid_mb_config() -> HybridRLConfig:
    """conf/agent/hybrid_rl_mb.yaml: hybrid_rl's config with its ``action.prior``."""
    raw = load_config("agent", "hybrid_rl")
    prior = load_config("agent", "hybrid_rl_mb")["action"]["prior"]
    return HybridRLConfig.from_mapping(
        {**raw, "action": {**raw["action"], "prior": prior}}, True, HOME_RPY
    )


def test_hybrid_model_based_prior_offsets_every_part() -> None:
    """prior: model_based: each action part is the prior's plus its half-width times a
    (T_h: the dtime window's affine map), so a = 0 plays the prior (window centred on 0)."""
    cfg = _hybrid_mb_config()
    prior = load_config("agent", "hybrid_rl_mb")["action"]["prior"]
    assert cfg.prior == "model_based"
    m = HybridRLMapping(cfg)
    td = _td(6)
    g = torch.Generator().manual_seed(3)
    td["prior_action"] = torch.randn(6, 10, generator=g)
    a = torch.rand(6, 10, generator=g) * 2 - 1
    out = m.action(a, td)
    p = td["prior_action"]
    half = torch.tensor(
        list(cfg.dpos_limit)
        + [math.radians(v) for v in prior["rpy_offset_deg"]]
        + list(prior["vel_offset"])
    )
    torch.testing.assert_close(out[:, :9], p[:, :9] + half * a[:, :9])
    t0, t1 = cfg.dtime_range
    torch.testing.assert_close(out[:, 9], p[:, 9] + t0 + (a[:, 9] + 1) / 2 * (t1 - t0))
    assert t0 == -t1  # the default window is centred: a = 0 is the prior itself
    torch.testing.assert_close(m.action(torch.zeros(6, 10), td), p)
    raw = load_config("agent", "hybrid_rl")
    bad = {**raw, "action": {**raw["action"], "prior": {"kind": "oracle"}}}
    with pytest.raises(ValueError, match="prior.kind"):
        HybridRLConfig.from_mapping(bad, True, HOME_RPY)
    bad = {
        **raw,
        "action": {**raw["action"], "prior": {"kind": "model_based", "vel_offset": [-1, 0, 0]}},
    }
    with pytest.raises(ValueError, match="prior"):
        HybridRLConfig.from_mapping(bad, True, HOME_RPY)


def test_model_based_prior_transform_writes_the_model_based_action() -> None:
    """agent=hybrid_rl_mb: the env's reset carries ``prior_action`` = the action of the
    model-based row (agent=model_based, its identified world model included) for the same
    balls, and a = 0 steps it."""
    from hydra import compose, initialize_config_dir

    from ttrl.config import conf_dir
    from ttrl.training.problem import TableTennisProblem, plain

    with initialize_config_dir(config_dir=str(conf_dir()), version_base="1.3"):
        cfg = plain(compose("config", overrides=["agent=hybrid_rl_mb"]))
        mb_cfg = plain(compose("config", overrides=["agent=model_based"]))
    problem = TableTennisProblem(cfg["agent"], cfg["env"], cfg.get("robot"))
    env = problem.make_env(4, seed=5, evaluation=True)
    td = env.reset()
    mb_problem = TableTennisProblem(mb_cfg["agent"], mb_cfg["env"], mb_cfg.get("robot"))
    mb_env = mb_problem.make_env(4, seed=5, evaluation=True)
    agent = mb_problem.make_model_based(mb_env)
    # the model-based row's ball model is the identified one, not the simulator's
    assert agent.model.drag == pytest.approx(mb_cfg["agent"]["world_model"]["ball"]["drag"])
    want = agent(td.select("ball_pos", "ball_vel", "ball_state", "target", "q_init").clone())
    torch.testing.assert_close(td["prior_action"], want["action"].float())
    torch.testing.assert_close(td["prior_outcome"], want["mb_outcome"])
    td["action"] = torch.zeros(4, 10)
    out = env.step(td)
    assert out["next", "reward"].shape == (4, 1)


def test_hybrid_observes_the_prior_action_by_hand() -> None:
    """observation.prior: the state is the paper's 9 entries, then the prior's rpy, v_h and
    T_h minus the predicted T_h normalised, then its timing outcome one-hot (full_speed,
    slowed, slowed_eq3, late; an unchecked -1 row all zero)."""
    raw = load_config("agent", "hybrid_rl")
    obs = {**raw["observation"], "prior": True}
    m = HybridRLMapping(HybridRLConfig.from_mapping({**raw, "observation": obs}, True, HOME_RPY))
    assert m.obs_dim == 9 + 7 + 4
    td = _td(5)
    g = torch.Generator().manual_seed(4)
    td["prior_action"] = torch.randn(5, 10, generator=g)
    td["prior_outcome"] = torch.tensor([[0], [1], [2], [3], [-1]])
    out = m.observation(td)
    torch.testing.assert_close(out[:, :9], _hybrid(True).observation(td))
    c, s = np.array(obs["prior_center"]), np.array(obs["prior_scale"])
    p = td["prior_action"].numpy()
    dtime = p[:, 9] - td["pred_hit_time"].numpy()[:, 0]
    want = (np.column_stack([p[:, 3:9], dtime]) - c) / s
    np.testing.assert_allclose(out[:, 9:16].numpy(), want, rtol=1e-5, atol=1e-6)
    onehot = np.zeros((5, 4))
    onehot[np.arange(4), np.arange(4)] = 1.0
    np.testing.assert_array_equal(out[:, 16:].numpy(), onehot)
    bad = {**raw, "observation": {**obs, "prior_scale": [1.0] * 6}}
    with pytest.raises(ValueError, match="prior_scale"):
        HybridRLConfig.from_mapping(bad, True, HOME_RPY)


def test_prior_in_the_state_reaches_the_env() -> None:
    """agent=hybrid_rl_mb with observation.prior: the env's observation is R^20 and its last
    4 entries one-hot the prior's outcome; agent=hybrid_rl with it but no prior agent config
    is refused with a message naming the missing key."""
    from ttrl.training.problem import TableTennisProblem, plain
    from ttrl.training.store import compose

    cfg = plain(compose("config", ["agent=hybrid_rl_mb", "++agent.observation.prior=true"]))
    problem = TableTennisProblem(cfg["agent"], cfg["env"], cfg.get("robot"))
    assert problem.obs_dim == 20
    env = problem.make_env(3, seed=2, evaluation=True)
    td = env.reset()
    assert td["observation"].shape == (3, 20)
    onehot = td["observation"][:, 16:]
    want = (td["prior_outcome"] == torch.arange(4)).float()
    torch.testing.assert_close(onehot, want)
    raw = plain(compose("config", ["agent=hybrid_rl", "++agent.observation.prior=true"]))
    box = TableTennisProblem(raw["agent"], raw["env"], raw.get("robot"))
    with pytest.raises(ValueError, match="action.prior.agent"):
        box.make_env(2, seed=0)
