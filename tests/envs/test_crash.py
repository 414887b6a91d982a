"""Crashes (ttrl.envs.crash): the clearance against a brute-force rim and link sampling through
pytorch-kinematics, and a stroke into the table ends as CRASH in both backends, never a hit."""

from __future__ import annotations

import math

import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from ttrl.envs import TableTennisEnv
from ttrl.envs.config import CrashConfig
from ttrl.envs.crash import CrashCheck
from ttrl.envs.outcome import Termination
from ttrl.frames import Table
from ttrl.kinematics import Arm
from ttrl.numerics import reference_path

F64 = torch.float64
ARM = Arm.default()
TABLE = Table()
CHECK = CrashCheck(ARM, CrashConfig(), TABLE)


def brute_touch(q: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """(touching, racket centre near the footprint edge) ``[M]`` by sampling: the disc's rim
    (720 points, the pose from pytorch-kinematics' ``fk_world``) and the links every 5 mm
    (``link_points``) against the table box."""
    pos, rot = ARM.fk_world(q)  # world frame
    ang = torch.linspace(0, 2 * math.pi, 720, dtype=F64)
    r, ht = ARM.racket_radius, 0.5 * ARM.racket_thickness
    rim = (
        pos.unsqueeze(1)
        + r * (ang.cos().view(1, -1, 1) * rot[:, :, 0].unsqueeze(1)
               + ang.sin().view(1, -1, 1) * rot[:, :, 1].unsqueeze(1))
    )  # fmt: skip
    normal = ht * rot[:, :, 2].unsqueeze(1)
    faces = torch.cat([rim + normal, rim - normal], 1)
    over = TABLE.over_table(faces)
    racket = (over & (faces[..., 2] < TABLE.height)).any(-1)
    lp = ARM.base_to_world(ARM.link_points(q))  # [M, n + 1, 3]
    lam = torch.linspace(0, 1, 200, dtype=F64).view(1, 1, -1, 1)
    seg = lp[:, :-2].unsqueeze(2) + lam * (lp[:, 1:-1] - lp[:, :-2]).unsqueeze(2)
    # The flange's stub and the racket's handle, up to the disc's reach of the centre.
    handle = lp[:, -2:-1] + 0.6 * lam[:, 0] * (lp[:, -1:] - lp[:, -2:-1])
    seg = torch.cat([seg.reshape(q.shape[0], -1, 3), handle], 1)
    link = (TABLE.over_table(seg) & (seg[..., 2] < TABLE.height + ARM.link_radius)).any(-1)
    # Where the two models may differ by construction: the racket within one radius of the
    # footprint's edge (the check takes the disc's lowest point with the centre's footprint
    # grown by the radius), the handle segment (flange to centre: checked as a link there).
    edge = ((pos[:, 0].abs() - TABLE.half_length).abs() < r) | (
        (pos[:, 1].abs() - TABLE.half_width).abs() < r
    )
    return racket | link, edge


def random_q(g: torch.Generator, n: int) -> torch.Tensor:
    lim = ARM.position_limits.to(F64)
    return lim[:, 0] + (lim[:, 1] - lim[:, 0]) * torch.rand(n, 6, generator=g, dtype=F64)


@settings(max_examples=10, deadline=None)
@given(seed=st.integers(0, 2**16))
def test_clearance_sign_matches_brute_force(seed) -> None:
    g = torch.Generator().manual_seed(seed)
    q = random_q(g, 400)
    c = CHECK.clearance(q)
    touch, edge = brute_touch(q)
    # A 1 cm band around contact is left to the sampling of the brute force.
    decided = ~edge & (c.abs() > 0.01)
    assert bool(((c <= 0) == touch)[decided].all())


def test_kernel_and_torch_clearance_agree() -> None:
    q = random_q(torch.Generator().manual_seed(3), 2000)
    torch.testing.assert_close(CHECK.clearance(q), CHECK.torch_clearance(q), atol=1e-12, rtol=0)


def test_kernels_off_finds_the_same_crashes() -> None:
    env = _env("torch")
    with reference_path():
        info_t = _into_table(env)
    assert info_t["crashed"].squeeze(-1).tolist() == [True, False]


def _env(backend: str) -> TableTennisEnv:
    # No clearance margins in the planner (it only refuses plans whose racket centre or link
    # centre lines enter the table), so a plan can put the rim through the top.
    planner = {"safe": False, "table_clearance": 0.0, "link_clearance": 0.0}
    return TableTennisEnv({"backend": backend, "planner": planner}, batch_size=2, seed=1)


def _into_table(env: TableTennisEnv):
    td = env.reset()
    # Row 0: racket centre 2.5 cm above the top over the table, disc vertical (the home
    # orientation): its rim reaches 5 cm below the top. Row 1: 34 cm above.
    td["action"] = torch.tensor(
        [[-1.0, 0.0, 0.785, math.pi / 2, 0.0, math.pi / 2, 0.0, 0.0, 0.0, 0.3],
         [-1.0, 0.2, 1.10, math.pi / 2, 0.0, math.pi / 2, 0.0, 0.0, 0.0, 0.3]]
    )  # fmt: skip
    out = env.step(td)["next"]
    assert out["info", "feasible"].all()
    return out["info"]


@pytest.mark.parametrize("backend", ["torch", "pybullet"])
def test_stroke_into_the_table_is_a_crash(backend) -> None:
    env = _env(backend)
    info = _into_table(env)
    assert info["crashed"].squeeze(-1).tolist() == [True, False]
    assert int(info["termination"][0]) == int(Termination.CRASH)
    assert not bool(info["hit"][0]) and not bool(info["returned"][0])
    assert float(info["r_hit"][0]) == 0.0
    env.close()


def test_ideal_world_has_no_crashes() -> None:
    planner = {"safe": False, "table_clearance": 0.0, "link_clearance": 0.0}
    env = TableTennisEnv({"planner": planner, "crash": {"enabled": False}}, batch_size=2, seed=1)
    info = _into_table(env)
    assert not bool(info["crashed"].any())
    assert int(info["termination"][0]) != int(Termination.CRASH)
