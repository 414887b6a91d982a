"""Synthetic camera frames of the table, the net and the ball (an analytic projection drawn
with OpenCV), and chessboard images for the calibration tool.

The scene is projected with :meth:`Camera.project` (OpenCV's model, distortion included):
the floor with optional clutter, the ITTF table top with its white lines, the net (a
translucent plate). The ball's image is drawn as a disc of radius ``f r / z`` at its projected
centre (a sphere off the optical axis images as an ellipse whose centre is off by about
``(r / z)^2`` of its distance from the image centre: under 0.05 px here), averaged over
``blur_samples`` positions across the exposure (motion blur), anti-aliased. Then exposure
gain and Gaussian sensor noise. The ball is drawn over the net (cameras look down on it).
"""

from __future__ import annotations

import cv2
import numpy as np

from ttrl.frames import Table
from ttrl.vision.camera import Camera
from ttrl.vision.config import BALL_BGR, RenderConfig

_SHIFT = 4  # sub-pixel bits of OpenCV's drawing functions
_SCALE = float(1 << _SHIFT)
_FLOOR_BGR = (96, 104, 112)
_TABLE_BGR = (115, 51, 13)  # the PyBullet world's table colour (0.05, 0.2, 0.45)
_LINE_BGR = (245, 245, 245)
_NET_BGR = (225, 225, 225)
_NET_ALPHA = 0.6
_LINE = 0.02  # m, ITTF side and end lines
_CENTRE_LINE = 0.003  # m
_NOISE_FIELDS, _NOISE_PAD = 4, 64


def _edge_points(corners: np.ndarray, per_edge: int = 16) -> np.ndarray:
    """``[4 * per_edge, 3]`` points along the closed polygon ``corners [4, 3]`` (so that
    distortion bends its projected edges)."""
    s = np.linspace(0.0, 1.0, per_edge, endpoint=False)[:, None]
    return np.concatenate(
        [a + s * (b - a) for a, b in zip(corners, np.roll(corners, -1, 0), strict=True)]
    )


def _fill(
    img: np.ndarray, camera: Camera, corners: np.ndarray, color: tuple[int, int, int]
) -> None:
    """Fill the projected world polygon ``corners [4, 3]`` into ``img`` (anti-aliased)."""
    pts = _edge_points(corners)
    if (camera.depth(pts) <= 0.05).any():
        return
    uv = np.round(camera.project(pts) * _SCALE).astype(np.int32)
    cv2.fillPoly(img, [uv], color, lineType=cv2.LINE_AA, shift=_SHIFT)


def _rect(x0: float, x1: float, y0: float, y1: float, z: float) -> np.ndarray:
    return np.array([[x0, y0, z], [x1, y0, z], [x1, y1, z], [x0, y1, z]], dtype=np.float64)


def scene_background(
    camera: Camera,
    table: Table | None = None,
    clutter: int = 0,
    seed: int = 0,
    net_overhang: float = 0.1525,
) -> np.ndarray:
    """``[H, W, 3]`` uint8 BGR image of the empty scene seen by ``camera``: floor, ``clutter``
    random shapes on the floor (random colours, some ball-coloured), table and net."""
    w, h = camera.size
    table = Table() if table is None else table
    img = np.empty((h, w, 3), dtype=np.uint8)
    img[:] = _FLOOR_BGR
    rng = np.random.default_rng(seed)
    hl, hw, top = table.half_length, table.half_width, table.height
    for _ in range(clutter):
        # Objects on the floor around the table (x in [-3, 3], y in [-2.5, 2.5]).
        cx, cy = rng.uniform(-3.0, 3.0), rng.uniform(-2.5, 2.5)
        sx, sy = rng.uniform(0.05, 0.4, size=2)
        if rng.random() < 0.25:
            color = BALL_BGR["orange"] if rng.random() < 0.5 else BALL_BGR["white"]
        else:
            color = tuple(int(c) for c in rng.integers(0, 256, size=3))
        z = rng.uniform(0.0, 0.5)
        _fill(img, camera, _rect(cx - sx, cx + sx, cy - sy, cy + sy, z), color)
    _fill(img, camera, _rect(-hl, hl, -hw, hw, top), _TABLE_BGR)
    for x0, x1, y0, y1 in (
        (-hl, hl, hw - _LINE, hw),
        (-hl, hl, -hw, -hw + _LINE),
        (hl - _LINE, hl, -hw, hw),
        (-hl, -hl + _LINE, -hw, hw),
        (-hl, hl, -0.5 * _CENTRE_LINE, 0.5 * _CENTRE_LINE),
    ):
        _fill(img, camera, _rect(x0, x1, y0, y1, top + 1e-4), _LINE_BGR)
    net = np.zeros_like(img)
    y = hw + net_overhang
    corners = np.array(
        [
            [0, -y, top],
            [0, y, top],
            [0, y, top + table.net_height],
            [0, -y, top + table.net_height],
        ],
        dtype=np.float64,
    )
    _fill(net, camera, corners, _NET_BGR)
    mask = net.any(-1)
    img[mask] = (
        (1 - _NET_ALPHA) * img[mask].astype(np.float32) + _NET_ALPHA * net[mask].astype(np.float32)
    ).astype(np.uint8)
    return img


