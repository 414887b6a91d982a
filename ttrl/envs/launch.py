"""Ball launch of section V-A-1: a random start on the opponent's side, the initial velocity
from ``ttrl.physics.solve_bvp`` so that the first bounce lands on the robot's half after a
random time in ``launch.bounce_time`` ([0.4, 0.6] s in the paper)."""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch

from ttrl.envs.config import LaunchConfig
from ttrl.physics import BallModel, predict, solve_bvp
from ttrl.physics.flight import COARSE_STEP

# Net-clearance prediction chunk [s]: balls leave it once they have crossed the net plane.
_CHUNK = 0.2


@dataclass(frozen=True)
class Launch:
    """A batch of launched balls; time 0 is the launch.

    Attributes:
        pos: ``[N, 3]`` launch position, world frame [m].
        vel: ``[N, 3]`` launch velocity [m/s].
        bounce_pos: ``[N, 3]`` aimed first-bounce point (ball centre at contact height) [m].
        bounce_time: ``[N]`` aimed time of the first bounce [s].
    """

    pos: torch.Tensor
    vel: torch.Tensor
    bounce_pos: torch.Tensor
    bounce_time: torch.Tensor

    @property
    def speed(self) -> torch.Tensor:
        """``[N]`` launch speed [m/s] (the paper's 5.3 m/s mean, [4.0, 7.1] range)."""
        return self.vel.norm(dim=-1)

    def index(self, rows: torch.Tensor | slice) -> Launch:
        """The launches of ``rows``."""
        return Launch(self.pos[rows], self.vel[rows], self.bounce_pos[rows], self.bounce_time[rows])


def _uniform(rng: tuple[float, float], n: int, gen: torch.Generator) -> torch.Tensor:
    lo, hi = rng
    return lo + (hi - lo) * torch.rand(n, generator=gen, dtype=torch.float64)


def net_clearance(
    pos: torch.Tensor, vel: torch.Tensor, horizon: float, model: BallModel
) -> torch.Tensor:
    """Height of the ball's bottom over the net top where the flight from ``pos [N, 3]``,
    ``vel [N, 3]`` (eq. 1 with table bounces, ``ttrl.physics.predict`` with ``COARSE_STEP``)
    first crosses x = 0 within ``horizon`` [s], z interpolated linearly between the 5 ms
    samples around the crossing; ``[N]`` [m], +inf for balls that never cross.

    The flight is predicted one sample per RK4 step; only the crossing step is predicted
    again at 5 ms (the same numbers ``predict`` at 5 ms gives there). A flight that
    crosses x = 0 and back within one 20 ms step is not seen (a launch never does).
    """
    dt = 0.005
    per = max(1, math.floor(COARSE_STEP / dt + 1e-9))  # 5 ms samples per RK4 step
    h = per * dt
    n_out = math.floor(horizon / dt + 1e-9) + 1
    full, rem = divmod(n_out - 1, per)
    chunk = max(1, round(_CHUNK / h))  # steps per prediction chunk
    out = torch.full((pos.shape[0],), float("inf"), dtype=pos.dtype, device=pos.device)
    net_top = model.table.height + model.table.net_height
    rows = torch.arange(pos.shape[0], device=pos.device)
    p, v = pos, vel

    def record(x: torch.Tensor, z: torch.Tensor) -> torch.Tensor:
        """Clearance at the first crossing of the samples ``x, z [R, S]``; returns ``has``."""
        crossed = (x[:, :-1] > 0) & (x[:, 1:] <= 0)
        has = crossed.any(-1)
        j = crossed.long().argmax(-1)  # first crossing interval
        sub = torch.arange(x.shape[0], device=x.device)
        x0, x1 = x[sub, j], x[sub, j + 1]
        frac = x0 / (x0 - x1).clamp_min(1e-12)
        z_at = z[sub, j] + frac * (z[sub, j + 1] - z[sub, j])
        out[rows[has]] = (z_at - model.radius - net_top)[has]
        return has

    done = 0
    # Chunks of whole RK4 steps (each continues the same steps exactly); a ball leaves once
    # it has crossed, most within the first chunk.
    while rows.numel() and done < full:
        k = min(chunk, full - done)
        traj = predict(p, v, k * h, h, model, max_step=COARSE_STEP)
        x = traj.pos[..., 0]
        step_x = (x[:, :-1] > 0) & (x[:, 1:] <= 0)
        has = step_x.any(-1)
        if bool(has.any()):
            hr = has.nonzero().squeeze(-1)
            js = step_x[hr].long().argmax(-1)
            # The crossing step again at 5 ms: the same step from the same state, so the
            # same samples as predicting everything at 5 ms (a bounce inside it included).
            fine = predict(traj.pos[hr, js], traj.vel[hr, js], h, dt, model, max_step=COARSE_STEP)
            fine = fine.pos  # [H, per + 1, 3]
            keep_rows = rows
            rows = rows[hr]
            record(fine[..., 0], fine[..., 2])
            rows = keep_rows
        keep = ~has
        rows, p, v = rows[keep], traj.pos[keep, -1], traj.vel[keep, -1]
        done += k
    if rows.numel() and rem:
        traj = predict(p, v, rem * dt, dt, model, max_step=COARSE_STEP)
        record(traj.pos[..., 0], traj.pos[..., 2])
    return out


