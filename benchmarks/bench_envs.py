"""Benchmark of the table-tennis environment (issue 4), in one run:

1. Throughput: episodes per second of the PyBullet backend (one process, one thread) and of
   the torch backend (N = 1024), each a full ``reset`` + ``step`` (the action, a fixed
   heuristic stroke from ``ttrl.agents.scripted``, is computed outside the timing); the
   simulator's own share (observation + stroke execution) is timed separately, since launch,
   estimation, hit-point prediction and planning are the same batched torch code in both.
   Then the torch backend's time per batch by stage (where the rest of the time goes).
2. Backend agreement (same seed, analytic contact, the same actions from the torch env's
   observation): equal hit/return outcome over 1,000 episodes (target >= 95 %), landing
   points of balls both return, contact states.
3. The launch speed distribution (paper, V-A-2: mean 5.3 m/s, range [4.0, 7.1]).

Run: ``.venv/bin/python benchmarks/bench_envs.py`` (``--quick`` for a short run).
"""

from __future__ import annotations

import argparse
import contextlib
import time
from collections import defaultdict

import torch
from torchrl.envs import TransformedEnv

import ttrl.agents.transforms as transforms_module
import ttrl.envs.env as env_module
from ttrl.agents.scripted import scripted_action
from ttrl.agents.transforms import HitPointTransform
from ttrl.envs import TableTennisEnv
from ttrl.envs.config import EnvConfig
from ttrl.envs.launch import sample_launch
from ttrl.training.store import load_config


class _Timed:
    """Wraps a simulator's observe/run to accumulate their wall time."""

    def __init__(self, sim) -> None:
        self.sim, self.seconds = sim, 0.0

    def __getattr__(self, name):
        return getattr(self.sim, name)

    def observe(self, *a, **k):
        t = time.perf_counter()
        try:
            return self.sim.observe(*a, **k)
        finally:
            self.seconds += time.perf_counter() - t

    def run(self, *a, **k):
        t = time.perf_counter()
        try:
            return self.sim.run(*a, **k)
        finally:
            self.seconds += time.perf_counter() - t


def predicting(cfg: dict, n: int, seed: int) -> TransformedEnv:
    """The env with the model-based hitting point (``pred_*``) that the scripted stroke reads
    (computed by the env itself before it became an agent-side transform: the same work)."""
    base = TableTennisEnv(cfg, batch_size=n, seed=seed)
    return TransformedEnv(base, HitPointTransform.from_env(base))


def throughput(backend: str, n: int, repeats: int, world: str = "default") -> dict[str, float]:
    """Episodes per second of a full reset + step, and of the simulator part alone, in the
    ``conf/env/<world>.yaml`` world (``default``: the motor model, crashes and latency;
    ``ideal``: the closed-form execution)."""
    cfg = {**load_config("env", world), "backend": backend, "target": "random"}
    env = predicting(cfg, n, 0)
    timed = _Timed(env.base_env.simulator)
    env.base_env.simulator = timed
    td = env.reset()  # warm-up
    td["action"] = scripted_action(td, env.arm, env.ball_model)
    env.step(td)
    timed.seconds = 0.0
    wall = 0.0
    hits = 0.0
    for _ in range(repeats):
        t = time.perf_counter()
        td = env.reset()
        wall += time.perf_counter() - t
        td["action"] = scripted_action(td, env.arm, env.ball_model)  # the agent: not timed
        t = time.perf_counter()
        out = env.step(td)
        wall += time.perf_counter() - t
        hits += float(out["next", "info", "hit"].float().mean())
    env.close()
    episodes = n * repeats
    return {
        "episodes": episodes,
        "eps": episodes / wall,
        "sim_eps": episodes / timed.seconds,
        "hit": hits / repeats,
    }


# The stages of one reset + step, by the module and name they are called under.
_STAGES = {
    (env_module, "sample_launch"): "launch (BVP, net clearance)",
    (env_module, "observe"): "observation noise + state estimate",
    (transforms_module, "select_hit_point"): "hit-point prediction",
    (env_module, "plan_swing"): "planning (plan_swing)",
    (env_module, "track"): "tracking (executed arm motion: the motor model)",
}


