"""Fit the torch backend's racket law to PyBullet's own contacts and check it (issue 11).

    python experiments/fit_contact.py                       # conf/fit_contact.yaml
    python experiments/fit_contact.py batches=2 replay_batches=1 out=results/contact_fit_small

1. Contacts: the model-based agents of ``agents`` (the Table III rows' agents) play
   ``batches`` env steps each on the env's own training launches in PyBullet with
   ``contact: engine``; :attr:`PyBulletSimulator.contacts` records each racket contact (the
   ball's velocity and spin before, its velocity after, the racket frame and contact-point
   velocity; :mod:`ttrl.envs.contact_fit`).
2. Fit on the even env steps' contacts, check on the odd ones': eq. (2) spinless
   (``k_racket`` tangential and normal: what the torch backend applies to a ball launched
   without spin) and the friction contact with the engine's incoming spin (``k_racket``
   and ``racket_friction``), on all contacts and on the face contacts (the rim's contact
   normal is not the face's); ``scipy.optimize.least_squares``, standard errors from the
   Jacobian, held-out residual rms, per-component bias with a 95 % interval, paired t and
   Wilcoxon tests.
3. End to end on the held-out steps: the same episodes (same launches, the engine run's
   actions) in the torch backend with the default racket law and with the fitted spinless
   law against PyBullet engine: hit / return agreement (exact McNemar tests on the
   discordant pairs), landing distances of balls both return, two-sample
   Kolmogorov-Smirnov tests on the landing x, y; and the racket law alone: the engine's own
   contacts given each law's outgoing velocity and flown on by the torch backend's flight.

Writes ``<out>/contact_fit.json``, ``<out>/contact_fit.md`` and, with ``world`` set, the
fitted spinless law as the named torch world ``conf/env/<world>.yaml`` (``env=<world>``).
"""

from __future__ import annotations

import sys

import hydra
from omegaconf import DictConfig, OmegaConf

from ttrl.config import conf_dir
from ttrl.training.store import register

register()


def _agreement(a, b) -> dict:
    """Paired outcomes ``a, b [N]`` (bool arrays): rates, agreement and an exact McNemar test
    (binomial test on the discordant pairs)."""
    import numpy as np
    from scipy import stats

    a, b = np.asarray(a, bool), np.asarray(b, bool)
    n01, n10 = int((~a & b).sum()), int((a & ~b).sum())
    p = float(stats.binomtest(n10, n01 + n10, 0.5).pvalue) if n01 + n10 else 1.0
    return {
        "rate_a": float(a.mean()),
        "rate_b": float(b.mean()),
        "agree": float((a == b).mean()),
        "a_only": n10,
        "b_only": n01,
        "mcnemar_p": p,
    }


def _landing(eng: dict, other: dict) -> dict:
    """Landing points of the returned balls: paired distance where both return, and
    two-sample KS tests on x and y."""
    import numpy as np
    from scipy import stats

    both = eng["returned"] & other["returned"]
    d = np.linalg.norm(eng["landing"][both] - other["landing"][both], axis=-1)
    le, lo = eng["landing"][eng["returned"]], other["landing"][other["returned"]]
    out = {
        "both_returned": int(both.sum()),
        "distance_m": {
            "median": float(np.median(d)) if d.size else None,
            "p90": float(np.percentile(d, 90)) if d.size else None,
            "mean": float(d.mean()) if d.size else None,
        },
        "mean_landing_engine": le.mean(0).tolist() if len(le) else None,
        "mean_landing_other": lo.mean(0).tolist() if len(lo) else None,
    }
    for i, ax in enumerate("xy"):
        if len(le) and len(lo):
            ks = stats.ks_2samp(le[:, i], lo[:, i])
            out[f"ks_{ax}"] = {"statistic": float(ks.statistic), "p": float(ks.pvalue)}
    return out


