"""How many balls can the arm return at all (issue 11): an oracle ceiling.

The ceiling of the safe planner and the arm's speed limits: for N validation balls (the
``validation`` stream of ``ttrl.training.evaluation.batch_seed``, seed 7: never the
evaluation balls) K hitting actions are tried on the SAME ball (the same launch, observations
and target at the centre: the paper's protocol) through the env's own safe planner and
execution (``TableTennisEnv.replay``: every ball's row repeated K times), and the fraction of
balls that at least one action returns is reported, overall and binned by the model-based
agent's sigma and ``mb_outcome``. Candidates per ball:

- ``model_based``: the model-based agent's own action (``conf/agent/model_based.yaml``);
- ``options``: its option set widened: ``--hit-times`` hitting points spread evenly over all
  the predicted samples that pass its checks (the paper's closest one first), x
  ``--flight-times`` x ``--aims``, each through the agent's own option search (eq. 3, the
  tangential velocity, T_h shortened so the stretched swing arrives on time);
- ``perturbed``: the model-based action plus uniform noise of a random scale in [0, 1] times
  +-``--pos-range`` (p_h), +-``--rpy-range-deg``, +-``--vel-range`` (v_h), +-``--time-range``
  (T_h), clipped to the env's action box;
- ``uniform``: uniform samples of Pure RL's action box (``conf/agent/pure_rl.yaml``, its own
  mapping with forced angle signs);
- ``refined``: ``--refine`` rounds of ``--perturb`` more perturbations, each around the ball's
  best action so far (the env's reward: hit, net, height, landing, distance);
- ``pure_box``, ``hybrid_box`` (with ``--box``): searches inside Pure RL's and the Hybrid's
  action boxes through their own mappings (the Hybrid's around its own predicted hitting
  point): ``--box`` uniform policy outputs, then ``--box-rounds`` rounds of ``--box``
  perturbations around the best so far: what an agent confined to that box could return;
- ``deep`` (with ``--deep``): on the balls none of the above returns only, ``--deep`` rounds
  of ``--deep-samples`` perturbations around the best so far, their ranges twice the
  perturbations' at first and shrinking by 0.7 per round.

The torch backend draws no random numbers in ``step``, so a returning action returns again;
the best one per ball (returned, closest to the target) is replayed ``--repeats`` times in
freshly built envs and other batch compositions to check it ("repeatable"), and ``--robust``
copies of it jittered by up to +-1 cm, 1 deg, 0.05 m/s, 5 ms are played ("robust": at least
half of them return: not a knife edge). The ceiling is a lower bound of what the arm can
return (more or better candidates may find more; the report gives it after each stage).

    python experiments/ceiling.py                                  # 100 balls, ~5 min
    python experiments/ceiling.py --balls 500 --out results/ceiling  # results/ceiling/

Prints a Markdown table and writes ``ceiling.md`` and ``ceiling.json`` to ``--out``.
"""

from __future__ import annotations

import argparse
import json
import math
import time
from collections.abc import Iterator, Sequence
from dataclasses import asdict, dataclass, field, fields, replace
from pathlib import Path
from typing import Any

import numpy as np
import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.envs.utils import ExplorationType, set_exploration_type

from ttrl.agents import HybridRLMapping, ModelBasedAgent, PureRLMapping
from ttrl.agents.model_based import OUTCOMES, _Options
from ttrl.envs import TableTennisEnv
from ttrl.envs.env import Episode
from ttrl.training.aggregate import code_version
from ttrl.training.evaluation import batch_seed
from ttrl.training.problem import TableTennisProblem
from ttrl.training.stats import wilson_interval
from ttrl.training.store import load_config

# A learning agent's policy-output -> world-action mapping (its action box).
BoxMapping = PureRLMapping | HybridRLMapping
SOURCES = (
    "model_based", "options", "perturbed", "uniform", "refined", "pure_box", "hybrid_box", "deep",
)  # fmt: skip


def _spec(default: Any, doc: str) -> Any:
    """A :class:`CandidateSpec` field with its ``--option``'s help."""
    return field(default=default, metadata={"help": doc})