class FrameRenderer:
    """Frames of one camera: a pre-rendered empty scene plus the ball.

    Args:
        camera: the camera (intrinsics, distortion, pose).
        cfg: colour, exposure, blur, noise, gain, clutter.
        table: table geometry.
        ball_radius: ball radius [m] (ITTF 20 mm).
    """

    def __init__(
        self,
        camera: Camera,
        cfg: RenderConfig | None = None,
        table: Table | None = None,
        ball_radius: float = 0.02,
    ) -> None:
        self.camera = camera
        self.cfg = RenderConfig() if cfg is None else cfg
        self.ball_radius = float(ball_radius)
        self.color = np.array(BALL_BGR[self.cfg.ball], dtype=np.float32)
        self.background = scene_background(
            camera, Table() if table is None else table, self.cfg.clutter, self.cfg.seed
        )
        self.rng = np.random.default_rng(self.cfg.seed + 1)
        # Sensor noise: a full frame of fresh Gaussian draws costs 20 ms (cv2.randn, 1 MP x 3),
        # 10x the rest of a frame; instead each frame takes a random window of one of a few
        # pre-drawn, larger fields (4 x 64 x 64 distinct windows; consecutive frames' noise is
        # independent unless they draw the same field and offset).
        self._noise: list[np.ndarray] = []
        if self.cfg.noise_std > 0:
            h, w = self.background.shape[:2]
            for _ in range(_NOISE_FIELDS):
                field = np.empty((h + _NOISE_PAD, w + _NOISE_PAD, 3), dtype=np.int8)
                cv2.setRNGSeed(int(self.rng.integers(2**31)))
                s = self.cfg.noise_std
                cv2.randn(field, (0.0, 0.0, 0.0), (s, s, s))  # per-channel scalars
                self._noise.append(field)

    def ball_image(self, path: np.ndarray) -> tuple[float, float, float]:
        """``(u, v, radius)`` [px] of the ball's image at the middle of ``path [S, 3]``
        (the positions over the exposure, world frame): the reference a detector should
        find (the mean of the projected centres)."""
        p = np.asarray(path, dtype=np.float64).reshape(-1, 3)
        uv = self.camera.project(p).mean(0)
        r = self.camera.K[0, 0] * self.ball_radius / float(self.camera.depth(p).mean())
        return float(uv[0]), float(uv[1]), r

    def render(self, path: np.ndarray | None, gain: float | None = None) -> np.ndarray:
        """``[H, W, 3]`` uint8 BGR frame with the ball along ``path [S, 3]`` (world positions
        spread evenly over the exposure; ``S = 1`` or zero exposure: a sharp ball; None: no
        ball). ``gain`` overrides the config's exposure gain for this frame."""
        img = self.background.copy()
        if path is not None:
            self._draw_ball(img, np.asarray(path, dtype=np.float64).reshape(-1, 3))
        g = self.cfg.gain if gain is None else float(gain)
        if g != 1.0:
            img = cv2.convertScaleAbs(img, alpha=g)
        if self._noise:
            h, w = img.shape[:2]
            k, dy, dx = self.rng.integers(len(self._noise)), *self.rng.integers(_NOISE_PAD, size=2)
            img = cv2.add(img, self._noise[k][dy : dy + h, dx : dx + w], dtype=cv2.CV_8U)
        return img

    def _draw_ball(self, img: np.ndarray, path: np.ndarray) -> None:
        cam = self.camera
        z = cam.depth(path)
        if (z <= 0.05).any():
            return
        uv = cam.project(path)
        radii = cam.K[0, 0] * self.ball_radius / z
        h, w = img.shape[:2]
        pad = float(radii.max()) + 3.0
        u0 = max(int(np.floor(uv[:, 0].min() - pad)), 0)
        u1 = min(int(np.ceil(uv[:, 0].max() + pad)) + 1, w)
        v0 = max(int(np.floor(uv[:, 1].min() - pad)), 0)
        v1 = min(int(np.ceil(uv[:, 1].max() + pad)) + 1, h)
        if u1 <= u0 or v1 <= v0:
            return  # entirely outside the image
        acc = np.zeros((v1 - v0, u1 - u0), dtype=np.float32)
        disc = np.zeros_like(acc, dtype=np.uint8)
        for (u, v), r in zip(uv, radii, strict=True):
            disc[:] = 0
            centre = (int(round((u - u0) * _SCALE)), int(round((v - v0) * _SCALE)))
            cv2.circle(disc, centre, int(round(r * _SCALE)), 255, -1, cv2.LINE_AA, _SHIFT)
            acc += disc
        alpha = (acc / (255.0 * len(uv)))[..., None]
        patch = img[v0:v1, u0:u1].astype(np.float32)
        img[v0:v1, u0:u1] = np.clip((1 - alpha) * patch + alpha * self.color, 0, 255).astype(
            np.uint8
        )


