"""``_swept_checks`` (the continuous clearance check) against dense sampling, motion by motion.

Each motion starts at rest at a random configuration and the keep-out regions are set so
that, at that rest pose, the racket or an arm point is a few millimetres outside the table
box or the base column: whatever the motion does next is decided in the first intervals,
where the travel bound is all acceleration. Every motion the check passes must stay clear
at 3,000 samples per phase (float64, ``Arm.link_points``), on the paper's base and on a
rotated and shifted one; and the batch must contain refusals of both kinds, so that a
check that skipped a region, a point, a phase or the acceleration term fails here.
"""

from __future__ import annotations

import copy
import math
from dataclasses import replace

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from ttrl.kinematics import Arm
from ttrl.planning import PlannerConfig
from ttrl.planning.quintic import rest_shape, rest_start_extrema
from ttrl.planning.swing import _any0, _check_geometry, _swept_checks
from ttrl.training.store import load_config

N_MOTIONS = 100
N_DENSE = 3000


def _rotated_arm() -> Arm:
    cfg = copy.deepcopy(dict(load_config("robot", "paper_arm")))
    cfg["base"] = {"position": [-1.55, 0.1, 0.70], "rpy_deg": [3.0, -2.0, 25.0]}
    return Arm.from_config(cfg)


def _points_world(arm: Arm, q: torch.Tensor) -> torch.Tensor:
    """The checked points ``[N, P, 3]`` (world frame) of configurations ``q [N, 6]``."""
    weights = _check_geometry(arm)[0]
    return arm.base_to_world(torch.einsum("pk,nkc->npc", weights, arm.link_points(q)))


def _violations(arm: Arm, q: torch.Tensor, cfg: PlannerConfig) -> tuple[bool, bool]:
    """(table, base) regions entered by any checked point at any of ``q [N, 6]``."""
    _, _, is_racket, near_base = _check_geometry(arm)
    pts = _points_world(arm, q)  # [N, P, 3]
    tb, r = cfg.table, arm.racket_radius
    grow = torch.where(is_racket, r, cfg.link_clearance).to(pts)
    top = tb.height + torch.where(is_racket, cfg.table_clearance, cfg.link_clearance).to(pts)
    in_table = (
        (pts[..., 0].abs() <= tb.half_length + grow)
        & (pts[..., 1].abs() <= tb.half_width + grow)
        & (pts[..., 2] <= top)
    )
    pts_b = arm.world_to_base(pts)
    radius = torch.where(is_racket, cfg.base_radius + r, cfg.base_radius).to(pts)
    in_base = (pts_b[..., :2].norm(dim=-1) <= radius) & (pts_b[..., 2] <= cfg.base_height)
    return bool(in_table.any()), bool((in_base & near_base).any())


def _critical_config(arm: Arm, q_rest: torch.Tensor, gap: float, region: str) -> PlannerConfig:
    """A config that puts the rest pose ``gap`` m outside the region under test: the base
    column (its radius), the table for the racket (its clearance) or for the arm points
    (the link clearance, with the footprint grown by the default)."""
    _, _, is_racket, near_base = _check_geometry(arm)
    pts = _points_world(arm, q_rest.unsqueeze(0))[0]
    cfg = PlannerConfig()
    tb, r = cfg.table, arm.racket_radius
    if region == "column":
        pts_b = arm.world_to_base(pts)
        rho = pts_b[:, :2].norm(dim=-1) - torch.where(is_racket, r, 0.0)
        rho = torch.where(near_base & (pts_b[:, 2] <= cfg.base_height), rho, math.inf)
        return replace(cfg, base_radius=max(float(rho.min()) - gap, 0.0))
    if region == "racket":
        return replace(cfg, table_clearance=max(float(pts[is_racket][0, 2]) - tb.height - gap, 0.0))
    grow = cfg.link_clearance
    over = (pts[:, 0].abs() <= tb.half_length + grow) & (pts[:, 1].abs() <= tb.half_width + grow)
    z = torch.where(over & ~is_racket, pts[:, 2], math.inf)
    # Keep the footprint: the clearance only lowers the allowed height, gap below the point.
    return replace(cfg, link_clearance=max(float(z.min()) - tb.height - gap, 0.0))


def _random_rest(arm: Arm, g: torch.Generator, region: str) -> torch.Tensor:
    """A rest configuration near the region under test."""
    lim = arm.position_limits
    _, _, is_racket, _ = _check_geometry(arm)
    tb = PlannerConfig().table
    while True:
        q = lim[:, 0] + torch.rand(6, generator=g, dtype=torch.float64) * (lim[:, 1] - lim[:, 0])
        pts = _points_world(arm, q.unsqueeze(0))[0]
        if region == "column":
            p_b = arm.world_to_base(pts[is_racket][0])
            if float(p_b[:2].norm()) < 0.45 and float(p_b[2]) < 0.25:
                return q
            continue
        cand = pts[is_racket] if region == "racket" else pts[~is_racket]
        over = (cand[:, 0].abs() < tb.half_length) & (cand[:, 1].abs() < tb.half_width)
        low = (cand[:, 2] > tb.height + 0.06) & (cand[:, 2] < tb.height + 0.5)
        if bool((over & low).any()) and (
            region == "racket" or float(cand[:, 2].min()) > tb.height + 0.06
        ):
            return q


