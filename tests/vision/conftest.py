"""Shared fixtures of the vision tests: the default stereo rig and its renderers."""

from __future__ import annotations

import cv2
import pytest
from _rig import rig_cameras

from ttrl.vision import Camera, FrameRenderer, RenderConfig

cv2.setNumThreads(1)


@pytest.fixture(scope="module")
def cameras() -> list[Camera]:
    return rig_cameras()


@pytest.fixture(scope="module")
def renderer(cameras: list[Camera]) -> FrameRenderer:
    """The left camera's renderer: blur over the 6.5 ms exposure, noise, clutter."""
    return FrameRenderer(cameras[0], RenderConfig())
