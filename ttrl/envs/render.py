"""Pictures and videos of episodes.

- :func:`plot_episode`: one episode as in the paper's Fig. 5 (actual ball path, estimated
  path, predicted hitting point, planned racket path), side and top views, matplotlib.
- :func:`record_video`: an mp4 of one episode replayed in the PyBullet world
  (``getCameraImage`` with the TINY renderer, ``cv2.VideoWriter``).

Both read the env's last step (:attr:`TableTennisEnv.last_step`), so call them after
``env.step``.
"""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path
from typing import Any

import numpy as np
import torch

from ttrl.envs.env import StepRecord, TableTennisEnv
from ttrl.envs.tracking import track
from ttrl.physics import predict


def _record(env: TableTennisEnv) -> StepRecord:
    if env.last_step is None:
        raise ValueError("env: no step recorded yet; call env.step(...) first")
    return env.last_step


def _check_index(rec: StepRecord, index: int) -> int:
    n = rec.action.shape[0]
    if not isinstance(index, int) or not 0 <= index < n:
        raise ValueError(f"index: expected an int in [0, {n}), got {index!r}")
    return index


def episode_paths(env: TableTennisEnv, index: int = 0) -> dict[str, np.ndarray]:
    """The curves of episode ``index`` of the last step (world frame, [K, 3] arrays, m).

    Keys: ``ball`` (the simulated ball from the launch to the episode's end, from the
    backend's outcome: incoming flight up to the contact, then the flight after it, both by
    ``ttrl.physics.predict`` with the true model), ``observed`` (the noisy frames),
    ``estimated`` (the prediction from the estimated state over ``hit_point.horizon``),
    ``racket`` (the planned racket-centre path, FK of ``plan.sample``), ``hit_point``
    ([1, 3] the action's hitting position p_h: the model-based agent's predicted hitting
    point), ``target`` ([1, 3] on the table), ``ball_t`` ([K] times of the ``ball`` points
    since the launch [s]) and, if the ball was hit, ``landing`` ([1, 3]: where its flight
    after the hit ended, on the table plane; else [0, 3]).
    """
    rec = _record(env)
    i = _check_index(rec, index)
    ep, out = rec.episode, rec.outcome
    model, arm = env.ball_model, env.arm
    dt = 0.005
    t_in = float(out.hit_time[i]) if bool(out.hit[i]) else float(out.end_time[i])
    t_in = max(t_in, dt)
    inc = predict(ep.launch.pos[i : i + 1], ep.launch.vel[i : i + 1], t_in, dt, model)
    ball = [inc.pos[0]]
    times = [inc.t.to(torch.float64)]
    if bool(out.hit[i]):
        ball[0] = torch.cat([ball[0], out.hit_pos[i : i + 1].to(ball[0])], 0)
        t_hit = float(out.hit_time[i])
        times[0] = torch.cat([times[0], torch.tensor([t_hit], dtype=torch.float64)])
        t_out = max(float(out.end_time[i] - out.hit_time[i]), dt)
        post = predict(
            out.hit_pos[i : i + 1].to(ball[0]),
            out.ball_vel_out[i : i + 1].to(ball[0]),
            t_out,
            dt,
            model,
        )
        ball.append(post.pos[0])
        times.append(t_hit + post.t.to(torch.float64))
    hp = env.config.hit_point
    est = predict(
        ep.obs.est_pos[i : i + 1], ep.obs.est_vel[i : i + 1], hp["horizon"], dt, env.predictor_model
    )
    plan = rec.plan
    dur = float(plan.duration[i])
    ts = torch.linspace(0.0, max(dur, 1e-3), 200, dtype=torch.float64, device=plan.coeffs.device)
    q, _, _ = plan.sample(ts)
    racket, _ = arm.fk_world(q[i])
    z_tab = model.table.height
    target = torch.tensor([[*ep.target[i].tolist(), z_tab]], dtype=torch.float64)
    landing = (
        np.array([[*out.landing_pos[i].tolist(), z_tab]]) if bool(out.hit[i]) else np.zeros((0, 3))
    )
    return {
        "ball": torch.cat(ball, 0).cpu().numpy(),
        "ball_t": torch.cat(times).cpu().numpy(),
        "landing": landing,
        "observed": ep.obs.pos[i].cpu().numpy(),
        "estimated": est.pos[0].cpu().numpy(),
        "racket": racket.cpu().numpy(),
        "hit_point": rec.action[i : i + 1, :3].cpu().numpy(),
        "target": target.numpy(),
    }


