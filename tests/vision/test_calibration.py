"""Calibration end to end: rendered ChArUco views of the default rig -> the command-line
tool -> YAML -> cameras, compared with the true cameras; the file's error messages."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest
import yaml
from _rig import rig_cameras

from ttrl.vision import StereoConfig
from ttrl.vision.calibration import load_calibration, save_calibration, world_pose
from ttrl.vision.pipeline import StereoPipeline
from ttrl.vision.stereo import triangulate

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT / "experiments"))
import calibrate_cameras  # noqa: E402


@pytest.fixture(scope="module")
def calibrated(tmp_path_factory: pytest.TempPathFactory) -> Path:
    folder = tmp_path_factory.mktemp("calib")
    out = calibrate_cameras.main([str(folder), "--render", "6", "--out", str(folder / "cal.yaml")])
    assert out is not None
    return out


def test_tool_recovers_the_rig(calibrated: Path) -> None:
    cams = load_calibration(calibrated)
    true = rig_cameras()
    assert [c.name for c in cams] == [c.name for c in true]
    for c, t in zip(cams, true, strict=True):
        assert abs(c.K[0, 0] / t.K[0, 0] - 1) < 0.01  # focal length within 1 %
        assert np.abs(c.K[:2, 2] - t.K[:2, 2]).max() < 6.0  # principal point [px]
        assert np.linalg.norm(c.center - t.center) < 0.02  # optical centre within 2 cm
    # Points over the table triangulated with the calibration from the true pixels.
    rng = np.random.default_rng(3)
    pts = np.stack([rng.uniform(-1.3, 1.3, 50), rng.uniform(-0.7, 0.7, 50),
                    rng.uniform(0.8, 1.3, 50)], -1)  # fmt: skip
    x, _ = triangulate(cams[0], cams[1], true[0].project(pts), true[1].project(pts))
    err = np.linalg.norm(x - pts, axis=-1)
    assert np.median(err) < 0.01, np.median(err)
    info = yaml.safe_load(calibrated.read_text())["info"]
    assert info["rms_stereo_px"] < 0.5 and info["world_check_m"] < 0.03


def test_world_pose_from_table_corners() -> None:
    cam = rig_cameras()[0]
    corners = np.array([[1.37, 0.7625, 0.76], [-1.37, 0.7625, 0.76], [-1.37, -0.7625, 0.76],
                        [1.37, -0.7625, 0.76]])  # fmt: skip
    r, t, rms = world_pose(cam.K, cam.dist, cam.project(corners), corners)
    assert np.allclose(r, cam.R, atol=1e-6) and np.allclose(t, cam.t, atol=1e-6) and rms < 1e-6
    with pytest.raises(ValueError, match="world_points: need at least 4"):
        world_pose(cam.K, cam.dist, cam.project(corners[:3]), corners[:3])
    with pytest.raises(ValueError, match="image_points"):
        world_pose(cam.K, cam.dist, cam.project(corners[:3]), corners)


def test_calibration_file_errors_name_the_file(tmp_path: Path) -> None:
    missing = tmp_path / "none.yaml"
    with pytest.raises(FileNotFoundError, match="none.yaml"):
        load_calibration(missing)
    good = save_calibration(tmp_path / "ok.yaml", rig_cameras())
    assert [c.name for c in load_calibration(good)] == ["left", "right"]
    data = yaml.safe_load(good.read_text())
    bad = tmp_path / "bad.yaml"
    broken = {**data, "cameras": [{k: v for k, v in data["cameras"][0].items() if k != "K"}]}
    bad.write_text(yaml.safe_dump(broken))
    with pytest.raises(ValueError, match=r"bad.yaml: cameras\[0\]: missing keys \['K'\]"):
        load_calibration(bad)
    skew = {**data, "cameras": [dict(data["cameras"][0], R=[[1, 0, 0], [0, 1, 0], [0, 0.5, 1]])]}
    bad.write_text(yaml.safe_dump(skew))
    with pytest.raises(ValueError, match="bad.yaml.*not a rotation"):
        load_calibration(bad)
    bad.write_text("cameras: [1, 2")
    with pytest.raises(ValueError, match="bad.yaml: not valid YAML"):
        load_calibration(bad)
    # A calibration whose images are smaller than the rig's renders, or lacks a camera.
    small = [c for c in rig_cameras()]
    from ttrl.vision.camera import Camera

    small[1] = Camera("right", small[1].K * [[0.5], [0.5], [1]], small[1].dist, small[1].R,
                      small[1].t, (640, 400))  # fmt: skip
    wrong = save_calibration(tmp_path / "small.yaml", small)
    with pytest.raises(ValueError, match="small.yaml: camera 'right' is calibrated for 640x400"):
        StereoPipeline(StereoConfig(calibration=str(wrong)))
    one = save_calibration(tmp_path / "one.yaml", rig_cameras()[:1])
    with pytest.raises(ValueError, match="one.yaml: no camera named 'right'"):
        StereoPipeline(StereoConfig(calibration=str(one)))