@pytest.mark.parametrize("arm", [Arm.default(), _rotated_arm()], ids=["paper_base", "rotated"])
@pytest.mark.parametrize("region", ["racket", "arm", "column"])
def test_passed_motions_stay_clear_and_refusals_happen(arm: Arm, region: str) -> None:
    g = torch.Generator().manual_seed(7 + len(region))
    base = region == "column"
    amp = 0.4 if region == "arm" else 1.0  # arm points sit low: smaller motions, some pass
    refused = passed = 0
    eta = torch.linspace(0.0, 1.0, N_DENSE, dtype=torch.float64)
    a, b, _, _ = (x.unsqueeze(-1) for x in rest_shape(eta))
    for _ in range(N_MOTIONS):
        q_rest = _random_rest(arm, g, region)
        cfg = _critical_config(
            arm, q_rest, gap=0.002 + 0.01 * float(torch.rand(1, generator=g)), region=region
        )
        h = amp * 1.2 * (2.0 * torch.rand(6, generator=g, dtype=torch.float64) - 1.0)
        v = amp * 1.5 * (2.0 * torch.rand(6, generator=g, dtype=torch.float64) - 1.0)
        v_phases = torch.stack([v, -v]).unsqueeze(0)  # [1, 2, 6]
        _, _, _, acc = rest_start_extrema(h.view(1, 1, 6), v_phases)
        code = _swept_checks(
            arm,
            q_rest.unsqueeze(0),
            h.unsqueeze(0),
            v_phases,
            acc,
            torch.tensor([0.4], dtype=torch.float64),
            cfg,
            torch.ones(1, dtype=torch.bool),
        )
        q_fwd = q_rest + h * a + v * b
        q_bwd = q_rest + h * a - v * b
        in_table, in_base = _violations(arm, torch.cat([q_fwd, q_bwd]), cfg)
        if int(code[0]) == 0:
            passed += 1
            assert not in_table and not in_base, "a motion entering a region was passed"
        elif int(code[0]) == (2 if base else 1):
            refused += 1
    # Teeth: many near-critical motions refused for the region under test, many passed.
    assert refused >= 0.15 * N_MOTIONS and passed >= 0.05 * N_MOTIONS, (refused, passed)


def test_travel_bound_covers_the_path_length_in_every_interval() -> None:
    """The branch and bound's joint travel bound against the path length of the Table I
    phase from the sample to either end of its interval (dense trapezoid of |q'|), for
    intervals at three levels, at rest included: how far a point can be from its sample."""
    from ttrl.planning.swing import _joint_travel_bound

    g = torch.Generator().manual_seed(3)
    h = 2.0 * (2.0 * torch.rand(200, 6, generator=g, dtype=torch.float64) - 1.0)
    v = 3.0 * (2.0 * torch.rand(200, 6, generator=g, dtype=torch.float64) - 1.0)
    for sign in (1.0, -1.0):  # both phases
        speed_max, _, _, acc = rest_start_extrema(h, sign * v)
        for k in (12, 48, 192):  # intervals per phase at three levels
            half = torch.full((200,), 0.5 / k, dtype=torch.float64)
            for centre in ((torch.arange(k, dtype=torch.float64) + 0.5) / k)[:: max(1, k // 12)]:
                s = centre + half[0] * torch.linspace(-1.0, 1.0, 401, dtype=torch.float64)
                _, _, da, db = rest_shape(s)
                dq = (h.unsqueeze(-1) * da + sign * v.unsqueeze(-1) * db).abs()  # [200, 6, 401]
                mid = s.numel() // 2  # the sample at the centre
                length = torch.maximum(
                    torch.trapezoid(dq[..., : mid + 1], s[: mid + 1], dim=-1),
                    torch.trapezoid(dq[..., mid:], s[mid:], dim=-1),
                )
                _, _, da0, db0 = rest_shape(centre.expand(1))
                dq0 = (h * da0 + sign * v * db0).abs()
                bound = _joint_travel_bound(dq0, acc, half)
                assert bool((bound >= length * (1 - 1e-6)).all()), (k, float(centre))


@settings(max_examples=200, deadline=None)
@given(
    st.integers(1, 20).flatmap(
        lambda p: st.lists(st.lists(st.booleans(), min_size=p, max_size=p), min_size=1, max_size=40)
    ),
    st.booleans(),
)
def test_any0_is_any_over_the_points(cols: list[list[bool]], transposed: bool) -> None:
    # The swept checks' "some point of this sample is unclear" reduction against numpy's any,
    # on contiguous and transposed (strided) masks, all-False and all-True columns included.
    ref = np.array(cols, dtype=bool).T  # [P, M]
    mask = torch.from_numpy(ref.copy())
    if transposed:
        mask = torch.from_numpy(ref.T.copy()).T
    out = _any0(mask)
    assert out.dtype == torch.bool and out.shape == (ref.shape[1],)
    np.testing.assert_array_equal(out.numpy(), ref.any(0))
    np.testing.assert_array_equal(_any0(torch.zeros(3, 5, dtype=torch.bool)).numpy(), [False] * 5)
    np.testing.assert_array_equal(_any0(torch.ones(0, 4, dtype=torch.bool)).numpy(), [False] * 4)
