"""Benchmark: plan_swing end to end (B = 1 and B = 1024) next to a scipy/numpy pipeline.

The baseline does the same steps one row at a time with the standard tools:
IK by ``scipy.optimize.least_squares`` (bounded, warm-started) on a numpy DH
product, eq. (5) by ``scipy.optimize.lsq_linear``, the Table I quintics by
``numpy.linalg.solve``, sigma from ``numpy.roots`` of the velocity polynomials and
the swept check by sampling the racket at the planner's check rate. Both run in the
same process on the same actions; the table reports medians and the ratio.

Run: ``.venv/bin/python benchmarks/bench_planning.py`` (``--quick`` for a short run).
"""

from __future__ import annotations

import argparse
import statistics
import time

import numpy as np
import torch
from scipy.optimize import least_squares, lsq_linear
from scipy.spatial.transform import Rotation

from ttrl.frames import Table
from ttrl.kinematics import Arm
from ttrl.planning import HitAction, PlannerConfig, plan_swing


def _actions(n: int, seed: int = 0) -> HitAction:
    g = torch.Generator().manual_seed(seed)
    u = torch.rand(n, 10, generator=g, dtype=torch.float64)
    pos = torch.stack([-1.30 + 0.45 * u[:, 0], -0.45 + 0.9 * u[:, 1], 0.95 + 0.35 * u[:, 2]], -1)
    # Racket normal near +x with its y axis up: rpy (90, 0, 90) deg, perturbed by +-23 deg.
    rpy = np.pi / 2 * torch.tensor([1.0, 0.0, 1.0], dtype=torch.float64) + 0.8 * (u[:, 3:6] - 0.5)
    vel = torch.stack([1.0 + 2.0 * u[:, 6], 0.6 * (u[:, 7] - 0.5), 0.6 * (u[:, 8] - 0.5)], -1)
    return HitAction(pos, rpy, vel, 0.25 + 0.35 * u[:, 9])