def chessboard_corners(pattern: tuple[int, int], square: float) -> np.ndarray:
    """``[cols * rows, 3]`` inner-corner coordinates of a chessboard in its own frame
    (z = 0), in OpenCV's ``findChessboardCorners`` order (row by row) [m]."""
    cols, rows = pattern
    grid = np.mgrid[0:cols, 0:rows].T.reshape(-1, 2).astype(np.float64) * square
    return np.hstack([grid, np.zeros((len(grid), 1))])


def render_chessboard(
    camera: Camera,
    pattern: tuple[int, int],
    square: float,
    board_rot: np.ndarray,
    board_pos: np.ndarray,
    noise_std: float = 1.0,
    seed: int = 0,
) -> np.ndarray:
    """``[H, W, 3]`` uint8 BGR image of a flat chessboard with ``pattern = (cols, rows)``
    inner corners and ``square`` [m], whose frame (origin at the first inner corner, z = its
    normal) is at ``board_pos [3]``, ``board_rot [3, 3]`` in the world; a white margin of
    one square around it, grey background."""
    w, h = camera.size
    img = np.full((h, w, 3), 90, dtype=np.uint8)
    cols, rows = pattern
    rot, pos = np.asarray(board_rot, dtype=np.float64), np.asarray(board_pos, dtype=np.float64)

    def world(x0: float, x1: float, y0: float, y1: float) -> np.ndarray:
        return _rect(x0, x1, y0, y1, 0.0) @ rot.T + pos

    _fill(
        img,
        camera,
        world(-2 * square, (cols + 1) * square, -2 * square, (rows + 1) * square),
        (235,) * 3,
    )
    for i in range(-1, cols):
        for j in range(-1, rows):
            if (i + j) % 2 == 0:
                sq = world(i * square, (i + 1) * square, j * square, (j + 1) * square)
                _fill(img, camera, sq, (20, 20, 20))
    if noise_std > 0:
        noise = np.random.default_rng(seed).normal(0.0, noise_std, img.shape)
        img = np.clip(img + noise, 0, 255).astype(np.uint8)
    return img
