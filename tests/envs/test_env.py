"""TableTennisEnv: specs, keys, seeding, targets, bad actions, gymnasium."""

from __future__ import annotations

import math

import pytest
import torch
from _predicting import predicting
from hypothesis import given, settings
from hypothesis import strategies as st
from torchrl.envs.utils import check_env_specs

from ttrl.agents.scripted import scripted_action
from ttrl.envs import TableTennisEnv, Termination
from ttrl.planning import PlanStatus

OBS = {
    "ball_obs": (7, 3),
    "ball_obs_t": (7,),
    "ball_pos": (3,),
    "ball_vel": (3,),
    "ball_state": (6,),
    "target": (2,),
    "q_init": (6,),
}
# Added by the agents' HitPointTransform (not the env's own observation).
PRED = {"pred_hit_pos": (3,), "pred_hit_time": (1,), "pred_ball_vel": (3,), "pred_valid": (1,)}
FLOAT64 = {"ball_state", "q_init"}
INFO = {
    "hit": (1,),
    "returned": (1,),
    "passed_net": (1,),
    "net_hit": (1,),
    "landing_pos": (2,),
    "distance": (1,),
    "net_height": (1,),
    "hit_time": (1,),
    "sigma": (1,),
    "feasible": (1,),
    "plan_reason": (1,),
    "invalid_action": (1,),
    "termination": (1,),
    "launch_speed": (1,),
    "crashed": (1,),
    "exec_error": (1,),
    "speed_excess": (1,),
    "accel_excess": (1,),
    "r_hit": (1,),
    "r_net": (1,),
    "r_height": (1,),
    "r_land": (1,),
    "r_distance": (1,),
}
BOOL = {
    "pred_valid", "hit", "returned", "passed_net", "net_hit", "feasible", "invalid_action",
    "crashed",
}  # fmt: skip
INT = {"plan_reason", "termination"}


@pytest.fixture(scope="module")
def env():
    return predicting({"target": "center"}, batch_size=16, seed=0)


@pytest.mark.parametrize("backend", ["torch", "pybullet"])
def test_check_env_specs(backend: str) -> None:
    n = 2 if backend == "pybullet" else 3
    e = TableTennisEnv({"backend": backend}, batch_size=n, seed=1)
    try:
        check_env_specs(e, seed=3)
        assert not set(PRED) & set(e.observation_spec.keys())  # the env predicts nothing
        check_env_specs(predicting({"backend": backend}, batch_size=n, seed=1), seed=3)
    finally:
        e.close()


def test_keys_shapes_dtypes(env) -> None:
    td = env.reset()
    for key, shape in {**OBS, **PRED}.items():
        dtype = torch.bool if key in BOOL else torch.float64 if key in FLOAT64 else torch.float32
        assert td[key].shape == (16, *shape) and td[key].dtype == dtype, key
    assert torch.allclose(td["ball_obs_t"][:, -1], torch.zeros(16))
    assert bool((td["ball_obs_t"].diff(dim=-1) > 0).all())
    td["action"] = scripted_action(td, env.arm, env.ball_model)
    out = env.step(td)["next"]
    assert set(out["info"].keys()) == set(INFO)
    for key, shape in INFO.items():
        dtype = torch.bool if key in BOOL else torch.int64 if key in INT else torch.float32
        assert out["info", key].shape == (16, *shape) and out["info", key].dtype == dtype, key
    assert bool(out["done"].all() and out["terminated"].all())
    assert out["reward"].shape == (16, 1)
    for key in {**OBS, **PRED}:  # the observation again, unchanged
        assert torch.equal(out[key], td[key])
    info = out["info"]
    terms = sum(info[k] for k in ("r_hit", "r_net", "r_height", "r_land", "r_distance"))
    assert torch.allclose(out["reward"], terms)
    d = (info["landing_pos"] - td["target"]).norm(dim=-1, keepdim=True)
    assert torch.allclose(info["distance"], torch.where(info["returned"], d, torch.zeros_like(d)))
    assert bool(info["hit"].any()), "the scripted stroke should hit some balls"
    assert bool((info["hit_time"][info["hit"]] > 0).all())


