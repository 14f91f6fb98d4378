"""The sensor: gain, noise, black level, quantisation and saturation.

``DN = clip(round(black + s + n), 0, saturation)`` with ``s = gain * radiance`` and
``n ~ Normal(0, read_noise^2 + shot_noise * s)``. The noise of each exposure is fresh
and seeded: the sensor's own numpy generator draws a seed for OpenCV's normal generator
per frame (``cv2.randn`` is several times faster than numpy's), so a sequence of grabs
is reproducible from the scene's seed.
"""

from __future__ import annotations

import cv2
import numpy as np

from flexinspect.sim.scene import SensorModel

_ZERO = np.zeros(1, np.float64)
_ONE = np.ones(1, np.float64)


class Sensor:
    """Turns a radiance image (float32) into a frame (uint8 or uint16)."""

    def __init__(self, model: SensorModel, *, noise: bool = True) -> None:
        self.model = model
        self.noise = noise
        self.saturation = model.saturation_value
        self.dtype = np.uint8 if model.bit_depth == 8 else np.uint16
        self._rng = np.random.default_rng(model.seed)
        self._randn: np.ndarray | None = None

    def expose(self, radiance: np.ndarray) -> np.ndarray:
        """One frame of ``radiance`` (rows, cols) float32, in the sensor's DN."""
        m = self.model
        signal = radiance if m.gain == 1.0 else cv2.multiply(radiance, m.gain)
        depth = cv2.CV_8U if self.dtype == np.uint8 else cv2.CV_16U
        if self.noise and (m.read_noise > 0 or m.shot_noise > 0):
            if self._randn is None or self._randn.shape != signal.shape:
                self._randn = np.empty(signal.shape, np.float32)
            cv2.setRNGSeed(int(self._rng.integers(0, 2**31 - 1)))
            cv2.randn(self._randn, _ZERO, _ONE)
            if m.shot_noise > 0:
                # signal >= 0, so the variance is at least read_noise^2 > = 0.
                var = cv2.addWeighted(signal, m.shot_noise, signal, 0.0, m.read_noise**2)
                noise = cv2.multiply(self._randn, cv2.sqrt(var))
            else:
                noise = cv2.multiply(self._randn, m.read_noise)
            # Rounds and saturates to [0, 2^bits - 1] in one pass.
            out = cv2.addWeighted(signal, 1.0, noise, 1.0, m.black_level, dtype=depth)
        else:
            out = cv2.addWeighted(signal, 1.0, signal, 0.0, m.black_level, dtype=depth)
        full = 255 if depth == cv2.CV_8U else 65535
        if self.saturation < full:
            out = cv2.min(out, self.saturation)
        return out