def _contact_only(problem, model, kept: list, laws: dict) -> dict:
    """The racket law alone: the engine episodes' own contacts (incoming ball, racket) get
    each law's outgoing velocity (None: the engine's own) and fly on by the torch backend's
    flight after a hit (:meth:`TorchSimulator.after_hit`); their returns and landing points
    against the engine's. The table bounce and the contact search play no part."""
    import numpy as np
    import torch

    from ttrl.envs.contact_fit import Contacts
    from ttrl.envs.torch_sim import TorchSimulator

    recs, eng_ret, eng_land = [], [], []
    for k in kept:
        for i, rec in sorted(k["contacts"].items()):
            recs.append(rec)
            eng_ret.append(bool(k["returned"][i]))
            eng_land.append(k["landing"][i])
    if not recs:
        return {}
    c = Contacts(
        np.stack([r.vel_in for r in recs]), np.stack([r.vel_out for r in recs]),
        np.stack([r.spin_in for r in recs]), np.stack([r.racket_vel for r in recs]),
        np.stack([r.rot for r in recs]),
    )  # fmt: skip
    sim = TorchSimulator(problem.arm, model, problem.env_config)
    # Flown on from where and when the outgoing velocity holds (engine: the end of the
    # contact's last step).
    pos = torch.as_tensor(np.stack([r.pos_out for r in recs]))
    t_hit = torch.as_tensor([r.time_out for r in recs], dtype=torch.float64)
    eng = {"returned": np.asarray(eng_ret), "landing": np.stack(eng_land)}
    out: dict = {"contacts": len(recs)}
    for name, law in laws.items():
        vel = c.vel_out if law is None else law.predict(c, model)
        o = sim.after_hit(pos, torch.as_tensor(vel), t_hit)
        oth = {"returned": o.returned.numpy(), "landing": o.landing_pos.numpy()}
        out[name] = {
            "returned": _agreement(eng["returned"], oth["returned"]),
            "landing": _landing(eng, oth),
        }
    return out


def _check(cfg: dict) -> None:
    """The settings ``run`` needs, checked before any collection: ValueError naming the
    field."""
    for name in ("batches", "replay_batches"):
        v = cfg.get(name)
        if isinstance(v, bool) or not isinstance(v, int):
            raise ValueError(f"{name}: expected an int, got {v!r}")
    if cfg["batches"] < 2:
        raise ValueError(
            f"batches: need at least 2 per agent (even ones fitted, odd held out), "
            f"got {cfg['batches']}"
        )
    odd = cfg["batches"] // 2
    if not 1 <= cfg["replay_batches"] <= odd:
        raise ValueError(
            f"replay_batches: expected 1 to {odd} (the held-out odd batches of "
            f"batches={cfg['batches']}), got {cfg['replay_batches']}"
        )


