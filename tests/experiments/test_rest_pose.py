"""experiments/rest_pose.py: the rest-pose study on a few training balls."""

from __future__ import annotations

import importlib.util
import json
from pathlib import Path

from _entry import EXPERIMENTS, run_entry


def test_rest_pose_study_rows(tmp_path: Path) -> None:
    out = tmp_path / "rest.json"
    args = ["--q2", "0", "--q3", "45", "--balls", "20", "--out", str(out)]
    proc = run_entry("rest_pose", args, tmp_path)
    assert proc.returncode == 0, proc.stderr[-2000:]
    data = json.loads(out.read_text())
    assert data["stream"] == "train" and data["seed"] == 100
    (row,) = data["rows"]
    assert row["home_deg"] == [0.0, 0.0, 45.0, 0.0, 45.0, 0.0]  # q5 = 90 - q2 - q3
    # the earlier rest pose: the racket centre that ttrl/kinematics/config.py documents
    assert row["racket_at_rest_m"] == [-0.997, 0.08, 1.136]
    assert row["normal_at_rest"][0] == 1.0
    assert row["balls"] == 20 and 0 <= row["ret"] <= row["hit"] <= 100
    assert abs(sum(row["outcome_pct"].values()) - 100) < 0.5
    assert abs(sum(row["plan_reason_pct"].values()) - 100) < 0.5


def test_a_rest_pose_facing_down_is_skipped() -> None:
    spec = importlib.util.spec_from_file_location("rest_pose", EXPERIMENTS / "rest_pose.py")
    assert spec is not None and spec.loader is not None
    study = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(study)
    # q2 + q3 + q5 = 45 deg: the racket normal tilts 45 deg from +x (the agent needs +x)
    row = study.evaluate_home([0.0, 0.0, 45.0, 0.0, 0.0, 0.0], [], 10, 100, "train")
    assert "skipped" in row and "balls" not in row
    assert row["normal_at_rest"][0] < 0.8
