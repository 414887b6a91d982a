"""Property-based fuzzing of plan_swing (hypothesis): random and adversarial actions.

For every plan: no exception; a feasible plan sampled at 1 kHz keeps every joint
within its velocity limit (1e-9) and position limits, and the racket centre (from
pytorch-kinematics FK, not the planner's own points) above the table clearance while
over the footprint; an infeasible plan has a reason and never moves. Each test runs on both
backends of IK and eq. (5) (``backend``: numpy, which small CPU batches use, and torch).
"""

from __future__ import annotations

import math

import torch
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from ttrl.kinematics import Arm
from ttrl.planning import HitAction, PlannerConfig, PlanStatus, plan_swing

ARM = Arm.default()
CFG = PlannerConfig()
VLIM = ARM.velocity_limits
QLIM = ARM.position_limits

_extreme = st.sampled_from(
    [0.0, -0.0, 1e-12, -1e-12, 1e6, -1e6, 1e300, -1e300, math.inf, -math.inf, math.nan]
)


def _coord(lo: float, hi: float) -> st.SearchStrategy[float]:
    """Mostly plausible values, sometimes anything, sometimes extreme."""
    return st.one_of(
        st.floats(lo, hi),
        st.floats(lo, hi),
        st.floats(allow_nan=True, allow_infinity=True, width=64),
        _extreme,
    )


_row = st.tuples(
    _coord(-1.5, -0.6), _coord(-0.8, 0.8), _coord(0.7, 1.6),  # p_h
    _coord(-math.pi, math.pi), _coord(-math.pi, math.pi), _coord(-math.pi, math.pi),  # phi_h
    _coord(-6.0, 6.0), _coord(-6.0, 6.0), _coord(-6.0, 6.0),  # v_h
    _coord(0.02, 0.8),  # T_h
)  # fmt: skip
# q_init: home, a random configuration inside the limits, or an adversarial one.
_q_choice = st.one_of(
    st.just(None),
    st.lists(st.floats(0.0, 1.0), min_size=6, max_size=6),
    st.lists(st.one_of(st.floats(-10, 10), _extreme), min_size=6, max_size=6),
)


def _q_init(choice) -> torch.Tensor:
    if choice is None:
        return ARM.home
    u = torch.tensor(choice, dtype=torch.float64)
    if bool(((u >= 0) & (u <= 1)).all()):
        return QLIM[:, 0] + u * (QLIM[:, 1] - QLIM[:, 0])
    return u


def _check(plan, q0: torch.Tensor) -> None:
    B = plan.batch_size
    assert plan.reason.shape == (B,) and plan.feasible.shape == (B,)
    assert torch.equal(plan.feasible, plan.reason == PlanStatus.OK)
    # Rows given a non-finite q_init report it (NaN), never a made-up start; all others are
    # finite.
    known = q0.isfinite().all(-1)
    assert bool(torch.isfinite(plan.coeffs[known]).all()) and bool(torch.isfinite(plan.sigma).all())
    assert bool(plan.q_init[~known].isnan().all()) and not bool(plan.feasible[~known].any())
    end = float(plan.duration.max()) if B else 0.0
    t = torch.arange(0.0, end + 0.002, 0.001, dtype=torch.float64)
    q, qd, _ = plan.sample(t)
    assert bool(torch.isfinite(q[known]).all()) and bool(torch.isfinite(qd).all())
    assert bool(q[~known].isnan().all())
    feas = plan.feasible
    if bool(feas.any()):
        qf, qdf = q[feas], qd[feas]  # [F, N, 6]
        assert bool((qdf.abs() <= VLIM * (1 + 1e-9) + 1e-12).all())
        assert bool((qf >= QLIM[:, 0] - 1e-9).all() and (qf <= QLIM[:, 1] + 1e-9).all())
        p, _ = ARM.fk_world(qf.reshape(-1, 6))  # pytorch-kinematics, not the planner's points
        tb = CFG.table
        over = (p[:, 0].abs() <= tb.half_length + ARM.racket_radius) & (
            p[:, 1].abs() <= tb.half_width + ARM.racket_radius
        )
        assert bool((p[over, 2] >= tb.height + CFG.table_clearance - 1e-9).all())
    for i in (~feas).nonzero().squeeze(-1).tolist():
        assert int(plan.reason[i]) != PlanStatus.OK
        PlanStatus.name_of(int(plan.reason[i]))  # a known code
        assert bool((qd[i] == 0).all())
        assert bool((q[i] == plan.q_init[i]).all()) or bool(q[i].isnan().all())
        if bool(torch.isfinite(q0[i]).all()):
            assert torch.equal(plan.q_init[i], q0[i])


