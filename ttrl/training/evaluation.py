"""Evaluation protocol (section V-A-2) and its statistics.

Batched deterministic rollouts of single-step episodes; hit rate and return rate with
Wilson score intervals, mean landing distance of returned balls with a Student-t interval,
and the longest rally (Table IV): the most consecutive returns in the evaluation sequence.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch
from tensordict import TensorDictBase
from torchrl.envs import EnvBase
from torchrl.envs.utils import ExplorationType, set_exploration_type

from ttrl.training.stats import t_interval, wilson_interval


@dataclass
class EvalResult:
    """Outcome of an evaluation run; rates in [0, 1], distances in m.

    ``distance_*`` are over returned balls only (the paper's d-bar); ``longest_rally`` is
    the most consecutive returned balls in the evaluation order (Table IV's "longest
    rally"); ``rewards`` holds the mean of each reward term and of the total.
    """

    episodes: int
    hits: int
    returns: int
    hit_rate: float
    hit_ci: tuple[float, float]
    return_rate: float
    return_ci: tuple[float, float]
    distance_mean: float
    distance_ci: tuple[float, float]
    sigma_mean: float
    feasible_rate: float
    longest_rally: int = 0
    rewards: dict[str, float] = field(default_factory=dict)
    meta: dict[str, Any] = field(default_factory=dict)

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready dict (NaN -> None)."""

        def clean(x: Any) -> Any:
            if isinstance(x, float) and not math.isfinite(x):
                return None
            if isinstance(x, tuple | list):
                return [clean(v) for v in x]
            if isinstance(x, dict):
                return {k: clean(v) for k, v in x.items()}
            return x

        return clean(asdict(self))

    def table(self, title: str = "evaluation") -> str:
        """The results as a small text table (percent and cm, as Table III)."""

        def pct(r: float, ci: tuple[float, float]) -> str:
            return f"{100 * r:5.1f} %  [{100 * ci[0]:5.1f}, {100 * ci[1]:5.1f}]"

        d = self.distance_mean
        dist = (
            "   n/a"
            if not math.isfinite(d)
            else (
                f"{100 * d:5.1f} cm [{100 * self.distance_ci[0]:5.1f}, "
                f"{100 * self.distance_ci[1]:5.1f}]"
                if math.isfinite(self.distance_ci[0])
                else f"{100 * d:5.1f} cm"
            )
        )
        rows = [
            f"{title} ({self.episodes} episodes, 95 % CI)",
            f"  hit rate       {pct(self.hit_rate, self.hit_ci)}",
            f"  return rate    {pct(self.return_rate, self.return_ci)}",
            f"  mean distance  {dist}   (returned balls)",
            f"  feasible plans {100 * self.feasible_rate:5.1f} %"
            f"   mean sigma {self.sigma_mean:.3f}",
            f"  longest rally  {self.longest_rally} consecutive returns",
        ]
        return "\n".join(rows)


def longest_run(flags: np.ndarray) -> int:
    """The most consecutive true entries of the 1-D ``flags`` (0 for none): the longest
    rally of a sequence of ``returned`` flags in the order the balls were played."""
    f = np.asarray(flags, dtype=bool).reshape(-1)
    if not f.any():
        return 0
    # The changes of the zero-padded sequence alternate: a run's start, then its end.
    edges = np.flatnonzero(np.diff(np.concatenate(([0], f.astype(np.int8), [0]))))
    return int((edges[1::2] - edges[::2]).max())


def summarise(info: dict[str, np.ndarray], meta: dict[str, Any] | None = None) -> EvalResult:
    """EvalResult from per-episode arrays ``hit``, ``returned``, ``distance``, ``sigma``,
    ``feasible`` and reward terms ``r_*`` / ``reward``."""
    n = int(info["reward"].size)
    none = np.zeros(n, dtype=bool)
    hit = info["hit"].astype(bool) if "hit" in info else none
    ret = info["returned"].astype(bool) if "returned" in info else none
    dist = info["distance"][ret] if "distance" in info else np.zeros(0)
    rewards = {k: float(np.mean(v)) for k, v in info.items() if k.startswith("r_") or k == "reward"}
    return EvalResult(
        episodes=n,
        hits=int(hit.sum()),
        returns=int(ret.sum()),
        hit_rate=float(hit.mean()) if n else math.nan,
        hit_ci=wilson_interval(int(hit.sum()), n),
        return_rate=float(ret.mean()) if n else math.nan,
        return_ci=wilson_interval(int(ret.sum()), n),
        distance_mean=float(dist.mean()) if dist.size else math.nan,
        distance_ci=t_interval(dist),
        sigma_mean=float(np.mean(info["sigma"])) if "sigma" in info else math.nan,
        feasible_rate=float(np.mean(info["feasible"])) if "feasible" in info else math.nan,
        longest_rally=longest_run(ret),
        rewards=rewards,
        meta=dict(meta or {}),
    )


# Columns of the per-episode file (in this order where present; read by training.aggregate).
EPISODE_COLUMNS = ("hit", "returned", "feasible", "distance", "sigma", "reward")


def write_episodes(path: str | Path, arrays: dict[str, np.ndarray]) -> Path:
    """The evaluation's balls one per line, in the order they were played (``episode``,
    then :data:`EPISODE_COLUMNS` where present: 0/1 flags, distance [m], sigma, reward),
    as CSV: what a per-ball study (Fig. 6's sigma bins, the rally) reads back."""
    import csv

    path = Path(path)
    cols = [k for k in EPISODE_COLUMNS if k in arrays]
    n = len(arrays["reward"])
    path.parent.mkdir(parents=True, exist_ok=True)
    with path.open("w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["episode", *cols])
        for i in range(n):
            row: list[Any] = [i]
            for k in cols:
                v = float(arrays[k][i])
                row.append(int(v) if k in ("hit", "returned", "feasible") else f"{v:.6g}")
            w.writerow(row)
    return path


def episode_arrays(
    td: TensorDictBase, info_keys: Sequence[str] = (), keys: Sequence[str] = ()
) -> dict[str, np.ndarray]:
    """Per-episode arrays from a step's output (``TableTennisEnv`` info, or just the reward);
    ``info_keys``: more ``info`` entries to take (e.g. ``plan_reason``), ``keys``: entries of
    the step's root (what the policy wrote, e.g. ``mb_outcome``)."""
    nxt = td.get("next")
    out = {"reward": nxt.get("reward").reshape(-1).float().cpu().numpy()}
    info = nxt.get("info", None)
    if info is not None:
        for k in (
            "hit",
            "returned",
            "feasible",
            "distance",
            "sigma",
            "net_height",
            "r_hit",
            "r_net",
            "r_height",
            "r_land",
            "r_distance",
            *info_keys,
        ):
            if k in info.keys():
                out[k] = info.get(k).reshape(-1).float().cpu().numpy()
    for k in keys:
        out[k] = td.get(k).reshape(-1).float().cpu().numpy()
    return out


def rollout_batches(
    env: EnvBase,
    policy: Callable[[TensorDictBase], TensorDictBase],
    episodes: int,
    seed: int,
    progress: bool = False,
    desc: str = "evaluate",
    stream: str = "eval",
    info_keys: Sequence[str] = (),
    keys: Sequence[str] = (),
) -> dict[str, np.ndarray]:
    """Run ``episodes`` single-step episodes in batches of ``env.batch_size``, deterministic
    policy; batch i uses env seed ``batch_seed(seed, i, stream)`` (evaluation balls by
    default; ``"validation"`` for a validation set). Returns concatenated arrays
    (:func:`episode_arrays`, with its ``info_keys`` and ``keys``)."""
    from tqdm import tqdm

    n = env.batch_size.numel()
    chunks: list[dict[str, np.ndarray]] = []
    done = 0
    bar = tqdm(total=episodes, desc=desc, unit="ep", disable=not progress, leave=False)
    with torch.no_grad(), set_exploration_type(ExplorationType.DETERMINISTIC):
        i = 0
        while done < episodes:
            env.set_seed(batch_seed(seed, i, stream))
            td = env.step(policy(env.reset()))
            arr = episode_arrays(td, info_keys, keys)
            take = min(n, episodes - done)
            chunks.append({k: v[:take] for k, v in arr.items()})
            done += take
            bar.update(take)
            i += 1
    bar.close()
    keys = chunks[0].keys()
    return {k: np.concatenate([c[k] for c in chunks]) for k in keys}


# Ball streams: the two lowest bits of every env seed (see :func:`batch_seed`).
STREAMS = {"train": 0, "eval": 1, "validation": 2}


def batch_seed(seed: int, index: int, stream: str = "train") -> int:
    """Env seed of batch ``index`` of ``stream`` in a run seeded with ``seed`` (62 bits).

    torch's CPU generator keeps only the low 32 bits of a seed (``manual_seed(s)`` and
    ``manual_seed(s + 2**32)`` draw the same numbers), so the stream is written into the two
    lowest bits: a training batch, an evaluation batch and a validation batch never start
    from the same generator state, whatever the seeds and indices (a run trained with
    ``seed`` = ``eval_seed`` still never sees an evaluation ball). The other bits hash
    ``(seed, index, stream)`` (numpy's ``SeedSequence``), so batches are independent.
    """
    if stream not in STREAMS:
        raise ValueError(f"stream: expected one of {sorted(STREAMS)}, got {stream!r}")
    code = STREAMS[stream]
    h = np.random.SeedSequence([int(seed) % 2**63, int(index), code]).generate_state(1, np.uint64)[
        0
    ] >> np.uint64(2)
    return int(h) & ~3 | code
