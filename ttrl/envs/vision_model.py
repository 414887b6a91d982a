"""What the vision system reports (section IV-A) and the state estimate it leads to (II-B-2).

``env.observation = noise`` (default): the simulated cameras deliver ball positions at
``vision.rate`` (63 Hz) with Gaussian noise; frames drop out at random; the first ``n_obs``
detected frames are fitted by ``ttrl.physics.estimate_state``.

``env.observation = vision`` (:class:`VisionObserver`): the two cameras' frames are rendered
from the simulator's ball and go through :class:`ttrl.vision.StereoPipeline` (detect,
match, triangulate, track); its first ``n_obs`` accepted 3D samples are fitted the same way.

Either way the stroke starts ``vision.latency`` after the last frame.
"""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass
from typing import Protocol

import numpy as np
import torch

from ttrl.envs.config import EnvConfig, VisionConfig
from ttrl.envs.launch import Launch
from ttrl.physics import BallModel, estimate_state
from ttrl.vision import StereoPipeline


@dataclass(frozen=True)
class Observation:
    """Ball observations of a batch of episodes.

    Attributes:
        times: ``[N, M]`` frame times since the launch [s], increasing per row.
        pos: ``[N, M, 3]`` observed (noisy) positions, world frame [m].
        est_pos: ``[N, 3]`` estimated position at the last frame, b_init [m].
        est_vel: ``[N, 3]`` estimated velocity at the last frame, bdot_init [m/s].
    """

    times: torch.Tensor
    pos: torch.Tensor
    est_pos: torch.Tensor
    est_vel: torch.Tensor

    @property
    def t_now(self) -> torch.Tensor:
        """``[N]`` time of the last frame since the launch: "now" of the observation [s]."""
        return self.times[:, -1]

    @property
    def relative_times(self) -> torch.Tensor:
        """``[N, M]`` frame times relative to the last frame (latest = 0, earlier < 0) [s]."""
        return self.times - self.times[:, -1:]


def frame_times(n: int, cfg: VisionConfig, generator: torch.Generator) -> torch.Tensor:
    """``[N, n_obs]`` times since the launch of the first ``n_obs`` detected frames [s].

    Frames come every ``1 / rate`` from a uniformly drawn first-frame time; each frame is
    lost with probability ``dropout`` independently. Float64 on the CPU.
    """
    m = cfg.n_obs
    period = 1.0 / cfg.rate
    lo, hi = cfg.first_frame
    first = lo + (hi - lo) * torch.rand(n, 1, generator=generator, dtype=torch.float64)
    if cfg.dropout == 0.0:
        k = torch.arange(m, dtype=torch.float64).expand(n, m)
        return first + k * period
    # Draw frames in growing chunks until every row has n_obs detections.
    n_frames = max(2 * m, int(m / (1.0 - cfg.dropout)) + 8)
    while True:
        kept = torch.rand(n, n_frames, generator=generator, dtype=torch.float64) >= cfg.dropout
        if bool((kept.sum(-1) >= m).all()):
            break
        n_frames *= 2
    # Index of the j-th kept frame: stable sort of "not kept" brings kept frames first in order.
    order = torch.argsort((~kept).to(torch.int8), dim=-1, stable=True)[:, :m]
    return first + order.to(torch.float64) * period


def observe(
    true_pos: torch.Tensor, times: torch.Tensor, cfg: VisionConfig, generator: torch.Generator
) -> Observation:
    """Noisy observations of ``true_pos [N, M, 3]`` at ``times [N, M]`` and the state estimate.

    Noise is drawn on the CPU from ``generator`` (reproducible across devices) and moved to
    ``true_pos``'s device.
    """
    noise = torch.randn(true_pos.shape, generator=generator, dtype=torch.float64)
    std: float | torch.Tensor = cfg.noise_std
    if cfg.noise_std_xyz is not None:  # per axis (the stereo pipeline's error model)
        std = torch.tensor(cfg.noise_std_xyz, dtype=true_pos.dtype, device=true_pos.device)
    obs = true_pos + std * noise.to(device=true_pos.device, dtype=true_pos.dtype)
    t = times.to(device=true_pos.device, dtype=true_pos.dtype)
    est_pos, est_vel = estimate_state(t, obs, order=cfg.order)
    return Observation(times=t, pos=obs, est_pos=est_pos, est_vel=est_vel)


class Simulated(Protocol):
    def observe(self, launch: Launch, times: torch.Tensor) -> torch.Tensor: ...