def _plausible_hits(seed: int, speed: float, t_h: float) -> HitAction:
    """4 hits an agent would ask for: over the robot's half, racket speed ``speed`` [m/s],
    around the natural hitting orientation rpy (90, 0, 90) deg (normal +x, racket y up)."""
    g = torch.Generator().manual_seed(seed)
    u = torch.rand(4, 10, generator=g, dtype=torch.float64)
    pos = torch.stack([-1.35 + 0.5 * u[:, 0], -0.5 + u[:, 1], 0.92 + 0.4 * u[:, 2]], -1)
    rpy = math.pi / 2 * torch.tensor([1.0, 0.0, 1.0], dtype=torch.float64) + 0.6 * (u[:, 3:6] - 0.5)
    vel = speed * torch.nn.functional.normalize(u[:, 6:9] - torch.tensor([0.0, 0.5, 0.5]), dim=-1)
    return HitAction(pos, rpy, vel, torch.full((4,), t_h, dtype=torch.float64))


@settings(
    max_examples=60,
    deadline=None,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture],
)
@given(rows=st.lists(_row, min_size=1, max_size=6), q_choice=_q_choice)
def test_any_action_gives_a_safe_plan_or_a_reason(rows, q_choice, backend) -> None:
    a = torch.tensor(rows, dtype=torch.float64)
    q0 = _q_init(q_choice).expand(a.shape[0], -1).clone()
    plan = plan_swing(ARM, q0, HitAction.from_tensor(a))
    _check(plan, q0)


# The plausible hits' draws (_plausible_hits) and settings, shared by the tests on them.
_HITS = dict(
    seed=st.integers(0, 2**31 - 1),
    speed=st.floats(0.5, 8.0),
    t_h=st.floats(0.05, 0.6),
)
_HIT_SETTINGS = settings(
    max_examples=30,
    deadline=None,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture],
)


@_HIT_SETTINGS
@given(**_HITS)
def test_plausible_hits_respect_limits(seed, speed, t_h, backend) -> None:
    """Hits an agent would ask for (over the robot's half, facing +x), fast and slow."""
    act = _plausible_hits(seed, speed, t_h)
    q0 = ARM.home.expand(4, -1).clone()
    plan = plan_swing(ARM, q0, act)
    _check(plan, q0)


@_HIT_SETTINGS
@given(
    **_HITS,
    # per joint the time to full speed at full acceleration, V_i / A_i [s]
    to_full=st.lists(st.floats(0.005, 0.4), min_size=6, max_size=6),
)
def test_known_accel_limits_bound_the_plans_accelerations(
    seed, speed, t_h, to_full, backend
) -> None:
    """An arm whose motors' acceleration limits are known (robot.acceleration_limits_deg_s2):
    every feasible plan sampled at 1 kHz keeps |qdd| <= A (and still |qd| <= V), its sigma is
    at least the speed's alone (the same actions on the arm without them), and where the
    accelerations set it, some joint reaches its limit (sigma is the smallest that fits)."""
    acc_deg = [v / t for v, t in zip((180, 180, 220, 220, 200, 200), to_full, strict=True)]
    arm = Arm.from_config({"acceleration_limits_deg_s2": acc_deg})
    alim = torch.tensor([math.radians(a) for a in acc_deg], dtype=torch.float64)
    act = _plausible_hits(seed, speed, t_h)
    q0 = ARM.home.expand(4, -1).clone()
    plan = plan_swing(arm, q0, act)
    _check(plan, q0)
    speed_only = plan_swing(ARM, q0, act)
    both = plan.feasible & speed_only.feasible
    assert bool((plan.sigma[both] >= speed_only.sigma[both] * (1 - 1e-12)).all())
    if not bool(plan.feasible.any()):
        return
    end = float(plan.duration.max())
    t = torch.arange(0.0, end + 0.002, 0.001, dtype=torch.float64)
    _, _, qdd = plan.sample(t)
    ratio = (qdd[plan.feasible].abs() / alim).amax(1)  # [F, 6] largest |qdd| / A per joint
    assert bool((ratio <= 1 + 1e-9).all())
    set_by_accel = both & (plan.sigma > speed_only.sigma * (1 + 1e-6))
    tight = ratio.amax(-1)[set_by_accel[plan.feasible]]
    # The 1 kHz samples miss the exact peak by at most ~1e-3 of it (the quintics are smooth).
    assert bool((tight >= 0.99).all())