def run(cfg: dict) -> dict:
    """Collect, fit, check (module docstring); returns the report."""
    import math
    import time

    import numpy as np
    import torch

    from ttrl.envs import TableTennisEnv
    from ttrl.envs.contact_fit import (
        ContactLaw,
        Contacts,
        collect_contacts,
        compare,
        fit_contact_law,
        step_seed,
    )
    from ttrl.physics import BallModel
    from ttrl.training.problem import TableTennisProblem, plain
    from ttrl.training.store import compose

    _check(cfg)
    t0 = time.time()
    batch, seed = int(cfg["batch"]), int(cfg["seed"])
    fit_parts, held_parts, episodes = [], [], []
    for a_i, agent in enumerate(cfg["agents"]):
        over = [f"agent={agent}", "env.backend=pybullet", "env.contact=engine", *cfg["overrides"]]
        full = plain(compose("config", over))
        problem = TableTennisProblem(full["agent"], full["env"], full.get("robot"))
        env = problem.make_env(batch, seed, evaluation=False)
        base = env.base_env if hasattr(env, "base_env") else env
        policy = problem.make_model_based(env)
        kept: list = []

        def keep(b: int, td, kept=kept, sim=base.simulator) -> None:
            info = td["next", "info"]
            kept.append(
                {
                    "batch": b,
                    "action": td["action"].clone(),
                    "hit": info["hit"].squeeze(-1).numpy().copy(),
                    "returned": info["returned"].squeeze(-1).numpy().copy(),
                    "landing": info["landing_pos"].double().numpy().copy(),
                    "contacts": dict(sim.contacts),
                }
            )

        c, rows_of = collect_contacts(env, policy, cfg["batches"], seed + a_i, keep)
        # Fit on the even batches, check on the odd ones (contacts and episodes held out).
        start = 0
        for b, size in enumerate(r.size for r in rows_of):
            if size:
                part = c.index(slice(start, start + size))
                (fit_parts if b % 2 == 0 else held_parts).append(part)
            start += size
        held_eps = [k for k in kept if k["batch"] % 2 == 1][: cfg["replay_batches"]]
        episodes.append((agent, seed + a_i, problem, held_eps))
        radius = base.arm.racket_radius
        truth = base.ball_model
        env.close()
    if not fit_parts or not held_parts:
        raise ValueError("agents: hit no ball in the even (fitted) or odd (held-out) batches")
    fit_half, held = Contacts.cat(fit_parts), Contacts.cat(held_parts)
    contacts = Contacts.cat([fit_half, held])
    t_collect = time.time() - t0
    report: dict = {
        "command": "python experiments/fit_contact.py " + " ".join(cfg.get("argv", [])),
        "contacts": len(contacts),
        "fit_half": len(fit_half),
        "held_out": len(held),
        "face_share": float(contacts.on_face(radius).mean()),
        "engine": {
            "pybullet_racket_friction": problem.env_config.pybullet.racket_friction,
            "restitution": abs(truth.k_racket[2]),
        },
        "default_law": {  # racket_friction None: no cap (inf), as Fit.to_dict
            "k_racket": list(truth.k_racket),
            "racket_friction": (
                truth.racket_friction if math.isfinite(truth.racket_friction) else None
            ),
        },
        "fits": {},
    }
    rel_in, _ = contacts.relative()
    face = contacts.on_face(radius)
    imp = contacts.impulse_ratio()
    report["friction_needed_face"] = {
        "median": float(np.median(imp[face])),
        "p99": float(np.percentile(imp[face], 99)),
        "max": float(imp[face].max()),
    }
    report["incoming"] = {
        "rel_normal_speed_m_s_p5_p50_p95": np.percentile(-rel_in[:, 2], [5, 50, 95]).tolist(),
        "rel_tangential_speed_m_s_p5_p50_p95": np.percentile(
            np.linalg.norm(rel_in[:, :2], axis=-1), [5, 50, 95]
        ).tolist(),
        "spin_rad_s_p5_p50_p95": np.percentile(
            np.linalg.norm(contacts.spin_in, axis=-1), [5, 50, 95]
        ).tolist(),
    }
    default = ContactLaw.of(truth, use_spin=False)
    held_face = held.index(held.on_face(radius))
    report["default_held_out"] = {
        "all": compare(default, held),
        "face": compare(default, held_face),
    }
    laws = {}
    for name, law, use_spin, subset in (
        ("spinless_all", "restitution", False, "all"),
        ("spinless_face", "restitution", False, "face"),
        ("friction_spin_all", "friction", True, "all"),
        ("friction_spin_face", "friction", True, "face"),
    ):
        data = fit_half if subset == "all" else fit_half.index(fit_half.on_face(radius))
        f = fit_contact_law(data, law, use_spin)
        laws[name] = f.law
        report["fits"][name] = {
            "law": law,
            "use_spin": use_spin,
            "subset": subset,
            "fit": f.to_dict(),
            "held_out": {"all": compare(f.law, held), "face": compare(f.law, held_face)},
        }
    # The agents' racket model (the identified world model) against the engine's contacts.
    mb = plain(compose("config", ["agent=model_based"]))["agent"]
    wm = (mb.get("world_model") or {}).get("ball") or {}
    if "k_racket" in wm:
        k = [float(v) for v in wm["k_racket"]]
        agent_law = ContactLaw.of(BallModel(k_racket=tuple(k)), use_spin=False)
        report["agent_racket_model"] = {
            "k_racket": k,
            "held_out": {"all": compare(agent_law, held), "face": compare(agent_law, held_face)},
        }
    # End to end: replay the engine episodes' actions in the torch backend.
    fitted = laws["spinless_all"]
    contact_laws = {
        "engine_out": None,
        "default": default,
        "spinless_all": fitted,
        "friction_spin_face": laws["friction_spin_face"],
    }
    e2e: dict = {}
    for agent, a_seed, problem, kept in episodes:
        worlds = {
            "torch_default": default,
            "torch_fitted": fitted,
        }
        eng = {k: np.concatenate([b[k] for b in kept]) for k in ("hit", "returned", "landing")}
        rows: dict = {"episodes": int(eng["hit"].shape[0])}
        for wname, law in worlds.items():
            env_cfg = dict(problem.env_settings(False))
            env_cfg["backend"], env_cfg["contact"] = "torch", "analytic"
            ball = dict(env_cfg.get("ball") or {})
            ball["k_racket"] = list(law.k_racket)
            env_cfg["ball"] = ball
            env = TableTennisEnv(env_cfg, batch_size=batch, seed=a_seed, arm=problem.arm)
            got = []
            for rec in kept:
                env.set_seed(step_seed(a_seed, rec["batch"]))  # collect_contacts' balls
                td = env.reset()
                td["action"] = rec["action"]
                info = env.step(td)["next", "info"]
                got.append(
                    {
                        "hit": info["hit"].squeeze(-1).numpy(),
                        "returned": info["returned"].squeeze(-1).numpy(),
                        "landing": info["landing_pos"].double().numpy(),
                    }
                )
            env.close()
            oth = {k: np.concatenate([g[k] for g in got]) for k in ("hit", "returned", "landing")}
            rows[wname] = {
                "hit": _agreement(eng["hit"], oth["hit"]),
                "returned": _agreement(eng["returned"], oth["returned"]),
                "landing": _landing(eng, oth),
            }
        rows["contact_only"] = _contact_only(problem, truth, kept, contact_laws)
        e2e[agent] = rows
    report["end_to_end"] = e2e
    report["wall_time_s"] = {"collect": t_collect, "total": time.time() - t0}
    report["torch_threads"] = torch.get_num_threads()
    return report