@contextlib.contextmanager
def _timed_stages(env: TransformedEnv, seconds: dict[str, float]):
    """Accumulates the wall time of each stage of ``env``'s reset/step into ``seconds``."""

    def timed(label, fn):
        def call(*a, **k):
            t = time.perf_counter()
            try:
                return fn(*a, **k)
            finally:
                seconds[label] += time.perf_counter() - t

        return call

    saved = {key: getattr(*key) for key in _STAGES}
    sim = env.base_env.simulator
    saved_sim = {name: getattr(sim, name) for name in ("observe", "run")}
    try:
        for (module, name), label in _STAGES.items():
            setattr(module, name, timed(label, saved[module, name]))
        sim.observe = timed("simulator: true ball flight (reset)", saved_sim["observe"])
        sim.run = timed("simulator: stroke execution (step)", saved_sim["run"])
        crash = env.base_env.crash_check
        if crash is not None:
            crash.first_crash = timed("crash check (executed motion vs table)", crash.first_crash)
        yield
    finally:
        for (module, name), fn in saved.items():
            setattr(module, name, fn)
        del sim.observe, sim.run
        if env.base_env.crash_check is not None:
            del env.base_env.crash_check.first_crash


def stages(n: int, repeats: int) -> tuple[dict[str, float], float]:
    """Torch backend: seconds per batch of ``n`` by stage, and the whole reset + step."""
    env = predicting({"backend": "torch", "target": "random"}, n, 1)
    td = env.reset()  # warm-up
    td["action"] = scripted_action(td, env.arm, env.ball_model)
    env.step(td)
    seconds: dict[str, float] = defaultdict(float)
    wall = 0.0
    with _timed_stages(env, seconds):
        for _ in range(repeats):
            t = time.perf_counter()
            td = env.reset()
            wall += time.perf_counter() - t
            td["action"] = scripted_action(td, env.arm, env.ball_model)  # not timed
            t = time.perf_counter()
            env.step(td)
            wall += time.perf_counter() - t
    env.close()
    return {k: v / repeats for k, v in seconds.items()}, wall / repeats


def agreement(n: int, seed: int) -> dict[str, float]:
    """Torch vs PyBullet (analytic contact) on the same launches and actions."""
    envs = {
        b: predicting({"backend": b, "target": "center"}, n, seed) for b in ("torch", "pybullet")
    }
    tds = {b: e.reset() for b, e in envs.items()}
    action = scripted_action(tds["torch"], envs["torch"].arm, envs["torch"].ball_model)
    info, outcome = {}, {}
    for b, e in envs.items():
        td = tds[b].clone()
        td["action"] = action
        info[b] = e.step(td)["next", "info"]
        outcome[b] = e.last_step.outcome
        e.close()
    it, ip = info["torch"], info["pybullet"]
    same_hit = it["hit"] == ip["hit"]
    same_ret = it["returned"] == ip["returned"]
    both = (it["returned"] & ip["returned"]).squeeze(-1)
    land = (it["landing_pos"][both] - ip["landing_pos"][both]).norm(dim=-1)
    if land.numel() == 0:  # keep the statistics defined (NaN) for tiny runs
        land = torch.full((1,), float("nan"))
    ot, op = outcome["torch"], outcome["pybullet"]
    h = ot.hit & op.hit
    if not bool(h.any()):
        h = torch.ones_like(h)
    q = torch.tensor([0.5, 0.95], dtype=torch.float64)
    dt_hit = (ot.hit_time - op.hit_time)[h].abs().quantile(q)
    dv = (ot.ball_vel_out - op.ball_vel_out)[h].norm(dim=-1).quantile(q)
    obs = (tds["torch"]["ball_obs"] - tds["pybullet"]["ball_obs"]).abs().max()
    return {
        "n": n,
        "hit_torch": float(it["hit"].float().mean()),
        "hit_pb": float(ip["hit"].float().mean()),
        "ret_torch": float(it["returned"].float().mean()),
        "ret_pb": float(ip["returned"].float().mean()),
        "same_hit": float(same_hit.float().mean()),
        "same_ret": float(same_ret.float().mean()),
        "same_both": float((same_hit & same_ret).float().mean()),
        "same_term": float((it["termination"] == ip["termination"]).float().mean()),
        "land_med": float(land.median()),
        "land_p95": float(land.quantile(0.95)),
        "land_max": float(land.max()),
        "land_1cm": float((land <= 0.01).float().mean()),
        "n_land": int(both.sum()),
        "dt_med": float(dt_hit[0]),
        "dt_p95": float(dt_hit[1]),
        "dv_med": float(dv[0]),
        "dv_p95": float(dv[1]),
        "obs_max": float(obs),
    }


def launch_speeds(n: int) -> dict[str, float]:
    cfg = EnvConfig()
    launch = sample_launch(n, cfg.launch, cfg.ball_model(), torch.Generator().manual_seed(0))
    s = launch.speed
    qs = s.quantile(torch.tensor([0.01, 0.5, 0.99], dtype=s.dtype))
    return {
        "n": n,
        "mean": float(s.mean()),
        "std": float(s.std()),
        "min": float(s.min()),
        "p01": float(qs[0]),
        "median": float(qs[1]),
        "p99": float(qs[2]),
        "max": float(s.max()),
        "t_min": float(launch.bounce_time.min()),
        "t_max": float(launch.bounce_time.max()),
    }


