"""A fixed heuristic stroke for demos, tests and benchmarks of the environment.

Not an agent of the paper: it reads the model-based hitting point (the ``pred_*`` keys of
:class:`ttrl.agents.transforms.HitPointTransform`), aims at the target with a fixed
flight time by ``solve_bvp`` and inverts eq. (2) in closed form for ``K_r = diag(1, 1, k)``:
the racket normal is along ``b_out - b_in`` and its normal speed follows; the speed is capped
so most swings stay within the joint limits. The racket keeps its rest roll about the normal.
"""

from __future__ import annotations

import torch
from tensordict import TensorDictBase

from ttrl.frames import matrix_to_rpy
from ttrl.kinematics import Arm
from ttrl.physics import BallModel, solve_bvp


def rotation_between(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """Smallest rotations ``[N, 3, 3]`` taking unit vectors ``a [N, 3]`` onto ``b [N, 3]``
    (Rodrigues; ``a = -b`` is degenerate and returns a 180 deg turn about an arbitrary axis)."""
    v = torch.cross(a, b, dim=-1)
    c = (a * b).sum(-1)
    z = torch.zeros_like(c)
    vx = torch.stack(
        [
            torch.stack([z, -v[:, 2], v[:, 1]], -1),
            torch.stack([v[:, 2], z, -v[:, 0]], -1),
            torch.stack([-v[:, 1], v[:, 0], z], -1),
        ],
        -2,
    )
    eye = torch.eye(3, dtype=a.dtype, device=a.device).expand_as(vx)
    return eye + vx + vx @ vx / (1.0 + c).clamp_min(1e-9)[:, None, None]


def scripted_action(
    td: TensorDictBase, arm: Arm, model: BallModel, flight_time: float = 0.6, max_speed: float = 1.0
) -> torch.Tensor:
    """``[N, 10]`` float32 actions for the observation ``td`` of a ``TableTennisEnv``.

    Args:
        td: reset observation with the hitting point (``pred_hit_pos``, ``pred_ball_vel``,
            ``pred_hit_time``; :class:`~ttrl.agents.transforms.HitPointTransform`) and ``target``.
        arm: the robot (its rest racket orientation fixes the roll about the normal).
        model: ball model of the BVP and of eq. (2).
        flight_time: time from the hit to the landing on the target [s].
        max_speed: cap on the racket speed [m/s].
    """
    b_h = td["pred_hit_pos"].double()
    b_in = td["pred_ball_vel"].double()
    n = b_h.shape[0]
    target = torch.cat(
        [
            td["target"].double(),
            torch.full((n, 1), model.contact_height, dtype=b_h.dtype, device=b_h.device),
        ],
        -1,
    )
    flight = torch.full((n,), flight_time, dtype=b_h.dtype, device=b_h.device)
    b_out, _ = solve_bvp(b_h, target, flight, model, steps=30)
    normal = b_out - b_in
    normal = normal / normal.norm(dim=-1, keepdim=True).clamp_min(1e-9)
    kn = -model.k_racket[2]
    # Normal part of eq. (2): n.b_out = (1 + kn) n.v - kn n.b_in.
    speed = ((normal * b_out).sum(-1) + kn * (normal * b_in).sum(-1)) / (1.0 + kn)
    vel = speed.unsqueeze(-1) * normal
    vel = vel * (max_speed / vel.norm(dim=-1, keepdim=True).clamp_min(1e-9)).clamp(max=1.0)
    _, rot_home = arm.fk_world(arm.home.to(b_h).unsqueeze(0))
    rot_home = rot_home.expand(n, 3, 3)
    rot = rotation_between(rot_home[..., 2], normal) @ rot_home
    # Racket centre behind the ball centre by ball radius + half the racket thickness.
    pos = b_h - (model.radius + 0.5 * arm.racket_thickness) * normal
    return torch.cat([pos, matrix_to_rpy(rot), vel, td["pred_hit_time"].double()], -1).float()
