"""Camera calibration (OpenCV) and its YAML file.

- :func:`calibrate_intrinsics`: K and distortion from views of a ChArUco board
  (``cv2.aruco.CharucoDetector``, ``cv2.calibrateCamera``).
- :func:`calibrate_stereo`: the second camera's pose relative to the first from simultaneous
  views (``cv2.stereoCalibrate``, intrinsics fixed).
- :func:`world_pose`: a camera's pose in the world (table) frame from points of known world
  position, e.g. the table corners or the board lying on the table (``cv2.solvePnP``).
- :func:`calibrate_rig`: all three for a two-camera rig (``experiments/calibrate_cameras.py``).
- :func:`save_calibration` / :func:`load_calibration`: the cameras as YAML; a missing or
  inconsistent file raises an error naming it.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import yaml

from ttrl.vision.camera import Camera
from ttrl.vision.config import BoardConfig

FORMAT_VERSION = 1
_MIN_CORNERS = 8  # corners of one view worth using (calibrateCamera needs >= 4, non-collinear)


@dataclass(frozen=True)
class Intrinsics:
    """Result of :func:`calibrate_intrinsics`.

    Attributes:
        K: ``[3, 3]`` intrinsic matrix [px].
        dist: ``[5]`` distortion (k1, k2, p1, p2, k3).
        rms: RMS reprojection error over all corners [px].
        size: (width, height) [px].
        used: indices of the images in which the board was found.
    """

    K: np.ndarray
    dist: np.ndarray
    rms: float
    size: tuple[int, int]
    used: list[int]


@lru_cache(maxsize=8)
def _board(squares: tuple[int, int], square: float, marker: float, dictionary: str) -> Any:
    if not hasattr(cv2.aruco, dictionary):
        raise ValueError(f"board.dictionary: cv2.aruco has no {dictionary!r}")
    d = cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, dictionary))
    return cv2.aruco.CharucoBoard(squares, square, marker, d)


def make_board(board: BoardConfig) -> Any:
    """The ``cv2.aruco.CharucoBoard`` of ``board``."""
    return _board(tuple(board.squares), board.square, board.marker, board.dictionary)


def find_board(
    image: np.ndarray, board: BoardConfig
) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
    """``(ids [N], image points [N, 2] px, board points [N, 3] m)`` of the ChArUco corners
    found in ``image`` (BGR or grey uint8), or None with fewer than 8."""
    gray = image if image.ndim == 2 else cv2.cvtColor(image, cv2.COLOR_BGR2GRAY)
    b = make_board(board)
    corners, ids, _, _ = cv2.aruco.CharucoDetector(b).detectBoard(gray)
    if ids is None or len(ids) < _MIN_CORNERS:
        return None
    ids = np.asarray(ids).reshape(-1)
    obj = np.asarray(b.getChessboardCorners(), dtype=np.float64)[ids]
    return ids, np.asarray(corners, dtype=np.float64).reshape(-1, 2), obj


def _check_images(name: str, images: Sequence[np.ndarray]) -> tuple[int, int]:
    if len(images) == 0:
        raise ValueError(f"{name}: empty")
    for i, im in enumerate(images):
        if not isinstance(im, np.ndarray) or im.dtype != np.uint8 or im.ndim not in (2, 3):
            raise ValueError(f"{name}[{i}]: expected a uint8 image [H, W] or [H, W, 3]")
    sizes = {(im.shape[1], im.shape[0]) for im in images}
    if len(sizes) != 1:
        raise ValueError(f"{name}: expected one image size, got {sorted(sizes)}")
    return sizes.pop()


def calibrate_intrinsics(images: Sequence[np.ndarray], board: BoardConfig) -> Intrinsics:
    """K and distortion of one camera from views of the ChArUco ``board`` (``[H, W, 3]``
    uint8 BGR images, all of one size).

    Raises:
        ValueError: naming ``images`` when they are malformed, differ in size or fewer than
            3 show the board.
    """
    size = _check_images("images", images)
    used, objs, pts = [], [], []
    for i, im in enumerate(images):
        found = find_board(im, board)
        if found is not None:
            used.append(i)
            objs.append(found[2].astype(np.float32))
            pts.append(found[1].astype(np.float32))
    if len(used) < 3:
        raise ValueError(
            f"images: the board was found in {len(used)} of {len(images)} images; need 3"
        )
    rms, k, dist, _, _ = cv2.calibrateCamera(objs, pts, size, None, None)
    return Intrinsics(k, dist.ravel()[:5], float(rms), size, used)


def calibrate_stereo(
    images_a: Sequence[np.ndarray],
    images_b: Sequence[np.ndarray],
    board: BoardConfig,
    cam_a: Intrinsics,
    cam_b: Intrinsics,
) -> tuple[np.ndarray, np.ndarray, float]:
    """``(R [3, 3], T [3], rms px)``: camera b's pose relative to camera a
    (``x_b = R x_a + T``) from simultaneous views of the board (pairs ``images_a[i]``,
    ``images_b[i]``; the corners both see), the intrinsics held fixed.

    Raises:
        ValueError: naming ``images_b`` when the lists differ in length, or
            ``images_a``/``images_b`` when fewer than 3 pairs show the board in both.
    """
    if len(images_a) != len(images_b):
        raise ValueError(
            f"images_b: expected as many images as images_a ({len(images_a)}), got {len(images_b)}"
        )
    objs, pts_a, pts_b = [], [], []
    for im_a, im_b in zip(images_a, images_b, strict=True):
        fa, fb = find_board(im_a, board), find_board(im_b, board)
        if fa is None or fb is None:
            continue
        common, ia, ib = np.intersect1d(fa[0], fb[0], return_indices=True)
        if len(common) < _MIN_CORNERS:
            continue
        objs.append(fa[2][ia].astype(np.float32))
        pts_a.append(fa[1][ia].astype(np.float32))
        pts_b.append(fb[1][ib].astype(np.float32))
    if len(objs) < 3:
        raise ValueError(
            f"images_a, images_b: the board was found in both images of {len(objs)} pairs; need 3"
        )
    out = cv2.stereoCalibrate(
        objs, pts_a, pts_b, cam_a.K, cam_a.dist, cam_b.K, cam_b.dist, cam_a.size,
        flags=cv2.CALIB_FIX_INTRINSIC,
        criteria=(cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_MAX_ITER, 100, 1e-7),
    )  # fmt: skip
    rms, r, t = out[0], out[5], out[6]
    return np.asarray(r, dtype=np.float64), np.asarray(t, dtype=np.float64).ravel(), float(rms)


def world_pose(
    K: np.ndarray, dist: np.ndarray, image_points: np.ndarray, world_points: np.ndarray
) -> tuple[np.ndarray, np.ndarray, float]:
    """``(R [3, 3], t [3], rms px)``: the world -> camera pose from ``image_points [N, 2]``
    [px] of ``world_points [N, 3]`` [m] (N >= 4: e.g. the table's four corners), by
    ``cv2.solvePnP`` (SQPnP, refined iteratively).

    Raises:
        ValueError: naming ``image_points`` / ``world_points`` for mismatched or too few points.
    """
    img = np.asarray(image_points, dtype=np.float64).reshape(-1, 2)
    wp = np.asarray(world_points, dtype=np.float64).reshape(-1, 3)
    if len(img) != len(wp):
        raise ValueError(
            f"image_points: {len(img)} points for {len(wp)} world_points (expected equal)"
        )
    if len(wp) < 4:
        raise ValueError(f"world_points: need at least 4 points, got {len(wp)}")
    # SQPnP: globally optimal for any N >= 3, coplanar points included (IPPE returns NaN
    # on float64 input in this OpenCV build); then Levenberg-Marquardt refinement.
    ok, rvec, tvec = cv2.solvePnP(wp, img, K, dist, flags=cv2.SOLVEPNP_SQPNP)
    if not ok or not np.isfinite(rvec).all():
        raise ValueError("image_points: cv2.solvePnP found no pose")
    ok, rvec, tvec = cv2.solvePnP(wp, img, K, dist, rvec, tvec, True, cv2.SOLVEPNP_ITERATIVE)
    rot, trans = cv2.Rodrigues(rvec)[0], tvec.ravel()
    proj, _ = cv2.projectPoints(wp, rvec, tvec, K, dist)
    rms = float(np.sqrt(np.mean(np.sum((proj.reshape(-1, 2) - img) ** 2, -1))))
    return rot, trans, rms


def calibrate_rig(
    views: Mapping[str, Sequence[np.ndarray]],
    world_views: Mapping[str, np.ndarray],
    board: BoardConfig,
    board_rot: np.ndarray,
    board_pos: np.ndarray,
) -> tuple[list[Camera], dict[str, Any]]:
    """Calibrate a two-camera rig.

    Intrinsics from each camera's ``views`` (lists of simultaneous images, camera name ->
    images in the same order), the second camera's pose relative to the first from the
    pairs, and the first camera's world pose from its ``world_views`` image of the board
    lying at ``board_rot [3, 3]``, ``board_pos [3]`` in the world (the second camera's world
    pose follows from the stereo pose; its own view of the board checks it).

    Returns:
        ``(cameras, info)``: the calibrated cameras in the order of ``views`` and the RMS
        errors [px] and the check's disagreement [m] in ``info``.

    Raises:
        ValueError: naming the camera and the images when a step fails.
    """
    names = list(views)
    if len(names) != 2:
        raise ValueError(f"views: expected the images of 2 cameras, got {names}")
    missing = set(names) - set(world_views)
    if missing:
        raise ValueError(f"world_views: no image of the board on the table for {sorted(missing)}")
    intr = {}
    for n in names:
        try:
            intr[n] = calibrate_intrinsics(views[n], board)
        except ValueError as err:
            raise ValueError(f"views[{n!r}]: {err}") from err
    a, b = names
    r_ab, t_ab, rms_stereo = calibrate_stereo(views[a], views[b], board, intr[a], intr[b])
    rot, pos = np.asarray(board_rot, dtype=np.float64), np.asarray(board_pos, dtype=np.float64)
    poses = {}
    for n in names:
        found = find_board(world_views[n], board)
        if found is None:
            raise ValueError(f"world_views[{n!r}]: the board was not found")
        poses[n] = world_pose(intr[n].K, intr[n].dist, found[1], found[2] @ rot.T + pos)
    r_a, t_a, rms_world = poses[a]
    r_b, t_b = r_ab @ r_a, r_ab @ t_a + t_ab
    cams = [
        Camera(a, intr[a].K, intr[a].dist, r_a, t_a, intr[a].size),
        Camera(b, intr[b].K, intr[b].dist, r_b, t_b, intr[b].size),
    ]
    own_b = Camera(b, intr[b].K, intr[b].dist, poses[b][0], poses[b][1], intr[b].size)
    info = {
        "rms_intrinsics_px": {n: intr[n].rms for n in names},
        "views_used": {n: len(intr[n].used) for n in names},
        "rms_stereo_px": rms_stereo,
        "rms_world_px": rms_world,
        "world_check_m": float(np.linalg.norm(own_b.center - cams[1].center)),
    }
    return cams, info


# ---------------------------------------------------------------------- YAML file
def save_calibration(
    path: str | Path, cameras: Sequence[Camera], info: dict[str, Any] | None = None
) -> Path:
    """Write ``cameras`` (intrinsics, distortion, world pose, size) and ``info`` (e.g.
    RMS errors) to the YAML file ``path``; returns the path."""
    path = Path(path)
    data = {
        "version": FORMAT_VERSION,
        "cameras": [
            {
                "name": c.name,
                "size": list(c.size),
                "K": c.K.tolist(),
                "dist": c.dist.tolist(),
                "R": c.R.tolist(),
                "t": c.t.tolist(),
            }
            for c in cameras
        ],
        "info": dict(info or {}),
    }
    path.write_text(
        "# Camera calibration (ttrl.vision.calibration): world frame of ttrl.frames,\n"
        "# x_cam = R x_world + t [m], K [px], OpenCV distortion (k1, k2, p1, p2, k3).\n"
        + yaml.safe_dump(data, sort_keys=False)
    )
    return path


def load_calibration(path: str | Path) -> list[Camera]:
    """The cameras of a calibration YAML written by :func:`save_calibration`.

    Raises:
        FileNotFoundError: naming the file when it does not exist.
        ValueError: naming the file and the entry when it is not valid YAML, lacks a key,
            has a wrong shape, a non-rotation R, or two cameras of one name.
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{path}: calibration file not found")
    try:
        data = yaml.safe_load(path.read_text())
    except yaml.YAMLError as err:
        raise ValueError(f"{path}: not valid YAML ({err})") from err
    if not isinstance(data, dict) or "cameras" not in data:
        raise ValueError(f"{path}: expected a mapping with a 'cameras' list")
    if data.get("version") != FORMAT_VERSION:
        raise ValueError(
            f"{path}: version {data.get('version')!r}; this ttrl reads version {FORMAT_VERSION}"
        )
    cams = data["cameras"]
    if not isinstance(cams, list) or not cams:
        raise ValueError(f"{path}: 'cameras' must be a non-empty list")
    out: list[Camera] = []
    for i, c in enumerate(cams):
        where = f"{path}: cameras[{i}]"
        if not isinstance(c, dict):
            raise ValueError(f"{where}: expected a mapping")
        missing = {"name", "size", "K", "dist", "R", "t"} - set(c)
        if missing:
            raise ValueError(f"{where}: missing keys {sorted(missing)}")
        try:
            out.append(Camera(str(c["name"]), c["K"], c["dist"], c["R"], c["t"], tuple(c["size"])))
        except (TypeError, ValueError) as err:
            raise ValueError(f"{where}: {err}") from err
    names = [c.name for c in out]
    if len(set(names)) != len(names):
        raise ValueError(f"{path}: camera names repeat: {names}")
    return out


def camera_by_name(cameras: Sequence[Camera], name: str, source: str | Path) -> Camera:
    """The camera called ``name``; ValueError naming ``source`` (the file) if absent."""
    for c in cameras:
        if c.name == name:
            return c
    raise ValueError(f"{source}: no camera named {name!r} (has {[c.name for c in cameras]})")
