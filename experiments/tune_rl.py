"""Validation runs for choosing the learning agents' TD3 settings (issue 11's protocol).

Trains an agent on training seeds (default 100-102, never the Table III seeds 0-4) and
evaluates each run's deterministic actor on validation balls (the ``validation`` ball stream
of :func:`ttrl.training.evaluation.batch_seed`, seed ``--val-seed``: disjoint from every
training and evaluation ball), target fixed at the centre as in V-A-2. Prints one JSON line
per run and the mean over seeds; ``--out`` appends them to a JSONL file.

    python experiments/tune_rl.py +experiment=hybrid_rl_300
    python experiments/tune_rl.py +experiment=pure_rl_4k ++agent.td3.updates_per_episode=2 \
        --seeds 100 101 102 --val-episodes 1000 --out tune.jsonl
    python experiments/tune_rl.py +experiment=hybrid_rl_300 --grid grid.txt --out tune.jsonl

``--grid`` runs several settings in one process (the CPU kernels compile once): one line of
space-separated overrides per setting, added to those of the command line (a line ``.``: the
command line's alone; ``#`` starts a comment, blank lines are skipped).

Everything after the options is a Hydra override of ``conf/config.yaml``.
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from pathlib import Path

import numpy as np
import torch

from ttrl.training.evaluation import EvalResult, rollout_batches, summarise
from ttrl.training.problem import TableTennisProblem, plain
from ttrl.training.store import compose
from ttrl.training.trainer import TD3Trainer, TrainSettings


def run(overrides: list[str], seed: int, val_seed: int, val_episodes: int) -> dict:
    """Train one run and evaluate it on the validation balls."""
    cfg = plain(compose("config", [*overrides, f"seed={seed}"]))
    cfg["train"].update(threads=1, progress=False, eval_episodes=0)
    torch.set_num_threads(1)
    settings = TrainSettings.from_mapping(cfg["train"])
    problem = TableTennisProblem(cfg["agent"], cfg["env"], cfg.get("robot"))
    t0 = time.perf_counter()
    with tempfile.TemporaryDirectory() as tmp:
        trainer = TD3Trainer(problem, settings, seed, tmp)
        trainer.train()
        t_train = time.perf_counter() - t0
        env = problem.make_env(settings.eval_batch, val_seed, evaluation=True)
        arrays = rollout_batches(env, trainer.actor, val_episodes, val_seed, stream="validation")
        res = summarise(arrays)
        with torch.no_grad():
            a = trainer.actor(env.reset()).get("action")
        env.close()
    return {
        "overrides": overrides,
        "seed": seed,
        "val_seed": val_seed,
        "episodes": settings.episodes,
        **rates(res),
        "sigma": round(res.sigma_mean, 3),
        "act_abs": round(float(a.abs().mean()), 2),  # mean |a| of the actor (0 = box centre)
        "act_sat": round(float((a.abs() > 0.9).float().mean()), 2),  # share of |a| > 0.9
        "train_s": round(t_train, 1),
        "total_s": round(time.perf_counter() - t0, 1),
    }


def rates(res: EvalResult) -> dict:
    """An evaluation's hit and return rates (%) and landing distance (cm; None without a
    returned ball), rounded for the JSON lines."""
    return {
        "hit": round(100 * res.hit_rate, 1),
        "ret": round(100 * res.return_rate, 1),
        "dist_cm": round(100 * res.distance_mean, 1) if res.returns else None,
    }


def means(rows: list[dict], keys: tuple[str, ...]) -> dict:
    """The mean over ``rows`` of each of ``keys`` that some row has (None values skipped)."""
    return {
        k: round(float(np.mean([r[k] for r in rows if r[k] is not None])), 1)
        for k in keys
        if any(r[k] is not None for r in rows)
    }


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--seeds", type=int, nargs="+", default=[100, 101, 102])
    p.add_argument("--val-seed", type=int, default=7)
    p.add_argument("--val-episodes", type=int, default=1000)
    p.add_argument("--out", type=Path, default=None, help="JSONL file to append to")
    p.add_argument("--grid", type=Path, default=None, help="one line of overrides per setting")
    args, overrides = p.parse_known_args()
    for setting in read_grid(p, args.grid, overrides):
        _run_setting(args, setting)


def read_grid(
    parser: argparse.ArgumentParser, grid: Path | None, overrides: list[str]
) -> list[list[str]]:
    """The settings of ``--grid`` (module docstring), each with ``overrides`` first; without
    a grid, ``overrides`` alone."""
    if grid is None:
        return [overrides]
    lines = [ln.split("#")[0].split() for ln in grid.read_text().splitlines()]
    settings = [[*overrides, *(x for x in ln if x != ".")] for ln in lines if ln]
    if not settings:
        parser.error(f"--grid {grid}: no settings in the file")
    return settings


def _run_setting(args: argparse.Namespace, overrides: list[str]) -> None:
    """Train and validate one setting on every seed; print and append the rows and mean."""
    rows = []
    for seed in args.seeds:
        row = run(overrides, seed, args.val_seed, args.val_episodes)
        rows.append(row)
        print(json.dumps(row), flush=True)
        if args.out:
            with args.out.open("a") as f:
                f.write(json.dumps(row) + "\n")
    summary = {
        "overrides": overrides,
        "seeds": args.seeds,
        **means(rows, ("hit", "ret", "dist_cm", "train_s", "total_s")),
        "ret_per_seed": [r["ret"] for r in rows],
    }
    print("MEAN " + json.dumps(summary), flush=True)
    if args.out:
        with args.out.open("a") as f:
            f.write("MEAN " + json.dumps(summary) + "\n")


if __name__ == "__main__":
    main()