class VisionObserver:
    """``env.observation = vision``: observations from rendered frames through the stereo
    pipeline (:class:`ttrl.vision.StereoPipeline`), one ball after the other.

    Camera a's frames come every ``1 / vision.rate`` from the first-frame time drawn as in the
    noise model; camera b runs at the same rate with a phase drawn from ``stereo.phase`` (the
    cameras are not synchronised). ``n_obs + stereo.extra_frames`` frames are rendered; the
    first ``n_obs`` 3D samples the tracker accepts are the observation (lost or rejected
    frames make the window longer, as ``vision.dropout`` does in the noise model). A ball
    with fewer samples is observed over three times as many frames; a ball still short is
    given the tracker's coasted positions at its next frame times (``stats['coasted']``);
    one never tracked keeps NaN positions and estimate (``stats['unseen']``), which the
    agents' planners reject as a miss.

    Args:
        cfg: the env settings (``vision`` and ``stereo``).
        model: the true ball model (rendered radius, the tracker's prediction).
    """

    def __init__(self, cfg: EnvConfig, model: BallModel) -> None:
        self.cfg = cfg
        self.pipeline = StereoPipeline(cfg.stereo, model)
        self.stats: Counter[str] = Counter()
        # The last call's tracker states (pos [N, 3], vel [N, 3] at times [N]; NaN: lost).
        self.track: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None

    def observe(self, sim: Simulated, launch: Launch, generator: torch.Generator) -> Observation:
        """The observations of ``launch``'s balls (float64, on ``launch``'s device)."""
        v, st = self.cfg.vision, self.cfg.stereo
        n, dev = launch.pos.shape[0], launch.pos.device
        u = torch.rand(n, 3, generator=generator, dtype=torch.float64).numpy()
        seeds = torch.randint(0, 2**31 - 1, (n,), generator=generator).tolist()
        (f0, f1), (p0, p1) = v.first_frame, st.phase
        first, phase = f0 + (f1 - f0) * u[:, 0], p0 + (p1 - p0) * u[:, 1]
        if launch.watch_from is not None:  # a serve: watched after its own-side bounce
            first = first + launch.watch_from.cpu().double().numpy()
        times = np.zeros((n, v.n_obs))
        pos = np.full((n, v.n_obs, 3), np.nan)
        track = (np.full((n, 3), np.nan), np.full((n, 3), np.nan), np.full(n, np.nan))
        todo = np.arange(n)
        for factor in (1, 3):
            if todo.size == 0:
                break
            k = factor * (v.n_obs + st.extra_frames)
            t_a, t_b, paths_a, paths_b = self._frames(sim, launch, todo, first, phase, k)
            short = []
            for j, i in enumerate(todo):
                self.pipeline.reseed(seeds[i])
                seq = self.pipeline.run(t_a[j], paths_a[j], t_b[j], paths_b[j], v.n_obs)
                m = len(seq.times)
                if m >= v.n_obs or factor == 3:
                    times[i], pos[i] = self._fill(seq, t_a[j], v.n_obs)
                    # Frames the pipeline looked at and the ones it turned into samples.
                    self.stats["frames"] += len(seq.status)
                    self.stats["accepted"] += sum(s in ("init", "updated") for s in seq.status)
                    if len(seq.frame_times):
                        track[0][i], track[1][i] = seq.track_pos, seq.track_vel
                        track[2][i] = seq.frame_times[-1]
                else:
                    short.append(i)
            todo = np.asarray(short, dtype=int)
        self.track = track
        t = torch.as_tensor(times, dtype=torch.float64)
        p = torch.as_tensor(pos, dtype=torch.float64)
        seen = torch.isfinite(p).all(-1).all(-1)
        est_pos = torch.full((n, 3), float("nan"), dtype=torch.float64)
        est_vel = est_pos.clone()
        if bool(seen.any()):
            est_pos[seen], est_vel[seen] = estimate_state(t[seen], p[seen], order=v.order)
        # The simulator's stroke continues from the last frame (PyBullet resumes there).
        sim.observe(launch, t.to(dev))
        return Observation(times=t.to(dev), pos=p.to(dev), est_pos=est_pos.to(dev),
                           est_vel=est_vel.to(dev))  # fmt: skip

    def _frames(self, sim: Simulated, launch: Launch, rows: np.ndarray, first, phase, k: int):
        """Frame times ``[R, k]``, ``[R, k + 1]`` of cameras a and b and the true ball
        positions over their exposures, for the balls ``rows``."""
        period = 1.0 / self.cfg.vision.rate
        t_a = first[rows, None] + period * np.arange(k)
        t_b = (first[rows] + phase[rows] - period)[:, None] + period * np.arange(k + 1)
        t_b = np.maximum(t_b, 1e-4)  # a frame before the launch sees the ball at its start
        e_a, e_b = self.pipeline.exposure_times(t_a), self.pipeline.exposure_times(t_b)
        query = np.concatenate([e_a.reshape(len(rows), -1), e_b.reshape(len(rows), -1)], 1)
        order = np.argsort(query, axis=1, kind="stable")
        sub = launch.index(torch.as_tensor(rows, device=launch.pos.device))
        q = torch.as_tensor(np.take_along_axis(query, order, 1), device=launch.pos.device)
        true_sorted = sim.observe(sub, q).cpu().double().numpy()
        true = np.empty_like(true_sorted)
        np.put_along_axis(true, order[..., None], true_sorted, 1)
        na = e_a.shape[1] * e_a.shape[2]
        return (
            t_a,
            t_b,
            true[:, :na].reshape(e_a.shape + (3,)),
            true[:, na:].reshape(e_b.shape + (3,)),
        )

    def _fill(self, seq, t_a: np.ndarray, m: int) -> tuple[np.ndarray, np.ndarray]:
        """The first ``m`` samples of ``seq``; a short one continued by the tracker's coasted
        (eq. 1 predicted) positions at the next frames; NaN if it was never tracked."""
        if len(seq.times) >= m:
            return seq.times[:m], seq.pos[:m]
        if len(seq.times) == 0 or not np.isfinite(seq.track_pos).all():
            self.stats["unseen"] += 1
            return t_a[:m], np.full((m, 3), np.nan)
        self.stats["coasted"] += 1
        from ttrl.physics import predict

        # The next frames after the last processed one (where the tracker's state is).
        t0, need = float(seq.frame_times[-1]), m - len(seq.times)
        later = t0 + np.arange(1, need + 1) / self.cfg.vision.rate
        p0 = torch.tensor(seq.track_pos, dtype=torch.float64)[None]
        v0 = torch.tensor(seq.track_vel, dtype=torch.float64)[None]
        tr = predict(p0, v0, float(later[-1] - t0) + 1e-3, 1e-3, self.pipeline.model)
        tt, pp = tr.t.numpy() + t0, tr.pos[0].numpy()
        extra = np.stack([np.interp(later, tt, pp[:, d]) for d in range(3)], -1)
        return np.concatenate([seq.times, later]), np.concatenate([seq.pos, extra])


