"""Arm.default() is the paper's arm (RobotConfig's defaults, which conf/robot/paper_arm.yaml
selects); a partial config overrides them; bad configs raise ValueError naming the field."""

from __future__ import annotations

import copy
import math
from typing import Any

import numpy as np
import pytest
from _dh_reference import BASE_IN_WORLD, TABLE_II

from ttrl.kinematics import Arm, DHRow
from ttrl.training.store import load_config

CFG = load_config("robot", "paper_arm")


def test_default_is_the_papers_arm() -> None:
    arm = Arm.default()
    assert arm.n_joints == 6
    for row, (d, off, a, alpha) in zip(arm.dh, TABLE_II, strict=True):
        assert (row.d, row.a) == (d, a)
        assert row.theta_offset == pytest.approx(math.radians(off), abs=1e-15)
        assert row.alpha == pytest.approx(math.radians(alpha), abs=1e-15)
    np.testing.assert_allclose(
        arm.velocity_limits.numpy(), np.radians([180, 180, 220, 220, 200, 200])
    )
    pos, rot = arm.base_pose
    np.testing.assert_allclose(pos.numpy(), BASE_IN_WORLD)
    np.testing.assert_allclose(rot.numpy(), np.eye(3), atol=1e-15)
    assert arm.racket_radius == 0.075
    lim = arm.position_limits
    assert lim.shape == (6, 2) and (lim[:, 0] < lim[:, 1]).all()
    assert arm.within_limits(arm.home)


def _with(path: tuple[Any, ...], value: Any) -> dict[str, Any]:
    cfg = copy.deepcopy(CFG)
    node = cfg
    for key in path[:-1]:
        node = node[key]
    if value is _DELETE:
        del node[path[-1]]
    else:
        node[path[-1]] = value
    return cfg


_DELETE = object()


@pytest.mark.parametrize(
    ("path", "value", "field"),
    [
        (("dh",), [], "'dh'"),
        (("dh", 2), [0.0, 0.0, "x", -90.0], r"dh\[2\]"),
        (("dh", 1), [0.0, -90.0, 0.5], r"dh\[1\]"),
        (("dh", 3), [math.nan, 0.0, 0.0, 90.0], r"dh\[3\]"),
        (("velocity_limits_deg_s",), [180.0] * 5, "velocity_limits_deg_s"),
        (("velocity_limits_deg_s", 2), -1.0, "velocity_limits_deg_s"),
        (("position_limits_deg", 1), [90.0, -90.0], r"position_limits_deg\[1\]"),
        (("position_limits_deg",), [[-90.0, 90.0]] * 5, "position_limits_deg"),
        (("home_deg",), [0.0, 0.0, 120.0, 0.0, 30.0, 0.0], "home_deg"),
        (("home_deg",), "zeros", "home_deg"),
        (("base", "position"), [0.0, 0.0], r"base\.position"),
        (("base", "orientation"), [0.0, 0.0, 0.0], "base"),
        (("racket_offset", "rpy_deg"), [0.0, math.inf, 0.0], r"racket_offset\.rpy_deg"),
        (("racket", "radius"), -0.075, "racket_radius"),
        (("racket", "handle"), 0.1, "racket"),
        (("link_radius",), 0.0, "link_radius"),
        (("joint_names",), ["a", "a", "b", "c", "d", "e"], "joint_names"),
        (("nmae",), "typo", "nmae"),
    ],
)
def test_bad_config_names_the_field(path: tuple[Any, ...], value: Any, field: str) -> None:
    with pytest.raises(ValueError, match=field):
        Arm.from_config(_with(path, value))


def test_a_partial_config_overrides_the_papers_arm() -> None:
    # Keys left out keep the paper's values; the ones given replace them.
    arm = Arm.from_config({"velocity_scale": 0.5, "home_deg": [0.0, 0.0, 30.0, 0.0, 45.0, 0.0]})
    np.testing.assert_allclose(
        arm.velocity_limits.numpy(), np.radians([90, 90, 110, 110, 100, 100]), rtol=1e-14
    )
    np.testing.assert_allclose(arm.home.numpy(), np.radians([0, 0, 30, 0, 45, 0]), rtol=1e-14)
    assert [r.d for r in arm.dh] == [r[0] for r in TABLE_II]
    trimmed = {k: v for k, v in CFG.items() if k != "dh"}
    assert [r.a for r in Arm.from_config(trimmed).dh] == [r[2] for r in TABLE_II]


def test_constructor_validation() -> None:
    rows = [DHRow(0.1, 0.0, 0.2, 0.0)] * 2
    with pytest.raises(ValueError, match="position_limits"):
        Arm(rows, position_limits=[[0.0, 1.0]])
    with pytest.raises(ValueError, match="home"):
        Arm(rows, home=[4.0, 0.0])
    with pytest.raises(ValueError, match="velocity_limits"):
        Arm(rows, velocity_limits=[1.0, 0.0])
    with pytest.raises(ValueError, match="DHRow"):
        Arm([(0.1, 0.0, 0.2, 0.0)])  # type: ignore[list-item]
    with pytest.raises(ValueError, match="DHRow.d"):
        DHRow(math.nan, 0.0, 0.0, 0.0)
    with pytest.raises(ValueError, match="config must be a mapping"):
        Arm.from_config([1, 2])  # type: ignore[arg-type]


def test_a_modified_config_changes_the_arm() -> None:
    # Everything comes from the config: a longer flange moves the racket by exactly that.
    cfg = _with(("dh", 5), [0.3, 0.0, 0.0, 0.0])
    arm, ref = Arm.from_config(cfg), Arm.default()
    p1, r1 = arm.fk(arm.home)
    p0, _ = ref.fk(ref.home)
    np.testing.assert_allclose((p1 - p0).numpy(), 0.1 * r1[:, 2].numpy(), atol=1e-12)
