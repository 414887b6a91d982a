"""Arm kinematics timing: Arm.ik next to pytorch-kinematics' PseudoInverseIK, plus FK/Jacobian.

Run: ``python benchmarks/bench_kinematics.py [--quick]``. Prints markdown tables.

IK problems: racket poses sampled over the hitting workspace (robot's half of the table,
0.15-0.6 m above it, <= 0.95 m from the base, normal within 45 deg of +x), seeded from
``arm.home`` as the planner does. A few of them have no solution inside the limits. Each
solver's own convergence flag is reported, and "ok" re-checks the returned q with
``Arm.fk`` against one common tolerance (1e-4 m, 1e-3 rad) and the joint limits.

Baselines (same run, same chain): ``pk.PseudoInverseIK`` with its defaults (50
iterations, 1 mm / 0.01 rad tolerances), warm-started from home (``retry_configs`` =
home), and with 10 uniform random retries instead. Target: one-ball IK < 5 ms.
"""

from __future__ import annotations

import argparse
import math
import statistics
import time
from collections.abc import Callable
from typing import Any

import pytorch_kinematics as pk
import torch

from ttrl.frames import Table, matrix_to_rpy
from ttrl.kinematics import Arm, reference_path

POS_TOL, ROT_TOL = 1e-4, 1e-3


def hitting_poses(arm: Arm, n: int, seed: int) -> tuple[torch.Tensor, torch.Tensor]:
    """``n`` racket poses in the BASE frame: (pos [n, 3], rot [n, 3, 3]), float64."""
    g = torch.Generator().manual_seed(seed)
    table = Table()
    base, _ = arm.base_pose
    out_p, out_r = [], []
    while sum(len(p) for p in out_p) < n:
        m = 4 * n
        u = torch.rand(m, 3, generator=g, dtype=torch.float64)
        pos = torch.stack(
            [
                -table.half_length + u[:, 0] * 0.75,
                (2 * u[:, 1] - 1) * table.half_width,
                table.height + 0.15 + 0.45 * u[:, 2],
            ],
            -1,
        )
        rel = pos - base
        keep = (rel.norm(dim=-1) <= 0.95) & (rel[:, :2].norm(dim=-1) >= 0.35)
        tilt = torch.acos(
            1 - torch.rand(m, generator=g, dtype=torch.float64) * (1 - math.cos(math.pi / 4))
        )
        az = 2 * math.pi * torch.rand(m, generator=g, dtype=torch.float64)
        nrm = torch.stack([tilt.cos(), tilt.sin() * az.cos(), tilt.sin() * az.sin()], -1)
        up = torch.tensor([0.0, 0.0, 1.0], dtype=torch.float64)
        y = up - (nrm @ up).unsqueeze(-1) * nrm
        y = y / y.norm(dim=-1, keepdim=True)
        rot = torch.stack([torch.linalg.cross(y, nrm, dim=-1), y, nrm], -1)
        out_p.append(arm.world_to_base(pos[keep]))
        out_r.append(arm.rot_world_to_base(rot[keep]))
    return torch.cat(out_p)[:n], torch.cat(out_r)[:n]


def check(arm: Arm, q: torch.Tensor, pos: torch.Tensor, rot: torch.Tensor) -> torch.Tensor:
    """[B] bool: q inside the limits and at the target within POS_TOL / ROT_TOL."""
    p, r = arm.fk(q.double())
    e_rot = torch.linalg.matrix_norm(r - rot)  # ~ angle * sqrt(2) for small angles
    return (
        ((p - pos).norm(dim=-1) <= POS_TOL)
        & (e_rot <= ROT_TOL * math.sqrt(2))
        & arm.within_limits(q)
    )


def timeit(fn: Callable[[], object], repeat: int) -> float:
    """Median wall time of ``fn`` [s] over ``repeat`` calls (after one warm-up call)."""
    fn()
    times = []
    for _ in range(repeat):
        t = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t)
    return statistics.median(times)


