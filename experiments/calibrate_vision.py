"""Measure the vision pipeline on rendered frames and write the noise model that matches it.

    python experiments/calibrate_vision.py --balls 200 --out conf/env/vision_noise.yaml
    python experiments/calibrate_vision.py --part table --balls 12   # 3D error across the table

``--part noise`` (default): ``env.observation=vision`` observations of training-distribution
launches (seed 11: neither the evaluation nor the validation balls) against the simulated
ball; the per-axis error (bias, std, lag-1 correlation), the frames lost, and the initial-state
error of the paper's polynomial fit beside the Kalman tracker's; then the noise model
``vision.noise_std_xyz`` / ``vision.dropout`` with the measured values, checked by feeding
the same true positions through it, written as an env config (``env=vision_noise``).
``--part table``: whole flights from the opponent's end through the bounce, the 3D error of
every frame binned along the table. Results also as JSON (``--json``).
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import torch

from ttrl.training.cli import fail


def _stats(e: np.ndarray) -> dict[str, float]:
    n = np.linalg.norm(e, axis=-1)
    return {"median_mm": 1e3 * float(np.median(n)), "p95_mm": 1e3 * float(np.percentile(n, 95)),
            "max_mm": 1e3 * float(n.max())}  # fmt: skip


def _config(calibration: str | None):
    from dataclasses import replace

    from ttrl.envs.config import EnvConfig

    cfg = EnvConfig.default()
    return replace(cfg, stereo=replace(cfg.stereo, calibration=calibration))


def noise_part(balls: int, seed: int, calibration: str | None) -> dict:
    """The pipeline's observation errors and the fitted noise model."""
    from ttrl.envs.config import VisionConfig
    from ttrl.envs.vision_model import measure_observations, observe

    cfg = _config(calibration)
    m = measure_observations(cfg, balls, seed)
    err = m["err"].reshape(-1, 3)
    ok = np.isfinite(err).all(-1)
    err = err[ok]
    e3 = m["err"][np.isfinite(m["err"]).all(-1).all(-1)]
    lag1 = [float(np.corrcoef(e3[:, :-1, d].ravel(), e3[:, 1:, d].ravel())[0, 1]) for d in range(3)]
    std = err.std(0)
    dropout = 1.0 - float(m["accepted"]) / max(float(m["frames"]), 1.0)
    # The fitted noise model on the same true positions and times.
    vc = VisionConfig(noise_std_xyz=tuple(float(s) for s in std))
    t = torch.as_tensor(m["times"])
    model = observe(torch.as_tensor(m["true"]), t, vc, torch.Generator().manual_seed(seed))
    now = torch.as_tensor(m["true"][:, -1])
    paper = observe(
        torch.as_tensor(m["true"]), t, VisionConfig(), torch.Generator().manual_seed(seed)
    )

    def est(o) -> dict[str, float]:
        pe = (o.est_pos - now).numpy()
        return {"pos_median_mm": 1e3 * float(np.median(np.linalg.norm(pe, axis=-1)))}

    fin = np.isfinite(m["kf_vel_err"]).all(-1) & np.isfinite(m["est_vel_err"]).all(-1)

    def med(a: np.ndarray, scale: float) -> float:
        return scale * float(np.median(np.linalg.norm(a[fin], axis=-1)))

    return {
        "balls": balls,
        "seed": seed,
        "samples": int(ok.sum()),
        "error": _stats(err),
        "bias_mm": (1e3 * err.mean(0)).tolist(),
        "std_mm": (1e3 * std).tolist(),
        "lag1_correlation": lag1,
        "frames": int(m["frames"]),
        "frames_lost": dropout,
        "initial_state": {
            "polynomial_pos_median_mm": med(m["est_pos_err"], 1e3),
            "polynomial_vel_median_m_s": med(m["est_vel_err"], 1.0),
            "kalman_pos_median_mm": med(m["kf_pos_err"], 1e3),
            "kalman_vel_median_m_s": med(m["kf_vel_err"], 1.0),
        },
        "polynomial_from": {
            "vision": {"pos_median_mm": med(m["est_pos_err"], 1e3)},
            "fitted_noise_model": est(model),
            "paper_noise_model_2mm": est(paper),
        },
        "noise_std_xyz": [float(s) for s in std],
        "dropout": dropout,
    }


