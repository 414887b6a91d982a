"""experiments/export_urdf.py and experiments/render.py (the README's commands)."""

from __future__ import annotations

import math
import sys
import xml.etree.ElementTree as ET
from pathlib import Path

import pytest
from _entry import ROOT
from hydra import compose, initialize_config_dir

from ttrl.training.cli import prepare_argv
from ttrl.training.run import run_render
from ttrl.training.store import load_config

sys.path.insert(0, str(ROOT / "experiments"))
import export_urdf  # noqa: E402


def test_export_urdf_writes_the_configured_arm(tmp_path: Path) -> None:
    out = export_urdf.main(["--out", str(tmp_path / "arm.urdf")])
    root = ET.parse(out).getroot()
    joints = [j for j in root.iter("joint") if j.get("type") == "revolute"]
    cfg = load_config("robot", "paper_arm")  # the YAML the URDF must follow, in degrees
    assert len(joints) == len(cfg["dh"]) == 6
    for j, (lo, hi), v in zip(
        joints, cfg["position_limits_deg"], cfg["velocity_limits_deg_s"], strict=True
    ):
        lim = j.find("limit")
        assert float(lim.get("lower")) == pytest.approx(math.radians(lo), abs=1e-12)
        assert float(lim.get("upper")) == pytest.approx(math.radians(hi), abs=1e-12)
        assert float(lim.get("velocity")) == pytest.approx(math.radians(v), abs=1e-12)
    assert "racket" in {link.get("name") for link in root.iter("link")}
    with pytest.raises(SystemExit) as exc:
        export_urdf.main(["--robot", "nope", "--out", str(tmp_path / "x.urdf")])
    assert exc.value.code == 2 and not (tmp_path / "x.urdf").exists()


def _render_cfg(overrides: list[str]):
    with initialize_config_dir(config_dir=str(ROOT / "conf"), version_base="1.3"):
        return compose(config_name="render", overrides=overrides)


def test_render_a_checkpoint_episode(trained_run: Path, tmp_path: Path) -> None:
    out = tmp_path / "ep.png"
    argv = ["render.py", f"checkpoint={trained_run}", "batch=4", "index=2", f"out={out}"]
    assert prepare_argv("render", argv) == argv
    assert run_render(_render_cfg(argv[1:])) == out
    png = out.read_bytes()
    assert png[:4] == b"\x89PNG" and len(png) > 20_000


def test_render_bad_commands(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    for args, key in (
        (["agent=model_based", f"out={tmp_path}/ep.gif"], "out"),
        (["agent=model_based", "batch=4", "index=4"], "index"),
        (["agent=hybrid_rl"], "needs checkpoint"),
    ):
        with pytest.raises(SystemExit):
            prepare_argv("render", ["render.py", *args])
        err = capsys.readouterr().err
        assert err.startswith("error: ") and key in err, err
    assert list(tmp_path.iterdir()) == []