def make_pk_ik(arm: Arm, chain: pk.SerialChain, retries: int | None) -> Callable:
    """``solve(pos [B,3], rot [B,3,3]) -> (q [B,6], converged [B])`` with PseudoInverseIK."""
    lim = arm.position_limits
    if retries is None:
        ik = pk.PseudoInverseIK(chain, retry_configs=arm.home.unsqueeze(0), joint_limits=lim)
    else:
        ik = pk.PseudoInverseIK(chain, num_retries=retries, joint_limits=lim)

    def solve(pos: torch.Tensor, rot: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        sol = ik.solve(pk.Transform3d(pos=pos, rot=rot, dtype=pos.dtype))
        conv = sol.converged  # [B, R]
        pick = torch.where(conv.any(1), conv.float().argmax(1), 0)
        q = sol.solutions[torch.arange(len(pos)), pick]
        return q, sol.converged_any

    return solve


def bench_ik(arm: Arm, quick: bool) -> list[tuple[str, ...]]:
    chain = arm.chain(torch.float64)
    # Arm.ik takes rpy: convert once outside the timed call (the planner holds rpy).
    solvers: dict[str, Callable] = {
        "Arm.ik (warm start: home)": lambda p, r: arm.ik(p, matrix_to_rpy(r), arm.home),
        "Arm.ik (home, up to 8 restarts)": lambda p, r: arm.ik(
            p, matrix_to_rpy(r), arm.home, restarts=8
        ),
        "pk.PseudoInverseIK (retry_configs = home)": make_pk_ik(arm, chain, None),
        "pk.PseudoInverseIK (10 random retries)": make_pk_ik(arm, chain, 10),
    }
    rows = []
    n_single = 20 if quick else 100
    pos1, rot1 = hitting_poses(arm, n_single, 0)
    posb, rotb = hitting_poses(arm, 1024, 1)
    base_ms = None
    for name, solve in solvers.items():
        torch.manual_seed(0)  # pk samples its retries with the global generator
        times, oks, convs = [], [], []
        solve(pos1[:1], rot1[:1])  # warm-up
        for i in range(n_single):
            p_i, r_i = pos1[i : i + 1], rot1[i : i + 1]
            if name.startswith("Arm"):  # time the public rpy API without the conversion
                rpy_i = matrix_to_rpy(r_i)
                call = lambda p_i=p_i, rpy_i=rpy_i, n=name: arm.ik(  # noqa: E731
                    p_i, rpy_i, arm.home, restarts=8 if "restarts" in n else 0
                )
            else:
                call = lambda p_i=p_i, r_i=r_i, s=solve: s(p_i, r_i)  # noqa: E731
            t = time.perf_counter()
            q, conv = call()
            times.append(time.perf_counter() - t)
            oks.append(bool(check(arm, q, pos1[i : i + 1], rot1[i : i + 1])[0]))
            convs.append(bool(conv[0]))
        ms1 = 1e3 * statistics.median(times)
        base_ms = base_ms or ms1
        tb = timeit(lambda s=solve: s(posb, rotb), 1 if quick else 3)
        q, conv = solve(posb, rotb)
        ok = check(arm, q, posb, rotb)
        out = [
            name,
            f"{ms1:.2f}",
            f"{ms1 / base_ms:.1f}x",
            f"{sum(convs) / n_single:.0%}",
            f"{sum(oks) / n_single:.0%}",
            f"{1e3 * tb:.0f}",
            f"{conv.float().mean():.1%}",
            f"{ok.float().mean():.1%}",
        ]
        rows.append(tuple(out))
    return rows


def _ref(fn: Callable, q: torch.Tensor) -> Any:
    """``fn(q)`` on the reference path (pytorch-kinematics)."""
    with reference_path():
        return fn(q)


def bench_fk(arm: Arm, quick: bool) -> list[tuple[str, ...]]:
    urdf_chain = pk.build_serial_chain_from_urdf(arm.urdf(), "racket").to(dtype=torch.float64)
    rep = 20 if quick else 200
    rows = []
    for B in (1, 1024):
        g = torch.Generator().manual_seed(B)
        lim = arm.position_limits
        q = lim[:, 0] + torch.rand(B, 6, generator=g, dtype=torch.float64) * (lim[:, 1] - lim[:, 0])
        base = timeit(lambda q=q: urdf_chain.forward_kinematics(q), rep)
        cases = {
            "pk FK, chain parsed from the URDF (baseline)": lambda q=q: (
                urdf_chain.forward_kinematics(q)
            ),
            "Arm.fk, reference path (pk, hand-built float64 chain)": lambda q=q: _ref(arm.fk, q),
            "Arm.jacobian, reference path (pk)": lambda q=q: _ref(arm.jacobian, q),
            "Arm.fk (fast kernel)": lambda q=q: arm.fk(q),
            "Arm.fk_jacobian (fast kernel, pose + Jacobian)": lambda q=q: arm.fk_jacobian(q),
            "Arm.link_points (fast kernel)": lambda q=q: arm.link_points(q),
        }
        for name, fn in cases.items():
            t = base if "baseline" in name else timeit(fn, rep)
            rows.append((name, str(B), f"{1e3 * t:.3f}", f"{t / base:.2f}"))
    return rows


def table(header: tuple[str, ...], rows: list[tuple[str, ...]]) -> str:
    lines = ["| " + " | ".join(header) + " |", "|" + "|".join("---" for _ in header) + "|"]
    lines += ["| " + " | ".join(r) + " |" for r in rows]
    return "\n".join(lines)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="fewer repetitions (smoke test)")
    args = parser.parse_args()
    torch.set_num_threads(1)  # small tensors: threading only adds overhead on a shared machine
    arm = Arm.default()
    print(f"torch {torch.__version__}, 1 thread, float64, CPU\n")
    print(
        "IK, hitting-workspace targets seeded from home "
        f"(ok = within {POS_TOL:g} m / {ROT_TOL:g} rad and the limits, checked by Arm.fk)\n"
    )
    print(
        table(
            (
                "solver",
                "B=1 ms (median)",
                "B=1 vs Arm.ik",
                "B=1 converged",
                "B=1 ok",
                "B=1024 ms",
                "B=1024 converged",
                "B=1024 ok",
            ),
            bench_ik(arm, args.quick),
        )
    )
    print("\nFK / Jacobian (random q in the limits)\n")
    print(table(("call", "B", "ms (median)", "time / baseline"), bench_fk(arm, args.quick)))


if __name__ == "__main__":
    main()
