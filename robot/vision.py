"""The real robot's eyes and referee: live frames of the calibrated cameras through
``ttrl.vision`` (detection, unsynchronised stereo, triangulation) into timestamped ball
samples; the stroke's outcome judged from the samples after it (:func:`judge_track`).

:class:`StereoSampler` is that path from frames to samples, whoever makes the frames: the
real cameras (:class:`VisionReferee`, one thread per camera, ``robot.drivers.camera``) or the
twin's rendered ones (``robot.twin``, ``twin.vision: render``). Each frame is searched by
``ttrl.vision.BallDetector`` in a region of interest around the ball's image extrapolated
from that camera's last two detections (the whole frame without them); camera a's detections
are paired with camera b's track interpolated to the same instants
(``ttrl.vision.interpolate_track``) and triangulated (``ttrl.vision.triangulate``); a pair
whose reprojection error exceeds ``stereo.max_reprojection`` is dropped.
"""

from __future__ import annotations

import collections
import threading
import time
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np
import torch

from robot.config import CameraConfig
from robot.control import Clock, Controller, StrokeResult
from robot.drivers.camera import make_camera
from robot.world import Ball
from ttrl.envs.config import EnvConfig
from ttrl.envs.outcome import Outcome, Termination
from ttrl.frames import Table
from ttrl.vision import BallDetector, Camera, DetectorConfig, interpolate_track, triangulate


class StereoSampler:
    """Frames of two cameras in, 3D ball samples out (module docstring).

    Args:
        cameras: the two calibrated cameras (a, b) the pixels are triangulated with.
        detector: the per-camera detector settings (``env.stereo.detector``).
        max_gap: longest interval between two detections of one camera that is interpolated
            or extrapolated [s].
        max_reprojection: largest RMS reprojection error of an accepted sample [px].
        history: detections kept per camera.

    With ``detector.background: static`` each camera's first frame is its background (start
    with no ball in view), unless :meth:`set_background` gave one. :meth:`add_frame` may be
    called from one thread per camera; :meth:`poll` from the control loop.
    """

    def __init__(
        self,
        cameras: Sequence[Camera],
        detector: DetectorConfig,
        max_gap: float,
        max_reprojection: float = 3.0,
        history: int = 64,
    ) -> None:
        if len(cameras) != 2:
            raise ValueError(f"cameras: the stereo rig has 2 cameras, got {len(cameras)}")
        self.cameras = list(cameras)
        self.detectors = [BallDetector(detector) for _ in cameras]
        self.max_gap = float(max_gap)
        self.max_reprojection = float(max_reprojection)
        self.tracks: list[collections.deque] = [collections.deque(maxlen=history) for _ in cameras]
        self._done_a = -np.inf
        # Wall time [s] of each detection and each pairing (the pipeline's compute latency).
        self.detect_wall: list[float] = []
        self.pair_wall: list[float] = []

    def set_background(self, i: int, image: np.ndarray) -> None:
        """Camera ``i``'s frame without the ball (``background: static``)."""
        self.detectors[i].set_background(image)

    def _predicted(self, i: int, t: float) -> tuple[tuple[float, float] | None, float | None]:
        """Camera ``i``'s ball image at ``t`` extrapolated from its last two detections."""
        found = [x for x in list(self.tracks[i])[-3:] if x[2]]
        if len(found) < 2:
            return None, None
        (t0, uv0, _, _), (t1, uv1, _, r1) = found[-2], found[-1]
        if t - t1 > self.max_gap or t1 - t0 > self.max_gap or t1 <= t0:
            return None, None
        s = (t - t1) / (t1 - t0)
        return (uv1[0] + s * (uv1[0] - uv0[0]), uv1[1] + s * (uv1[1] - uv0[1])), r1

    def add_frame(self, i: int, t: float, image: np.ndarray) -> bool:
        """Detect the ball in camera ``i``'s frame of (mid-exposure) time ``t`` [s]; returns
        whether it was found."""
        det = self.detectors[i]
        if det.cfg.background == "static" and det.background is None:
            det.set_background(image)
            return False
        start = time.perf_counter()
        roi, radius = self._predicted(i, t)
        d = det.detect(image, predicted=roi, expected_radius=radius)
        self.detect_wall.append(time.perf_counter() - start)
        self.tracks[i].append((t, d.center if d.found else (np.nan, np.nan), d.found, d.radius))
        return d.found

    def poll(self) -> list[tuple[float, np.ndarray]]:
        """The 3D samples ``(t, pos [3])`` of camera a's detections not returned before whose
        time camera b's track brackets (frames b has not caught up with wait)."""
        a, b = list(self.tracks[0]), list(self.tracks[1])
        if not a or not b:
            return []
        start = time.perf_counter()
        ta = np.array([x[0] for x in a])
        new = (ta > self._done_a) & np.array([x[2] for x in a])
        if not new.any():
            return []
        tb = np.array([x[0] for x in b])
        uvb = np.array([x[1] for x in b], dtype=np.float64)
        ok_b = np.array([x[2] for x in b])
        uv_at, valid = interpolate_track(ta[new], tb, uvb, ok_b, self.max_gap)
        uva = np.array([x[1] for x in a], dtype=np.float64)[new]
        out = []
        if valid.any():
            X, err = triangulate(self.cameras[0], self.cameras[1], uva[valid], uv_at[valid])
            for t, x, e in zip(ta[new][valid], X, err, strict=True):
                if e <= self.max_reprojection:
                    out.append((float(t), x))
            self._done_a = float(ta[new][valid].max())
        self.pair_wall.append(time.perf_counter() - start)
        return out