def _table(header: list[str], rows: list[list[str]]) -> None:
    print("| " + " | ".join(header) + " |")
    print("|" + "---|" * len(header))
    for row in rows:
        print("| " + " | ".join(row) + " |")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="small sizes (CI smoke run)")
    parser.add_argument("--threads", type=int, default=1, help="torch threads (default 1)")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    n_pb, r_pb = (16, 1) if args.quick else (64, 2)
    n_t, r_t = (256, 1) if args.quick else (1024, 3)
    n_agree = 100 if args.quick else 1000

    print(f"## Throughput (torch threads: {args.threads}; the heuristic stroke is not timed)\n")
    print("World `default` (the motor model, crashes, latency) and `ideal` (`conf/env/ideal.yaml`:")
    print("the closed-form execution before issue 11), both measured in this run.\n")
    rows = []
    for world in ("ideal", "default"):
        pb = throughput("pybullet", n_pb, r_pb, world)
        tt = throughput("torch", n_t, r_t, world)
        for name, n, r in (("pybullet (1 process)", n_pb, pb), ("torch", n_t, tt)):
            rows.append([world, name, str(n), str(r["episodes"]), f"{r['eps']:.1f}",
                         f"{r['sim_eps']:.1f}", f"{r['hit']:.3f}"])  # fmt: skip
        ratio, sim_ratio = tt["eps"] / pb["eps"], tt["sim_eps"] / pb["sim_eps"]
        rows.append([world, "**ratio torch / pybullet**", "", "", f"**{ratio:.1f}x**",
                     f"**{sim_ratio:.1f}x**", ""])  # fmt: skip
    _table(
        ["world", "backend", "batch", "episodes", "episodes/s (reset + step)",
         "simulator-only episodes/s", "hit rate"],
        rows,
    )  # fmt: skip

    per, whole = stages(n_t, r_t)
    print(f"\n## Torch backend: time per batch of {n_t} by stage\n")
    rows = [[k, f"{1000 * v:.0f}", f"{100 * v / whole:.0f} %"] for k, v in per.items()]
    rest = whole - sum(per.values())
    rows.append(
        [
            "other (TensorDicts, action check, reward)",
            f"{1000 * rest:.0f}",
            f"{100 * rest / whole:.0f} %",
        ]
    )
    rows.append(["**reset + step**", f"**{1000 * whole:.0f}**", "100 %"])
    _table(["stage", "ms per batch", "share"], rows)

    a = agreement(n_agree, seed=2024)
    print(f"\n## Backend agreement ({a['n']} episodes, same seed and actions, analytic contact)\n")
    land = (
        f"median {1000 * a['land_med']:.1f} mm, p95 {1000 * a['land_p95']:.1f} mm, "
        f"max {1000 * a['land_max']:.1f} mm; {a['land_1cm']:.3f} within 1 cm"
        if a["n_land"]
        else "n/a"
    )
    _table(
        ["quantity", "torch", "pybullet", "agreement"],
        [
            [
                "hit rate",
                f"{a['hit_torch']:.3f}",
                f"{a['hit_pb']:.3f}",
                f"{a['same_hit']:.3f} equal",
            ],
            [
                "return rate",
                f"{a['ret_torch']:.3f}",
                f"{a['ret_pb']:.3f}",
                f"{a['same_ret']:.3f} equal",
            ],
            ["hit and return outcome", "", "", f"**{a['same_both']:.3f} equal** (target >= 0.95)"],
            ["termination code", "", "", f"{a['same_term']:.3f} equal"],
            [f"landing point, both returned (n={a['n_land']})", "", "", land],
            [
                "contact time",
                "",
                "",
                f"median {1000 * a['dt_med']:.2f} ms, p95 {1000 * a['dt_p95']:.2f} ms",
            ],
            [
                "ball velocity after the hit",
                "",
                "",
                f"median {a['dv_med']:.3f} m/s, p95 {a['dv_p95']:.3f} m/s",
            ],
            ["observed positions", "", "", f"max {1000 * a['obs_max']:.3f} mm"],
        ],
    )

    s = launch_speeds(1000)
    print(f"\n## Launch speed ({s['n']} launches; paper V-A-2: mean 5.3 m/s, range [4.0, 7.1])\n")
    _table(
        ["mean", "std", "min", "p01", "median", "p99", "max", "first-bounce time range"],
        [
            [f"{s[k]:.2f}" for k in ("mean", "std", "min", "p01", "median", "p99", "max")]
            + [f"[{s['t_min']:.3f}, {s['t_max']:.3f}] s"]
        ],
    )


if __name__ == "__main__":
    main()