@dataclass(frozen=True)
class CandidateSpec:
    """The candidate actions per ball (module docstring); each field is an ``--option``.
    The defaults are the settings of ``results/ceiling/``."""

    hit_times: int = _spec(8, "hitting points per ball of the widened options")
    flight_times: tuple[float, ...] = _spec((0.4, 0.5, 0.6, 0.7, 0.8), "T_tgt of the options [s]")
    aims: tuple[tuple[float, float], ...] = _spec(
        ((0.0, 0.0), (0.0, 0.3), (0.0, -0.3)), "landing offsets of the options, dx,dy [m]"
    )
    perturb: int = _spec(128, "perturbations of the model-based action (and per round)")
    pos_range: float = _spec(0.10, "their largest p_h offset per axis [m]")
    rpy_range_deg: float = _spec(10.0, "... rpy offset per angle [deg]")
    vel_range: float = _spec(0.5, "... v_h offset per axis [m/s]")
    time_range: float = _spec(0.10, "... T_h offset [s]")
    uniform: int = _spec(32, "uniform samples of Pure RL's box")
    refine: int = _spec(6, "rounds of --perturb perturbations around each ball's best so far")
    box: int = _spec(256, "samples per round of the searches in Pure RL's / the Hybrid's box")
    box_rounds: int = _spec(10, "refinement rounds of those searches")
    deep: int = _spec(8, "rounds of the narrowing search on the balls nothing returned")
    deep_samples: int = _spec(256, "samples per round of that search")
    deep_scale: float = _spec(2.0, "its first ranges over the perturbations'")
    deep_shrink: float = _spec(0.7, "its ranges' factor per round")
    robust: int = _spec(16, "jittered copies of each ball's best action")
    jitter_pos: float = _spec(0.01, "their largest p_h offset [m]")
    jitter_rpy_deg: float = _spec(1.0, "... rpy offset [deg]")
    jitter_vel: float = _spec(0.05, "... v_h offset [m/s]")
    jitter_time: float = _spec(0.005, "... T_h offset [s]")

    def __post_init__(self) -> None:
        for f in fields(self):
            v = getattr(self, f.name)
            if f.type == "int" and not (isinstance(v, int) and v >= 0):
                raise ValueError(f"{f.name}: expected an int >= 0, got {v!r}")
            if f.type == "float" and not (math.isfinite(v) and v >= 0):
                raise ValueError(f"{f.name}: expected a number >= 0, got {v!r}")
        if self.hit_times and not (self.flight_times and self.aims):
            raise ValueError("flight_times, aims: at least one each when hit_times > 0")

    @property
    def counts(self) -> dict[str, int]:
        """Candidates per ball of each source."""
        opts = self.hit_times * len(self.flight_times) * len(self.aims)
        box = self.box * (1 + self.box_rounds)
        return dict(
            model_based=1, options=opts, perturbed=self.perturb, uniform=self.uniform,
            refined=self.refine * self.perturb, pure_box=box, hybrid_box=box,
            deep=0,  # only on the balls nothing else returns: deep * deep_samples each
        )  # fmt: skip

    @property
    def k(self) -> int:
        """K, the candidates per ball."""
        return sum(self.counts.values())


def hit_indices(ok: torch.Tensor, closest: torch.Tensor, k: int) -> torch.Tensor:
    """``[N, k]`` predicted-sample indices: the paper's hitting point ``closest [N]`` first,
    then ``k - 1`` spread evenly (in sample order) over each row's samples that pass the
    agent's checks (``ok [N, T]``; a row without any gets indices that are not candidates)."""
    n = ok.shape[0]
    out = [closest.unsqueeze(-1)]
    if k > 1:
        order = torch.argsort((~ok).to(torch.int8), dim=1, stable=True)  # ok samples first
        count = ok.sum(1, keepdim=True).clamp_min(1)
        frac = torch.linspace(0.0, 1.0, k - 1, dtype=torch.float64).expand(n, -1)
        pick = torch.round(frac * (count - 1)).long()
        out.append(order.gather(1, pick))
    return torch.cat(out, 1)


def option_actions(
    agent: ModelBasedAgent, obs: TensorDict, spec: CandidateSpec
) -> torch.Tensor:  # fmt: skip
    """``[N, Ko, 10]`` the model-based agent's widened options (hitting point x flight time
    x aim), each planned by the agent's own option search (``_search`` with one option: the
    same eq. 3, tangential velocity and on-time T_h as its chosen action)."""
    state = obs["ball_state"].double()
    pos, vel, q0 = state[:, :3], state[:, 3:], obs["q_init"].double()
    target = obs["target"].double()
    n, kt = pos.shape[0], spec.hit_times
    cand = agent.candidates(pos, vel, q0)
    idx = hit_indices(cand.ok, cand.closest, kt).reshape(-1, 1)  # [N * kt, 1]
    balls = torch.arange(n).repeat_interleave(kt)
    blocks = []
    for flight in spec.flight_times:
        for aim in spec.aims:
            opts = _Options(
                idx=idx,
                flight=torch.tensor([flight], dtype=torch.float64),
                aim=torch.tensor([aim], dtype=torch.float64),
                rank=torch.zeros(1, dtype=torch.int64),
            )
            # The agent's own option search (private: it has no public per-option call), so
            # the widened options are planned by the same code as its chosen action.
            dec = agent._search(cand, balls, opts, target, q0)
            blocks.append(dec.action.to_tensor().double().view(n, kt, 10))
    return torch.cat(blocks, 1) if blocks else torch.zeros(n, 0, 10, dtype=torch.float64)


