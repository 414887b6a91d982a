"""Where the no-safety plans go in the faithful world (issue 11): Model-based vs Model-based
(no safety) on the evaluation balls, per world and motor acceleration assumption.

For each world (``conf/env/<world>.yaml``), each ``actuator.accel_time`` of the sweep (the
documented assumption and values around it; the ideal world has no motor model) and each
agent, the paper's evaluation protocol (target at the centre, the evaluation ball stream of
``experiments/evaluate.py``: the same balls, the same hit / return / distance), plus what
execution did: how many plans exceed the motors' speed (per joint) and acceleration limits
and by how much, how many executed joints ended on a position limit, the tracking error at
the planned hit, and what happened to the over-limit balls (crash, miss, hit without
return, return).

    python experiments/execution_study.py                               # torch, 1,000 balls
    python experiments/execution_study.py --backend pybullet --episodes 200 --accel-times 0.05
    python experiments/execution_study.py --out execution_study.md
    python experiments/execution_study.py --worlds default --accel-times 0.1,0.2 --known-accel

``--known-accel``: the arm knows its motors' acceleration limits (the swept ones,
``robot.acceleration_limits_deg_s2 = V_i / accel_time``), so the safe planner time-scales
for them too and the model-based agent's timing accounts for them.

Prints Markdown tables (and writes them to ``--out``).
"""

from __future__ import annotations

import argparse
import math
import time
from pathlib import Path

import numpy as np
import torch
from torchrl.envs.utils import ExplorationType, set_exploration_type

from ttrl.training.evaluation import batch_seed
from ttrl.training.problem import TableTennisProblem
from ttrl.training.store import load_config

AGENTS = ("model_based", "model_based_no_safety")


def study(
    world: str, accel_time: float | None, agent: str, backend: str, episodes: int, batch: int,
    seed: int, known_accel: bool = False,
) -> dict[str, np.ndarray]:  # fmt: skip
    """Per-episode arrays of one configuration (the evaluation protocol's balls)."""
    env_cfg = load_config("env", world)
    env_cfg["backend"] = backend
    robot = None
    if accel_time is not None:
        env_cfg.setdefault("actuator", {})["accel_time"] = accel_time
        if known_accel:  # the same limits, known to the arm (planner and agent)
            robot = load_config("robot", "paper_arm")
            vel = robot["velocity_limits_deg_s"]
            robot["acceleration_limits_deg_s2"] = [v / accel_time for v in vel]
    problem = TableTennisProblem(load_config("agent", agent), env_cfg, robot)
    env = problem.make_env(min(batch, episodes), seed, evaluation=True)
    policy = problem.make_model_based(env)
    vel = env.arm.velocity_limits.double()
    lim = env.arm.position_limits.double()
    keys = ("hit", "returned", "distance", "crashed", "termination", "speed_excess",
            "accel_excess", "exec_error", "sigma", "feasible")  # fmt: skip
    out: dict[str, list[np.ndarray]] = {k: [] for k in (*keys, "joint_excess", "on_limit")}
    done, i = 0, 0
    with torch.no_grad(), set_exploration_type(ExplorationType.DETERMINISTIC):
        while done < episodes:
            env.set_seed(batch_seed(seed, i, "eval"))
            td = env.step(policy(env.reset()))
            take = min(env.batch_size[0], episodes - done)
            info = td["next", "info"]
            for k in keys:
                out[k].append(info[k].reshape(-1)[:take].double().numpy())
            rec = env.last_step
            plan, motion = rec.plan, rec.motion
            dur = plan.duration.double()
            ts = torch.linspace(0, 1, 201, dtype=torch.float64).unsqueeze(0) * dur.unsqueeze(-1)
            _, qd = plan.sample(ts, derivatives=1)
            joint = (qd.abs() / vel).amax(1) * rec.executed.unsqueeze(-1)  # [N, 6]
            out["joint_excess"].append(joint[:take].numpy())
            t_m = rec.plan_start.unsqueeze(-1) + ts
            q_ex, _ = motion.state(torch.minimum(t_m, motion.end.unsqueeze(-1)))
            near = ((q_ex - lim[:, 0]).abs() < 1e-3) | ((q_ex - lim[:, 1]).abs() < 1e-3)
            out["on_limit"].append((near.any(1).any(-1) & rec.executed)[:take].double().numpy())
            done += take
            i += 1
    env.close()
    return {k: np.concatenate(v) for k, v in out.items()}