def test_seeding_is_reproducible() -> None:
    def run(seed: int):
        e = predicting(batch_size=8, seed=seed)
        td = e.reset()
        td["action"] = scripted_action(td, e.arm, e.ball_model)
        return td, e.step(td)["next"]

    a, b, c = run(5), run(5), run(6)
    assert (a[0] == b[0]).all() and (a[1] == b[1]).all()
    assert not torch.equal(a[0]["ball_pos"], c[0]["ball_pos"])
    e = TableTennisEnv(batch_size=4, seed=0)
    e.set_seed(42)
    first = e.reset()["ball_obs"]
    e.set_seed(42)
    assert torch.equal(first, e.reset()["ball_obs"])


def test_targets() -> None:
    td = TableTennisEnv({"target": "center"}, batch_size=5, seed=0).reset()
    assert torch.allclose(td["target"], torch.tensor([0.685, 0.0]).expand(5, 2))
    td = TableTennisEnv({"target": "random"}, batch_size=200, seed=0).reset()
    x, y = td["target"].unbind(-1)
    assert bool(((x >= 0.3) & (x <= 1.1) & (y.abs() <= 0.55)).all())
    assert float(x.std()) > 0.15 and float(y.std()) > 0.2


def _bad_batch(td, env):
    act = scripted_action(td, env.arm, env.ball_model)
    act[2] = float("nan")
    act[3, 4] = float("inf")
    act[4, 9] = 3.0  # T_h beyond the box (the planner itself would accept 3 s)
    act[5, 0] = -50.0
    return act


@pytest.mark.parametrize("mode", ["reject", "clip"])
def test_bad_actions_never_crash_and_are_misses(mode: str) -> None:
    cfg = {"action": {"out_of_spec": mode}, "target": "center"}
    env = predicting(cfg, batch_size=6, seed=9)
    td = env.reset()
    act = _bad_batch(td, env)
    td["action"] = act
    info = env.step(td)["next", "info"]
    inv = info["invalid_action"].squeeze(-1)
    assert inv.tolist() == [False, False, True, True, True, True]
    assert int(info["plan_reason"][2]) == int(PlanStatus.NON_FINITE_INPUT)
    for i in (2, 3):  # non-finite: always rejected
        assert not bool(info["hit"][i]) and int(info["termination"][i]) == int(
            Termination.NOT_EXECUTED
        )
        assert float(info["r_hit"][i] + info["r_land"][i]) == 0.0
    if mode == "reject":
        for i in (4, 5):
            assert int(info["termination"][i]) == int(Termination.NOT_EXECUTED)
            assert not bool(info["hit"][i])
    # Valid rows are unaffected by the bad ones: same seed, all-valid batch.
    ref = predicting(cfg, batch_size=6, seed=9)
    td_ref = ref.reset()
    good = scripted_action(td_ref, ref.arm, ref.ball_model)
    if mode == "clip":
        low, high = ref.config.action.bounds()
        good[4:] = torch.clamp(act[4:], torch.tensor(low), torch.tensor(high))
    td_ref["action"] = good
    info_ref = ref.step(td_ref)["next", "info"]
    rows = [0, 1, 4, 5] if mode == "clip" else [0, 1]
    for key in ("hit", "returned", "termination", "landing_pos", "r_distance"):
        assert torch.equal(info[key][rows], info_ref[key][rows]), key


def test_wrong_action_shape_raises(env) -> None:
    td = env.reset()
    with pytest.raises(ValueError, match="action"):
        env._check_action(torch.zeros(16, 9))
    td["action"] = torch.zeros(16, 10)
    env.step(td)  # zeros are out of the box: rejected, no crash


finite = st.floats(-10.0, 10.0, allow_nan=False, width=32)
value = st.one_of(finite, st.sampled_from([math.nan, math.inf, -math.inf, 1e30, -1e30]))