def perturbed_actions(
    base: torch.Tensor, spec: CandidateSpec, low: torch.Tensor, high: torch.Tensor,
    gen: torch.Generator,
) -> torch.Tensor:  # fmt: skip
    """``[N, P, 10]`` ``base [N, 10]`` plus uniform noise of a random scale per sample, in
    the action box ``[low, high]``."""
    n, p = base.shape[0], spec.perturb
    r = math.radians(spec.rpy_range_deg)
    half = torch.tensor(
        [spec.pos_range] * 3 + [r] * 3 + [spec.vel_range] * 3 + [spec.time_range],
        dtype=torch.float64,
    )
    scale = torch.rand(n, p, 1, generator=gen, dtype=torch.float64)
    u = 2.0 * torch.rand(n, p, 10, generator=gen, dtype=torch.float64) - 1.0
    out = base.unsqueeze(1) + scale * u * half
    return torch.minimum(torch.maximum(out, low), high)


def box_actions(mapping: BoxMapping, obs: TensorDictBase, u: torch.Tensor) -> torch.Tensor:
    """``[N, C, 10]`` world actions of a learning agent's policy outputs ``u [N, C, 10]`` in
    [-1, 1] (its own mapping onto its action box) for the balls of ``obs`` (``N`` rows with
    the keys the mapping reads: ``target``, the hybrid's ``pred_*``)."""
    n, c = u.shape[:2]
    keys = [k for k in ("target", "pred_hit_pos", "pred_hit_time") if k in obs.keys()]
    td = TensorDict({k: obs[k].double().repeat_interleave(c, 0) for k in keys}, [n * c])
    return mapping.action(u.reshape(n * c, 10), td).view(n, c, 10)


def uniform_actions(
    mapping: BoxMapping, obs: TensorDictBase, count: int, gen: torch.Generator
) -> torch.Tensor:
    """``[N, U, 10]`` uniform samples of a learning agent's action box (:func:`box_actions`)."""
    u = 2.0 * torch.rand(obs.batch_size[0], count, 10, generator=gen, dtype=torch.float64) - 1.0
    return box_actions(mapping, obs, u)


def box_search(
    replayer: Replayer, ep: Episode, mapping: BoxMapping, obs: TensorDictBase, spec: CandidateSpec,
    gen: torch.Generator,
) -> tuple[torch.Tensor, dict[str, np.ndarray]]:  # fmt: skip
    """A search inside a learning agent's action box: ``spec.box`` uniform policy outputs,
    then ``spec.box_rounds`` rounds of ``spec.box`` perturbations (up to +-0.5 in policy
    units, clipped to [-1, 1]) around each ball's best so far (the env's reward). Returns
    the world actions ``[N, C, 10]`` and their outcomes (:meth:`Replayer.play`)."""
    n, c = obs.batch_size[0], spec.box
    rows = torch.arange(n).repeat_interleave(c)
    u = 2.0 * torch.rand(n, c, 10, generator=gen, dtype=torch.float64) - 1.0
    acts = box_actions(mapping, obs, u)
    res = replayer.play(ep, rows, acts.reshape(-1, 10))
    for _ in range(spec.box_rounds):
        top = u[torch.arange(n), torch.as_tensor(res["reward"].reshape(n, -1).argmax(1))]
        scale = torch.rand(n, c, 1, generator=gen, dtype=torch.float64)
        step = 0.5 * scale * (2.0 * torch.rand(n, c, 10, generator=gen, dtype=torch.float64) - 1)
        more_u = (top.unsqueeze(1) + step).clamp(-1.0, 1.0)
        more = box_actions(mapping, obs, more_u)
        got = replayer.play(ep, rows, more.reshape(-1, 10))
        u, acts = torch.cat([u, more_u], 1), torch.cat([acts, more], 1)
        res = _append(res, got, n)
    return acts, res


def _append(res: dict[str, np.ndarray], got: dict[str, np.ndarray], n: int) -> dict[str, Any]:
    """Per-row outcomes of two candidate blocks of ``n`` balls, ball-major."""
    both = {k: np.concatenate([res[k].reshape(n, -1), got[k].reshape(n, -1)], 1) for k in res}
    return {k: v.reshape(-1) for k, v in both.items()}


