"""One ball's decision latency: 7 noisy samples to a planned swing, one ball at a time.

The model-based pipeline per ball, as the robot would run it: ``estimate_state`` on the
seven observed positions, ``select_hit_point`` (prediction over 1.5 s), the agent's
``act`` (phi_bvp by ``solve_bvp``, eq. 3 and the spin choice), ``plan_swing``: the paper's
agent (``conf/agent/model_based_paper.yaml``). Then the timing-aware agent of
``conf/agent/model_based.yaml`` (``estimate_state``, its ``decide``, ``plan_swing``).

Each pipeline runs twice per ball, alternating on the same balls: ``after`` hands the hit
pose's IK solution that the spin choice found to ``plan_swing`` (``q_hit``: eq. 4 solved
once); ``before`` is the same code with every ``plan_swing`` call's ``q_hit`` dropped, so
each plan solves eq. (4) again (what the tree before this change did). Balls from the
environment's launch distribution and vision model; one torch thread. Prints p50 / p90 /
p99 of wall and thread CPU time and the stages' medians [ms]; the target is p99 <= 20 ms
(issue 12).

    python benchmarks/bench_decision.py [--balls 300]
"""

from __future__ import annotations

import argparse
import contextlib
import time
from collections.abc import Callable, Iterator
from typing import Any

import numpy as np
import torch

import ttrl.agents.model_based as model_based
from ttrl.agents.hit_point import select_hit_point
from ttrl.agents.model_based import ModelBasedAgent, ModelBasedConfig
from ttrl.envs import TableTennisEnv
from ttrl.envs.launch import sample_launch
from ttrl.envs.vision_model import frame_times, observe
from ttrl.frames import matrix_to_rpy
from ttrl.physics import estimate_state
from ttrl.planning import plan_swing
from ttrl.training.store import load_config


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--balls", type=int, default=300)
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    torch.set_num_threads(1)
    env = TableTennisEnv({"target": "random"}, batch_size=args.balls, seed=args.seed)
    cfg = env.config
    gen = torch.Generator().manual_seed(args.seed)
    n = args.balls
    launch = sample_launch(n, cfg.launch, env.ball_model, gen)
    times = frame_times(n, cfg.vision, gen)
    obs = observe(env.simulator.observe(launch, times), times, cfg.vision, gen)
    rel = obs.times - obs.times[:, -1:]
    target = torch.zeros(n, 2, dtype=torch.float64)
    target[:, 0] = 0.9
    rot = env.arm.fk_world(env.arm.home.unsqueeze(0))[1]
    home_rpy = tuple(float(v) for v in matrix_to_rpy(rot)[0])
    agents = {}
    for name in ("model_based_paper", "model_based"):
        raw = load_config("agent", "model_based")
        if name == "model_based_paper":
            raw["timing"]["aware"] = False  # what conf/agent/model_based_paper.yaml sets
        agents[name] = ModelBasedAgent(
            ModelBasedConfig.from_mapping(raw, home_rpy),
            env.predictor_model,
            env.arm,
            planner=env.planner_config,
            start_delay=cfg.vision.latency,
        )
    agent = agents["model_based_paper"]
    timed = agents["model_based"]
    q_init = env.arm.home.unsqueeze(0).double()
    hp = cfg.hit_point
    # [variant, ball]: wall, CPU (the thread's: what one free core needs on a busy machine)
    wall: dict[str, np.ndarray] = {}
    cpu: dict[str, np.ndarray] = {}
    stages = {v: np.zeros((n, 4)) for v in ("before", "after")}

    def paper(i: int, variant: str) -> None:
        c0, t0 = time.thread_time(), time.perf_counter()
        p, v = estimate_state(rel[i : i + 1], obs.pos[i : i + 1], order=cfg.vision.order)
        t1 = time.perf_counter()
        hit = select_hit_point(
            p, v, env.arm, q_init, env.predictor_model, env.planner_config,
            horizon=hp["horizon"], dt=hp["dt"],
        )  # fmt: skip
        t2 = time.perf_counter()
        acted = agent.act(hit, target[i : i + 1], q_init)
        t3 = time.perf_counter()
        q_hit = acted.q_hit if variant == "after" else None
        plan_swing(env.arm, q_init, acted.action, env.planner_config, q_hit=q_hit)
        t4 = time.perf_counter()
        stages[variant][i] = (t1 - t0, t2 - t1, t3 - t2, t4 - t3)
        _record(f"paper {variant}", i, t4 - t0, time.thread_time() - c0)

    def timing_aware(i: int, variant: str) -> None:
        with _without_q_hit() if variant == "before" else contextlib.nullcontext():
            c0, t0 = time.thread_time(), time.perf_counter()
            p, v = estimate_state(rel[i : i + 1], obs.pos[i : i + 1], order=cfg.vision.order)
            out = timed.decide(p, v, target[i : i + 1], q_init)
            q_hit = out.q_hit if variant == "after" else None
            plan_swing(env.arm, q_init, out.action, env.planner_config, q_hit=q_hit)
            _record(f"timing {variant}", i, time.perf_counter() - t0, time.thread_time() - c0)

    def _record(key: str, i: int, w: float, c: float) -> None:
        wall.setdefault(key, np.zeros(n))[i] = w
        cpu.setdefault(key, np.zeros(n))[i] = c

    order = ("before", "after")
    for i in range(min(20, n)):  # warm-up: caches, kernels loaded
        for variant in order:
            paper(i, variant)
            timing_aware(i, variant)
    for i in range(n):
        for variant in order if i % 2 == 0 else order[::-1]:  # alternate who goes first
            paper(i, variant)
            timing_aware(i, variant)
    print(f"decision, {n} balls, one thread [ms]: p50 / p90 / p99 of wall and CPU time")
    for key in ("paper before", "paper after", "timing before", "timing after"):
        w = np.percentile(wall[key] * 1e3, [50, 90, 99])
        c = np.percentile(cpu[key] * 1e3, [50, 90, 99])
        print(
            f"  {key:14s} wall {w[0]:6.2f} {w[1]:6.2f} {w[2]:6.2f}   "
            f"CPU {c[0]:6.2f} {c[1]:6.2f} {c[2]:6.2f}"
        )
    for variant in order:
        med = np.median(stages[variant], 0) * 1e3
        print(
            f"  paper {variant} stage medians: estimate {med[0]:.2f}, hit point {med[1]:.2f}, "
            f"act (BVP + eq. 3 + spin) {med[2]:.2f}, plan_swing {med[3]:.2f}"
        )
    for who in ("paper", "timing"):
        b99 = np.percentile(cpu[f"{who} before"], 99)
        a99 = np.percentile(cpu[f"{who} after"], 99)
        print(f"  {who}: CPU p99 after / before = {a99 / b99:.3f}")


@contextlib.contextmanager
def _without_q_hit() -> Iterator[None]:
    """The timing-aware agent's ``plan_swing`` calls with their ``q_hit`` dropped (each solves
    eq. 4 again): the tree before the agent handed its IK solutions to the planner."""
    original: Callable[..., Any] = model_based.plan_swing

    def replan(*args: Any, q_hit: Any = None, **kwargs: Any) -> Any:
        return original(*args, **kwargs)

    model_based.plan_swing = replan  # type: ignore[assignment]
    try:
        yield
    finally:
        model_based.plan_swing = original  # type: ignore[assignment]


if __name__ == "__main__":
    main()