def measure_observations(cfg: EnvConfig, n: int, seed: int) -> dict[str, np.ndarray]:
    """The vision pipeline's observations of ``n`` launches of ``cfg.launch`` (torch
    backend's flight as the truth) against the truth, for ``experiments/calibrate_vision.py``.

    Returns arrays: ``err [n, n_obs, 3]`` observed - true positions [m]; ``est_pos_err``,
    ``est_vel_err [n, 3]`` of the polynomial estimate at the last sample; ``kf_pos_err``,
    ``kf_vel_err [n, 3]`` of the tracker's state at its last frame; ``frames``,
    ``accepted`` (counts of processed frames and accepted samples); ``times [n, n_obs]``;
    ``true [n, n_obs, 3]``.
    """
    from dataclasses import replace

    from ttrl.envs.launch import sample_launch
    from ttrl.envs.torch_sim import TorchSimulator
    from ttrl.kinematics import Arm
    from ttrl.physics import predict

    cfg = replace(cfg, observation="vision")
    model = cfg.ball_model()
    gen = torch.Generator().manual_seed(seed)
    launch = sample_launch(n, cfg.launch, model, gen)
    sim = TorchSimulator(Arm.default(), model, cfg)
    observer = VisionObserver(cfg, model)
    obs = observer.observe(sim, launch, gen)
    true = sim.observe(launch, obs.times)
    assert observer.track is not None
    kf_pos, kf_vel, kf_t = observer.track
    # True states at the last sample and at the tracker's last frame (eq. 1, RK4).
    horizon = float(max(np.nanmax(kf_t), float(obs.times.max()))) + 0.01
    traj = predict(launch.pos, launch.vel, horizon, 5e-4, model)
    tt = traj.t.numpy()

    def state_at(t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        p = np.stack([[np.interp(t[i], tt, traj.pos[i, :, d].numpy()) for d in range(3)]
                      for i in range(n)])  # fmt: skip
        v_ = np.stack([[np.interp(t[i], tt, traj.vel[i, :, d].numpy()) for d in range(3)]
                       for i in range(n)])  # fmt: skip
        return p, v_

    p_now, v_now = state_at(obs.t_now.numpy())
    p_kf, v_kf = state_at(np.nan_to_num(kf_t))
    return {
        "err": (obs.pos - true).numpy(),
        "times": obs.times.numpy(),
        "true": true.numpy(),
        "est_pos_err": obs.est_pos.numpy() - p_now,
        "est_vel_err": obs.est_vel.numpy() - v_now,
        "kf_pos_err": kf_pos - p_kf,
        "kf_vel_err": kf_vel - v_kf,
        "frames": np.array(observer.stats["frames"]),
        "accepted": np.array(observer.stats["accepted"]),
    }