def sample_launch(
    n: int, cfg: LaunchConfig, model: BallModel, generator: torch.Generator
) -> Launch:
    """Draw ``n`` launches (float64, CPU) as section V-A-1.

    Start ``(x, y, table height + h)`` uniform in the config ranges; first-bounce point
    uniform on the robot's half at contact height (ball bottom on the table top); bounce
    time uniform in ``cfg.bounce_time``; the velocity solves the boundary value problem
    ``solve_bvp(start, bounce point, bounce time)`` of eq. (1). Launches whose BVP does not
    converge or whose ball would touch the net are drawn again (``cfg.max_tries`` rounds;
    any left after that raise, which means the ranges are inconsistent).
    """
    if not isinstance(n, int) or n < 0:
        raise ValueError(f"n: expected an int >= 0, got {n!r}")
    table = model.table
    pos = torch.empty(n, 3, dtype=torch.float64)
    vel = torch.empty(n, 3, dtype=torch.float64)
    tgt = torch.empty(n, 3, dtype=torch.float64)
    t_b = torch.empty(n, dtype=torch.float64)
    todo = torch.arange(n)
    for _ in range(cfg.max_tries):
        if todo.numel() == 0:
            break
        m = todo.numel()
        start = torch.stack(
            [
                _uniform(cfg.start_x, m, generator),
                _uniform(cfg.start_y, m, generator),
                table.height + _uniform(cfg.start_height, m, generator),
            ],
            -1,
        )
        bounce = torch.stack(
            [
                _uniform(cfg.bounce_x, m, generator),
                _uniform(cfg.bounce_y, m, generator),
                torch.full((m,), model.contact_height, dtype=torch.float64),
            ],
            -1,
        )
        time = _uniform(cfg.bounce_time, m, generator)
        # 25 RK4 steps over <= 0.6 s: ~1e-7 m from the converged 100-step solution.
        v, ok = solve_bvp(start, bounce, time, model, steps=25)
        ok &= net_clearance(start, v, cfg.bounce_time[1], model) >= cfg.net_clearance
        good = todo[ok]
        pos[good], vel[good], tgt[good], t_b[good] = start[ok], v[ok], bounce[ok], time[ok]
        todo = todo[~ok]
    if todo.numel():
        raise ValueError(
            f"launch: {todo.numel()} of {n} launches failed the BVP or the net clearance after "
            f"{cfg.max_tries} tries; check the launch ranges"
        )
    return Launch(pos=pos, vel=vel, bounce_pos=tgt, bounce_time=t_b)
