"""What the vision system reports (section IV-A) and the state estimate it leads to (II-B-2).

The simulated cameras deliver ball positions at ``vision.rate`` (63 Hz) with Gaussian
noise; frames drop out at random; the first ``n_obs`` detected frames are fitted by
``ttrl.physics.estimate_state``. The stroke starts ``vision.latency`` after the last frame.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from ttrl.envs.config import VisionConfig
from ttrl.physics import estimate_state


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
    obs = true_pos + cfg.noise_std * noise.to(device=true_pos.device, dtype=true_pos.dtype)
    t = times.to(device=true_pos.device, dtype=true_pos.dtype)
    est_pos, est_vel = estimate_state(t, obs, order=cfg.order)
    return Observation(times=t, pos=obs, est_pos=est_pos, est_vel=est_vel)
