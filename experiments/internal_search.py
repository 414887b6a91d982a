"""What the model-based agent would gain by checking its swings in its own simulation (issue 11).

The oracle of ``experiments/ceiling.py`` shows that most balls the model-based agent loses
to a late swing are returned by some small change of its action, judged in the TRUE world.
This study asks how many of them the agent could find itself, with nothing but its own
models: for N validation balls (the ``validation`` stream, seed 7: never the evaluation
balls; target at the centre) the model-based agent (``conf/agent/model_based.yaml``) acts;
on the balls whose swing it plans with the timing outcome(s) ``--outcomes`` (default
``late``: no swing of its options arrives on time) it tries ``--k`` candidates, its action
and perturbations of it (``ceiling.perturbed_actions``, the oracle's ranges), in its
INTERNAL world, then ``--rounds`` rounds of ``--k`` perturbations around the best predicted
one so far. The internal world (``TableTennisProblem.internal_env``) is a
``TableTennisEnv`` of the same world config whose ball is the agent's identified world
model (``conf/world_model/identified.yaml``: drag, table and racket restitutions), the ball
launched from the agent's own state estimate at the latest frame (``Episode.as_estimated``),
through the same planner, motors and contact.
The candidate it predicts best (returned and closest to the target, else the highest
reward) is played in the true world.

Reported: the return of the agent and with the search (all balls and the searched ones,
Wilson intervals), the oracle among the same candidates (any returns in the true world),
how often the internal world predicts a candidate's true return flag, and the search's
wall time per ball searched alone (one thread, batch 1: what it would add to a decision on
the robot, whose measured p50 / p99 is 17.6 / 32.6 ms today).

    python experiments/internal_search.py                       # 200 balls, ~3 min
    python experiments/internal_search.py --balls 1000 --out results/internal_search
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
import torch

from ttrl.agents.model_based import OUTCOMES
from ttrl.envs.env import Episode
from ttrl.training.aggregate import code_version
from ttrl.training.problem import TableTennisProblem
from ttrl.training.stats import wilson_interval
from ttrl.training.store import load_config

sys.path.insert(0, str(Path(__file__).resolve().parent))
import ceiling  # noqa: E402  (the oracle's replayer and perturbations, one source)


def internal_problem(world: str = "default", **env: Any) -> TableTennisProblem:
    """The model-based agent (``conf/agent/model_based.yaml``, its identified world model)
    in ``conf/env/<world>.yaml`` (torch backend, the keys ``env`` on top); its
    ``internal_env`` is the agent's own simulation."""
    env_cfg = {**load_config("env", world), **env, "backend": "torch"}
    return TableTennisProblem(load_config("agent", "model_based"), env_cfg)


def _best(res: dict[str, np.ndarray], n: int) -> np.ndarray:
    """``[n]`` index of each ball's best candidate: returned and closest to the target, else
    the highest reward."""
    ret = res["returned"].reshape(n, -1)
    dist = np.where(ret, res["distance"].reshape(n, -1), np.inf)
    by_reward = res["reward"].reshape(n, -1).argmax(1)
    return np.where(ret.any(1), dist.argmin(1), by_reward)


class Search:
    """The internal search on some balls: ``k`` candidates, ``rounds`` refinements, judged
    by ``inner`` (a :class:`ceiling.Replayer` of the internal world)."""

    def __init__(self, inner: ceiling.Replayer, spec: Any, low: torch.Tensor,
                 high: torch.Tensor, rounds: int, gen: torch.Generator) -> None:  # fmt: skip
        self.inner, self.spec, self.low, self.high = inner, spec, low, high
        self.rounds, self.gen = rounds, gen

    def __call__(self, ep: Episode, action: torch.Tensor) -> tuple[torch.Tensor, dict]:
        """Candidates ``[n, K, 10]`` for the balls ``ep`` around ``action [n, 10]`` (the
        first is ``action`` itself) and their predicted outcomes (flat, ``n * K``)."""
        n, spec = action.shape[0], self.spec
        pert = ceiling.perturbed_actions(action, spec, self.low, self.high, self.gen)
        cand = torch.cat([action.unsqueeze(1), pert], 1)
        known = ep.as_estimated()
        k = cand.shape[1]
        pred = self.inner.play(known, torch.arange(n).repeat_interleave(k), cand.reshape(-1, 10))
        for _ in range(self.rounds):
            cand, pred = ceiling._refine(
                self.inner, known, cand, pred, spec, self.low, self.high, self.gen
            )
        return cand, pred


