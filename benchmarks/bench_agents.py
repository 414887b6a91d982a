"""Wall time of the issue-5 workloads: train the hybrid agent for 1,500 episodes and evaluate
it on 1,000, per backend, on a fixed number of CPU threads (default 1).

    python benchmarks/bench_agents.py                      # torch backend
    python benchmarks/bench_agents.py --backend torch pybullet
    python benchmarks/bench_agents.py --episodes 300 --eval 200   # quicker look

Baseline measured in the same run: the model-based agent evaluated on the same 1,000 balls
(the env and planner work every agent pays, with no learning). The table reports each
workload's time, its ratio to that baseline and to the issue's target (< 2 min torch,
< 10 min pybullet for training + evaluation).
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import torch

from ttrl.training.problem import TableTennisProblem
from ttrl.training.run import evaluate_problem
from ttrl.training.store import load_config
from ttrl.training.trainer import TD3Trainer, TrainSettings

TARGET_S = {"torch": 120.0, "pybullet": 600.0}


def bench(
    backend: str, episodes: int, evals: int, env_batch: int, eval_batch: int, seed: int
) -> list[tuple[str, float, str]]:
    env_cfg = load_config("env", "default")
    env_cfg["backend"] = backend
    rows = []
    mb = TableTennisProblem(load_config("agent", "model_based"), env_cfg)
    t0 = time.perf_counter()
    base = evaluate_problem(mb, None, evals, seed, eval_batch, progress=False)
    t_base = time.perf_counter() - t0
    rows.append(
        (
            f"{backend}: model-based, evaluate {evals}",
            t_base,
            f"hit {100 * base.hit_rate:.1f} % return {100 * base.return_rate:.1f} %",
        )
    )

    hyb = TableTennisProblem(load_config("agent", "hybrid_rl"), env_cfg)
    settings = TrainSettings(
        episodes=episodes,
        env_batch=env_batch,
        checkpoint_every=episodes,
        log_every=episodes,
        eval_episodes=evals,
        eval_batch=eval_batch,
        progress=False,
    )
    with tempfile.TemporaryDirectory() as tmp:
        t0 = time.perf_counter()
        trainer = TD3Trainer(hyb, settings, seed, Path(tmp))
        trainer.train()
        t_train = time.perf_counter() - t0
        t0 = time.perf_counter()
        res = trainer.evaluate(evals, seed, eval_batch)
        t_eval = time.perf_counter() - t0
    rows.append((f"{backend}: hybrid, train {episodes}", t_train, f"{trainer.updates} TD3 updates"))
    rows.append(
        (
            f"{backend}: hybrid, evaluate {evals}",
            t_eval,
            f"hit {100 * res.hit_rate:.1f} % return {100 * res.return_rate:.1f} %",
        )
    )
    rows.append(
        (
            f"{backend}: hybrid, train + evaluate",
            t_train + t_eval,
            f"target < {TARGET_S[backend]:.0f} s: "
            f"{(t_train + t_eval) / TARGET_S[backend]:.2f} of it",
        )
    )
    return [(name, t, f"{t / t_base:5.2f}x baseline  {note}") for name, t, note in rows]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--backend", nargs="+", default=["torch"], choices=["torch", "pybullet"])
    ap.add_argument("--episodes", type=int, default=1500)
    ap.add_argument("--eval", type=int, default=1000)
    ap.add_argument("--env-batch", type=int, default=50)
    ap.add_argument("--eval-batch", type=int, default=250)
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    rows = []
    for backend in args.backend:
        rows += bench(backend, args.episodes, args.eval, args.env_batch, args.eval_batch, args.seed)
    print(f"\nbench_agents ({args.threads} threads, torch {torch.__version__})")
    print(f"{'workload':44s} {'wall s':>8s}  notes")
    for name, t, note in rows:
        print(f"{name:44s} {t:8.1f}  {note}")


if __name__ == "__main__":
    main()