def plot_episode(env: TableTennisEnv, index: int = 0, path: str | Path | None = None) -> Any:
    """Fig. 5 of the paper for episode ``index`` of the last step: side (x-z) and top (x-y)
    views with the table, the net, the actual ball path (green, a tick every 0.1 s since the
    launch, labelled every 0.2 s), the estimated path (yellow), the action's hitting point
    (black cross), the planned racket path (red) and, for a hit ball, its landing point
    (orange triangle); a legend on each panel.

    Returns the matplotlib Figure; saved to ``path`` when given (format from the suffix).
    """
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    curves = episode_paths(env, index)
    rec = _record(env)
    table = env.ball_model.table
    fig, (side, top) = plt.subplots(2, 1, figsize=(9, 7), gridspec_kw={"height_ratios": [1, 1.2]})
    hl, hw, zt = table.half_length, table.half_width, table.height
    side.plot([-hl, hl], [zt, zt], color="tab:blue", lw=4, label="table")
    side.plot([0, 0], [zt, zt + table.net_height], color="0.3", lw=2, label="net")
    top.add_patch(
        matplotlib.patches.Rectangle((-hl, -hw), 2 * hl, 2 * hw, color="tab:blue", alpha=0.25)
    )
    top.plot([0, 0], [-hw - 0.15, hw + 0.15], color="0.3", lw=2)
    styles = [
        ("ball", dict(color="green", lw=2, label="ball (simulated)")),
        ("estimated", dict(color="gold", lw=2, ls="--", label="ball (estimated)")),
        ("racket", dict(color="red", lw=2, label="racket (planned)")),
    ]
    for key, style in styles:
        c = curves[key]
        side.plot(c[:, 0], c[:, 2], **style)
        top.plot(c[:, 0], c[:, 1], **style)
    obs = curves["observed"]
    ball, ball_t = curves["ball"], curves["ball_t"]
    # Time marks every 0.1 s since the launch along the simulated ball path.
    marks = [int(np.argmin(np.abs(ball_t - t))) for t in np.arange(0.1, ball_t[-1], 0.1)]
    for ax, j in ((side, 2), (top, 1)):
        ax.plot(obs[:, 0], obs[:, j], "o", ms=3, color="darkgreen", label="observations")
        ax.plot(*curves["hit_point"][0, [0, j]], "kx", ms=10, mew=2, label="hitting point")
        ax.plot(
            ball[marks, 0],
            ball[marks, j],
            "|",
            ms=8,
            mew=1.5,
            color="green",
            label="ball every 0.1 s",
        )
        for k in marks[1::2]:  # every 0.2 s a label, to stay readable
            ax.annotate(
                f"{ball_t[k]:.1f}s",
                (ball[k, 0], ball[k, j]),
                textcoords="offset points",
                xytext=(0, 6),
                ha="center",
                fontsize=6,
                color="green",
            )
        if len(curves["landing"]):
            ax.plot(
                *curves["landing"][0, [0, j]], "v", ms=9, color="darkorange", label="landing point"
            )
    top.plot(*curves["target"][0, :2], "*", ms=12, color="purple", label="target")
    i = index
    out = rec.outcome
    status = (
        f"hit={bool(out.hit[i])} returned={bool(out.returned[i])} "
        f"sigma={float(rec.plan.sigma[i]):.2f} feasible={bool(rec.plan.feasible[i])}"
    )
    side.set_title(f"episode {i}: {status}")
    side.set_xlabel("x [m]")
    side.set_ylabel("z [m]")
    top.set_xlabel("x [m]")
    top.set_ylabel("y [m]")
    for ax in (side, top):
        ax.set_xlim(-1.9, 1.9)
        ax.grid(alpha=0.3)
    side.set_ylim(zt - 0.1, zt + 0.9)
    top.set_aspect("equal")
    side.legend(loc="upper right", fontsize=7, ncol=3)
    top.legend(loc="upper right", fontsize=7, ncol=2)
    fig.tight_layout()
    if path is not None:
        fig.savefig(path, dpi=120)
    return fig


def record_video(
    env: TableTennisEnv, path: str | Path, index: int = 0, playback_fps: float = 25.0
) -> int:
    """Replay episode ``index`` of the last step in the PyBullet world and write an mp4.

    The episode replays in a fresh DIRECT PyBullet world with the env's settings (contact
    mode included), whichever backend played it.
    Frames are rendered every ``1 / camera.fps`` simulated seconds with ``getCameraImage``
    (TINY renderer) and written at ``playback_fps`` (slow motion by their ratio).

    Returns the number of frames written.
    """
    import cv2
    import pybullet as pb

    from ttrl.envs.pybullet_sim import PyBulletSimulator

    rec = _record(env)
    i = _check_index(rec, index)
    # A fresh world with the scenery (the env's own simulator stays lean and fast).
    sim = PyBulletSimulator(env.arm, env.ball_model, env.config, gui=False)
    sim.enable_rendering()
    cam = env.config.pybullet.camera
    w, h = int(cam["width"]), int(cam["height"])
    view = pb.computeViewMatrixFromYawPitchRoll(
        cameraTargetPosition=[float(v) for v in cam["target"]],
        distance=float(cam["distance"]),
        yaw=float(cam["yaw_deg"]),
        pitch=float(cam["pitch_deg"]),
        roll=0.0,
        upAxisIndex=2,
    )
    proj = pb.computeProjectionMatrixFOV(fov=55.0, aspect=w / h, nearVal=0.05, farVal=12.0)
    path = Path(path)
    writer = cv2.VideoWriter(
        str(path), cv2.VideoWriter_fourcc(*"mp4v"), float(playback_fps), (w, h)
    )
    if not writer.isOpened():
        raise RuntimeError(f"cv2.VideoWriter could not open {path}")
    period = 1.0 / float(cam["fps"])
    state = {"next": 0.0, "frames": 0}

    def grab(t: float) -> None:
        if t + 1e-9 < state["next"]:
            return
        state["next"] += period
        img = sim.client.getCameraImage(w, h, view, proj, renderer=pb.ER_TINY_RENDERER)[2]
        rgb = np.asarray(img, dtype=np.uint8).reshape(h, w, 4)[..., :3]
        writer.write(cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR))
        state["frames"] += 1

    active = torch.zeros(rec.action.shape[0], dtype=torch.bool, device=rec.executed.device)
    active[i] = True
    # The whole swing (the step's motion stops at the end of play); strokes that were not
    # executed show the arm at rest.
    motion = track(
        rec.plan, rec.plan_start, env.config.tracking, velocity_limits=env.arm.velocity_limits
    )
    motion = dataclasses.replace(motion, end=torch.where(rec.executed, motion.end, motion.start))
    try:
        sim.run(rec.episode.launch, motion, active, on_step=grab)
    finally:
        writer.release()
        sim.close()
    if state["frames"] == 0 or math.isnan(state["next"]):
        raise RuntimeError("no frame was rendered")
    return int(state["frames"])
