"""Benchmark: ttrl.physics.predict against a loop of scipy solve_ivp calls (with events).

Both predict the paper's horizon (T_pred = 1.5 s, III-B) sampled every 5 ms, with table
bounces by eq. (2). The baseline is one ``solve_ivp`` call per flight segment (RK45, the
bounce as a terminal event, eq. (2) applied at the event and integration restarted), at
three tolerances: scipy's default (about 6 mm off, so outside the issue's 1 mm), rtol 1e-6
(the cheapest under 1 mm: the speed-up target is against this one) and rtol 1e-8 (closer
to predict's ~1e-9 m). It is measured in the same run on a subset of the balls and
reported per ball. Everything runs on one CPU thread. On the CPU ``predict`` is a compiled
numba kernel: the first call of a process loads it from numba's cache (or compiles it,
seconds, after a source change), reported separately; the rows time later calls. The rows
with ``max_step`` 20 ms are the simulators' setting (``COARSE_STEP``).

Then ``solve_bvp`` on the environment's launches (``--part bvp`` runs only this part):
the compiled CPU kernel against the batched torch loop that GPUs and autograd callers run
(measured here on the CPU with autograd on) and against scipy (``root`` on a ``solve_ivp``
shot, per ball).

Then (``--part spin``) :func:`ttrl.physics.flight.predict_at` of spinning balls (Magnus,
friction contact) at 100 irregular times each: the compiled kernel against the torch loop
(the reference path) in the same run.

    python benchmarks/bench_physics.py [--repeats 5] [--scipy-balls 64]
        [--part all|predict|bvp|spin]
"""

from __future__ import annotations

import argparse
import time

import numpy as np
import torch
from scipy.integrate import solve_ivp
from scipy.optimize import root

from ttrl.envs.config import LaunchConfig
from ttrl.physics import BallModel, predict, solve_bvp
from ttrl.physics.flight import COARSE_STEP, MAX_STEP

HORIZON, DT = 1.5, 1.0 / 200


def launches(n: int, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """Balls from the opponent's side towards the robot (the training launches, V-A)."""
    rng = np.random.default_rng(seed)
    pos = np.stack(
        [rng.uniform(1.2, 1.6, n), rng.uniform(-0.5, 0.5, n), rng.uniform(0.9, 1.2, n)], 1
    )
    vel = np.stack([rng.uniform(-7, -4, n), rng.uniform(-1, 1, n), rng.uniform(-0.5, 1.5, n)], 1)
    return pos, vel


def scipy_predict(model: BallModel, pos0, vel0, t_eval, rtol=1e-6, atol=1e-8) -> np.ndarray:
    """Positions [T, 3] at ``t_eval``: solve_ivp per segment, the bounce as an event."""
    g = np.array([0.0, 0.0, -model.gravity])
    zc, k = model.contact_height, np.asarray(model.k_table)
    hl, hw = model.table.half_length, model.table.half_width

    def f(_t, y):
        v = y[3:]
        return np.concatenate([v, g - model.drag * np.sqrt(v @ v) * v])

    def plane(_t, y):
        return y[2] - zc

    plane.terminal, plane.direction = True, -1
    y, t0, out, events = np.concatenate([pos0, vel0]), 0.0, np.empty((len(t_eval), 3)), True
    while True:
        sel = t_eval >= t0
        sol = solve_ivp(
            f,
            (t0, t_eval[-1]),
            y,
            rtol=rtol,
            atol=atol,
            dense_output=True,
            events=plane if events else None,
        )
        end = sol.t[-1]
        idx = np.nonzero(sel & (t_eval <= end))[0]
        out[idx] = sol.sol(t_eval[idx])[:3].T
        if sol.status != 1:
            return out
        t0, y = sol.t_events[0][0], sol.y_events[0][0].copy()
        if abs(y[0]) <= hl and abs(y[1]) <= hw:
            y[3:] *= k
            y[2] = zc + 1e-12  # no immediate re-trigger on the plane
        else:
            events = False


def timed(fn, repeats: int) -> float:
    """Best wall time [s] of ``repeats`` calls (after one warm-up call)."""
    fn()
    best = float("inf")
    for _ in range(repeats):
        t = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t)
    return best