@settings(max_examples=60, deadline=None)
@given(
    st.lists(st.lists(value, min_size=10, max_size=10), min_size=16, max_size=16),
    st.sampled_from(["reject", "clip"]),
)
def test_action_check_property(env, rows, mode: str) -> None:
    a = torch.tensor(rows, dtype=torch.float32)
    env.config.action.out_of_spec = mode
    try:
        planned, executed, invalid = env._check_action(a)
    finally:
        env.config.action.out_of_spec = "reject"
    low, high = (torch.tensor(b, dtype=torch.float64) for b in env.config.action.bounds())
    ad = a.double()
    finite_rows = torch.isfinite(ad).all(-1)
    tol = 1e-5 * torch.maximum(low.abs(), high.abs()).clamp_min(1.0)
    inside = finite_rows & ((ad >= low - tol) & (ad <= high + tol)).all(-1)
    assert torch.equal(invalid, ~inside)
    assert torch.equal(executed, finite_rows if mode == "clip" else inside)
    ex = planned[executed]
    assert bool(((ex >= low) & (ex <= high)).all())


@settings(max_examples=6, deadline=None)
@given(st.lists(st.lists(value, min_size=10, max_size=10), min_size=4, max_size=4))
def test_step_with_arbitrary_actions_never_raises(rows) -> None:
    env = TableTennisEnv(batch_size=4, seed=2)
    td = env.reset()
    td["action"] = torch.tensor(rows, dtype=torch.float32)
    info = env.step(td)["next", "info"]
    bad = ~torch.isfinite(td["action"]).all(-1)
    assert bool(info["invalid_action"].squeeze(-1)[bad].all())
    assert not bool(info["hit"].squeeze(-1)[bad].any())
    assert bool(torch.isfinite(env.step(td)["next", "reward"]).all())


def test_infeasible_plans_are_misses_or_simulated_at_rest() -> None:
    for flag in (True, False):
        env = predicting({"miss_if_infeasible": flag}, batch_size=8, seed=4)
        td = env.reset()
        act = scripted_action(td, env.arm, env.ball_model)
        act[:, 2] = 0.77  # 1 cm above the table top: refused (TOO_LOW), the arm stays at rest
        td["action"] = act
        info = env.step(td)["next", "info"]
        assert not bool(info["feasible"].any())
        assert bool((info["plan_reason"] == int(PlanStatus.TOO_LOW)).all())
        term = info["termination"].squeeze(-1)
        not_run = term == int(Termination.NOT_EXECUTED)
        assert bool(not_run.all()) if flag else not bool(not_run.any())
        assert not bool(info["invalid_action"].any())


def test_partial_reset_keeps_the_other_rows() -> None:
    env = TableTennisEnv(batch_size=4, seed=8)
    first = env.reset()
    launch_before = env.episode.launch.pos.clone()
    mask = torch.tensor([[True], [False], [True], [False]])
    td = first.clone()
    td["_reset"] = mask
    second = env.reset(td)
    keep = ~mask.squeeze(-1)
    assert torch.equal(second["ball_obs"][keep], first["ball_obs"][keep])
    assert not torch.equal(second["ball_obs"][~keep], first["ball_obs"][~keep])
    # The env's own episode state agrees: kept rows keep their launch.
    assert torch.equal(env.episode.launch.pos[keep], launch_before[keep])
    assert not torch.equal(env.episode.launch.pos[~keep], launch_before[~keep])


def test_motion_cut_at_arm_until_changes_no_outcome() -> None:
    """The torch backend builds the arm motion only to ``arm_until`` (the end of the
    incoming play); the same stroke with the motion over the full horizon ends the same."""
    from ttrl.envs.tracking import track

    e = predicting({"target": "random"}, batch_size=64, seed=3)
    td = e.reset()
    g = torch.Generator().manual_seed(4)
    action = scripted_action(td, e.arm, e.ball_model)
    td["action"] = action + 0.05 * torch.randn(action.shape, generator=g).to(action)
    e.step(td)
    rec = e.last_step
    assert rec.motion is not None and bool(rec.outcome.hit.any())
    full = track(
        rec.plan,
        rec.plan_start,
        e.config.tracking,
        until=None,
        velocity_limits=e.arm.velocity_limits,
        motor=e.motor,
    )
    assert full.waypoints.shape[1] > rec.motion.waypoints.shape[1]  # the cut did cut
    again = e.simulator.run(rec.episode.launch, full, rec.executed)
    again.mark_not_executed(~rec.executed)
    for name in ("hit", "returned", "termination", "passed_net", "net_hit"):
        assert torch.equal(getattr(again, name), getattr(rec.outcome, name)), name
    for name in ("hit_time", "landing_pos", "ball_vel_out", "end_time"):
        torch.testing.assert_close(
            getattr(again, name), getattr(rec.outcome, name), atol=1e-9, rtol=0
        )