def markdown(r: dict) -> str:
    """A short summary of the report."""

    def pm(fit: dict, k: str) -> str:
        s = fit["std"][k]
        return (
            f"{fit['params'][k]:.4f} ± {s:.4f}"
            if s is not None
            else f"{fit['params'][k]:.4f} (not identified)"
        )

    lines = [
        "# Torch racket law fitted to PyBullet's engine contacts (issue 11)",
        "",
        f"`{r['command']}`: {r['contacts']} contacts ({100 * r['face_share']:.1f} % on the face), "
        f"fit on {r['fit_half']}, checked on {r['held_out']}; {r['wall_time_s']['total']:.0f} s.",
        "",
        "| law | fitted on | k_t | k_n | held-out rms, racket frame (t_x, t_y, n) [m/s]: all"
        " | face |",
        "|---|---|---|---|---|---|",
    ]
    d = r["default_held_out"]
    fmt = lambda v: "(" + ", ".join(f"{x:.3f}" for x in v) + ")"  # noqa: E731
    lines.append(
        f"| default eq. 2 {tuple(r['default_law']['k_racket'])} | - | - | - | "
        f"{fmt(d['all']['racket_frame']['rms'])} | {fmt(d['face']['racket_frame']['rms'])} |"
    )
    for name, f in r["fits"].items():
        fit = f["fit"]
        lines.append(
            f"| {name} | {f['subset']} | {pm(fit, 'k_tangential')} | {pm(fit, 'k_normal')} | "
            f"{fmt(f['held_out']['all']['racket_frame']['rms'])} | "
            f"{fmt(f['held_out']['face']['racket_frame']['rms'])} |"
        )
    if "agent_racket_model" in r:
        a = r["agent_racket_model"]
        lines.append(
            f"| agents' identified K_r {tuple(round(x, 4) for x in a['k_racket'])} | - | - | - | "
            f"{fmt(a['held_out']['all']['racket_frame']['rms'])} | "
            f"{fmt(a['held_out']['face']['racket_frame']['rms'])} |"
        )
    fn = r["friction_needed_face"]
    lines += [
        "",
        f"Friction needed by the face contacts (tangential over normal impulse): median "
        f"{fn['median']:.3f}, p99 {fn['p99']:.3f}, max {fn['max']:.3f} (engine mu "
        f"{r['engine']['pybullet_racket_friction']}).",
        "",
        "End to end (same launches and actions; engine vs torch):",
        "",
        "| agent | world | episodes | hit engine / torch | return engine / torch | return agree"
        " | McNemar p | landing median / p90 [cm] | KS p (x, y) |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for agent, rows in r["end_to_end"].items():
        for w in ("torch_default", "torch_fitted"):
            x = rows[w]
            ld = x["landing"]["distance_m"]
            ks = [x["landing"].get(f"ks_{a}", {}).get("p") for a in "xy"]
            ks_s = ", ".join("-" if p is None else f"{p:.3g}" for p in ks)
            lines.append(
                f"| {agent} | {w} | {rows['episodes']} | {100 * x['hit']['rate_a']:.1f} / "
                f"{100 * x['hit']['rate_b']:.1f} | {100 * x['returned']['rate_a']:.1f} / "
                f"{100 * x['returned']['rate_b']:.1f} | {100 * x['returned']['agree']:.1f} % | "
                f"{x['returned']['mcnemar_p']:.3g} | "
                f"{100 * (ld['median'] or 0):.1f} / {100 * (ld['p90'] or 0):.1f} | "
                f"{ks_s} |"
            )
    lines += [
        "",
        "The racket law alone (held-out engine contacts, each law's outgoing velocity flown on"
        " by the torch flight; `engine_out`: the engine's own outgoing velocity):",
        "",
        "| agent | law | contacts | return engine / law | return agree | landing median / p90"
        " [cm] |",
        "|---|---|---|---|---|---|",
    ]
    for agent, rows in r["end_to_end"].items():
        co = rows.get("contact_only") or {}
        for name, x in co.items():
            if name == "contacts":
                continue
            ld = x["landing"]["distance_m"]
            lines.append(
                f"| {agent} | {name} | {co['contacts']} | {100 * x['returned']['rate_a']:.1f} / "
                f"{100 * x['returned']['rate_b']:.1f} | {100 * x['returned']['agree']:.1f} % | "
                f"{100 * (ld['median'] or 0):.1f} / {100 * (ld['p90'] or 0):.1f} |"
            )
    return "\n".join(lines) + "\n"


@hydra.main(version_base="1.3", config_path=str(conf_dir()), config_name="fit_contact")
def main(cfg: DictConfig) -> None:
    import json
    from pathlib import Path

    import torch

    torch.set_num_threads(1)
    plain_cfg = OmegaConf.to_container(cfg, resolve=True)
    assert isinstance(plain_cfg, dict)
    plain_cfg["argv"] = sys.argv[1:]
    report = run(plain_cfg)
    out = Path(str(cfg.out))
    out.mkdir(parents=True, exist_ok=True)
    (out / "contact_fit.json").write_text(json.dumps(report, indent=1))
    (out / "contact_fit.md").write_text(markdown(report))
    print(markdown(report))
    print(f"written: {out}/contact_fit.json, contact_fit.md")
    if cfg.world:  # the fitted spinless law as a named torch world (conf/env/<world>.yaml)
        fit = report["fits"]["spinless_all"]["fit"]
        path = conf_dir() / "env" / f"{cfg.world}.yaml"
        header = (
            "# The torch backend with its racket law fitted to PyBullet's engine contacts\n"
            "# (issue 11): eq. (2)'s k_racket by least squares on the outgoing velocities of the\n"
            "# model-based agents' contacts in PyBullet with `contact: engine`, the ball taken as\n"
            "# spinless as the torch backend sees it; written by experiments/fit_contact.py\n"
            "# (results/contact_fit/). Regenerate, don't edit. env=" + str(cfg.world) + "\n"
        )
        body = {
            "defaults": ["default", "_self_"],
            "ball": {"k_racket": [round(float(v), 4) for v in fit["k_racket"]]},
        }
        path.write_text(header + OmegaConf.to_yaml(OmegaConf.create(body)))
        print(f"written: {path}")


if __name__ == "__main__":
    main()
