"""Calibrate the two ball cameras from a folder of ChArUco board images; write the YAML.

    python experiments/calibrate_cameras.py calib/ --out calibration.yaml
    python experiments/calibrate_cameras.py calib/ --render 12   # render a synthetic set first

The folder holds ``board.yaml`` (the board: ``squares``, ``square``, ``marker`` [m],
``dictionary``; ``table_pose``: ``position`` [m] and ``rpy_deg`` of the board frame when it
lies on the table), one sub-folder per camera with simultaneous views (paired by file name)
and ``world/<camera>.png``: each camera's image of the board lying on the table. Intrinsics
(``cv2.calibrateCamera``), the stereo pose (``cv2.stereoCalibrate``) and the world pose
(``cv2.solvePnP``) go into the YAML that ``env.stereo.calibration`` reads.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import cv2
import numpy as np
import yaml

from ttrl.training.cli import fail


def main(argv: list[str] | None = None) -> Path | None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("folder", help="folder of board.yaml, <camera>/*.png and world/<camera>.png")
    ap.add_argument("--out", default="calibration.yaml", help="calibration YAML to write")
    ap.add_argument(
        "--render", type=int, default=0, metavar="N",
        help="first render N synthetic views of the default rig into folder",
    )  # fmt: skip
    ap.add_argument("--seed", type=int, default=0, help="seed of the rendered board poses")
    args = ap.parse_args(argv)
    from scipy.spatial.transform import Rotation

    from ttrl.vision import BoardConfig
    from ttrl.vision.calibration import calibrate_rig, save_calibration

    folder = Path(args.folder)
    if args.render:
        render_set(folder, args.render, args.seed)
    spec_file = folder / "board.yaml"
    if not spec_file.is_file():
        fail(f"{spec_file}: board description not found")
    try:
        spec = yaml.safe_load(spec_file.read_text()) or {}
        pose = spec.pop("table_pose")
        board = BoardConfig(**{k: tuple(v) if isinstance(v, list) else v for k, v in spec.items()})
        rot = Rotation.from_euler("xyz", pose["rpy_deg"], degrees=True).as_matrix()
        pos = np.asarray(pose["position"], dtype=np.float64)
    except (yaml.YAMLError, KeyError, TypeError, ValueError) as err:
        fail(f"{spec_file}: {err!r}")
    names = sorted(p.name for p in folder.iterdir() if p.is_dir() and p.name != "world")
    if len(names) != 2:
        fail(f"{folder}: expected 2 camera folders (besides world/), found {names}")
    files = [sorted(p.name for p in (folder / n).glob("*.png")) for n in names]
    if files[0] != files[1] or not files[0]:
        fail(f"{folder}: {names[0]}/ and {names[1]}/ must hold the same file names (pairs)")
    views = {n: [_read(folder / n / f) for f in files[0]] for n in names}
    world = {n: _read(folder / "world" / f"{n}.png") for n in names}
    try:
        cams, info = calibrate_rig(views, world, board, rot, pos)
    except ValueError as err:
        fail(f"{folder}: {err}")
    out = save_calibration(args.out, cams, info)
    print(f"{out}: {', '.join(names)}; " + ", ".join(f"{k} {v}" for k, v in info.items()))
    return out


def _read(path: Path) -> np.ndarray:
    img = cv2.imread(str(path), cv2.IMREAD_COLOR)
    if img is None:
        fail(f"{path}: not found or not an image")
    return img


def render_set(folder: Path, n_views: int, seed: int) -> None:
    """Write a synthetic calibration set of the default rig into ``folder``."""
    from ttrl.envs.config import EnvConfig
    from ttrl.vision import BoardConfig, calibration_views, render_board
    from ttrl.vision.pipeline import rig_cameras

    cams = rig_cameras(EnvConfig.default().stereo)
    board = BoardConfig()
    images, _ = calibration_views(cams, board, n_views, seed=seed)
    pose = {"position": [-0.4, 0.3, 0.76], "rpy_deg": [180.0, 0.0, 0.0]}  # printed side up
    (folder / "world").mkdir(parents=True, exist_ok=True)
    for cam, ims in zip(cams, images, strict=True):
        (folder / cam.name).mkdir(exist_ok=True)
        for i, im in enumerate(ims):
            cv2.imwrite(str(folder / cam.name / f"{i:03d}.png"), im)
        rot = np.diag([1.0, -1.0, -1.0])
        cv2.imwrite(
            str(folder / "world" / f"{cam.name}.png"),
            render_board(cam, board, rot, np.array(pose["position"])),
        )
    spec = {
        "squares": list(board.squares),
        "square": board.square,
        "marker": board.marker,
        "dictionary": board.dictionary,
        "table_pose": pose,
    }
    (folder / "board.yaml").write_text(yaml.safe_dump(spec, sort_keys=False))


if __name__ == "__main__":
    main(sys.argv[1:])