def _pct(x: np.ndarray) -> str:
    return f"{100 * float(np.mean(x)):.1f}" if x.size else "-"


def summary_rows(name: str, a: dict[str, np.ndarray]) -> tuple[list[str], list[str]]:
    """(main row, over-limit row) of one configuration."""
    ret = a["returned"] > 0
    dist = f"{100 * a['distance'][ret].mean():.1f}" if ret.any() else "-"
    over = a["speed_excess"] > 1.0
    ex = a["speed_excess"][over]
    q = np.percentile(ex, [50, 95]) if ex.size else [math.nan, math.nan]
    main = [
        name, _pct(a["hit"] > 0), _pct(ret), dist, _pct(a["crashed"] > 0),
        f"{float(np.mean(a['sigma'])):.3f}", _pct(over),
        f"{q[0]:.2f} / {q[1]:.2f} / {ex.max():.2f}" if ex.size else "-",
        _pct(a["accel_excess"] > 1.0), _pct(a["on_limit"] > 0),
        f"{1000 * np.median(a['exec_error'][a['feasible'] > 0]):.1f}",
    ]  # fmt: skip
    miss = (a["hit"] <= 0) & (a["crashed"] <= 0)
    hit_no_ret = (a["hit"] > 0) & ~ret
    n_over = int(over.sum())
    within = ~over & (a["feasible"] > 0)
    err_o = f"{1000 * np.median(a['exec_error'][over]):.0f}" if n_over else "-"
    err_w = f"{1000 * np.median(a['exec_error'][within]):.0f}" if within.any() else "-"
    joints = " / ".join(_pct(a["joint_excess"][:, j] > 1.0) for j in range(6))
    detail = [
        name, str(n_over), _pct(a["crashed"][over] > 0), _pct(miss[over]), _pct(hit_no_ret[over]),
        _pct(ret[over]), _pct(ret[within]), f"{err_o} / {err_w}", joints,
    ]  # fmt: skip
    return main, detail


def _table(header: list[str], rows: list[list[str]]) -> str:
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    lines += ["| " + " | ".join(r) + " |" for r in rows]
    return "\n".join(lines)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--episodes", type=int, default=1000)
    parser.add_argument("--batch", type=int, default=250)
    parser.add_argument("--seed", type=int, default=2024, help="evaluation balls")
    parser.add_argument("--backend", default="torch")
    parser.add_argument("--worlds", default="ideal,default")
    parser.add_argument("--accel-times", default="0.025,0.05,0.1,0.2")
    parser.add_argument("--agents", default=",".join(AGENTS))
    parser.add_argument("--known-accel", action="store_true", help="the arm knows them")
    parser.add_argument("--out", default=None)
    args = parser.parse_args()
    torch.set_num_threads(1)
    mains, details = [], []
    for world in args.worlds.split(","):
        sweep = [None] if world == "ideal" else [float(x) for x in args.accel_times.split(",")]
        for at in sweep:
            for agent in args.agents.split(","):
                t0 = time.perf_counter()
                a = study(
                    world, at, agent, args.backend, args.episodes, args.batch, args.seed,
                    args.known_accel,
                )  # fmt: skip
                known = " (known)" if args.known_accel and at is not None else ""
                name = f"{world}{'' if at is None else f' accel_time={at:g}{known}'}: {agent}"
                m, d = summary_rows(name, a)
                mains.append(m)
                details.append(d)
                print(f"{name}: {time.perf_counter() - t0:.0f} s", flush=True)
    text = (
        f"backend {args.backend}, {args.episodes} evaluation balls (seed {args.seed}), "
        f"target at the centre\n\n"
        + _table(
            ["world: agent", "hit %", "return %", "distance cm", "crash %", "mean sigma",
             "plans over speed limit %", "speed excess p50 / p95 / max", "over accel limit %",
             "joint ended on a position limit %", "joint error at hit, median mrad"],
            mains,
        )
        + "\n\nOver-limit plans (speed excess > 1) and what happened to their balls:\n\n"
        + _table(
            ["world: agent", "over-limit plans", "crash %", "miss %", "hit, not returned %",
             "returned %", "returned % (within limits)",
             "joint error at hit over / within, mrad", "joints 1-6 over speed limit %"],
            details,
        )
    )  # fmt: skip
    print("\n" + text)
    if args.out:
        Path(args.out).write_text(text + "\n")


if __name__ == "__main__":
    main()
