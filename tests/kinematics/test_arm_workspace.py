"""The joint limits cover the hitting workspace: IK from home succeeds on a grid of hitting
poses over the robot's half of the table (Sec. III-D: >= 0.15 m above the table top,
<= 0.95 m from the base; racket normal within 45 deg of +x)."""

from __future__ import annotations

import math

import numpy as np
import torch
from _dh_reference import racket_pose, rot_log

from ttrl.frames import Table, matrix_to_rpy
from ttrl.kinematics import Arm
from ttrl.training.store import load_config

ARM = Arm.default()
TABLE = Table()


def hitting_poses() -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Grid of racket poses (world): positions over the robot's half, 0.15-0.6 m above the
    table top, <= 0.95 m from the base origin and >= 0.35 m from joint 1's axis; normals
    +x and tilted 30 and 45 deg from +x in 8 directions; racket y axis as close to world
    up as the normal allows. Returns (pos [P, 3], rot [P, 3, 3], axis distance [P])."""
    base, _ = ARM.base_pose
    xs = torch.linspace(-TABLE.half_length, -0.65, 9, dtype=torch.float64)
    ys = torch.linspace(-TABLE.half_width, TABLE.half_width, 9, dtype=torch.float64)
    zs = TABLE.height + torch.linspace(0.15, 0.60, 4, dtype=torch.float64)
    pos = torch.cartesian_prod(xs, ys, zs)
    rel = pos - base
    axis_dist = rel[:, :2].norm(dim=-1)
    keep = (rel.norm(dim=-1) <= 0.95) & (axis_dist >= 0.35)
    pos, axis_dist = pos[keep], axis_dist[keep]
    normals = [(1.0, 0.0, 0.0)]
    for tilt in (30.0, 45.0):
        t = math.radians(tilt)
        for k in range(8):
            a = k * math.pi / 4
            normals.append((math.cos(t), math.sin(t) * math.cos(a), math.sin(t) * math.sin(a)))
    n = torch.tensor(normals, dtype=torch.float64)
    up = torch.tensor([0.0, 0.0, 1.0], dtype=torch.float64)
    y = up - (n @ up).unsqueeze(-1) * n
    y = y / y.norm(dim=-1, keepdim=True)
    rot = torch.stack([torch.linalg.cross(y, n, dim=-1), y, n], -1)  # [17, 3, 3]
    P, R = len(pos), len(n)
    return pos.repeat_interleave(R, 0), rot.repeat(P, 1, 1), axis_dist.repeat_interleave(R, 0)


def test_workspace_config_documents_the_checked_region() -> None:
    ws = load_config("robot", "paper_arm")["workspace"]
    assert ws["max_radius"] == 0.95 and ws["min_height_above_table"] == 0.15  # III-D
    assert ws["max_height_above_table"] == 0.60 and ws["max_normal_angle_deg"] == 45.0


def test_hitting_workspace_is_reachable_within_limits() -> None:
    pos, rot, axis_dist = hitting_poses()
    B = len(pos)
    assert B > 2500
    q, ok = ARM.ik_world(pos, matrix_to_rpy(rot), ARM.home.expand(B, 6), restarts=16)
    assert ARM.within_limits(q).all()
    # The solutions are right by the independent FK.
    base, _ = ARM.base_pose
    for i in torch.nonzero(ok).squeeze(-1)[::25].tolist():
        t = racket_pose(q[i].numpy())
        assert np.linalg.norm(t[:3, 3] + base.numpy() - pos[i].numpy()) <= 1e-4
        assert np.linalg.norm(rot_log(rot[i].numpy() @ t[:3, :3].T)) <= 1e-3
    straight = rot[:, 0, 2] > 1 - 1e-12  # normal = +x
    far = axis_dist >= 0.45
    # Racket facing the opponent: everywhere at least 0.45 m out from the base axis.
    assert ok[far & straight].all()
    # Tilted normals: all but a few downward tilts high over the table's centre line.
    assert ok[far].float().mean() >= 0.99
    assert ok[far & (rot[:, 2, 2] >= -0.3)].float().mean() >= 0.995
    # Closer in the arm has to fold over its own base; most poses remain reachable.
    assert ok[~far].float().mean() >= 0.93
    # From home without restarts: the planner's usual call.
    _, ok0 = ARM.ik_world(pos[far], matrix_to_rpy(rot[far]), ARM.home.expand(int(far.sum()), 6))
    assert ok0.float().mean() >= 0.97