SCIPY_TOLS = (
    (1e-3, 1e-6, "rtol 1e-3 (default)"),
    (1e-6, 1e-8, "rtol 1e-6"),
    (1e-8, 1e-10, "rtol 1e-8"),
)
BASELINE = 1  # rtol 1e-6: the cheapest setting that stays under the 1 mm


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--scipy-balls", type=int, default=64)
    parser.add_argument("--part", choices=("all", "predict", "bvp", "spin"), default="all")
    args = parser.parse_args()
    torch.set_num_threads(1)
    if args.part in ("all", "spin"):
        spin_benchmark(args.repeats)
        if args.part == "spin":
            return
        print()
    if args.part != "predict":
        bvp_benchmark(args.repeats, min(args.scipy_balls, 16))
        if args.part == "bvp":
            return
        print()
    model = BallModel()
    pos, vel = launches(4096)
    t_eval = np.arange(int(HORIZON / DT + 1e-9) + 1) * DT
    n_ref = min(args.scipy_balls, len(pos))
    tight = [scipy_predict(model, pos[i], vel[i], t_eval, 1e-11, 1e-13) for i in range(n_ref)]

    scipy_rows = []
    for rtol, atol, name in SCIPY_TOLS:
        t = time.perf_counter()
        got = [scipy_predict(model, pos[i], vel[i], t_eval, rtol, atol) for i in range(n_ref)]
        per = (time.perf_counter() - t) / n_ref
        err = max(np.abs(a - b).max() for a, b in zip(got, tight, strict=True))
        scipy_rows.append((name, per, err))
    base = scipy_rows[BASELINE][1]
    matched = scipy_rows[2][1]

    first = {}
    for dtype in (torch.float64, torch.float32):
        p, v = torch.tensor(pos[:1], dtype=dtype), torch.tensor(vel[:1], dtype=dtype)
        t = time.perf_counter()
        predict(p, v, HORIZON, DT, model)
        first[str(dtype).split(".")[1]] = time.perf_counter() - t

    rows = []
    cases = [(1, MAX_STEP), (4096, MAX_STEP), (1024, COARSE_STEP), (4096, COARSE_STEP)]
    for b, step in cases:
        for dtype in (torch.float64, torch.float32):
            p, v = torch.tensor(pos[:b], dtype=dtype), torch.tensor(vel[:b], dtype=dtype)
            run = lambda p=p, v=v, s=step: predict(p, v, HORIZON, DT, model, max_step=s)  # noqa: E731
            wall = timed(run, args.repeats)
            traj = run()
            m = min(b, n_ref)
            err = max(np.abs(traj.pos[i].double().numpy() - tight[i]).max() for i in range(m))
            rows.append((b, step, str(dtype).split(".")[1], wall, wall / b, err))

    print(
        f"predict over {HORIZON} s, dt = {DT * 1e3:.0f} ms ({len(t_eval)} samples), 1 CPU "
        f"thread; scipy loop measured on {n_ref} balls in this run"
    )
    print()
    print(
        "| B | max_step [ms] | dtype | predict total [ms] | per ball [us] "
        "| speed-up vs scipy rtol 1e-6 | speed-up vs scipy rtol 1e-8 | max pos. error [m] |"
    )
    print("|---|---|---|---|---|---|---|---|")
    for b, step, dt_name, wall, per, err in rows:
        print(
            f"| {b} | {step * 1e3:.0f} | {dt_name} | {wall * 1e3:.2f} | {per * 1e6:.1f} "
            f"| {base / per:.1f}x | {matched / per:.1f}x | {err:.1e} |"
        )
    print()
    print(
        "First call in this process (kernel load from numba's cache, or compile): "
        + ", ".join(f"{k} {v:.2f} s" for k, v in first.items())
    )
    print()
    print("| scipy solve_ivp loop (RK45, events) | per ball [us] | max pos. error [m] |")
    print("|---|---|---|")
    for name, per, err in scipy_rows:
        print(f"| {name} | {per * 1e6:.0f} | {err:.1e} |")
    print()
    print(
        "Errors against solve_ivp (DOP853, rtol 1e-11) with the same events, over the "
        f"first min(B, {n_ref}) balls. Speed-ups are per ball: scipy per-ball time / "
        "(predict time / B)."
    )


BVP_STEPS = 25  # sample_launch's RK4 steps over <= 0.6 s