def run(
    balls: int, batch: int, seed: int, k: int, rounds: int, outcomes: tuple[int, ...],
    timed: int = 10, world: str = "default", search_seed: int = 0,
) -> dict[str, Any]:  # fmt: skip
    """Per-ball arrays of the study (module docstring) and the per-ball search times."""
    if balls < 1 or batch < 1 or k < 1 or rounds < 0:
        raise ValueError(f"balls, batch, k >= 1 and rounds >= 0, got {balls, batch, k, rounds}")
    problem = internal_problem(world)
    env = problem.make_env(min(batch, balls), seed, evaluation=True)
    base = env.base_env if hasattr(env, "base_env") else env
    agent = problem.make_model_based(env)
    true = ceiling.Replayer(problem, 4096)
    inner = ceiling.Replayer(problem, 4096, internal=True)
    low, high = (x.double() for x in (env.action_spec.space.low[0], env.action_spec.space.high[0]))
    spec = replace(ceiling.CandidateSpec(), perturb=k)
    search = Search(inner, spec, low, high, rounds, torch.Generator().manual_seed(search_seed))
    keys = ("outcome", "searched", "mb_returned", "returned", "oracle", "agree", "pred_any")
    out: dict[str, list[np.ndarray]] = {key: [] for key in keys}
    times: list[float] = []
    with torch.no_grad():
        for _, td, info, take in ceiling.model_based_batches(env, agent, balls, seed):
            mb_ret = ceiling._returned(info, env.batch_size[0])[:take]
            outcome = td["mb_outcome"].reshape(-1)[:take].numpy()
            searched = np.isin(outcome, outcomes)
            ret = mb_ret.copy()
            oracle, agree, pred_any = mb_ret.copy(), np.ones(take), mb_ret.copy()
            rows = np.flatnonzero(searched)
            if rows.size:
                r = torch.as_tensor(rows)
                ep = base.episode.index(r)
                cand, pred = search(ep, td["action"][r].double())
                n = rows.size
                best = _best(pred, n)
                played = true.play(ep, torch.arange(n).repeat_interleave(cand.shape[1]),
                                   cand.reshape(-1, 10))  # fmt: skip
                got = played["returned"].reshape(n, -1)
                ret[rows] = got[np.arange(n), best]
                oracle[rows] = got.any(1)
                agree[rows] = (pred["returned"].reshape(n, -1) == got).mean(1)
                pred_any[rows] = pred["returned"].reshape(n, -1).any(1)
                for j in rows[: max(0, timed - len(times))]:  # one ball alone, as on the robot
                    one = base.episode.index(torch.tensor([int(j)]))
                    if not times:  # builds the batch-size-1 envs: not part of a decision
                        search(one, td["action"][int(j) : int(j) + 1].double())
                    t0 = time.perf_counter()
                    c1, p1 = search(one, td["action"][int(j) : int(j) + 1].double())
                    _best(p1, 1)
                    times.append(time.perf_counter() - t0)
            for key, v in zip(keys, (outcome, searched, mb_ret, ret, oracle, agree, pred_any),
                              strict=True):  # fmt: skip
                out[key].append(np.asarray(v))
    a = {key: np.concatenate(v) for key, v in out.items()}
    a["search_s"] = np.asarray(times)
    return a


def _pct(flags: np.ndarray) -> str:
    if flags.size == 0:
        return "-"
    lo, hi = wilson_interval(int(flags.sum()), flags.size)
    return f"{100 * flags.mean():.1f} [{100 * lo:.1f}, {100 * hi:.1f}]"


def summary(a: dict[str, np.ndarray]) -> dict[str, Any]:
    """Rates (%) over all balls and the searched ones, and the search time (ms)."""
    s = a["searched"]
    t = 1e3 * a["search_s"]
    return dict(
        balls=int(s.size), searched=int(s.sum()),
        mb_return=100 * float(a["mb_returned"].mean()),
        search_return=100 * float(a["returned"].mean()),
        searched_mb_return=100 * float(a["mb_returned"][s].mean()) if s.any() else None,
        searched_return=100 * float(a["returned"][s].mean()) if s.any() else None,
        searched_oracle=100 * float(a["oracle"][s].mean()) if s.any() else None,
        agreement=100 * float(a["agree"][s].mean()) if s.any() else None,
        searched_predicted_any=100 * float(a["pred_any"][s].mean()) if s.any() else None,
        search_ms_p50=float(np.percentile(t, 50)) if t.size else None,
        search_ms_p99=float(np.percentile(t, 99)) if t.size else None,
    )  # fmt: skip


