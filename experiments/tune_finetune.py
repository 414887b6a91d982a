"""Validation runs for choosing the fine-tuning settings (Table IV in simulation).

Fine-tunes the agents of a finished Table III sweep (``<sweep>/<row>_seed<k>/checkpoint.pt``,
parents k = 0-4 by default) in another world (``env=perturbed`` unless overridden) with
fine-tune seeds 100 + k (never Table IV's seeds 0-4), and evaluates each fine-tuned actor on
that world's validation balls (the ``validation`` stream of
:func:`ttrl.training.evaluation.batch_seed`, seed ``--val-seed``: disjoint from the Table IV
evaluation balls), target at the centre. ``--episodes 0`` evaluates the parents as they are.
Prints one JSON line per run and the mean over parents; ``--out`` appends them to a JSONL
file.

    python experiments/tune_finetune.py --sweep multirun/table3/<date> --episodes 0 100 200
    python experiments/tune_finetune.py --sweep multirun/table3/<date> ++td3.actor_lr=1e-4
    python experiments/tune_finetune.py --sweep multirun/table3/<date> --grid grid.txt

Everything after the options is a Hydra override of ``conf/finetune.yaml`` (``td3.*``,
``keep_replay=true``, ``train.*``, ``env=...``); ``--grid`` as in ``tune_rl.py``.
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from pathlib import Path

import torch
from tune_rl import means, rates, read_grid

from ttrl.training.checkpoint import load_checkpoint
from ttrl.training.evaluation import rollout_batches, summarise
from ttrl.training.finetune import agent_problem, finetune
from ttrl.training.problem import plain
from ttrl.training.store import compose
from ttrl.training.trainer import TrainSettings

SEED_OFFSET = 100  # fine-tune seed = parent seed + 100: never a Table IV fine-tune's seed


def run(
    overrides: list[str], parent: Path, seed: int, episodes: int, val_seed: int, val_episodes: int
) -> dict:
    """Fine-tune ``parent`` for ``episodes`` balls and evaluate it on the validation balls."""
    cfg = plain(compose("finetune", ["env=perturbed", *overrides, f"episodes={episodes}",
                                     f"seed={seed}"]))  # fmt: skip
    cfg["train"].update(threads=1, progress=False, eval_episodes=0)
    torch.set_num_threads(1)
    state = {**load_checkpoint(parent), "path": str(parent)}
    problem = agent_problem(state, cfg["env"], cfg.get("robot"), td3=cfg.get("td3"))
    settings = TrainSettings.from_mapping(cfg["train"])
    t0 = time.perf_counter()
    with tempfile.TemporaryDirectory() as tmp:
        keep = bool(cfg.get("keep_replay", False))  # 0 episodes: the parent's own actor
        actor = finetune(problem, state, settings, tmp, seed=seed, keep_replay=keep).actor
        env = problem.make_env(min(settings.eval_batch, val_episodes), val_seed, evaluation=True)
        arrays = rollout_batches(env, actor, val_episodes, val_seed, stream="validation")
        env.close()
    res = summarise(arrays)
    return {
        "overrides": overrides,
        "parent": str(parent),
        "seed": seed,
        "episodes": episodes,
        "val_seed": val_seed,
        "balls": res.episodes,
        **rates(res),
        "total_s": round(time.perf_counter() - t0, 1),
    }


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--sweep", type=Path, required=True, help="a finished Table III sweep")
    p.add_argument("--row", default="hybrid_rl_1500", help="the parents' Table III row")
    p.add_argument("--parents", type=int, nargs="+", default=[0, 1, 2, 3, 4])
    p.add_argument("--episodes", type=int, nargs="+", default=[100, 200])
    p.add_argument("--val-seed", type=int, default=7)
    p.add_argument("--val-episodes", type=int, default=1000)
    p.add_argument("--out", type=Path, default=None, help="JSONL file to append to")
    p.add_argument("--grid", type=Path, default=None, help="one line of overrides per setting")
    args, overrides = p.parse_known_args()
    if args.val_seed == 2024:
        p.error("--val-seed: 2024 is the evaluation seed; validation plays other balls")
    if any(e < 0 for e in args.episodes):
        p.error(f"--episodes: expected numbers >= 0, got {args.episodes}")
    parents = [args.sweep / f"{args.row}_seed{k}" / "checkpoint.pt" for k in args.parents]
    missing = [str(x) for x in parents if not x.is_file()]
    if missing:
        p.error(f"--sweep/--row/--parents: no checkpoint at {', '.join(missing)}")
    for setting in read_grid(p, args.grid, overrides):
        for episodes in args.episodes:
            rows = []
            for k, parent in zip(args.parents, parents, strict=True):
                row = run(setting, parent, k + SEED_OFFSET, episodes, args.val_seed,
                          args.val_episodes)  # fmt: skip
                rows.append(row)
                _emit(args.out, json.dumps(row))
            summary = {
                "overrides": setting,
                "episodes": episodes,
                "parents": args.parents,
                **means(rows, ("hit", "ret", "dist_cm", "total_s")),
                "ret_per_parent": [r["ret"] for r in rows],
            }
            _emit(args.out, "MEAN " + json.dumps(summary))


def _emit(out: Path | None, line: str) -> None:
    print(line, flush=True)
    if out:
        with out.open("a") as f:
            f.write(line + "\n")


if __name__ == "__main__":
    main()
