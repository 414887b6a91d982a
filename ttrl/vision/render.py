"""Synthetic camera frames of the table, the net and the ball (an analytic projection drawn
with OpenCV), and ChArUco board images for the calibration tool.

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
from ttrl.vision.config import BALL_BGR, BoardConfig, RenderConfig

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
# A board frame with its printed (-z) side up: x along world x, z down.
_FACE_UP = np.diag([1.0, -1.0, -1.0])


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
        self._noise: list[tuple[np.ndarray, np.ndarray]] = []
        if self.cfg.noise_std > 0:
            h, w = self.background.shape[:2]
            for _ in range(_NOISE_FIELDS):
                field = np.empty((h + _NOISE_PAD, w + _NOISE_PAD, 3), dtype=np.int16)
                cv2.setRNGSeed(int(self.rng.integers(2**31)))
                s = self.cfg.noise_std
                cv2.randn(field, (0.0, 0.0, 0.0), (s, s, s))  # per-channel scalars
                pos = np.clip(field, 0, 255).astype(np.uint8)
                neg = np.clip(-field, 0, 255).astype(np.uint8)
                self._noise.append((pos, neg))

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
        g = self.cfg.gain if gain is None else float(gain)
        gained = (lambda im: cv2.convertScaleAbs(im, alpha=g)) if g != 1.0 else (lambda im: im)
        noise = self._draw_noise()
        # The whole frame is the background plus noise; only the ball's patch is composed
        # (the frame-sized float work of a blend would cost 10x the rest).
        img = self._noisy(gained(self.background), noise, np.s_[:, :])
        if path is not None:
            drawn = self._ball_patch(np.asarray(path, dtype=np.float64).reshape(-1, 3))
            if drawn is not None:
                box, patch = drawn
                img[box] = self._noisy(gained(patch), noise, box)
        return img

    def _draw_noise(self) -> tuple[np.ndarray, np.ndarray] | None:
        """Random windows (positive part, negative part) of one pre-drawn noise field."""
        if not self._noise:
            return None
        h, w = self.background.shape[:2]
        k, dy, dx = self.rng.integers(len(self._noise)), *self.rng.integers(_NOISE_PAD, size=2)
        pos, neg = self._noise[k]
        return pos[dy : dy + h, dx : dx + w], neg[dy : dy + h, dx : dx + w]

    @staticmethod
    def _noisy(img: np.ndarray, noise: tuple[np.ndarray, np.ndarray] | None, box) -> np.ndarray:
        """``clip(img + n)`` for the noise ``n = pos - neg`` over ``box`` (a new array):
        two saturating uint8 operations (only one of pos, neg is non-zero per element)."""
        if noise is None:
            return img.copy()
        out = cv2.add(img, noise[0][box])
        return cv2.subtract(out, noise[1][box], dst=out)

    def _ball_patch(self, path: np.ndarray) -> tuple[tuple[slice, slice], np.ndarray] | None:
        """(the image box, the noise-free background of the box with the ball blended in)."""
        cam = self.camera
        z = cam.depth(path)
        if (z <= 0.05).any():
            return None
        uv = cam.project(path)
        radii = cam.K[0, 0] * self.ball_radius / z
        h, w = self.background.shape[:2]
        pad = float(radii.max()) + 3.0
        u0 = max(int(np.floor(uv[:, 0].min() - pad)), 0)
        u1 = min(int(np.ceil(uv[:, 0].max() + pad)) + 1, w)
        v0 = max(int(np.floor(uv[:, 1].min() - pad)), 0)
        v1 = min(int(np.ceil(uv[:, 1].max() + pad)) + 1, h)
        if u1 <= u0 or v1 <= v0:
            return None  # entirely outside the image
        acc = np.zeros((v1 - v0, u1 - u0), dtype=np.float32)
        disc = np.zeros_like(acc, dtype=np.uint8)
        for (u, v), r in zip(uv, radii, strict=True):
            disc[:] = 0
            centre = (int(round((u - u0) * _SCALE)), int(round((v - v0) * _SCALE)))
            cv2.circle(disc, centre, int(round(r * _SCALE)), 255, -1, cv2.LINE_AA, _SHIFT)
            acc += disc
        alpha = (acc / (255.0 * len(uv)))[..., None]
        box = np.s_[v0:v1, u0:u1]
        patch = self.background[box].astype(np.float32)
        return box, np.clip((1 - alpha) * patch + alpha * self.color, 0, 255).astype(np.uint8)


def render_board(
    camera: Camera,
    board: BoardConfig,
    board_rot: np.ndarray,
    board_pos: np.ndarray,
    noise_std: float = 1.0,
    seed: int = 0,
) -> np.ndarray:
    """``[H, W, 3]`` uint8 BGR image of the ChArUco ``board`` (with a white margin of one
    square) whose frame (origin at its outer corner, x along its columns, z its normal;
    OpenCV's board coordinates) is at ``board_pos [3]``, ``board_rot [3, 3]`` in the world,
    on a grey background. The planar board maps to the image by a homography (no
    distortion) or, with distortion, through the undistorted pixel of every image pixel;
    drawn at twice the resolution and area-averaged."""
    from ttrl.vision.calibration import make_board

    ppm = 400.0  # board image pixels per metre
    margin = int(round(board.square * ppm))
    cols, rows = board.squares
    size = (int(round(cols * board.square * ppm)) + 2 * margin,
            int(round(rows * board.square * ppm)) + 2 * margin)  # fmt: skip
    src = make_board(board).generateImage(size, marginSize=margin)
    rot, pos = np.asarray(board_rot, dtype=np.float64), np.asarray(board_pos, dtype=np.float64)
    h_cam = camera.K @ np.column_stack(
        [camera.R @ rot[:, 0], camera.R @ rot[:, 1], camera.R @ pos + camera.t]
    )  # board (X, Y, 1) [m] -> ideal pixel
    # Board image index i <-> X = (i + 0.5 - margin) / ppm (pixel centres).
    s = np.array(
        [[1 / ppm, 0, (0.5 - margin) / ppm], [0, 1 / ppm, (0.5 - margin) / ppm], [0, 0, 1]]
    )
    w, h = camera.size
    up = np.array([[2.0, 0, 0.5], [0, 2.0, 0.5], [0, 0, 1]])  # pixel u -> 2x grid 2u + 0.5
    if not np.any(camera.dist):
        big = cv2.warpPerspective(
            src, up @ h_cam @ s, (2 * w, 2 * h), flags=cv2.INTER_LINEAR, borderValue=90
        )
    else:
        gu, gv = np.meshgrid((np.arange(2 * w) - 0.5) / 2.0, (np.arange(2 * h) - 0.5) / 2.0)
        ideal = camera.undistort(np.stack([gu.ravel(), gv.ravel()], -1))
        back = np.linalg.inv(h_cam @ s) @ np.vstack([ideal.T, np.ones(len(ideal))])
        mx = (back[0] / back[2]).reshape(2 * h, 2 * w).astype(np.float32)
        my = (back[1] / back[2]).reshape(2 * h, 2 * w).astype(np.float32)
        big = cv2.remap(src, mx, my, cv2.INTER_LINEAR, borderValue=90)
    img = cv2.cvtColor(cv2.resize(big, (w, h), interpolation=cv2.INTER_AREA), cv2.COLOR_GRAY2BGR)
    if noise_std > 0:
        noise = np.random.default_rng(seed).normal(0.0, noise_std, img.shape)
        img = np.clip(img + noise, 0, 255).astype(np.uint8)
    return img


def calibration_views(
    cameras: list[Camera],
    board: BoardConfig,
    n_views: int,
    seed: int = 0,
    noise_std: float = 1.0,
) -> tuple[list[list[np.ndarray]], list[tuple[np.ndarray, np.ndarray]]]:
    """Simultaneous views of the calibration ``board`` by all ``cameras``: held over the
    table at random positions (0.4-1.0 m above it) and tilts (up to 40 deg), each pose seen
    whole by every camera.

    Returns:
        ``(images, poses)``: ``images[c][i]`` the view of camera ``c`` of pose ``i``;
        ``poses[i] = (rot [3, 3], pos [3])`` of the board in the world.
    """
    from scipy.spatial.transform import Rotation

    rng = np.random.default_rng(seed)
    cols, rows = board.squares
    sq = board.square
    hi_x, hi_y = (cols + 1) * sq, (rows + 1) * sq
    outline = np.array([[-sq, -sq, 0], [hi_x, -sq, 0], [hi_x, hi_y, 0], [-sq, hi_y, 0]])
    centre = np.array([0.5 * cols * sq, 0.5 * rows * sq, 0.0])
    images: list[list[np.ndarray]] = [[] for _ in cameras]
    poses: list[tuple[np.ndarray, np.ndarray]] = []
    while len(poses) < n_views:
        tilt = rng.uniform(-40.0, 40.0, size=2)
        r = Rotation.from_euler("xyz", [*tilt, rng.uniform(-180, 180)], degrees=True).as_matrix()
        r = r @ _FACE_UP  # the printed side up, towards the ceiling cameras
        mid = np.array([rng.uniform(-0.8, 0.8), rng.uniform(-0.35, 0.35), rng.uniform(1.15, 1.75)])
        pos = mid - r @ centre
        world = outline @ r.T + pos
        if not all(
            c.in_image(c.project(world), margin=10).all()
            and (c.depth(world) > 0).all()
            and (c.R[2] @ r[:, 2]) > 0.35  # the printed side (-z, OpenCV's) faces the camera
            for c in cameras
        ):
            continue
        poses.append((r, pos))
        for c, ims in zip(cameras, images, strict=True):
            ims.append(render_board(c, board, r, pos, noise_std, int(rng.integers(2**31))))
    return images, poses
