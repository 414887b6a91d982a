"""Decision time of one ball on one CPU core (issue 11: the stroke's start latency).

From the 7 observed positions of one ball to a planned swing, as the real system would run
it at B = 1: ``estimate_state`` (II-B-2), ``select_hit_point`` (III-B), the model-based
agent's action (eq. 3) and ``plan_swing`` (III-D), on the balls of the evaluation protocol
(``conf/env/default.yaml``'s launches and vision, target at the centre). Reported: p50, p90,
p99 and max over the balls, after a warm-up, in wall time and in the thread's CPU time (on
a busy machine the wall time includes waiting for a core; the CPU time is what one free core
needs). ``conf/env/default.yaml``'s ``vision.latency`` adds the CPU p50 to the camera
pipeline's latency.

    python benchmarks/bench_decision.py            # 300 balls
    python benchmarks/bench_decision.py --balls 1000
"""

from __future__ import annotations

import argparse
import time

import numpy as np
import torch

from ttrl.agents.model_based import ModelBasedAgent, select_hit_point
from ttrl.envs import TableTennisEnv
from ttrl.physics import estimate_state
from ttrl.planning import plan_swing


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--balls", type=int, default=300)
    parser.add_argument("--warmup", type=int, default=20)
    parser.add_argument("--seed", type=int, default=2024)
    args = parser.parse_args()
    torch.set_num_threads(1)
    env = TableTennisEnv({"target": "center"}, batch_size=args.balls + args.warmup, seed=args.seed)
    ep = env.sample_episode()
    cfg = env.config
    agent = ModelBasedAgent(model=env.predictor_model, arm=env.arm)
    times, cpu = [], []
    with torch.inference_mode():
        for i in range(args.balls + args.warmup):
            t_obs, pos = ep.obs.times[i : i + 1], ep.obs.pos[i : i + 1]
            q0, target = ep.q_init[i : i + 1], ep.target[i : i + 1]
            start, start_cpu = time.perf_counter(), time.thread_time()
            b_pos, b_vel = estimate_state(t_obs, pos, cfg.vision.order)
            hp = select_hit_point(
                b_pos, b_vel, env.arm, q0, env.predictor_model, env.planner_config,
                horizon=cfg.hit_point["horizon"], dt=cfg.hit_point["dt"],
            )  # fmt: skip
            action, _, _ = agent.act(hp, target, q0)
            plan_swing(env.arm, q0, action, env.planner_config)
            if i >= args.warmup:
                times.append(time.perf_counter() - start)
                cpu.append(time.thread_time() - start_cpu)
    for name, values in (("wall", times), ("CPU (this thread)", cpu)):
        ms = np.array(values) * 1e3
        p50, p90, p99 = np.percentile(ms, [50, 90, 99])
        print(
            f"decision time, {name}, {len(ms)} balls, B = 1, 1 thread: p50 {p50:.1f} ms, "
            f"p90 {p90:.1f} ms, p99 {p99:.1f} ms, max {ms.max():.1f} ms"
        )


if __name__ == "__main__":
    main()