def test_cpu_kernels_and_torch_ops_give_the_same_episodes(monkeypatch) -> None:
    """The torch backend's numba CPU kernels (tracking, racket poses, contact search, ball
    flight) against the torch ops that other devices run, end to end: the same strokes give
    the same motions and outcomes (to round-off) with the fast paths switched off."""
    from ttrl.envs.tracking import track
    from ttrl.numerics import set_fast_paths

    e = predicting({"target": "random"}, batch_size=256, seed=5)
    td = e.reset()
    g = torch.Generator().manual_seed(6)
    action = scripted_action(td, e.arm, e.ball_model)
    td["action"] = action + 0.05 * torch.randn(action.shape, generator=g).to(action)
    e.step(td)
    rec = e.last_step
    assert rec.motion is not None and bool(rec.outcome.hit.sum() > 100)
    until = e.simulator.arm_until(rec.episode.launch)
    runs = {}
    for kernels in (True, False):
        set_fast_paths(kernels)
        motion = track(
            rec.plan, rec.plan_start, e.config.tracking, until=until,
            velocity_limits=e.arm.velocity_limits, motor=e.motor,
        )  # fmt: skip
        e.simulator._memo = None  # the incoming flight again, too
        runs[kernels] = (motion, e.simulator.run(rec.episode.launch, motion, rec.executed))
    set_fast_paths(True)
    (m_k, out_k), (m_t, out_t) = runs[True], runs[False]
    torch.testing.assert_close(m_k.table, m_t.table, atol=1e-12, rtol=0)
    torch.testing.assert_close(m_k.lag, m_t.lag, atol=1e-12, rtol=0)
    torch.testing.assert_close(m_k.max_speed, m_t.max_speed, atol=0, rtol=1e-10)
    torch.testing.assert_close(m_k.max_accel, m_t.max_accel, atol=0, rtol=1e-10)
    for name in ("hit", "returned", "termination", "passed_net", "net_hit"):
        assert torch.equal(getattr(out_k, name), getattr(out_t, name)), name
    # The ball flights switch too (predict's kernel and torch loop, ~1e-15 m apart); the
    # contact searches resolve such a difference to their own tolerance.
    for name in ("hit_time", "hit_pos", "landing_pos", "ball_vel_out", "racket_vel", "end_time"):
        torch.testing.assert_close(getattr(out_k, name), getattr(out_t, name), atol=1e-7, rtol=0)


@pytest.mark.parametrize("bad", [2.5, "3", True, (2, 2), 0, [1.5], None])
def test_bad_batch_size_is_named(bad) -> None:
    with pytest.raises(ValueError, match=r"^batch_size: expected an int"):
        TableTennisEnv(batch_size=bad)


def test_stroke_starts_after_the_latency() -> None:
    """``vision.latency`` after the last frame the stroke starts; ``pred_hit_time`` counts
    from that start (the action's clock), the arm rests until then."""
    lat = 0.04
    e = predicting({"vision": {"latency": lat}, "target": "center"}, batch_size=16, seed=0)
    td = e.reset()
    ep = e.episode
    assert ep is not None
    hp = e.transform.hit_point(td["ball_state"], td["q_init"])
    torch.testing.assert_close(td["pred_hit_time"].squeeze(-1), (hp.time - lat).to(torch.float32))
    td["action"] = scripted_action(td, e.arm, e.ball_model)
    e.step(td)
    rec = e.last_step
    assert rec is not None
    torch.testing.assert_close(rec.plan_start, ep.obs.t_now + lat, atol=1e-12, rtol=0)
    q, _ = rec.motion.state(rec.plan_start - 1e-6)
    torch.testing.assert_close(q, ep.q_init, atol=0, rtol=0)
