"""The hardware configs compose (Hydra, the structured schema) and the loop-timing summary
counts what it is given."""

from __future__ import annotations

import numpy as np
import pytest
from hydra import compose, initialize_config_dir

from robot.config import HardwareConfig, register
from robot.control import LoopTiming
from ttrl.config import conf_dir


@pytest.mark.parametrize("name", ["serial", "twin"])
def test_hardware_configs_compose(name: str) -> None:
    register()
    with initialize_config_dir(config_dir=str(conf_dir()), version_base="1.3"):
        cfg = compose(overrides=[f"+robot/hardware@hardware={name}"])
    hw = HardwareConfig.from_mapping(cfg.hardware)
    assert hw.name == name and hw.supervisor.rate == hw.controller.rate == 200.0
    if name == "serial":
        assert hw.driver.kind == "serial" and len(hw.cameras) == 2
        assert (hw.cameras[0].width, hw.cameras[0].height, hw.cameras[0].fps) == (1280, 800, 83.0)
    else:  # the twin's cameras render frames through the real cameras' path
        assert hw.driver.kind == "twin" and hw.twin.vision == "render"
    with pytest.raises(ValueError, match="twin.vision: expected one of render | noise"):
        HardwareConfig.from_mapping({"twin": {"vision": "pixels"}})
    with pytest.raises(ValueError, match="hardware.supervisor.vision_timout"):
        HardwareConfig.from_mapping({"supervisor": {"vision_timout": 0.1}})
    with pytest.raises(ValueError, match="driver.kind"):
        HardwareConfig.from_mapping({"driver": {"kind": "usb"}})


def test_loop_timing_summary() -> None:
    t = LoopTiming(period=0.005, overrun_factor=1.5)
    late = [0.0, 0.001, -0.0005, 0.002, 0.0]
    busy = [0.001, 0.002, 0.007, 0.006, 0.008]  # the last two run past 7.5 ms with lateness
    for a, b in zip(late, busy, strict=True):
        t.add(a, b)
    s = t.summary()
    assert s["periods"] == 5
    assert s["overruns"] == sum(b + max(a, 0) > 0.0075 for a, b in zip(late, busy, strict=True))
    assert s["jitter_ms_max"] == pytest.approx(2.0)
    assert s["busy_ms_p99"] == pytest.approx(np.percentile(np.array(busy) * 1e3, 99))


def test_robot_play_on_the_twin(tmp_path) -> None:
    from robot.runs import run_play

    register()
    with initialize_config_dir(config_dir=str(conf_dir()), version_base="1.3"):
        cfg = compose(config_name="robot_play", overrides=["hardware=twin", "episodes=2"])
        compose(config_name="robot_finetune", overrides=["hardware=twin", "checkpoint=x"])
    out = run_play(cfg, tmp_path)
    assert out["episodes"] == 2 and out["hits"] >= 1  # the model-based agent on the twin
    assert len((tmp_path / "episodes.jsonl").read_text().splitlines()) == 2
    assert (tmp_path / "robot_summary.json").is_file()
    with pytest.raises(ValueError, match="hardware: expected one of"):
        run_play({**cfg, "hardware": "nope"}, tmp_path / "bad")
