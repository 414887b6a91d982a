"""Choose the arm's rest pose (``robot.home_deg``) on training balls.

The paper does not give the configuration the arm waits in between strokes; every swing
starts there at rest, so it sets how far each joint travels to the hit within the joint
speed limits (a model-based swing whose travel needs more than the ball leaves is late).
This study evaluates the model-based agent (``agent=model_based``, the Table III row) with
each candidate rest pose on balls of the *training* stream (never the evaluation balls) and
reports hit / return rates, the share of swings that arrive on time (the agent's
``mb_outcome``), the planner's refusals and where the racket waits. Candidates keep the
racket face as the model-based agent needs it at rest (normal along world +x, the flange
horizontal): with the paper arm's three pitch joints, ``q5 = 90 - q2 - q3`` [deg].

    python experiments/rest_pose.py                         # the default grid, 1,000 balls
    python experiments/rest_pose.py --q2 0 10 --q3 45 --balls 300 --stream validation
    python experiments/rest_pose.py --out results/rest_pose/rest_pose.json

Everything after the options is a Hydra override of ``conf/config.yaml`` (e.g. ``env=ideal``).
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np
import torch

from ttrl.agents.model_based import OUTCOMES
from ttrl.planning import PlanStatus
from ttrl.training.evaluation import rollout_batches
from ttrl.training.problem import TableTennisProblem, plain
from ttrl.training.store import compose

BATCH = 100  # balls per env step


def evaluate_home(
    home_deg: list[float],
    overrides: list[str],
    balls: int,
    seed: int,
    stream: str,
    agent: str = "model_based",
) -> dict:
    """A model-based agent's outcomes on ``balls`` balls of ``stream`` with this rest pose."""
    home = "[" + ",".join(f"{v:g}" for v in home_deg) + "]"
    cfg = plain(compose("config", [f"agent={agent}", *overrides, f"robot.home_deg={home}"]))
    problem = TableTennisProblem(cfg["agent"], cfg["env"], cfg.get("robot"))
    arm = problem.arm
    pos, rot = arm.fk_world(arm.home.unsqueeze(0))
    row: dict = {
        "agent": agent,
        "home_deg": home_deg,
        "racket_at_rest_m": [round(float(v), 3) for v in pos[0]],
        "normal_at_rest": [round(float(v), 3) for v in rot[0, :, 2]],
    }
    if float(rot[0, 0, 2]) < 0.999:  # the model-based agent's face frame needs normal +x
        row["skipped"] = "the racket normal at rest is not world +x"
        return row
    env = problem.make_env(BATCH, seed, evaluation=True)
    policy = problem.make_model_based(env)
    a = rollout_batches(
        env,
        policy,
        balls,
        seed,
        stream=stream,
        info_keys=("plan_reason", "crashed"),
        keys=("mb_outcome",),
    )
    env.close()
    returned = a["returned"] > 0
    reasons, counts = np.unique(a["plan_reason"].astype(int), return_counts=True)
    row.update(
        balls=balls,
        hit=round(100 * float(a["hit"].mean()), 1),
        ret=round(100 * float(returned.mean()), 1),
        dist_cm=round(100 * float(a["distance"][returned].mean()), 1) if returned.any() else None,
        crashed=round(100 * float(a["crashed"].mean()), 1),
        outcome_pct={
            OUTCOMES[int(o)]: round(100 * float((a["mb_outcome"] == o).mean()), 1)
            for o in np.unique(a["mb_outcome"])
        },
        plan_reason_pct={
            PlanStatus(int(r)).name: round(100 * c / balls, 1)
            for r, c in zip(reasons, counts, strict=True)
        },
    )
    return row


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--q2", type=float, nargs="+", default=[0, 10, 20, 30], help="deg")
    p.add_argument("--q3", type=float, nargs="+", default=[35, 45, 55], help="deg")
    p.add_argument("--balls", type=int, default=1000)
    p.add_argument("--seed", type=int, default=100, help="ball seed (a training seed)")
    p.add_argument("--stream", default="train", choices=("train", "validation"))
    p.add_argument("--agent", default="model_based", help="a model-based agent config")
    p.add_argument("--out", type=Path, default=None, help="JSON file of every row")
    args, overrides = p.parse_known_args()
    if args.balls < 1:
        p.error(f"--balls must be >= 1, got {args.balls}")
    torch.set_num_threads(1)
    rows = []
    for q2 in args.q2:
        for q3 in args.q3:
            t0 = time.perf_counter()
            home = [0.0, q2, q3, 0.0, 90.0 - q2 - q3, 0.0]
            row = evaluate_home(home, overrides, args.balls, args.seed, args.stream, args.agent)
            row["wall_s"] = round(time.perf_counter() - t0, 1)
            rows.append(row)
            print(json.dumps(row), flush=True)
    if args.out:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        meta = {"agent": args.agent, "stream": args.stream, "seed": args.seed}
        meta["overrides"] = overrides
        args.out.write_text(json.dumps({**meta, "rows": rows}, indent=1) + "\n")


if __name__ == "__main__":
    main()
