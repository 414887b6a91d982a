"""What happened in an episode (section V-A): hit, net, landing, and why the episode ended."""

from __future__ import annotations

from dataclasses import dataclass, fields
from enum import IntEnum

import torch


class Termination(IntEnum):
    """Why an episode ended (V-A: the ball leaves the table, hits the net, or bounces on the
    robot's side after the hit); the first event wins."""

    MISSED = 0  # never hit: the ball bounced twice or left the table on the robot's side
    RETURNED = 1  # hit, then first bounce on the opponent's half
    ROBOT_SIDE = 2  # hit, then first bounce on the robot's half
    NET = 3  # hit, then touched the net
    OUT = 4  # hit, then left the table plane outside the footprint without a bounce
    TIMEOUT = 5  # hit, and nothing happened within the post-hit horizon
    NOT_EXECUTED = 6  # invalid action or infeasible plan with miss_if_infeasible: no stroke
    CRASH = 7  # the racket or arm touched the table during the executed stroke (never a hit)

    @classmethod
    def name_of(cls, code: int) -> str:
        return cls(int(code)).name


@dataclass
class Outcome:
    """Per-episode result of a stroke, float64/bool/int64 tensors, batch ``[N]``.

    Attributes:
        hit: racket touched the ball.
        hit_time: contact time since the launch [s] (0 without a hit).
        hit_pos: ``[N, 3]`` ball centre at the contact [m] (0 without a hit).
        ball_vel_in: ``[N, 3]`` ball velocity just before the contact [m/s].
        ball_vel_out: ``[N, 3]`` ball velocity just after the contact, eq. (2) [m/s].
        racket_vel: ``[N, 3]`` racket velocity at the contact point [m/s].
        passed_net: after the hit the ball crossed x = 0 over the net.
        net_hit: after the hit the ball touched the net.
        net_height: clearance of the ball centre over the net top where it crossed x = 0
            after the hit [m] (negative: below the top; 0 if it never crossed).
        returned: first bounce after the hit on the opponent's half.
        landing_pos: ``[N, 2]`` where the ball ended its flight after the hit (first
            bounce, leaving the table plane, or the net), x-y [m]; 0 without a hit.
        end_time: time since the launch of the terminating event [s].
        termination: :class:`Termination` codes, int64.
    """

    hit: torch.Tensor
    hit_time: torch.Tensor
    hit_pos: torch.Tensor
    ball_vel_in: torch.Tensor
    ball_vel_out: torch.Tensor
    racket_vel: torch.Tensor
    passed_net: torch.Tensor
    net_hit: torch.Tensor
    net_height: torch.Tensor
    returned: torch.Tensor
    landing_pos: torch.Tensor
    end_time: torch.Tensor
    termination: torch.Tensor

    @classmethod
    def empty(
        cls, n: int, dtype: torch.dtype = torch.float64, device: torch.device | str = "cpu"
    ) -> Outcome:
        """``n`` episodes without a hit (MISSED)."""
        z = torch.zeros(n, dtype=dtype, device=device)
        z3 = torch.zeros(n, 3, dtype=dtype, device=device)
        f = torch.zeros(n, dtype=torch.bool, device=device)
        return cls(
            hit=f.clone(),
            hit_time=z.clone(),
            hit_pos=z3.clone(),
            ball_vel_in=z3.clone(),
            ball_vel_out=z3.clone(),
            racket_vel=z3.clone(),
            passed_net=f.clone(),
            net_hit=f.clone(),
            net_height=z.clone(),
            returned=f.clone(),
            landing_pos=torch.zeros(n, 2, dtype=dtype, device=device),
            end_time=z.clone(),
            termination=torch.full((n,), int(Termination.MISSED), dtype=torch.long, device=device),
        )

    def __len__(self) -> int:
        return self.hit.shape[0]

    def set_rows(self, rows: torch.Tensor, other: Outcome) -> None:
        """Write ``other``'s episodes into ``rows`` (index tensor or bool mask)."""
        for f in fields(self):
            getattr(self, f.name)[rows] = getattr(other, f.name).to(getattr(self, f.name))

    def mark_not_executed(self, rows: torch.Tensor) -> None:
        """Episodes ``rows`` (bool mask) become misses without a stroke."""
        for f in fields(self):
            v = getattr(self, f.name)
            if f.name == "termination":
                v[rows] = int(Termination.NOT_EXECUTED)
            else:
                v[rows] = 0

    def mark_crashed(self, rows: torch.Tensor, times: torch.Tensor) -> None:
        """Episodes ``rows`` (bool mask) end in a crash at ``times [N]`` since launch [s]:
        whatever the ball did, no hit, no return (the stroke hit the table)."""
        for f in fields(self):
            v = getattr(self, f.name)
            if f.name == "termination":
                v[rows] = int(Termination.CRASH)
            elif f.name == "end_time":
                v[rows] = times[rows].to(v)
            else:
                v[rows] = 0

    def distance(self, target: torch.Tensor) -> torch.Tensor:
        """``[N]`` landing distance to ``target [N, 2]`` [m] for returned balls, 0 otherwise."""
        d = (self.landing_pos - target.to(self.landing_pos)).norm(dim=-1)
        return torch.where(self.returned, d, torch.zeros_like(d))
