"""Fixtures of the robot tests."""

from __future__ import annotations

import pytest

from ttrl.kinematics import Arm


@pytest.fixture(scope="session")
def arm() -> Arm:
    return Arm.default()