def judge_track(
    t: np.ndarray, pos: np.ndarray, t_stroke: float, table: Table, radius: float
) -> Outcome:
    """The outcome of a stroke from the ball samples ``t [K]``, ``pos [K, 3]`` around it.

    Hit: after ``t_stroke`` the ball's x velocity turns positive (towards the opponent) over
    two consecutive sample pairs. Landing: the first sample after the hit whose height is
    within 3 cm of the ball resting on the table top and whose vertical velocity turns
    upward (the bounce), its (x, y) the landing point. Net: the ball crossing x = 0 below the
    net top or stopping before it.
    """
    out = Outcome.empty(1)
    if len(t) < 4:
        return out
    vx = np.diff(pos[:, 0]) / np.maximum(np.diff(t), 1e-9)
    after = np.nonzero(t[:-1] >= t_stroke)[0]
    k_hit = next((k for k in after[:-1] if vx[k] > 0 and vx[k + 1] > 0), None)
    if k_hit is None:
        return out
    out.hit[0] = True
    out.hit_time[0] = float(t[k_hit])
    out.hit_pos[0] = torch.tensor(pos[k_hit])
    vz = np.diff(pos[:, 2]) / np.maximum(np.diff(t), 1e-9)
    contact = table.height + radius
    net_top = table.height + table.net_height
    for k in range(k_hit + 1, len(t) - 1):
        x0, x1 = pos[k - 1, 0], pos[k, 0]
        if x0 < 0 <= x1:
            f = -x0 / max(x1 - x0, 1e-12)
            z = pos[k - 1, 2] + f * (pos[k, 2] - pos[k - 1, 2])
            out.net_height[0] = float(z - net_top)
            out.passed_net[0] = bool(z > net_top)
        if pos[k, 2] < contact + 0.03 and vz[k - 1] < 0 <= vz[k]:
            x, y = float(pos[k, 0]), float(pos[k, 1])
            out.landing_pos[0, 0], out.landing_pos[0, 1] = x, y
            out.end_time[0] = float(t[k])
            on_table = abs(x) <= table.half_length and abs(y) <= table.half_width
            if on_table and x > 0 and bool(out.passed_net[0]):
                out.termination[0] = int(Termination.RETURNED)
                out.returned[0] = True
            elif on_table and x <= 0:
                out.termination[0] = int(Termination.ROBOT_SIDE)
            else:
                out.termination[0] = int(Termination.OUT)
            return out
    out.termination[0] = int(Termination.TIMEOUT)
    return out


class VisionReferee:
    """Balls and outcomes from the two calibrated cameras (``hardware.cameras``; the
    calibration file of ``experiments/calibrate_cameras.py`` as ``env.stereo.calibration``),
    each read by its own thread into a :class:`StereoSampler`.
    """

    def __init__(
        self, cameras: Sequence[CameraConfig], env_cfg: Mapping[str, Any], clock: Clock
    ) -> None:
        from ttrl.vision import load_calibration

        if len(cameras) != 2:
            raise ValueError(f"hardware.cameras: the stereo rig has 2 cameras, got {len(cameras)}")
        self.cfg = EnvConfig.from_mapping(dict(env_cfg))
        st = self.cfg.stereo
        if not st.calibration:
            raise ValueError("env.stereo.calibration: the calibration YAML of the two cameras")
        self.sampler = StereoSampler(
            load_calibration(st.calibration)[:2],
            st.detector,
            max_gap=2.0 / min(c.fps for c in cameras),
            max_reprojection=st.max_reprojection,
        )
        self.cams = [make_camera(c, clock.now) for c in cameras]
        self._samples: list[tuple[float, np.ndarray]] = []
        self._stop = False
        self.table = self.cfg.planner_config().table
        self.radius = self.cfg.ball_model().radius
        for i in range(len(cameras)):
            threading.Thread(target=self._grab, args=(i,), daemon=True).start()

    def _grab(self, i: int) -> None:
        cam = self.cams[i]
        while not self._stop:
            frame = cam.grab()
            if frame is not None:
                self.sampler.add_frame(i, frame.t, frame.image)

    def poll(self, now: float) -> list[tuple[float, np.ndarray]]:
        out = self.sampler.poll()
        self._samples += out
        return out

    def next_ball(self, controller: Controller, n_obs: int) -> Ball | None:
        self._samples = []
        while True:
            controller.hold(controller.cfg.period)
            s = self._samples
            if len(s) >= n_obs:
                t = np.array([x[0] for x in s[-n_obs:]])
                p = np.stack([x[1] for x in s[-n_obs:]])
                if p[-1, 0] < p[0, 0] and p[-1, 0] < 0.5:  # coming towards the robot
                    return Ball(t, p)

    def outcome(self, ball: Ball, stroke: StrokeResult, controller: Controller) -> Outcome:
        controller.hold(self.cfg.sim.post_hit_horizon)
        s = [x for x in self._samples if x[0] >= ball.times[0]]
        t = np.array([x[0] for x in s])
        p = np.stack([x[1] for x in s]) if s else np.zeros((0, 3))
        out = judge_track(t, p, stroke.t_start, self.table, self.radius)
        out.hit_time[0] -= float(ball.times[0])  # times since the first sample, as the env's
        return out

    def close(self) -> None:
        self._stop = True
        for c in self.cams:
            c.close()
