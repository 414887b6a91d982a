"""The batched pure-torch simulator (beyond the paper): the same episode as the PyBullet world,
for all N episodes at once.

- Ball: ``ttrl.physics.predict`` (RK4 of eq. 1, table bounces of eq. 2 at their exact
  instant), sampled every ``sim.coarse_dt`` in chunks that stop at each ball's last event;
  between samples cubic Hermite interpolation (position and velocity known at both ends;
  1e-9 m at 10 ms); event instants (bounce, net plane, table plane) from the local quadratic.
- Arm: the executed motion of :mod:`ttrl.envs.tracking`, racket pose by
  :meth:`ttrl.kinematics.Arm.fk_world`.
- Contact: continuous collision of the ball's path relative to the racket with the racket
  disc grown by the ball radius (:class:`ttrl.envs.contact.ContactSearch`).
- Response: eq. (2) (``ttrl.physics.racket_bounce``) with ``k_racket`` and the racket's
  velocity at the contact point (``v + w x r`` from the Jacobian); later contacts with the
  racket are ignored (as MPI's pam_mujoco mutes contacts after a hit).
- Flight after the hit: the first net contact, bounce or exit through the table plane
  decides the outcome (section V-A).
- Spin (beyond the paper; a launch with ``spin``): ``predict(spin=)`` carries it (the
  Magnus force of ``model.lift``, spin decay, the friction contact of the table bounce,
  :mod:`ttrl.physics.dynamics`), the racket contact is
  :func:`ttrl.physics.dynamics.racket_bounce_spin`, and the event instants' local
  quadratics use the spinning acceleration. A launch without spin runs the spinless path
  unchanged. A serve's bounces on the opponent's half (``launch.pre_bounces``) do not count
  towards the end of play.
"""

from __future__ import annotations

import math

import torch

from ttrl.envs.config import EnvConfig
from ttrl.envs.contact import ContactSearch
from ttrl.envs.geometry import first_root
from ttrl.envs.launch import Launch
from ttrl.envs.outcome import Outcome, Termination
from ttrl.envs.tracking import ArmMotion
from ttrl.kinematics import Arm
from ttrl.numerics import hermite, hermite_rate, hermite_rate_weights, hermite_weights
from ttrl.physics import BallModel, BallTrajectory, predict, racket_bounce
from ttrl.physics.dynamics import ball_acceleration, racket_bounce_spin
from ttrl.physics.flight import COARSE_STEP, chunk_samples

_CHUNK = 0.3  # s of flight per predict call; most balls end within two or three


def hermite_state(
    p0: torch.Tensor,
    v0: torch.Tensor,
    p1: torch.Tensor,
    v1: torch.Tensor,
    s: torch.Tensor,
    h: float,
) -> tuple[torch.Tensor, torch.Tensor]:
    """Cubic Hermite position and velocity (:mod:`ttrl.numerics.hermite`) at local times
    ``s [...]`` in ``[0, h]`` between states ``(p0, v0)`` and ``(p1, v1)`` ``[..., 3]``."""
    u = (s / h).unsqueeze(-1)
    pos = hermite(p0, v0, p1, v1, h, hermite_weights(u))
    vel = hermite_rate(p0, v0, p1, v1, h, hermite_rate_weights(u))
    return pos, vel


