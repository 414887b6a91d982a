"""experiments/calibrate_vision.py: the measured pipeline and the noise-model config it
writes (loadable as an env config whose noise matches the measured spread)."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import yaml

from ttrl.config import structured
from ttrl.envs.config import EnvConfig

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT / "experiments"))
import calibrate_vision  # noqa: E402


def test_noise_config_is_written_from_the_measurement(tmp_path: Path) -> None:
    out = tmp_path / "vision_noise.yaml"
    res = calibrate_vision.main(["--balls", "3", "--out", str(out), "--json",
                                 str(tmp_path / "r.json")])  # fmt: skip
    assert res["samples"] == 3 * 7 and res["frames"] >= 21
    # Sub-millimetre to millimetre errors of the rendered pipeline (perfect calibration).
    assert 0.0 < res["error"]["median_mm"] < 2.0
    raw = yaml.safe_load(out.read_text())
    assert raw["defaults"] == ["default", "_self_"]
    cfg = structured(EnvConfig, {"vision": raw["vision"]}, "env")
    assert np.allclose(cfg.vision.noise_std_xyz, res["noise_std_xyz"], rtol=1e-3)
    assert cfg.observation == "noise"  # the file configures the noise model, not the renderer