def _col(info: TensorDictBase, key: str, n: int) -> np.ndarray:
    """``[n]`` the first ``n`` rows of an ``info`` entry."""
    return info[key].reshape(-1)[:n].numpy()


def _returned(info: TensorDictBase, n: int) -> np.ndarray:
    """``[n]`` bool: returned (the outcome's flag: implies a hit, and a crash clears it)."""
    return _col(info, "returned", n).astype(bool)


class Replayer:
    """Plays given actions on given balls through fresh ``TableTennisEnv`` s of the world
    (one per batch size, built on first use); ``internal``: of the agent's own simulation
    (``TableTennisProblem.internal_env``, episodes given ``as_estimated``)."""

    def __init__(self, problem: TableTennisProblem, chunk: int, internal: bool = False) -> None:
        self.problem, self.chunk, self.internal = problem, chunk, internal
        self.envs: dict[int, TableTennisEnv] = {}

    def env(self, n: int) -> TableTennisEnv:
        if self.internal:
            return self.problem.internal_env(n)
        if n not in self.envs:
            self.envs[n] = TableTennisEnv(
                self.problem.env_settings(evaluation=True), batch_size=n, seed=0,
                arm=self.problem.arm,
            )  # fmt: skip
        return self.envs[n]

    def play(self, episode: Episode, rows: torch.Tensor, action: torch.Tensor) -> dict[str, Any]:
        """Outcome arrays of ``action [M, 10]`` on the balls ``episode.index(rows [M])``, in
        chunks of at most ``chunk`` rows: ``returned``, ``hit``,
        ``distance`` [m], ``sigma``, ``feasible``, ``reward``."""
        keys = ("returned", "hit", "distance", "sigma", "feasible", "reward")
        out: dict[str, list[np.ndarray]] = {k: [] for k in keys}
        for s in range(0, rows.numel(), self.chunk):
            r = rows[s : s + self.chunk]
            env = self.env(r.numel())
            td = env.replay(episode.index(r))
            td["action"] = action[s : s + self.chunk].float()
            nxt = env.step(td)["next"]
            info, n = nxt["info"], r.numel()
            out["reward"].append(nxt["reward"].reshape(-1).numpy())
            out["returned"].append(_returned(info, n))
            for k in ("hit", "distance", "sigma", "feasible"):
                out[k].append(_col(info, k, n))
        return {k: np.concatenate(v) for k, v in out.items()}


def _refine(
    replayer: Replayer, ep: Episode, cand: torch.Tensor, res: dict[str, np.ndarray],
    spec: CandidateSpec, low: torch.Tensor, high: torch.Tensor, gen: torch.Generator,
) -> tuple[torch.Tensor, dict[str, np.ndarray]]:  # fmt: skip
    """One refinement round: ``spec.perturb`` perturbations around each ball's best
    candidate so far (``cand [N, K, 10]``, by the env's reward in ``res``), played; the
    candidates and outcomes with them appended."""
    n = cand.shape[0]
    top = cand[torch.arange(n), torch.as_tensor(res["reward"].reshape(n, -1).argmax(1))]
    more = perturbed_actions(top, spec, low, high, gen)
    got = replayer.play(ep, torch.arange(n).repeat_interleave(spec.perturb), more.reshape(-1, 10))
    return torch.cat([cand, more], 1), _append(res, got, n)


def _deep(
    replayer: Replayer, ep: Episode, cand: torch.Tensor, res: dict[str, np.ndarray],
    spec: CandidateSpec, low: torch.Tensor, high: torch.Tensor, gen: torch.Generator,
) -> tuple[torch.Tensor, dict[str, np.ndarray]]:  # fmt: skip
    """``spec.deep`` refinement rounds of ``spec.deep_samples`` on some balls (``ep``, their
    candidates so far ``cand [M, K, 10]`` and outcomes ``res``), the ranges ``deep_scale``
    times the perturbations' and shrinking by ``deep_shrink`` per round. Returns only the new
    candidates ``[M, D, 10]`` and their outcomes."""
    k = cand.shape[1]
    for r in range(spec.deep):
        f = spec.deep_scale * spec.deep_shrink**r
        wide = replace(spec, perturb=spec.deep_samples, pos_range=f * spec.pos_range,
                       rpy_range_deg=f * spec.rpy_range_deg, vel_range=f * spec.vel_range,
                       time_range=f * spec.time_range)  # fmt: skip
        cand, res = _refine(replayer, ep, cand, res, wide, low, high, gen)
    m = cand.shape[0]
    return cand[:, k:], {key: v.reshape(m, -1)[:, k:].reshape(-1) for key, v in res.items()}


