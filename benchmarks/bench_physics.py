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

    python benchmarks/bench_physics.py [--repeats 5] [--scipy-balls 64]
"""

from __future__ import annotations

import argparse
import time

import numpy as np
import torch
from scipy.integrate import solve_ivp

from ttrl.physics import BallModel, predict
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
    args = parser.parse_args()
    torch.set_num_threads(1)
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


if __name__ == "__main__":
    main()