def report(a: dict[str, np.ndarray], meta: dict[str, Any]) -> str:
    s = a["searched"]
    t = 1e3 * a["search_s"]
    lines = [
        f"Internal search: {meta['balls']} validation balls (seed {meta['seed']}), K "
        f"{meta['k']} candidates + {meta['rounds']} rounds of {meta['k']}, on the "
        f"`{', '.join(meta['outcomes'])}` swings; code {meta['code']}, {meta['wall_s']:.0f} s",
        "",
        "| balls | n | model-based return % | with the internal search % | oracle among the "
        "same candidates % |",
        "|---|---|---|---|---|",
        f"| all | {s.size} | {_pct(a['mb_returned'])} | {_pct(a['returned'])} | "
        f"{_pct(a['oracle'])} |",
        f"| searched | {int(s.sum())} | {_pct(a['mb_returned'][s])} | {_pct(a['returned'][s])}"
        f" | {_pct(a['oracle'][s])} |",
        "",
        f"Internal world's return flag = true one: {100 * a['agree'][s].mean():.1f} % of the "
        "searched candidates; it predicts a return for at least one candidate on "
        f"{_pct(a['pred_any'][s])} % of the searched balls."
        if s.any()
        else "No ball searched.",
    ]
    if t.size:
        lines.append(
            f"Search time per ball alone (one thread, {t.size} balls): p50 "
            f"{np.percentile(t, 50):.0f} ms, p99 {np.percentile(t, 99):.0f} ms."
        )
    return "\n".join(lines) + "\n"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--balls", type=int, default=200)
    parser.add_argument("--batch", type=int, default=100, help="balls per validation batch")
    parser.add_argument("--seed", type=int, default=7, help="validation balls (never 2024)")
    parser.add_argument("--k", type=int, default=128, help="candidates per round")
    parser.add_argument("--rounds", type=int, default=2, help="refinement rounds")
    parser.add_argument("--outcomes", default="late", help=f"of {list(OUTCOMES.values())}")
    parser.add_argument("--timed", type=int, default=10, help="balls searched alone, timed")
    parser.add_argument("--world", default="default", help="conf/env/<world>.yaml")
    parser.add_argument("--search-seed", type=int, default=0, help="the perturbations")
    parser.add_argument("--out", default=None, help="folder for internal_search.md / .json")
    args = parser.parse_args()
    if args.seed == 2024:
        parser.error("--seed: 2024 is the evaluation seed; the study plays validation balls")
    names = [x for x in args.outcomes.split(",") if x]
    codes = {v: c for c, v in OUTCOMES.items()}
    bad = [x for x in names if x not in codes]
    if bad or not names:
        parser.error(f"--outcomes: expected names of {list(codes)}, got {args.outcomes!r}")
    torch.set_num_threads(1)
    code = code_version()
    t0 = time.perf_counter()
    a = run(args.balls, args.batch, args.seed, args.k, args.rounds,
            tuple(codes[x] for x in names), args.timed, args.world, args.search_seed)  # fmt: skip
    meta = dict(balls=args.balls, batch=args.batch, seed=args.seed, k=args.k, rounds=args.rounds,
                outcomes=names, world=args.world, search_seed=args.search_seed, code=code,
                wall_s=time.perf_counter() - t0)  # fmt: skip
    text = report(a, meta)
    print("\n" + text)
    if args.out:
        out = Path(args.out)
        out.mkdir(parents=True, exist_ok=True)
        (out / "internal_search.md").write_text(text)
        per_ball = {
            key: (v.round(6) if v.dtype.kind == "f" else v).tolist() for key, v in a.items()
        }
        doc = dict(meta=meta, summary=summary(a), per_ball=per_ball)
        (out / "internal_search.json").write_text(json.dumps(doc, indent=1) + "\n")


if __name__ == "__main__":
    main()