def _repeat(
    problem: TableTennisProblem, chunk: int, ep: Episode, chosen: torch.Tensor, repeats: int
) -> np.ndarray:
    """``[N]`` bool: ``chosen [N, 10]`` returns ball i of ``ep`` in each of ``repeats`` fresh
    envs, the balls in reversed and then shifted order (another batch composition)."""
    n = chosen.shape[0]
    again = np.ones(n, dtype=bool)
    for r in range(repeats):
        order = torch.arange(n).flip(0).roll(r)
        got = Replayer(problem, chunk).play(ep, order, chosen[order])["returned"]
        back = np.empty(n, dtype=bool)
        back[order.numpy()] = got
        again &= back
    return again


def model_based_batches(
    env: Any, agent: ModelBasedAgent, balls: int, seed: int
) -> Iterator[tuple[TensorDictBase, TensorDictBase, TensorDictBase, int]]:
    """The model-based agent on ``balls`` validation balls (stream ``validation`` of seed
    ``seed``), a batch of ``env`` at a time: yields ``(obs, td, info, take)``, the reset
    observation, the agent's output, the played step's ``info`` and the number of the
    batch's first rows that count (the last batch may be cut)."""
    done, i = 0, 0
    while done < balls:
        env.set_seed(batch_seed(seed, i, "validation"))
        obs = env.reset()
        td = agent(obs.clone())
        info = env.step(td)["next", "info"]
        take = min(env.batch_size[0], balls - done)
        yield obs, td, info, take
        done += take
        i += 1


