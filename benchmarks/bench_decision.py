"""One ball's decision latency: 7 noisy samples to a planned swing, one ball at a time.

The model-based pipeline per ball, as the robot would run it: ``estimate_state`` on the
seven observed positions, ``select_hit_point`` (prediction over 1.5 s), the agent's
``act`` (phi_bvp by ``solve_bvp`` and eq. 3), ``plan_swing``: the paper's agent
(``conf/agent/model_based_paper.yaml``). The second row is the timing-aware agent of
``conf/agent/model_based.yaml`` (``estimate_state``, its ``decide``, ``plan_swing``), on the
same balls, alternating with the first ball by ball. Balls from the environment's launch
distribution and vision model; one torch thread. Prints p50 / p90 / p99 and the stages'
medians [ms]; the target is p99 <= 20 ms (issue 12).

    python benchmarks/bench_decision.py [--balls 300]
"""

from __future__ import annotations

import argparse
import time

import numpy as np
import torch

from ttrl.agents.hit_point import select_hit_point
from ttrl.agents.model_based import ModelBasedAgent, ModelBasedConfig
from ttrl.config import load_config
from ttrl.envs import TableTennisEnv
from ttrl.envs.launch import sample_launch
from ttrl.envs.vision_model import frame_times, observe
from ttrl.frames import matrix_to_rpy
from ttrl.physics import estimate_state
from ttrl.planning import plan_swing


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
    stages = np.zeros((n, 4))
    total = np.zeros(n)
    cpu = np.zeros(n)  # the thread's CPU time: what one free core needs on a busy machine
    total_t, cpu_t = np.zeros(n), np.zeros(n)

    def one_timed(i: int) -> None:
        c0 = time.thread_time()
        t0 = time.perf_counter()
        p, v = estimate_state(rel[i : i + 1], obs.pos[i : i + 1], order=cfg.vision.order)
        out = timed.decide(p, v, target[i : i + 1], q_init)
        plan_swing(env.arm, q_init, out.action, env.planner_config)
        total_t[i] = time.perf_counter() - t0
        cpu_t[i] = time.thread_time() - c0

    def one(i: int) -> None:
        c0 = time.thread_time()
        t0 = time.perf_counter()
        p, v = estimate_state(rel[i : i + 1], obs.pos[i : i + 1], order=cfg.vision.order)
        t1 = time.perf_counter()
        hit = select_hit_point(
            p, v, env.arm, q_init, env.predictor_model, env.planner_config,
            horizon=hp["horizon"], dt=hp["dt"],
        )  # fmt: skip
        t2 = time.perf_counter()
        action, _, _ = agent.act(hit, target[i : i + 1], q_init)
        t3 = time.perf_counter()
        plan_swing(env.arm, q_init, action, env.planner_config)
        t4 = time.perf_counter()
        stages[i] = (t1 - t0, t2 - t1, t3 - t2, t4 - t3)
        total[i] = t4 - t0
        cpu[i] = time.thread_time() - c0

    for i in range(min(20, n)):  # warm-up: caches, kernels loaded
        one(i)
        one_timed(i)
    for i in range(n):
        one(i)
        one_timed(i)
    ms = total * 1e3
    p50, p90, p99 = np.percentile(ms, [50, 90, 99])
    med = np.median(stages, 0) * 1e3
    print(f"decision, {n} balls, one thread: p50 {p50:.2f} ms, p90 {p90:.2f}, p99 {p99:.2f}")
    c50, c90, c99 = np.percentile(cpu * 1e3, [50, 90, 99])
    print(f"decision CPU time (this thread): p50 {c50:.2f} ms, p90 {c90:.2f}, p99 {c99:.2f}")
    print(
        f"stage medians [ms]: estimate {med[0]:.2f}, hit point {med[1]:.2f}, "
        f"act (BVP + eq. 3 + spin) {med[2]:.2f}, plan_swing {med[3]:.2f}"
    )
    t50, t90, t99 = np.percentile(total_t * 1e3, [50, 90, 99])
    print(f"timing-aware decision: p50 {t50:.2f} ms, p90 {t90:.2f}, p99 {t99:.2f}")
    c50, c90, c99 = np.percentile(cpu_t * 1e3, [50, 90, 99])
    print(f"timing-aware decision CPU time: p50 {c50:.2f} ms, p90 {c90:.2f}, p99 {c99:.2f}")


if __name__ == "__main__":
    main()