def ball_between(
    p0: torch.Tensor,
    v0: torch.Tensor,
    p1: torch.Tensor,
    v1: torch.Tensor,
    bounced: torch.Tensor,
    s: torch.Tensor,
    h: float,
    model: BallModel,
    w0: torch.Tensor | None = None,
    w1: torch.Tensor | None = None,
) -> tuple[torch.Tensor, torch.Tensor]:
    """Ball state at local time ``s [...]`` of a sample interval of length ``h``.

    Hermite interpolation when no table bounce lies inside (``bounced`` False); otherwise a
    quadratic from the sample on the same side of the bounce instant (its acceleration with
    the spins ``w0``, ``w1`` at the ends, when given).
    """
    pos, vel = hermite_state(p0, v0, p1, v1, s, h)
    if bool(bounced.any()):
        a0, a1 = ball_acceleration(v0, model, spin=w0), ball_acceleration(v1, model, spin=w1)
        sb = first_root(p0[..., 2] - model.contact_height, v0[..., 2], a0[..., 2], h)
        early = (s <= sb).unsqueeze(-1)
        ss = s.unsqueeze(-1)
        back = ss - h
        pos_q = torch.where(
            early, p0 + v0 * ss + 0.5 * a0 * ss * ss, p1 + v1 * back + 0.5 * a1 * back * back
        )
        vel_q = torch.where(early, v0 + a0 * ss, v1 + a1 * back)
        b = bounced.unsqueeze(-1)
        pos, vel = torch.where(b, pos_q, pos), torch.where(b, vel_q, vel)
    return pos, vel


def sample_trajectory(
    traj: BallTrajectory, t: torch.Tensor, dt: float, model: BallModel
) -> tuple[torch.Tensor, torch.Tensor]:
    """Ball states ``[N, M, 3]`` at times ``t [N, M]`` (since the trajectory's t = 0) from the
    samples of ``traj`` (period ``dt``); times past the end are clamped to the last interval."""
    n_t = traj.pos.shape[1]
    k = torch.floor(t / dt).long().clamp(0, n_t - 2)
    s = (t - k.to(t) * dt).clamp(0.0, dt)
    gather = lambda x: torch.gather(x, 1, k.unsqueeze(-1).expand(-1, -1, 3))  # noqa: E731
    gather1 = lambda x: torch.gather(x, 1, (k + 1).unsqueeze(-1).expand(-1, -1, 3))  # noqa: E731
    p0, v0, p1, v1 = gather(traj.pos), gather(traj.vel), gather1(traj.pos), gather1(traj.vel)
    bounced = torch.gather(traj.bounce, 1, k + 1)
    if traj.spin is None:
        return ball_between(p0, v0, p1, v1, bounced, s, dt, model)
    w0, w1 = gather(traj.spin), gather1(traj.spin)
    return ball_between(p0, v0, p1, v1, bounced, s, dt, model, w0, w1)