def run(
    balls: int, batch: int, seed: int, spec: CandidateSpec, repeats: int = 2,
    chunk: int = 4096, oracle_seed: int = 0, world: str = "default",
) -> dict[str, Any]:  # fmt: skip
    """Per-ball arrays of the oracle study (module docstring)."""
    if balls < 1 or batch < 1:
        raise ValueError(f"balls, batch: expected ints >= 1, got {balls}, {batch}")
    env_cfg = load_config("env", world)
    env_cfg["backend"] = "torch"
    problem = TableTennisProblem(load_config("agent", "model_based"), env_cfg)
    pure = TableTennisProblem(load_config("agent", "pure_rl"), env_cfg)
    hybrid = TableTennisProblem(load_config("agent", "hybrid_rl"), env_cfg)
    assert pure.mapping is not None and hybrid.mapping is not None
    env = problem.make_env(min(batch, balls), seed, evaluation=True)
    base = env.base_env if hasattr(env, "base_env") else env
    agent = problem.make_model_based(env)
    if agent.model.spinning:
        raise ValueError(f"world: {world!r} gives the agent a spin-aware model (not supported)")
    replayer = Replayer(problem, chunk)
    low, high = (x.double() for x in (env.action_spec.space.low[0], env.action_spec.space.high[0]))
    gen = torch.Generator().manual_seed(oracle_seed)
    keys = ("mb_returned", "mb_hit", "mb_sigma", "mb_outcome", "n_returned", "any_hit",
            "source_any", "best_source", "best_distance", "repeat_returned", "stage_any",
            "jitter_returned")  # fmt: skip
    out: dict[str, list[np.ndarray]] = {k: [] for k in keys}
    counts = spec.counts
    k, k0 = spec.k, spec.k - counts["refined"] - counts["pure_box"] - counts["hybrid_box"]
    src = np.repeat(np.arange(len(SOURCES)), [spec.counts[s] for s in SOURCES])
    done = 0  # balls so far, for the progress line
    with torch.no_grad(), set_exploration_type(ExplorationType.DETERMINISTIC):
        for obs, td, played, take in model_based_batches(env, agent, balls, seed):
            ep = base.episode.index(slice(0, take))
            obs = obs[:take]
            a_mb = td["action"][:take].double()
            blocks = [a_mb.unsqueeze(1)]
            if spec.hit_times:
                blocks.append(option_actions(agent, obs, spec))
            if spec.perturb:
                blocks.append(perturbed_actions(a_mb, spec, low, high, gen))
            if spec.uniform:
                blocks.append(uniform_actions(pure.mapping, obs, spec.uniform, gen))
            cand = torch.cat(blocks, 1)  # [take, K, 10]
            res = replayer.play(ep, torch.arange(take).repeat_interleave(k0), cand.reshape(-1, 10))
            stages = [res["returned"].reshape(take, k0).any(1)]
            for _ in range(spec.refine if spec.perturb else 0):
                cand, res = _refine(replayer, ep, cand, res, spec, low, high, gen)
                stages.append(res["returned"].reshape(take, -1).any(1))
            if spec.box:  # inside Pure RL's and the Hybrid's action boxes (their own mappings)
                # The hybrid's box is around its own predicted hitting point (pred_*: its
                # HitPointTransform, the first of its env's transforms, with its world model).
                pred = hybrid.wrap(base).transform[0](obs.clone())
                for mapping, o in ((pure.mapping, obs), (hybrid.mapping, pred)):
                    acts, got = box_search(replayer, ep, mapping, o, spec, gen)
                    cand, res = torch.cat([cand, acts], 1), _append(res, got, take)
            ret = res["returned"].reshape(take, k)
            dist = np.where(ret, res["distance"].reshape(take, k), np.inf)
            best = dist.argmin(1)
            chosen = cand[torch.arange(take), torch.as_tensor(best)]
            n_ret, any_hit = ret.sum(1), res["hit"].reshape(take, k).any(1)
            best_src = np.where(ret.any(1), src[best], -1)
            best_dist = dist[np.arange(take), best]
            deep = np.zeros(take, dtype=bool)
            lost = np.flatnonzero(~ret.any(1))
            if spec.deep and lost.size:  # the balls nothing returned: a wider, narrowing search
                got = _deep(replayer, ep.index(torch.as_tensor(lost)), cand[torch.as_tensor(lost)],
                            {key: v.reshape(take, -1)[lost].reshape(-1) for key, v in res.items()},
                            spec, low, high, gen)  # fmt: skip
                d_acts, d_res = got
                d_ret = d_res["returned"].reshape(lost.size, -1)
                d_dist = np.where(d_ret, d_res["distance"].reshape(lost.size, -1), np.inf)
                d_best = d_dist.argmin(1)
                n_ret[lost] += d_ret.sum(1)
                any_hit[lost] |= d_res["hit"].reshape(lost.size, -1).any(1)
                deep[lost] = d_ret.any(1)
                win = lost[d_ret.any(1)]
                pick = d_best[d_ret.any(1)]
                chosen[win] = d_acts[torch.as_tensor(np.flatnonzero(d_ret.any(1))),
                                     torch.as_tensor(pick)]  # fmt: skip
                best_src[win] = SOURCES.index("deep")
                best_dist[win] = d_dist[d_ret.any(1), pick]
            stages.append(ret.any(1) | deep)
            out["mb_returned"].append(_returned(played, take))
            out["mb_hit"].append(_col(played, "hit", take))
            out["mb_sigma"].append(_col(played, "sigma", take).astype(np.float64))
            out["mb_outcome"].append(td["mb_outcome"].reshape(-1)[:take].numpy())
            out["n_returned"].append(n_ret)
            out["any_hit"].append(any_hit)
            alone = [ret[:, src == j].any(1) for j in range(len(SOURCES) - 1)]
            out["source_any"].append(np.stack([*alone, deep], 1))
            out["best_source"].append(best_src)
            out["best_distance"].append(best_dist)
            found = n_ret > 0
            out["stage_any"].append(np.stack(stages, 1))
            out["repeat_returned"].append(_repeat(problem, chunk, ep, chosen, repeats) & found)
            # The best action jittered: does it return only on a knife edge?
            jit = replace(spec, perturb=spec.robust, pos_range=spec.jitter_pos,
                          rpy_range_deg=spec.jitter_rpy_deg, vel_range=spec.jitter_vel,
                          time_range=spec.jitter_time)  # fmt: skip
            if spec.robust:
                near = perturbed_actions(chosen, jit, low, high, gen)
                rows = torch.arange(take).repeat_interleave(spec.robust)
                frac = replayer.play(ep, rows, near.reshape(-1, 10))["returned"]
                frac = frac.reshape(take, -1).mean(1)
            else:
                frac = np.full(take, np.nan)
            out["jitter_returned"].append(np.where(found, frac, 0.0))
            done += take
            print(f"{done}/{balls} balls", flush=True)
    env.close()
    arrays = {key: np.concatenate(v) for key, v in out.items()}
    arrays["k"] = np.asarray(k)
    return arrays


def _pct(flags: np.ndarray) -> str:
    if not flags.size:
        return "-"
    lo, hi = wilson_interval(int(flags.sum()), int(flags.size))
    return f"{100 * flags.mean():.1f} [{100 * lo:.1f}, {100 * hi:.1f}]"


def _robust(a: dict[str, np.ndarray]) -> np.ndarray:
    """``[N]`` bool: the ball's best action returns it in at least half of its jittered copies."""
    return (a["n_returned"] > 0) & (a["jitter_returned"] >= 0.5)


