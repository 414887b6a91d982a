"""Cameras: timestamped frames from OpenCV ``VideoCapture`` (USB / V4L2 / a stream), a
GenICam camera through ``harvesters`` (the paper's industrial cameras, section IV-A; an
optional extra imported only when selected) or a recorded video (replay)."""

from __future__ import annotations

import functools
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Protocol

import numpy as np

from robot.config import CameraConfig


@dataclass(frozen=True)
class Frame:
    """One image.

    Attributes:
        t: capture time on the host clock [s] (mid-exposure where the backend knows it).
        image: ``[H, W, 3]`` uint8 BGR (OpenCV's order).
        index: frame counter of the camera.
    """

    t: float
    image: np.ndarray
    index: int


class Camera(Protocol):
    """A source of timestamped frames."""

    def grab(self) -> Frame | None: ...

    def close(self) -> None: ...


class OpenCVCamera:
    """``cv2.VideoCapture`` on a device index or a URL, at the configured size and rate."""

    def __init__(self, cfg: CameraConfig, clock: Callable[[], float] = time.monotonic) -> None:
        import cv2

        src: int | str = int(cfg.source) if cfg.source.isdigit() else cfg.source
        self.cap = cv2.VideoCapture(src)
        if not self.cap.isOpened():
            raise RuntimeError(f"camera.source: cannot open {cfg.source!r} with OpenCV")
        self.cap.set(cv2.CAP_PROP_FRAME_WIDTH, cfg.width)
        self.cap.set(cv2.CAP_PROP_FRAME_HEIGHT, cfg.height)
        self.cap.set(cv2.CAP_PROP_FPS, cfg.fps)
        self.clock = clock
        self.exposure = cfg.exposure_us * 1e-6
        self.index = 0

    def grab(self) -> Frame | None:
        ok, image = self.cap.read()
        if not ok:
            return None
        self.index += 1
        return Frame(self.clock() - 0.5 * self.exposure, image, self.index)

    def close(self) -> None:
        self.cap.release()


class GenICamCamera:
    """A GenICam camera through ``harvesters`` (``pip install -e .[genicam]`` and the camera
    vendor's GenTL producer ``.cti`` file as ``camera.source``)."""

    def __init__(self, cfg: CameraConfig, clock: Callable[[], float] = time.monotonic) -> None:
        try:
            from harvesters.core import Harvester
        except ImportError as err:
            raise RuntimeError(
                "camera.kind=genicam needs the optional extra: pip install -e '.[genicam]'"
            ) from err
        self.h = Harvester()
        self.h.add_file(cfg.source)
        self.h.update()
        query: dict[str, Any] = {"serial_number": cfg.serial} if cfg.serial else {}
        self.ia = self.h.create(query) if query else self.h.create()
        nm = self.ia.remote_device.node_map
        nm.Width.value, nm.Height.value = cfg.width, cfg.height
        if cfg.exposure_us > 0:
            nm.ExposureTime.value = cfg.exposure_us
        nm.AcquisitionFrameRate.value = cfg.fps
        self.pixel_format = str(nm.PixelFormat.value)
        self.serial = cfg.serial
        self.ia.start()
        self.clock = clock
        self.exposure = cfg.exposure_us * 1e-6
        self.index = 0

    def grab(self) -> Frame | None:
        import cv2

        with self.ia.fetch(timeout=0.1) as buffer:
            comp = buffer.payload.components[0]
            raw = comp.data.reshape(comp.height, comp.width, -1).copy()
        self.index += 1
        code = _pixel_formats().get(self.pixel_format)
        if code is None:
            raise RuntimeError(
                f"camera {self.serial!r}: pixel format {self.pixel_format!r} is not one of "
                f"{sorted(_pixel_formats())}; set the camera's PixelFormat to one of them"
            )
        image = raw if code < 0 else cv2.cvtColor(raw.squeeze(-1) if raw.shape[-1] == 1 else raw,
                                                  code)  # fmt: skip
        return Frame(self.clock() - 0.5 * self.exposure, image, self.index)

    def close(self) -> None:
        self.ia.stop()
        self.ia.destroy()
        self.h.reset()


# GenICam (SFNC) pixel formats -> the OpenCV conversion to BGR (-1: already BGR). OpenCV
# names a Bayer pattern by its second row's start, so a GenICam BayerRG (RGGB) sensor is
# OpenCV's BayerBG.
@functools.cache
def _pixel_formats() -> dict[str, int]:
    import cv2

    return {
        "BayerRG8": cv2.COLOR_BayerBG2BGR,
        "BayerBG8": cv2.COLOR_BayerRG2BGR,
        "BayerGR8": cv2.COLOR_BayerGB2BGR,
        "BayerGB8": cv2.COLOR_BayerGR2BGR,
        "Mono8": cv2.COLOR_GRAY2BGR,
        "RGB8": cv2.COLOR_RGB2BGR,
        "BGR8": -1,
    }


class ReplayCamera:
    """Frames of a recorded video, timestamped from a sidecar ``<video>.times.txt`` (one time
    [s] per line) or from ``cfg.fps``."""

    def __init__(self, cfg: CameraConfig) -> None:
        import cv2

        path = Path(cfg.source)
        if not path.is_file():
            raise FileNotFoundError(f"camera.source: no video at {path}")
        self.cap = cv2.VideoCapture(str(path))
        sidecar = path.with_suffix(path.suffix + ".times.txt")
        self.times = np.loadtxt(sidecar, ndmin=1) if sidecar.is_file() else None
        self.period = 1.0 / cfg.fps
        self.index = 0

    def grab(self) -> Frame | None:
        ok, image = self.cap.read()
        if not ok:
            return None
        t = float(self.times[self.index]) if self.times is not None else self.index * self.period
        self.index += 1
        return Frame(t, image, self.index)

    def close(self) -> None:
        self.cap.release()


def make_camera(cfg: CameraConfig, clock: Callable[[], float] = time.monotonic) -> Camera:
    """The camera backend ``cfg.kind`` selects (the twin's cameras: ``robot.twin``)."""
    if cfg.kind == "opencv":
        return OpenCVCamera(cfg, clock)
    if cfg.kind == "genicam":
        return GenICamCamera(cfg, clock)
    if cfg.kind == "replay":
        return ReplayCamera(cfg)
    raise ValueError(f"camera.kind: {cfg.kind!r} is built by robot.twin, not make_camera")