def table_part(balls: int, seed: int, calibration: str | None) -> dict:
    """3D error of whole rendered flights, binned along the table (x)."""
    from ttrl.envs.launch import sample_launch
    from ttrl.envs.torch_sim import TorchSimulator
    from ttrl.kinematics import Arm
    from ttrl.vision import StereoPipeline

    cfg = _config(calibration)
    model = cfg.ball_model()
    gen = torch.Generator().manual_seed(seed)
    launch = sample_launch(balls, cfg.launch, model, gen)
    sim = TorchSimulator(Arm.default(), model, cfg)
    pipe = StereoPipeline(cfg.stereo, model)
    period = 1.0 / cfg.vision.rate
    rng = np.random.default_rng(seed)
    errs, xs, lost, frames = [], [], 0, 0
    for i in range(balls):
        first, phase = rng.uniform(0.005, 0.005 + period), rng.uniform(0.0, period)
        t_a = first + period * np.arange(int(0.75 / period))
        t_b = np.maximum(first + phase - period + period * np.arange(len(t_a) + 1), 1e-4)
        e_a, e_b = pipe.exposure_times(t_a), pipe.exposure_times(t_b)
        one = torch.arange(i, i + 1)
        sub = type(launch)(
            *(getattr(launch, f)[one] for f in ("pos", "vel", "bounce_pos", "bounce_time"))
        )
        p_a = (
            sim.observe(sub, torch.as_tensor(e_a.reshape(1, -1))).numpy().reshape(e_a.shape + (3,))
        )
        p_b = (
            sim.observe(sub, torch.as_tensor(e_b.reshape(1, -1))).numpy().reshape(e_b.shape + (3,))
        )
        pipe.reseed(seed + i)
        seq = pipe.run(t_a, p_a, t_b, p_b)
        truth = sim.observe(sub, torch.as_tensor(seq.frame_times[None])).numpy()[0]
        over = np.abs(truth[:, 0]) <= 1.37  # over the table
        ok = np.isfinite(seq.frame_pos[:, 0]) & over
        frames += int(over.sum())
        lost += int((over & ~ok).sum())
        errs.append(seq.frame_pos[ok] - truth[ok])
        xs.append(truth[ok, 0])
    e, x = np.concatenate(errs), np.concatenate(xs)
    bins = {}
    for lo in np.arange(-1.5, 1.5, 0.5):
        sel = (x >= lo) & (x < lo + 0.5)
        if sel.any():
            bins[f"[{lo:+.1f}, {lo + 0.5:+.1f})"] = {"n": int(sel.sum()), **_stats(e[sel])}
    return {"balls": balls, "seed": seed, "frames": frames, "frames_lost": lost / max(frames, 1),
            "error": _stats(e), "by_x_m": bins}  # fmt: skip


def write_noise_config(path: Path, res: dict, command: str) -> None:
    """The noise model as an env config selecting ``default`` (``env=<stem>``)."""
    sx, sy, sz = (round(1e3 * s, 3) for s in res["noise_std_xyz"])
    commit = subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True,
                            text=True).stdout.strip()  # fmt: skip
    path.write_text(
        "# The torch backend's noise model calibrated to the vision pipeline\n"
        f"# (env.observation=vision on rendered frames), written by: {command}\n"
        f"# (ttrl {commit}; {res['balls']} balls, seed {res['seed']}, {res['samples']} samples).\n"
        f"# Error per axis: bias {[round(b, 3) for b in res['bias_mm']]} mm,"
        f" std {sx}/{sy}/{sz} mm,\n"
        f"# lag-1 correlation {[round(c, 2) for c in res['lag1_correlation']]} (the model's noise"
        " is independent);\n"
        f"# frames without an accepted sample: {100 * res['dropout']:.1f} %.\n"
        "defaults:\n  - default\n  - _self_\n\nvision:\n"
        f"  noise_std_xyz: [{', '.join(f'{v:.5e}' for v in res['noise_std_xyz'])}]  # m\n"
        f"  dropout: {res['dropout']:.4f}\n"
    )


def main(argv: list[str] | None = None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--part", choices=("noise", "table"), default="noise")
    ap.add_argument("--balls", type=int, default=200)
    ap.add_argument("--seed", type=int, default=11, help="launch seed (not 2024: evaluation)")
    ap.add_argument("--out", default=None, help="noise-model env config to write (--part noise)")
    ap.add_argument("--json", default=None, help="results JSON to write")
    ap.add_argument(
        "--calibration", default=None,
        help="triangulate with this calibration YAML (experiments/calibrate_cameras.py) "
        "instead of the true cameras",
    )  # fmt: skip
    args = ap.parse_args(argv)
    if args.balls < 1:
        fail(f"--balls: expected >= 1, got {args.balls}")
    torch.set_num_threads(1)
    part = noise_part if args.part == "noise" else table_part
    res = part(args.balls, args.seed, args.calibration)
    res["calibration"] = args.calibration
    print(json.dumps(res, indent=1))
    if args.json:
        Path(args.json).parent.mkdir(parents=True, exist_ok=True)
        Path(args.json).write_text(json.dumps(res, indent=1))
    if args.out and args.part == "noise":
        cmd = "python experiments/calibrate_vision.py " + " ".join(
            argv if argv is not None else sys.argv[1:]
        )
        write_noise_config(Path(args.out), res, cmd)
    return res


if __name__ == "__main__":
    main(sys.argv[1:])