def _row(name: str, a: dict[str, np.ndarray], m: np.ndarray) -> list[str]:
    anyr = a["n_returned"][m] > 0
    return [name, str(int(m.sum())), _pct(a["mb_returned"][m]), _pct(anyr),
            _pct(a["repeat_returned"][m]), _pct(_robust(a)[m])]  # fmt: skip


def _table(header: Sequence[str], rows: Sequence[Sequence[str]]) -> str:
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    return "\n".join(lines + ["| " + " | ".join(r) + " |" for r in rows])


def sigma_bins(sigma: np.ndarray) -> dict[str, np.ndarray]:
    """Bins of the model-based agent's sigma ``[N]`` (Fig. 6's up to 1.3, then [1.3, 1.5)
    and >= 1.5, for the few balls there): name -> ball mask."""
    out = {"1 (no scaling)": sigma <= 1.0}
    edges = (1.0, 1.1, 1.2, 1.3, 1.5)
    for lo, hi in zip(edges, (*edges[1:], math.inf), strict=True):
        name = f"({lo:g}, {hi:g})" if lo == 1.0 else f"[{lo:g}, {hi:g})"
        m = (sigma > lo) if lo == 1.0 else (sigma >= lo)
        out[name if math.isfinite(hi) else f">= {lo:g}"] = m & (sigma < hi)
    return out


def summary(a: dict[str, np.ndarray]) -> dict[str, Any]:
    """Overall and binned rates [%] and the per-source ceilings."""
    n = a["mb_returned"].size
    every = np.ones(n, dtype=bool)

    def rates(m: np.ndarray) -> dict[str, Any]:
        return dict(
            balls=int(m.sum()),
            model_based=100 * float(a["mb_returned"][m].mean()) if m.any() else None,
            ceiling=100 * float((a["n_returned"][m] > 0).mean()) if m.any() else None,
            repeatable=100 * float(a["repeat_returned"][m].mean()) if m.any() else None,
            robust=100 * float(_robust(a)[m].mean()) if m.any() else None,
        )

    sig = {k: rates(m) for k, m in sigma_bins(a["mb_sigma"]).items()}
    out = dict(
        overall=rates(every),
        sigma=sig,
        mb_outcome={
            OUTCOMES[c]: rates(a["mb_outcome"] == c)
            for c in sorted(OUTCOMES)
            if (a["mb_outcome"] == c).any()
        },  # fmt: skip
        source_ceiling={
            s_: 100 * float(a["source_any"][:, j].mean()) for j, s_ in enumerate(SOURCES)
        },  # fmt: skip
        best_source={s_: int((a["best_source"] == j).sum()) for j, s_ in enumerate(SOURCES)},
        returning_actions_median=float(np.median(a["n_returned"])),
        ceiling_by_stage=[100 * float(x) for x in a["stage_any"].mean(0)],
        hit_by_any_when_none_returns=(
            100 * float(a["any_hit"][a["n_returned"] == 0].mean())
            if (a["n_returned"] == 0).any()
            else None
        ),  # fmt: skip
    )
    d = a["best_distance"][np.isfinite(a["best_distance"])]
    out["best_distance_cm"] = 100 * float(d.mean()) if d.size else None
    return out


def report(a: dict[str, np.ndarray], meta: dict[str, Any]) -> str:
    """The Markdown report."""
    s = summary(a)
    hdr = ["balls", "n", "model-based return %", "ceiling: any action returns %",
           "repeatable %", "robust %"]  # fmt: skip
    m_all = np.ones(a["mb_returned"].size, dtype=bool)
    rows = [_row("all", a, m_all)]
    for name, m in sigma_bins(a["mb_sigma"]).items():
        if m.any():
            rows.append(_row(f"sigma {name}", a, m))
    for c in sorted(OUTCOMES):
        m = a["mb_outcome"] == c
        if m.any():
            rows.append(_row(f"mb_outcome {OUTCOMES[c]}", a, m))
    src = ", ".join(f"{k} {v:.1f} %" for k, v in s["source_ceiling"].items())
    lost = a["n_returned"] == 0
    stages = " -> ".join(f"{v:.1f}" for v in s["ceiling_by_stage"])
    j = meta["spec"]
    best = ", ".join(f"{k} {v}" for k, v in s["best_source"].items())
    return (
        f"# How many balls can the arm return at all (issue 11)\n\n"
        f"{meta['balls']} validation balls (seed {meta['seed']}, stream `validation`), K = "
        f"{meta['k']} actions per ball ({meta['counts']}), world `{meta['world']}`, torch "
        f"backend, target at the centre; code `{meta['code']}`, wall time "
        f"{meta['wall_s']:.0f} s.\n\n"
        + _table(hdr, rows)
        + f"\n\n(95 % Wilson intervals in brackets; sigma and mb_outcome of the model-based "
        f"agent's own action; repeatable: the best action returns the ball again in "
        f"{meta['repeats']} fresh envs and other batch orders; robust: it returns in at least "
        f"half of {j['robust']} copies jittered by up to +-{100 * j['jitter_pos']:g} cm, "
        f"+-{j['jitter_rpy_deg']:g} deg, +-{j['jitter_vel']:g} m/s, "
        f"+-{1000 * j['jitter_time']:g} ms.)\n\nCeiling after the first stage, then after "
        f"each refinement round, then with the box and deep searches [%]: {stages}. "
        f"Ceiling of each source alone: {src}. "
        f"Best action (closest to the target) from: {best}. Median returning actions per ball: "
        f"{s['returning_actions_median']:.0f} of {meta['k']}; mean distance of the best "
        f"actions {s['best_distance_cm']:.1f} cm. Of the {int(lost.sum())} balls no action "
        f"returns, {_pct(a['any_hit'][lost])} % are hit by one.\n"
    )