class TorchSimulator:
    """Batched episode simulation in torch (float64, on the device of the inputs).

    Args:
        arm: the robot.
        model: the true ball model.
        cfg: the environment settings (``sim``, ``planner`` table).
    """

    name = "torch"

    def __init__(self, arm: Arm, model: BallModel, cfg: EnvConfig) -> None:
        self.arm = arm
        self.model = model
        self.cfg = cfg
        self.dt = cfg.sim.coarse_dt
        self.fine = cfg.sim.dt
        self.contact = ContactSearch(arm, model, self.dt, self.fine)
        self._memo: tuple[Launch, BallTrajectory, torch.Tensor] | None = None

    def close(self) -> None:
        """Nothing to release (kept for the backend interface)."""

    # ------------------------------------------------------------------ observation
    def observe(self, launch: Launch, times: torch.Tensor) -> torch.Tensor:
        """True ball positions ``[N, M, 3]`` at ``times [N, M]`` since launch [m] (from the
        incoming flight that :meth:`run` uses too). Valid up to each ball's end of play (the
        flight is held there), which the default vision frames (the first ~0.13 s) are."""
        traj, _ = self._incoming(launch)
        pos, _ = sample_trajectory(traj, times.to(launch.pos), self.dt, self.model)
        return pos

    def arm_until(self, launch: Launch) -> float:
        """Latest time since launch [s] at which :meth:`run` reads the arm motion of these
        launches: the last end of play plus one broad-phase interval and a sample (at most
        ``sim.horizon``); ``track(..., until=)`` needs to build no waypoints after it."""
        _, t_end = self._incoming(launch)
        if t_end.numel() == 0:
            return self.cfg.sim.horizon
        return min(self.cfg.sim.horizon, float(t_end.max()) + self.contact.lookahead)

    def _incoming(self, launch: Launch) -> tuple[BallTrajectory, torch.Tensor]:
        """The incoming flight of ``launch`` (``sim.coarse_dt`` samples) and its end of play
        ``[N]`` [s]; kept for the last launch object (reset observes it, step reads it twice;
        keyed by identity, so a launch must not be edited in place)."""
        memo = self._memo
        if memo is not None and memo[0] is launch:
            return memo[1], memo[2]
        pre = launch.pre_bounces
        bounces = 1 if pre is None else 1 + pre
        traj = self._flight(
            launch.pos, launch.vel, self.cfg.sim.horizon, bounces=bounces, spin=launch.spin
        )
        t_end = self._end_of_play(traj, pre)
        self._memo = (launch, traj, t_end)
        return traj, t_end

    # ------------------------------------------------------------------ episode
    def run(self, launch: Launch, motion: ArmMotion, active: torch.Tensor) -> Outcome:
        """Simulate the episodes of ``active [N]`` (bool) rows; the rest are MISSED.

        ``launch`` and ``motion`` (times since launch) cover all N rows.
        """
        n = launch.pos.shape[0]
        dev = launch.pos.device
        out = Outcome.empty(n, device=dev)
        rows = active.nonzero().squeeze(-1)
        if rows.numel() == 0:
            return out
        full, t_end = self._incoming(launch)
        traj = BallTrajectory(
            t=full.t,
            pos=full.pos[rows],
            vel=full.vel[rows],
            bounce=full.bounce[rows],
            spin=None if full.spin is None else full.spin[rows],
        )
        res = self._run(traj, t_end[rows], motion.index(rows))
        out.set_rows(rows, res)
        return out

    def _run(self, traj: BallTrajectory, t_end: torch.Tensor, motion: ArmMotion) -> Outcome:
        n = traj.pos.shape[0]
        t_hit, info = self.contact.first_contact(traj, t_end, motion)
        out = Outcome.empty(n, device=traj.pos.device)
        out.end_time = t_end.clone()
        hit = torch.isfinite(t_hit)
        if not bool(hit.any()):
            return out
        hrows = hit.nonzero().squeeze(-1)
        b_pos, b_vel, r_vel, vel_out, spin_out = self._respond(hrows, t_hit[hrows], info, motion)
        post = self.after_hit(b_pos, vel_out, t_hit[hrows], spin_out)
        post.hit_pos, post.ball_vel_in, post.racket_vel = b_pos, b_vel, r_vel
        out.set_rows(hrows, post)
        return out

    def _flight(
        self,
        pos: torch.Tensor,
        vel: torch.Tensor,
        horizon: float,
        bounces: int | torch.Tensor,
        spin: torch.Tensor | None = None,
    ) -> BallTrajectory:
        """``predict`` every ``sim.coarse_dt`` up to ``horizon``, in chunks: a row stops once
        it has bounced more than ``bounces`` (an int or ``[N]``) times or left through the
        table plane outside the footprint; its later samples hold the last position (and
        spin) at zero velocity (no events). RK4 steps of ``COARSE_STEP`` (20 ms, two samples
        each: ~3e-7 m over the flight; eq. 1's time scale is 1 / (C_d |v|) > 1 s). ``spin
        [N, 3]``: the flight carries it (``predict(spin=)``) and the trajectory has it."""
        model, dt = self.model, self.dt
        n = pos.shape[0]
        total = max(1, int(round(horizon / dt)))
        chunk = chunk_samples(dt, _CHUNK, COARSE_STEP)
        out_p = pos.new_empty(n, total + 1, 3)
        out_v = pos.new_empty(n, total + 1, 3)
        out_b = torch.zeros(n, total + 1, dtype=torch.bool, device=pos.device)
        out_p[:, 0], out_v[:, 0] = pos, vel
        out_w = None
        if spin is not None:
            out_w = pos.new_empty(n, total + 1, 3)
            out_w[:, 0] = spin
        if isinstance(bounces, torch.Tensor):
            bounces = bounces.to(device=pos.device, dtype=torch.long)
        last = torch.full((n,), total, dtype=torch.long, device=pos.device)
        count = torch.zeros(n, dtype=torch.long, device=pos.device)
        rows = torch.arange(n, device=pos.device)
        done, zc = 0, model.contact_height
        while rows.numel() and done < total:
            k = min(chunk, total - done)
            # A row's bounce past `bounces` ends it: flagged, not resolved (its later states
            # are replaced by the hold below).
            allowed = bounces if isinstance(bounces, int) else bounces.index_select(0, rows)
            left = allowed - count.index_select(0, rows)
            tr = predict(
                out_p[rows, done],
                out_v[rows, done],
                k * dt,
                dt,
                model,
                resolve=left,
                max_step=COARSE_STEP,
                spin=None if out_w is None else out_w[rows, done],
            )
            out_p[rows, done + 1 : done + k + 1] = tr.pos[:, 1:]
            out_v[rows, done + 1 : done + k + 1] = tr.vel[:, 1:]
            out_b[rows, done + 1 : done + k + 1] = tr.bounce[:, 1:]
            if out_w is not None and tr.spin is not None:
                out_w[rows, done + 1 : done + k + 1] = tr.spin[:, 1:]
            z = tr.pos[..., 2]
            exit_ = (z[:, :-1] >= zc) & (z[:, 1:] < zc) & ~tr.bounce[:, 1:]
            cum = count.index_select(0, rows).unsqueeze(-1) + tr.bounce[:, 1:].long().cumsum(-1)
            over = cum > (allowed if isinstance(allowed, int) else allowed.unsqueeze(-1))
            ev = exit_ | over
            stop = ev.any(-1)
            count[rows] += tr.bounce[:, 1:].long().sum(-1)
            last[rows[stop]] = done + 1 + ev[stop].long().argmax(-1)
            rows = rows[~stop]
            done += k
        # Rows that stopped hold their last state (at rest) afterwards.
        idx = torch.arange(total + 1, device=pos.device).unsqueeze(0)
        after = idx > last.unsqueeze(-1)
        # Each sample's source: itself up to `last`, `last` after it (one gather).
        src = torch.minimum(idx, last.unsqueeze(-1)).unsqueeze(-1).expand(n, total + 1, 3)
        out_p = torch.gather(out_p, 1, src)
        out_v = out_v.masked_fill_(after.unsqueeze(-1), 0.0)
        out_b &= ~after
        if out_w is not None:
            out_w = torch.gather(out_w, 1, src)
        t = torch.arange(total + 1, dtype=pos.dtype, device=pos.device) * dt
        return BallTrajectory(t=t, pos=out_p, vel=out_v, bounce=out_b, spin=out_w)

    def _end_of_play(
        self, traj: BallTrajectory, pre_bounces: torch.Tensor | None = None
    ) -> torch.Tensor:
        """``[N]`` time the incoming ball stops being playable: its second bounce on the
        robot's half (after ``pre_bounces [N]`` on the opponent's, None: none) or its exit
        through the table plane outside the footprint (or the horizon) [s]."""
        model, dt = self.model, self.dt
        zc = model.contact_height
        z = traj.pos[..., 2]
        nb = traj.bounce.long().cumsum(-1)
        if pre_bounces is None:
            second = traj.bounce & (nb == 2)
        else:
            second = traj.bounce & (nb == 2 + pre_bounces.to(nb).unsqueeze(-1))
        exit_ = (z[:, :-1] >= zc) & (z[:, 1:] < zc) & ~traj.bounce[:, 1:]
        ev = second[:, 1:] | exit_  # interval k -> k + 1
        has = ev.any(-1)
        k = ev.long().argmax(-1)
        rows = torch.arange(z.shape[0], device=z.device)
        p0, v0 = traj.pos[rows, k], traj.vel[rows, k]
        a0 = ball_acceleration(v0, model, spin=None if traj.spin is None else traj.spin[rows, k])
        s = first_root(p0[:, 2] - zc, v0[:, 2], a0[:, 2], dt)
        t = traj.t[k] + s
        horizon = traj.t[-1]
        return torch.where(has, t, horizon.expand_as(t))

    def _respond(
        self,
        hrows: torch.Tensor,
        t_hit: torch.Tensor,
        info: dict[str, torch.Tensor],
        motion: ArmMotion,
    ) -> tuple[torch.Tensor, ...]:
        """Eq. (2) at the contact: (ball pos, ball vel in, racket point vel, ball vel out,
        ball spin out or None for a spinless ball)."""
        arm, model = self.arm, self.model
        w0, w1 = info.get("w0"), info.get("w1")
        pos_in, vel_in = ball_between(
            info["p0"],
            info["v0"],
            info["p1"],
            info["v1"],
            info["bounced"],
            info["s"],
            self.fine,
            model,
            w0,
            w1,
        )
        q, qd = motion.state_of(hrows, t_hit)
        _, _, jac = arm.fk_jacobian(q)  # base frame, linear rows first
        c, rot = arm.fk_world(q)
        twist = (jac @ qd.unsqueeze(-1)).squeeze(-1)
        base_rot = arm.base_pose[1].to(twist)
        v_c, w = twist[:, :3] @ base_rot.T, twist[:, 3:] @ base_rot.T
        rel = torch.einsum("bji,bj->bi", rot, pos_in - c)  # ball centre in the racket frame
        xy = rel[:, :2]
        rho = xy.norm(dim=-1, keepdim=True).clamp_min(1e-12)
        xy = xy * (arm.racket_radius / rho).clamp(max=1.0)
        contact = c + torch.einsum("bij,bj->bi", rot[..., :2], xy)
        v_point = v_c + torch.cross(w, contact - c, dim=-1)
        if w0 is None or w1 is None:
            vel_out = racket_bounce(vel_in, v_point, rot, model.k_racket)
            return pos_in, vel_in, v_point, vel_out, None
        # The spin at the contact: linear over the 1 ms interval (exact without spin decay);
        # the later end's where a table bounce lies inside it.
        frac = (info["s"] / self.fine).unsqueeze(-1)
        spin_in = torch.where(info["bounced"].unsqueeze(-1), w1, w0 + frac * (w1 - w0))
        vel_out, spin_out = racket_bounce_spin(
            vel_in,
            spin_in,
            v_point,
            rot,
            model.k_racket_tensor(vel_in),
            model.friction_inv("racket"),
            model.radius,
            model.inertia,
        )
        return pos_in, vel_in, v_point, vel_out, spin_out

    def after_hit(
        self,
        pos: torch.Tensor,
        vel: torch.Tensor,
        t_hit: torch.Tensor,
        spin: torch.Tensor | None = None,
    ) -> Outcome:
        """Flight after the hit (with ``spin [H, 3]``, None: spinless) and its outcome
        (V-A), rows of the hit balls: ``pos, vel [H, 3]`` leaving the racket at ``t_hit
        [H]`` since the launch. Public for contacts resolved elsewhere
        (``experiments/fit_contact.py`` flies PyBullet's engine contacts on through it)."""
        model, dt = self.model, self.dt
        table = model.table
        n = pos.shape[0]
        out = Outcome.empty(n, device=pos.device)
        out.hit[:] = True
        out.hit_time = t_hit.clone()
        out.ball_vel_out = vel.clone()
        traj = self._flight(pos, vel, self.cfg.sim.post_hit_horizon, bounces=0, spin=spin)
        p, v = traj.pos, traj.vel
        w = traj.spin
        rows = torch.arange(n, device=pos.device)
        zc = model.contact_height
        # The first net-plane crossing towards the opponent (interval kx) and the first bounce
        # or exit through the table plane (interval ke); 0 where none (has_x, has_e False).
        xing = (p[:, :-1, 0] < 0) & (p[:, 1:, 0] >= 0)
        has_x = xing.any(-1)
        kx = xing.long().argmax(-1)
        exit_ = (p[:, :-1, 2] >= zc) & (p[:, 1:, 2] < zc) & ~traj.bounce[:, 1:]
        ev = traj.bounce[:, 1:] | exit_
        has_e = ev.any(-1)
        ke = ev.long().argmax(-1)
        p0, v0x = p[rows, kx], v[rows, kx]
        a0x = ball_acceleration(v0x, model, spin=None if w is None else w[rows, kx])
        sx = first_root(p0[:, 0], v0x[:, 0], a0x[:, 0], dt)
        at_net = p0 + v0x * sx.unsqueeze(-1) + 0.5 * a0x * (sx * sx).unsqueeze(-1)
        t_net = traj.t[kx] + sx
        p0, v0 = p[rows, ke], v[rows, ke]
        a0 = ball_acceleration(v0, model, spin=None if w is None else w[rows, ke])
        se = first_root(p0[:, 2] - zc, v0[:, 2], a0[:, 2], dt)
        land = p0 + v0 * se.unsqueeze(-1) + 0.5 * a0 * (se * se).unsqueeze(-1)
        t_ev = torch.where(has_e, traj.t[ke] + se, torch.full_like(se, math.inf))
        bounce = has_e & traj.bounce[rows, ke + 1]
        net_first = has_x & (t_net < t_ev)
        net_top = table.height + table.net_height
        # The net is a plate x in [-w/2, w/2], z in [table, net_top]. Near x = 0 the centre
        # path is a line in the x-z plane: it touches the plate when it passes below the top
        # edge or within one ball radius of either top corner.
        v_net = v0x + a0x * sx.unsqueeze(-1)
        vxz = v_net[:, [0, 2]]
        speed_xz = vxz.norm(dim=-1).clamp_min(1e-12)
        half_w = 0.5 * self.cfg.sim.net_thickness
        gap = net_top - at_net[:, 2]
        corner = torch.stack(
            [(e * v_net[:, 2] - gap * v_net[:, 0]).abs() / speed_xz for e in (-half_w, half_w)], -1
        ).amin(-1)
        over_net_span = at_net[:, 1].abs() <= table.half_width + self.cfg.sim.net_overhang
        touches = (
            over_net_span
            & (at_net[:, 2] >= table.height - model.radius)
            & ((gap >= 0) | (corner <= model.radius))
        )
        net_hit = net_first & touches
        # A ball coming down beside the net (centre within r + w/2 of the plate) touches it
        # before it reaches the table.
        beside = has_e & ~net_hit & (land[:, 0].abs() <= half_w + model.radius)
        beside &= land[:, 1].abs() <= table.half_width + self.cfg.sim.net_overhang
        out.passed_net = net_first & ~touches
        out.net_height = torch.where(net_first, at_net[:, 2] - net_top, torch.zeros_like(sx))
        out.net_height = torch.where(beside, land[:, 2] - net_top, out.net_height)
        net_xy = torch.stack([torch.zeros_like(sx), at_net[:, 1]], -1)
        net_xy = torch.where(
            beside.unsqueeze(-1), torch.stack([torch.zeros_like(sx), land[:, 1]], -1), net_xy
        )
        t_net = torch.where(beside, t_ev, t_net)
        out.passed_net &= ~beside
        net_hit = net_hit | beside
        out.net_hit = net_hit
        term = torch.full((n,), int(Termination.TIMEOUT), dtype=torch.long, device=pos.device)
        term = torch.where(has_e & ~bounce, int(Termination.OUT), term)
        term = torch.where(bounce & (land[:, 0] <= 0), int(Termination.ROBOT_SIDE), term)
        term = torch.where(bounce & (land[:, 0] > 0), int(Termination.RETURNED), term)
        term = torch.where(net_hit, int(Termination.NET), term)
        out.termination = term
        out.returned = term == int(Termination.RETURNED)
        land_xy = torch.where(has_e.unsqueeze(-1), land[:, :2], p[:, -1, :2])
        out.landing_pos = torch.where(net_hit.unsqueeze(-1), net_xy, land_xy)
        t_end = torch.where(has_e, t_ev, traj.t[-1].expand_as(t_ev))
        out.end_time = t_hit + torch.where(net_hit, t_net, t_end)
        return out
