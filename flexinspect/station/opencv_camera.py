"""A camera read through OpenCV's ``cv2.VideoCapture`` (device index, URL or file).

Frames are converted to grayscale (ITU-R BT.601 weights, as OpenCV does); every failure
to open or to read is a :class:`~flexinspect.errors.HardwareError` naming the device.
"""

from __future__ import annotations

import logging

import cv2
import numpy as np

from flexinspect.errors import HardwareError
from flexinspect.stack import to_gray
from flexinspect.station.config import OpenCVCamera as OpenCVConfig

log = logging.getLogger(__name__)


class OpenCVCamera:
    """One ``cv2.VideoCapture``; :meth:`grab` returns a grayscale uint8/uint16 frame."""

    def __init__(self, config: OpenCVConfig) -> None:
        self.config = config
        self.name = f"opencv camera {config.device!r}"
        api: int = cv2.CAP_ANY
        if config.backend is not None:
            found = getattr(cv2, f"CAP_{config.backend.upper()}", None)
            if not isinstance(found, int):
                raise HardwareError(f"{self.name}: unknown capture backend {config.backend!r}")
            api = found
        self.capture = cv2.VideoCapture(config.device, api)
        if not self.capture.isOpened():
            self.capture.release()
            raise HardwareError(f"{self.name}: cannot open the camera")
        if config.resolution is not None:
            width, height = config.resolution
            self.capture.set(cv2.CAP_PROP_FRAME_WIDTH, width)
            self.capture.set(cv2.CAP_PROP_FRAME_HEIGHT, height)
        if config.exposure is not None and not self.capture.set(
            cv2.CAP_PROP_EXPOSURE, config.exposure
        ):
            log.warning("%s: the driver did not accept exposure %g", self.name, config.exposure)
        self.grabs = 0
        for _ in range(config.warmup_frames):
            self.capture.read()

    def grab(self) -> np.ndarray:
        """One grayscale frame, shape (rows, columns)."""
        ok, frame = self.capture.read()
        if not ok or frame is None:
            raise HardwareError(f"{self.name}: no frame (the camera stopped answering)")
        frame = to_gray(frame)
        if frame.dtype not in (np.uint8, np.uint16):
            raise HardwareError(f"{self.name}: {frame.dtype} frames, expected 8 or 16 bit")
        self.grabs += 1
        return frame

    def close(self) -> None:
        self.capture.release()