def write(out: Path, a: dict[str, np.ndarray], meta: dict[str, Any]) -> None:
    """``ceiling.md`` (:func:`report`) and ``ceiling.json`` (meta, :func:`summary`, and the
    per-ball arrays, one line each) into the folder ``out``."""
    out.mkdir(parents=True, exist_ok=True)
    (out / "ceiling.md").write_text(report(a, meta))
    head = json.dumps(dict(meta=meta, summary=summary(a)), indent=1)[:-2]
    rounded = {k: v.round(6) if v.dtype.kind == "f" else v for k, v in a.items() if k != "k"}
    balls = ",\n".join(f"  {json.dumps(k)}: {json.dumps(v.tolist())}" for k, v in rounded.items())
    (out / "ceiling.json").write_text(f'{head},\n "per_ball": {{\n{balls}\n }}\n}}\n')


def _pair(text: str) -> tuple[float, float]:
    try:
        dx, dy = (float(v) for v in text.split(","))
    except ValueError as err:
        raise ValueError(f"--aims: expected dx,dy pairs separated by ';', got {text!r}") from err
    return dx, dy


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--balls", type=int, default=100)
    parser.add_argument("--batch", type=int, default=100, help="balls per validation batch")
    parser.add_argument("--seed", type=int, default=7, help="validation balls (never 2024)")
    parser.add_argument("--world", default="default", help="conf/env/<world>.yaml")
    for f in fields(CandidateSpec):
        name, help_ = "--" + f.name.replace("_", "-"), f.metadata["help"]
        if f.type in ("int", "float"):
            parser.add_argument(name, type=int if f.type == "int" else float, default=f.default,
                                help=help_)  # fmt: skip
    parser.add_argument("--flight-times", default="0.4,0.5,0.6,0.7,0.8", help="T_tgt [s]")
    parser.add_argument("--aims", default="0,0;0,0.3;0,-0.3", help="dx,dy;... [m]")
    parser.add_argument("--repeats", type=int, default=2, help="fresh replays of the best")
    parser.add_argument("--chunk", type=int, default=4096, help="rows per env step")
    parser.add_argument("--oracle-seed", type=int, default=0, help="perturbations, uniform")
    parser.add_argument("--out", default=None, help="folder for ceiling.md / ceiling.json")
    args = parser.parse_args()
    if args.seed == 2024:
        parser.error("--seed: 2024 is the evaluation seed; the oracle plays validation balls")
    torch.set_num_threads(1)
    spec = CandidateSpec(
        flight_times=tuple(float(x) for x in args.flight_times.split(",") if x),
        aims=tuple(_pair(a) for a in args.aims.split(";") if a),
        **{
            f.name: getattr(args, f.name)
            for f in fields(CandidateSpec)
            if f.type in ("int", "float")
        },
    )
    code = code_version()  # what runs: before any later edit of the tree
    t0 = time.perf_counter()
    a = run(args.balls, args.batch, args.seed, spec, args.repeats, args.chunk,
            args.oracle_seed, args.world)  # fmt: skip
    meta = dict(balls=args.balls, batch=args.batch, seed=args.seed, world=args.world,
                k=spec.k, counts=spec.counts, spec=asdict(spec), repeats=args.repeats,
                oracle_seed=args.oracle_seed, code=code,
                wall_s=time.perf_counter() - t0)  # fmt: skip
    text = report(a, meta)
    print("\n" + text)
    if args.out:
        write(Path(args.out), a, meta)


if __name__ == "__main__":
    main()