def bvp_problems(n: int, seed: int = 0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The environment's launches (V-A-1): start, first-bounce point, bounce time."""
    cfg, model = LaunchConfig(), BallModel()
    rng = np.random.default_rng(seed)

    def u(r):
        return rng.uniform(r[0], r[1], n)

    start = np.stack([u(cfg.start_x), u(cfg.start_y), model.table.height + u(cfg.start_height)], 1)
    bounce = np.stack([u(cfg.bounce_x), u(cfg.bounce_y), np.full(n, model.contact_height)], 1)
    return start, bounce, u(cfg.bounce_time)


def scipy_bvp(model: BallModel, start, target, t) -> np.ndarray:
    """Launch velocity by scipy: ``root`` (hybr) on a ``solve_ivp`` (RK45, rtol 1e-10) shot."""
    g = np.array([0.0, 0.0, -model.gravity])

    def f(_t, y):
        v = y[3:]
        return np.concatenate([v, g - model.drag * np.sqrt(v @ v) * v])

    def miss(v):
        y = solve_ivp(f, (0.0, t), np.concatenate([start, v]), rtol=1e-10, atol=1e-12).y
        return y[:3, -1] - target

    return root(miss, (target - start) / t - 0.5 * g * t).x


def bvp_benchmark(repeats: int, n_ref: int) -> None:
    model = BallModel()
    start, target, t = bvp_problems(1024)
    ref_t = time.perf_counter()
    ref = [scipy_bvp(model, start[i], target[i], t[i]) for i in range(n_ref)]
    scipy_per = (time.perf_counter() - ref_t) / n_ref

    print(
        f"solve_bvp on the environment's launches ({BVP_STEPS} RK4 steps, tolerance default), "
        f"1 CPU thread; scipy measured on {n_ref} balls in this run"
    )
    print()
    print(
        "| B | dtype | kernel (CPU path) [ms] | torch loop, autograd [ms] | speed-up "
        "| per ball [us] | speed-up vs scipy | converged | max dv vs scipy [m/s] |"
    )
    print("|---|---|---|---|---|---|---|---|---|")
    for b, dtype in ((1, torch.float64), (1024, torch.float64), (1024, torch.float32)):
        args = [torch.tensor(a[:b], dtype=dtype) for a in (start, target, t)]
        grad_start = args[0].clone().requires_grad_(True)

        def kernel(args=args):
            return solve_bvp(*args, model, steps=BVP_STEPS)

        def torch_loop(args=args, grad_start=grad_start):
            return solve_bvp(grad_start, *args[1:], model, steps=BVP_STEPS)

        wall_k = timed(kernel, repeats)
        wall_t = timed(torch_loop, max(1, repeats // 2))
        vel, ok = kernel()
        m = min(b, n_ref)
        dv = max(np.abs(vel[i].double().numpy() - ref[i]).max() for i in range(m))
        print(
            f"| {b} | {str(dtype).split('.')[1]} | {wall_k * 1e3:.2f} | {wall_t * 1e3:.1f} "
            f"| {wall_t / wall_k:.1f}x | {wall_k / b * 1e6:.1f} | {scipy_per * b / wall_k:.0f}x "
            f"| {float(ok.double().mean()):.3f} | {dv:.1e} |"
        )
    print()
    print(
        f"scipy: {scipy_per * 1e6:.0f} us per ball. dv: the kernel's velocities against "
        f"scipy's over the first min(B, {n_ref}) balls ({BVP_STEPS} RK4 steps: discretisation "
        "error, not the solver's)."
    )


def spin_benchmark(repeats: int) -> None:
    """predict_at with spin: the numba kernel vs the torch loop, same balls, same run."""
    from ttrl.numerics import reference_path
    from ttrl.physics.flight import predict_at

    model = BallModel(lift=0.0036, table_friction=0.3)
    print("| B | kernel [ms] | torch loop [ms] | speed-up | max pos. difference [m] |")
    print("|---|---|---|---|---|")
    for b in (1, 24, 256):
        pos, vel = (torch.as_tensor(x) for x in launches(b, seed=3))
        g = torch.Generator().manual_seed(b)
        spin = 80.0 * torch.randn(b, 3, generator=g, dtype=torch.float64)
        times = torch.rand(b, 100, generator=g, dtype=torch.float64)

        def kernel(pos=pos, vel=vel, spin=spin, times=times):
            return predict_at(pos, vel, times, model, spin=spin)

        def torch_loop(pos=pos, vel=vel, spin=spin, times=times):
            with reference_path():
                return predict_at(pos, vel, times, model, spin=spin)

        wall_k, wall_t = timed(kernel, repeats), timed(torch_loop, max(1, repeats // 2))
        diff = float((kernel().pos - torch_loop().pos).abs().max())
        print(
            f"| {b} | {wall_k * 1e3:.2f} | {wall_t * 1e3:.1f} | {wall_t / wall_k:.0f}x "
            f"| {diff:.1e} |"
        )


if __name__ == "__main__":
    main()
