"""The whole vision pipeline of one ball: render -> detect -> match -> triangulate -> track
(section IV-A), feeding the state estimate of II-B-2.

Two unsynchronised cameras: camera a's frames at ``t_a``, camera b's at ``t_b``. Frames are
processed in time order as a live system would: each detector searches the region around the
tracker's prediction for its frame (the whole frame without a track); camera a's detection
at ``t_a[k]`` is paired with camera b's detections interpolated to ``t_a[k]`` (available
once b's next frame is in), triangulated with the calibrated cameras, checked by its
reprojection error and passed to the tracker with the covariance of the triangulation's error
model. Rendering uses the true cameras, triangulation the calibrated ones (the same unless
``stereo.calibration`` names a calibration file).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, replace

import numpy as np

from ttrl.frames import Table
from ttrl.physics import BallModel
from ttrl.vision.calibration import camera_by_name, load_calibration
from ttrl.vision.camera import Camera
from ttrl.vision.config import StereoConfig
from ttrl.vision.detect import NO_BALL, BallDetector, Detection
from ttrl.vision.render import FrameRenderer
from ttrl.vision.stereo import interpolate_track, triangulate, triangulation_covariance
from ttrl.vision.tracking import BallTracker


@dataclass(frozen=True)
class BallSequence:
    """What the pipeline made of one ball's frames.

    Attributes:
        times: ``[K]`` times of the accepted 3D samples (camera a frames) [s].
        pos: ``[K, 3]`` accepted triangulated positions [m].
        frame_times: ``[F]`` camera a frame times that were processed [s].
        frame_pos: ``[F, 3]`` triangulated position of each processed frame (NaN: none).
        reprojection: ``[F]`` RMS reprojection error of each triangulation [px] (NaN: none).
        status: ``[F]`` tracker status of each frame (``ttrl.vision.tracking.STATUSES``).
        track_pos, track_vel: the tracker's state at the last processed frame (NaN: lost).
        detections: ``(a, b)`` lists of the per-frame :class:`Detection` of each camera.
    """

    times: np.ndarray
    pos: np.ndarray
    frame_times: np.ndarray
    frame_pos: np.ndarray
    reprojection: np.ndarray
    status: list[str]
    track_pos: np.ndarray
    track_vel: np.ndarray
    detections: tuple[list[Detection], list[Detection]]


def rig_cameras(cfg: StereoConfig) -> list[Camera]:
    """The true cameras of ``cfg.cameras``."""
    return [
        Camera.look_at(c.name, c.position, c.target, c.focal_px, c.size, c.dist)
        for c in cfg.cameras
    ]


class StereoPipeline:
    """Renderers, detectors, triangulation and tracker of the two-camera rig.

    Args:
        cfg: the pipeline settings.
        model: the ball model (radius for rendering, the tracker's prediction).
        table: table geometry of the rendered scene.

    Raises:
        FileNotFoundError, ValueError: naming ``cfg.calibration``'s file when it is missing,
            malformed, lacks one of the rig's cameras or has another image size.
    """

    def __init__(
        self, cfg: StereoConfig, model: BallModel | None = None, table: Table | None = None
    ) -> None:
        self.cfg = cfg
        self.model = BallModel() if model is None else model
        self.true_cameras = rig_cameras(cfg)
        if cfg.calibration is None:
            self.cameras = list(self.true_cameras)
        else:
            loaded = load_calibration(cfg.calibration)
            self.cameras = []
            for true in self.true_cameras:
                cam = camera_by_name(loaded, true.name, cfg.calibration)
                if cam.size != true.size:
                    raise ValueError(
                        f"{cfg.calibration}: camera {true.name!r} is calibrated for "
                        f"{cam.size[0]}x{cam.size[1]} images, the rig renders "
                        f"{true.size[0]}x{true.size[1]}"
                    )
                self.cameras.append(cam)
        table = self.model.table if table is None else table
        self.renderers = [
            FrameRenderer(cam, replace(cfg.render, seed=cfg.render.seed + 7 * i), table,
                          self.model.radius)
            for i, cam in enumerate(self.true_cameras)
        ]  # fmt: skip
        self.detectors = [BallDetector(cfg.detector, r.background) for r in self.renderers]

    def reseed(self, seed: int) -> None:
        """Reseed the renderers' sensor noise (reproducible episodes)."""
        for i, r in enumerate(self.renderers):
            r.rng = np.random.default_rng([seed, i])

    def exposure_times(self, t: np.ndarray) -> np.ndarray:
        """``[..., S]`` times of the ``blur_samples`` ball positions over the exposure
        centred on frame times ``t [...]`` (clamped at the launch, t = 0)."""
        r = self.cfg.render
        s = np.linspace(-0.5, 0.5, r.blur_samples) if r.blur_samples > 1 else np.zeros(1)
        return np.maximum(np.asarray(t, dtype=np.float64)[..., None] + s * r.exposure, 0.0)

    def _predicted(self, tracker: BallTracker, cam: int, t: float) -> tuple:
        """(ROI centre (u, v) or None, expected radius or None) of camera ``cam`` at ``t``."""
        pred = tracker.predict(t)
        if pred is None:
            return None, None
        c = self.cameras[cam]
        z = float(c.depth(pred[0])[0])
        if z <= 0.1:
            return None, None
        uv = c.project(pred[0])[0]
        return (float(uv[0]), float(uv[1])), c.K[0, 0] * self.model.radius / z

    def _detect(
        self, cam: int, k: int, path: np.ndarray, tracker: BallTracker, t: float, corrupt
    ) -> Detection:
        frame = self.renderers[cam].render(path)
        if corrupt is not None:
            frame = corrupt(cam, k, frame)
            if frame is None:
                return NO_BALL  # the frame was lost
        roi, radius = self._predicted(tracker, cam, t)
        # A blob far from the size the predicted depth gives is not this ball.
        return self.detectors[cam].detect(frame, predicted=roi, expected_radius=radius)

    def run(
        self,
        t_a: np.ndarray,
        paths_a: np.ndarray,
        t_b: np.ndarray,
        paths_b: np.ndarray,
        n_samples: int | None = None,
        corrupt: Callable[[int, int, np.ndarray], np.ndarray | None] | None = None,
    ) -> BallSequence:
        """Process one ball's frames.

        Args:
            t_a, t_b: ``[Ka]``, ``[Kb]`` increasing frame (mid-exposure) times of cameras a
                and b [s].
            paths_a, paths_b: ``[Ka, S, 3]``, ``[Kb, S, 3]`` true ball positions over each
                frame's exposure (:meth:`exposure_times`) [m].
            n_samples: stop once this many 3D samples are accepted (None: all frames).
            corrupt: ``corrupt(camera (0: a, 1: b), frame index, image)`` returns the image
                the detector gets, or None for a lost frame (robustness studies).
        """
        cfg = self.cfg
        t_a, t_b = np.asarray(t_a, dtype=np.float64), np.asarray(t_b, dtype=np.float64)
        tracker = BallTracker(cfg.tracker, self.model)
        det_a: list[Detection] = []
        det_b: list[Detection] = []
        uv_b = np.full((len(t_b), 2), np.nan)
        ok_b = np.zeros(len(t_b), dtype=bool)
        f_t, f_pos, f_err, status = [], [], [], []
        jb = 0
        pending: list[int] = []  # camera a frames waiting for b's next frame
        done = False
        for ka in range(len(t_a)):
            d = self._detect(0, ka, paths_a[ka], tracker, t_a[ka], corrupt)
            det_a.append(d)
            pending.append(ka)
            # Camera b's frames up to the first after this a frame.
            while jb < len(t_b) and (jb == 0 or t_b[jb - 1] <= t_a[ka]):
                db = self._detect(1, jb, paths_b[jb], tracker, t_b[jb], corrupt)
                det_b.append(db)
                if db.found:
                    uv_b[jb], ok_b[jb] = db.center, True
                jb += 1
            # An a frame is paired once b has a detection after it (or b's frames ran
            # past the interpolation gap); frames go to the tracker in time order.
            while pending and not done:
                k = pending[0]
                after = ok_b[:jb] & (t_b[:jb] >= t_a[k])
                last = ka == len(t_a) - 1  # no more frames: pair with what there is
                if not (after.any() or t_b[jb - 1] - t_a[k] > cfg.max_gap or last):
                    break
                pending.pop(0)
                pos, err, st = self._triangulate_and_track(
                    k, t_a[k], det_a[k], t_b[:jb], uv_b[:jb], ok_b[:jb], tracker
                )
                f_t.append(t_a[k])
                f_pos.append(pos)
                f_err.append(err)
                status.append(st)
                done = n_samples is not None and len(tracker.times) >= n_samples
            if done:
                break
        t_s, p_s = tracker.samples(n_samples)
        state = tracker.state
        nan3 = np.full(3, np.nan)
        return BallSequence(
            times=t_s,
            pos=p_s,
            frame_times=np.asarray(f_t),
            frame_pos=np.asarray(f_pos).reshape(-1, 3),
            reprojection=np.asarray(f_err),
            status=status,
            track_pos=nan3 if state is None else state[0],
            track_vel=nan3 if state is None else state[1],
            detections=(det_a, det_b),
        )

    def _triangulate_and_track(
        self,
        k: int,
        t: float,
        det: Detection,
        t_b: np.ndarray,
        uv_b: np.ndarray,
        ok_b: np.ndarray,
        tracker: BallTracker,
    ) -> tuple[np.ndarray, float, str]:
        cfg = self.cfg
        nan3 = np.full(3, np.nan)
        if det.found and det.confidence >= cfg.min_confidence:
            uv, ok = interpolate_track(np.array([t]), t_b, uv_b, ok_b, cfg.max_gap)
            if ok[0]:
                x, err = triangulate(self.cameras[0], self.cameras[1], np.array(det.center), uv)
                if err[0] <= cfg.max_reprojection:
                    cov = triangulation_covariance(
                        self.cameras[0], self.cameras[1], x, cfg.tracker.pixel_std
                    )[0]
                    step = tracker.step(t, x[0], cov)
                    return x[0], float(err[0]), step.status
                # The two pixels do not see one point (a wrong blob in one camera).
                step = tracker.step(t, None)
                return x[0], float(err[0]), "rejected" if step.status == "coasted" else step.status
        return nan3, float("nan"), tracker.step(t, None).status
