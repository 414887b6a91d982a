"""Ball launch of section V-A-1: a random start on the opponent's side, the initial velocity
from ``ttrl.physics.solve_bvp`` so that the first bounce lands on the robot's half after a
random time in ``launch.bounce_time`` ([0.4, 0.6] s in the paper).

Beyond the paper: a launch spin (``launch.spin_top``, ``launch.spin_side``; the velocity
then solves the spinning flight's BVP, :func:`ttrl.physics.bvp.solve_bvp_spinning`), and
``launch.source: file``, balls drawn from measured states (e.g. human serves,
``../shared/data/human-ball-states/serves.json``) launched as measured.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass, fields
from pathlib import Path

import torch

from ttrl.envs.config import LaunchConfig
from ttrl.physics import BallModel, predict, solve_bvp
from ttrl.physics.bvp import solve_bvp_spinning
from ttrl.physics.flight import COARSE_STEP

# Net-clearance prediction chunk [s]: balls leave it once they have crossed the net plane.
_CHUNK = 0.2
# Flight predicted to find a measured ball's bounces [s] and its sample period [s].
_FILE_HORIZON = 1.5
_FILE_DT = 0.005
# Fewer measured states than this fraction that start over the opponent's half moving
# towards the robot means the file is in another frame than ``launch.file_frame``.
_FRAME_MIN_SHARE = 0.5


@dataclass(frozen=True)
class Launch:
    """A batch of launched balls; time 0 is the launch.

    Attributes:
        pos: ``[N, 3]`` launch position, world frame [m].
        vel: ``[N, 3]`` launch velocity [m/s].
        bounce_pos: ``[N, 3]`` aimed first-bounce point on the robot's half (ball centre at
            contact height) [m]; a measured ball's predicted one.
        bounce_time: ``[N]`` aimed time of that bounce [s].
        spin: ``[N, 3]`` launch angular velocity [rad/s]; None: spinless (the paper).
        pre_bounces: ``[N]`` int64 bounces on the opponent's half before the first on the
            robot's (a serve's own-side bounce: 1); None: none.
        watch_from: ``[N]`` time from which the robot's cameras follow the ball [s] (a
            serve: just after its bounce on the server's half); None: the launch.
    """

    pos: torch.Tensor
    vel: torch.Tensor
    bounce_pos: torch.Tensor
    bounce_time: torch.Tensor
    spin: torch.Tensor | None = None
    pre_bounces: torch.Tensor | None = None
    watch_from: torch.Tensor | None = None

    @property
    def speed(self) -> torch.Tensor:
        """``[N]`` launch speed [m/s] (the paper's 5.3 m/s mean, [4.0, 7.1] range)."""
        return self.vel.norm(dim=-1)

    def _map(self, fn) -> Launch:  # type: ignore[no-untyped-def]
        vals = {f.name: getattr(self, f.name) for f in fields(self)}
        return Launch(**{k: None if v is None else fn(v) for k, v in vals.items()})

    def index(self, rows: torch.Tensor | slice) -> Launch:
        """The launches of ``rows``."""
        return self._map(lambda x: x[rows])

    def to(self, device: torch.device | str) -> Launch:
        """The launches on ``device``."""
        return self._map(lambda x: x.to(device))

    def where(self, rows: torch.Tensor, other: Launch) -> Launch:
        """These launches with ``rows`` (bool ``[N]``) taken from ``other``; an optional
        field missing on one side is taken as its default (zero spin, no pre-bounces,
        watched from the launch)."""
        out = {}
        for f in fields(self):
            a, b = getattr(self, f.name), getattr(other, f.name)
            if a is None and b is None:
                out[f.name] = None
                continue
            a = _default(f.name, self.pos) if a is None else a
            b = _default(f.name, other.pos) if b is None else b
            m = rows.view(-1, *([1] * (a.ndim - 1)))
            out[f.name] = torch.where(m, b, a)
        return Launch(**out)


def _default(name: str, like: torch.Tensor) -> torch.Tensor:
    """The default of an optional :class:`Launch` field for the rows of ``like [N, 3]``."""
    n = like.shape[0]
    if name == "spin":
        return torch.zeros_like(like)
    if name == "pre_bounces":
        return torch.zeros(n, dtype=torch.int64, device=like.device)
    return torch.zeros(n, dtype=like.dtype, device=like.device)


def _uniform(rng: tuple[float, float], n: int, gen: torch.Generator) -> torch.Tensor:
    lo, hi = rng
    return lo + (hi - lo) * torch.rand(n, generator=gen, dtype=torch.float64)


def net_clearance(
    pos: torch.Tensor,
    vel: torch.Tensor,
    horizon: float,
    model: BallModel,
    spin: torch.Tensor | None = None,
) -> torch.Tensor:
    """Height of the ball's bottom over the net top where the flight from ``pos [N, 3]``,
    ``vel [N, 3]`` (and ``spin [N, 3]``, None: spinless) (eq. 1 with table bounces,
    ``ttrl.physics.predict`` with ``COARSE_STEP``) first crosses x = 0 within ``horizon``
    [s], z interpolated linearly between the 5 ms samples around the crossing; ``[N]`` [m],
    +inf for balls that never cross.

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
    p, v, w = pos, vel, spin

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
        traj = predict(p, v, k * h, h, model, max_step=COARSE_STEP, spin=w)
        x = traj.pos[..., 0]
        step_x = (x[:, :-1] > 0) & (x[:, 1:] <= 0)
        has = step_x.any(-1)
        if bool(has.any()):
            hr = has.nonzero().squeeze(-1)
            js = step_x[hr].long().argmax(-1)
            # The crossing step again at 5 ms: the same step from the same state, so the
            # same samples as predicting everything at 5 ms (a bounce inside it included).
            w_c = None if traj.spin is None else traj.spin[hr, js]
            fine = predict(
                traj.pos[hr, js], traj.vel[hr, js], h, dt, model, max_step=COARSE_STEP, spin=w_c
            )
            fine = fine.pos  # [H, per + 1, 3]
            keep_rows = rows
            rows = rows[hr]
            record(fine[..., 0], fine[..., 2])
            rows = keep_rows
        keep = ~has
        rows, p, v = rows[keep], traj.pos[keep, -1], traj.vel[keep, -1]
        w = None if traj.spin is None else traj.spin[keep, -1]
        done += k
    if rows.numel() and rem:
        traj = predict(p, v, rem * dt, dt, model, max_step=COARSE_STEP, spin=w)
        record(traj.pos[..., 0], traj.pos[..., 2])
    return out


def sample_launch(
    n: int, cfg: LaunchConfig, model: BallModel, generator: torch.Generator
) -> Launch:
    """Draw ``n`` launches (float64, CPU) as section V-A-1, or from ``cfg.file``
    (``cfg.source: file``, :func:`file_launch`).

    Start ``(x, y, table height + h)`` uniform in the config ranges; first-bounce point
    uniform on the robot's half at contact height (ball bottom on the table top); bounce
    time uniform in ``cfg.bounce_time``; the velocity solves the boundary value problem
    ``solve_bvp(start, bounce point, bounce time)`` of eq. (1). Launches whose BVP does not
    converge or whose ball would touch the net are drawn again (``cfg.max_tries`` rounds;
    any left after that raise, which means the ranges are inconsistent).

    With a spin range (``cfg.spin_top``, ``cfg.spin_side`` not (0, 0)) each round also
    draws the spins (after the rest, so a spinless config draws exactly what it always
    did) and the velocity solves the spinning flight's BVP
    (:func:`ttrl.physics.bvp.solve_bvp_spinning`, to 0.1 mm).
    """
    if not isinstance(n, int) or n < 0:
        raise ValueError(f"n: expected an int >= 0, got {n!r}")
    if cfg.source == "file":
        return file_launch(n, cfg, model, generator)
    table = model.table
    pos = torch.empty(n, 3, dtype=torch.float64)
    vel = torch.empty(n, 3, dtype=torch.float64)
    tgt = torch.empty(n, 3, dtype=torch.float64)
    t_b = torch.empty(n, dtype=torch.float64)
    spin = torch.zeros(n, 3, dtype=torch.float64) if cfg.spinning else None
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
        if spin is None:
            # 25 RK4 steps over <= 0.6 s: ~1e-7 m from the converged 100-step solution.
            v, ok = solve_bvp(start, bounce, time, model, steps=25)
            w = None
        else:
            w = launch_spin(
                bounce - start,
                _uniform(cfg.spin_top, m, generator),
                _uniform(cfg.spin_side, m, generator),
            )
            v, ok = solve_bvp_spinning(start, bounce, time, model, w, steps=25)
        ok &= net_clearance(start, v, cfg.bounce_time[1], model, spin=w) >= cfg.net_clearance
        good = todo[ok]
        pos[good], vel[good], tgt[good], t_b[good] = start[ok], v[ok], bounce[ok], time[ok]
        if spin is not None and w is not None:
            spin[good] = w[ok]
        todo = todo[~ok]
    if todo.numel():
        raise ValueError(
            f"launch: {todo.numel()} of {n} launches failed the BVP or the net clearance after "
            f"{cfg.max_tries} tries; check the launch ranges"
        )
    return Launch(pos=pos, vel=vel, bounce_pos=tgt, bounce_time=t_b, spin=spin)


def launch_spin(direction: torch.Tensor, top: torch.Tensor, side: torch.Tensor) -> torch.Tensor:
    """Spin vectors ``[N, 3]`` [rad/s] of ``top [N]`` topspin (about the horizontal axis
    ``z x d`` across the horizontal direction ``d`` of ``direction [N, 3]``: the ball's top
    turns along ``d``; < 0: backspin) and ``side [N]`` sidespin (about +z)."""
    d = direction[:, :2] / direction[:, :2].norm(dim=-1, keepdim=True).clamp_min(1e-12)
    axis = torch.stack([-d[:, 1], d[:, 0], torch.zeros_like(d[:, 0])], -1)
    z = torch.zeros_like(axis)
    z[:, 2] = 1.0
    return top.unsqueeze(-1) * axis + side.unsqueeze(-1) * z


@dataclass(frozen=True)
class MeasuredLaunches:
    """The playable records of a file of measured ball states (:func:`measured_launches`):
    ``launch`` (one row per record), ``rows [R]`` their indices in the file, ``dropped``
    the number of records left out (no bounce on the robot's half, or the net touched)."""

    launch: Launch
    rows: torch.Tensor
    dropped: int


def resolve_file(file: str) -> Path:
    """``launch.file`` as a path: absolute as given, else in the shared data folder
    (:func:`ttrl.physics.data.data_dir`); ValueError naming ``launch.file`` if missing."""
    from ttrl.physics.data import data_dir

    path = Path(file)
    if not path.is_absolute():
        path = data_dir() / path
    if not path.is_file():
        raise ValueError(
            f"launch.file: no file {path} (a relative path is in the shared data folder)"
        )
    return path


@functools.lru_cache(maxsize=8)
def measured_launches(
    file: str, frame: str, rows: tuple[float, float], model: BallModel, net_clearance_m: float
) -> MeasuredLaunches:
    """The records of ``file`` (``rows``: the fraction of them in file order) as launches.

    Each record is launched as measured (time 0: where the human's racket left it). Its
    flight under ``model`` (spin included, :func:`ttrl.physics.predict`) gives the bounces
    on the opponent's half before the first on the robot's (``pre_bounces``: a serve's
    own-side bounce), that bounce (``bounce_pos``, ``bounce_time``) and ``watch_from``,
    the first 5 ms sample after the last opponent-side bounce: the cameras follow the
    ball from there, where a rally ball's flight would start. Records without a bounce on
    the robot's half within 1.5 s, or whose ball passes less than ``net_clearance_m`` over
    the net (a let), are dropped.

    Raises:
        ValueError: naming ``launch.file`` for a bad file, one in another frame than
            ``frame`` (``launch.file_frame``: fewer than half the records start over the
            opponent's half, above the table, moving towards the robot) or without one
            playable record in ``rows``.
    """
    from ttrl.physics.data import load_ball_states

    path = resolve_file(file)
    try:
        states = load_ball_states(path, table_height=model.table.height, frame=frame)
    except ValueError as err:
        raise ValueError(f"launch.file: {err}") from err
    p, v, w = states.pos, states.vel, states.spin
    table = model.table
    towards = (p[:, 0] > 0) & (v[:, 0] < 0) & (p[:, 2] > table.height)
    share = float(towards.double().mean())
    if share < _FRAME_MIN_SHARE:
        raise ValueError(
            f"launch.file: only {share:.0%} of the {p.shape[0]} states of {path} start over "
            "the opponent's half (x > 0), above the table, moving towards the robot (vx < 0) "
            f"once converted from launch.file_frame={frame!r}: wrong frame?"
        )
    n_all = p.shape[0]
    lo, hi = (int(round(f * n_all)) for f in rows)
    idx = torch.arange(lo, hi)
    p, v, w = p[idx], v[idx], w[idx]
    tr = predict(p, v, _FILE_HORIZON, _FILE_DT, model, max_step=COARSE_STEP, spin=w)
    x = tr.pos[..., 0]
    robot_side = tr.bounce & (x < 0)
    has = robot_side.any(-1)
    first = robot_side.long().argmax(-1)  # first bounce sample on the robot's half
    before = tr.bounce & (torch.arange(x.shape[1]).unsqueeze(0) < first.unsqueeze(-1))
    pre = before.long().sum(-1)
    last_pre = torch.where(
        pre > 0, (before.long() * torch.arange(x.shape[1])).amax(-1), torch.zeros_like(pre)
    )
    watch = tr.t[last_pre]
    r = torch.arange(x.shape[0])
    clear = net_clearance(p, v, _FILE_HORIZON, model, spin=w) >= net_clearance_m
    ok = has & clear
    if not bool(ok.any()):
        raise ValueError(
            f"launch.file: none of the records {lo}..{hi} of {path} (launch.file_rows) bounces "
            "on the robot's half over the net"
        )
    b_pos = tr.pos[r, first]
    b_pos[:, 2] = model.contact_height
    launch = Launch(
        pos=p[ok],
        vel=v[ok],
        bounce_pos=b_pos[ok],
        bounce_time=tr.t[first][ok],
        spin=w[ok],
        pre_bounces=pre[ok],
        watch_from=watch[ok],
    )
    return MeasuredLaunches(launch, idx[ok], int((~ok).sum()))


def file_launch(n: int, cfg: LaunchConfig, model: BallModel, generator: torch.Generator) -> Launch:
    """``n`` launches drawn uniformly (with replacement) from the playable records of
    ``cfg.file`` (:func:`measured_launches`), float64 on the CPU."""
    assert cfg.file is not None  # LaunchConfig checks it
    table = measured_launches(cfg.file, cfg.file_frame, cfg.file_rows, model, cfg.net_clearance)
    k = table.rows.numel()
    pick = torch.randint(k, (n,), generator=generator)
    return table.launch.index(pick)