class ScipyPlanner:
    """The same pipeline, one row at a time, with scipy and numpy."""

    def __init__(self, arm: Arm, cfg: PlannerConfig) -> None:
        self.dh = [(r.d, r.theta_offset, r.a, r.alpha) for r in arm.dh]
        self.tool = arm.racket_offset.numpy()
        self.base_p, self.base_r = (x.numpy() for x in arm.base_pose)
        self.qlim = arm.position_limits.numpy()
        self.vlim = arm.velocity_limits.numpy()
        self.cfg = cfg
        self.w = np.asarray(cfg.weights)
        self.table = Table()

    def _fk(self, q: np.ndarray) -> tuple[np.ndarray, list[np.ndarray]]:
        t = np.eye(4)
        frames = [t]
        for qi, (d, th, a, al) in zip(q, self.dh, strict=True):
            c, s, ca, sa = np.cos(qi + th), np.sin(qi + th), np.cos(al), np.sin(al)
            t = t @ np.array(
                [
                    [c, -s * ca, s * sa, a * c],
                    [s, c * ca, -c * sa, a * s],
                    [0, sa, ca, d],
                    [0, 0, 0, 1.0],
                ]
            )
            frames.append(t)
        return t @ self.tool, frames

    def _jac(self, q: np.ndarray) -> np.ndarray:
        end, frames = self._fk(q)
        cols = []
        for f in frames[:-1]:
            z = f[:3, 2]
            cols.append(np.concatenate([np.cross(z, end[:3, 3] - f[:3, 3]), z]))
        return np.stack(cols, 1)

    def plan(
        self, q0: np.ndarray, pos: np.ndarray, rpy: np.ndarray, vel: np.ndarray, t_h: float
    ) -> tuple[bool, float]:
        cfg = self.cfg
        if pos[2] < self.table.height + cfg.min_hit_height:
            return False, 1.0
        if np.linalg.norm(pos - self.base_p) > cfg.max_reach:
            return False, 1.0
        p_b = self.base_r.T @ (pos - self.base_p)
        r_b = self.base_r.T @ Rotation.from_euler("ZYX", rpy[::-1]).as_matrix()

        def residual(q: np.ndarray) -> np.ndarray:
            end, _ = self._fk(q)
            rv = Rotation.from_matrix(r_b @ end[:3, :3].T).as_rotvec()
            return np.concatenate([p_b - end[:3, 3], rv])

        sol = least_squares(
            residual,
            np.clip(q0, *self.qlim.T),
            bounds=(self.qlim[:, 0], self.qlim[:, 1]),
            xtol=1e-10,
            ftol=1e-10,
            max_nfev=100,
        )
        err = residual(sol.x)
        if np.linalg.norm(err[:3]) > 1e-4 or np.linalg.norm(err[3:]) > 1e-3:
            return False, 1.0
        q_hit = sol.x
        jac = self._jac(q_hit)
        target = np.concatenate([self.base_r.T @ vel, np.zeros(3)])
        qd_hit = lsq_linear(
            self.w[:, None] * jac, self.w * target, bounds=(-self.vlim, self.vlim)
        ).x
        # Table I quintics per joint and phase, in physical time.
        m = np.array(
            [
                [1, 0, 0, 0, 0, 0],
                [0, 1, 0, 0, 0, 0],
                [0, 0, 2, 0, 0, 0],
                [1, t_h, t_h**2, t_h**3, t_h**4, t_h**5],
                [0, 1, 2 * t_h, 3 * t_h**2, 4 * t_h**3, 5 * t_h**4],
                [0, 0, 2, 6 * t_h, 12 * t_h**2, 20 * t_h**3],
            ]
        )
        polys = []
        for j in range(6):
            polys.append(np.linalg.solve(m, [q0[j], 0, 0, q_hit[j], qd_hit[j], 0]))
            polys.append(np.linalg.solve(m, [q_hit[j], qd_hit[j], 0, q0[j], 0, 0]))
        speed = np.zeros(6)
        for k, c in enumerate(polys):
            dc = np.polynomial.polynomial.polyder(c)
            ext = np.roots(np.polynomial.polynomial.polyder(dc)[::-1])
            ts = np.concatenate([[0.0, t_h], ext[np.isreal(ext)].real.clip(0, t_h)])
            speed[k // 2] = max(
                speed[k // 2], np.abs(np.polynomial.polynomial.polyval(ts, dc)).max()
            )
        sigma = max(1.0, float((speed / self.vlim).max()))
        # Swept check: racket centre sampled at the check rate over both phases.
        ts = np.arange(0.0, t_h, 1.0 / cfg.check_rate)
        for k in range(2):
            q = np.stack(
                [np.polynomial.polynomial.polyval(ts, polys[2 * j + k]) for j in range(6)], -1
            )
            if (q < self.qlim[:, 0]).any() or (q > self.qlim[:, 1]).any():
                return False, sigma
            for qi in q:
                p = self.base_r @ self._fk(qi)[0][:3, 3] + self.base_p
                if (
                    abs(p[0]) <= self.table.half_length
                    and abs(p[1]) <= self.table.half_width
                    and p[2] < self.table.height + cfg.table_clearance
                ):
                    return False, sigma
        return True, sigma


def _median_ms(fn, repeats: int) -> float:
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return 1e3 * statistics.median(times)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="fewer repeats and a smaller batch")
    ap.add_argument("--threads", type=int, default=1, help="torch threads (default 1)")
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    arm = Arm.default()
    cfg = PlannerConfig()
    big = 256 if args.quick else 1024
    reps = 20 if args.quick else 100
    acts = _actions(big)
    q0 = arm.home.expand(big, -1).clone()
    one = HitAction(acts.pos[:1], acts.rpy[:1], acts.vel[:1], acts.time[:1])
    plan_swing(arm, q0[:1], one)  # warm-up (caches, allocator)

    t1 = [
        _median_ms(
            lambda i=i: plan_swing(
                arm,
                q0[i : i + 1],
                HitAction(
                    acts.pos[i : i + 1],
                    acts.rpy[i : i + 1],
                    acts.vel[i : i + 1],
                    acts.time[i : i + 1],
                ),
            ),
            1,
        )
        for i in range(reps)
    ]
    ours_1 = statistics.median(t1)
    ours_1_p90 = float(np.percentile(t1, 90))
    ours_b = _median_ms(lambda: plan_swing(arm, q0, acts), 3 if args.quick else 5)
    feas = float(plan_swing(arm, q0, acts).feasible.double().mean())

    base = ScipyPlanner(arm, cfg)
    a_np = [x.numpy() for x in (acts.pos, acts.rpy, acts.vel, acts.time)]
    q0_np = arm.home.numpy()
    n_base = min(reps, 50)
    tb = [
        _median_ms(
            lambda i=i: base.plan(q0_np, a_np[0][i], a_np[1][i], a_np[2][i], float(a_np[3][i])), 1
        )
        for i in range(n_base)
    ]
    base_1 = statistics.median(tb)
    base_feas = np.mean(
        [
            base.plan(q0_np, a_np[0][i], a_np[1][i], a_np[2][i], float(a_np[3][i]))[0]
            for i in range(n_base)
        ]
    )
    base_b = base_1 * big  # one row at a time: a batch costs B rows

    print(
        f"torch threads: {args.threads}; feasible: ours {feas:.1%} of {big}, "
        f"scipy {base_feas:.1%} of {n_base}"
    )
    print("| case | ttrl plan_swing | scipy/numpy pipeline | speed-up |")
    print("|---|---|---|---|")
    print(
        f"| B = 1, p50 [ms] | {ours_1:.2f} (p90 {ours_1_p90:.2f}) | {base_1:.2f} | "
        f"{base_1 / ours_1:.1f}x |"
    )
    print(f"| B = {big} [ms] | {ours_b:.1f} | {base_b:.0f} (B x p50) | {base_b / ours_b:.0f}x |")


if __name__ == "__main__":
    main()
