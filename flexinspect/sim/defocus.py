"""Height-dependent defocus: each height layer blurs by its own distance from focus.

Thin lens, object side: a point at distance dz from the focal plane images as a blur
circle of diameter ``c = blur_per_mm * |dz|`` (``blur_per_mm = aperture / working
distance``). We blur with a Gaussian of the pillbox's standard deviation ``c / 4``, in
quadrature with the in-focus floor::

    sigma_px = sqrt((blur_per_mm * |dz| / 4 / pixel_size)^2 + floor_px^2)

The height map is cut into layers ``defocus_layer_mm`` thick; each layer's part of the
image (image times the layer's mask) is blurred with its own sigma and the results are
summed. That is linear in the image, so blurring a superposition of basis images equals
the superposition of the blurred basis images exactly. Layers whose sigmas agree within
``SIGMA_STEP_PX`` are blurred together, each over its bounding box only.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

from flexinspect.sim.scene import CameraModel

SIGMA_STEP_PX = 0.1
_MIN_SIGMA_PX = 0.15


@dataclass(frozen=True)
class HeightLayer:
    """One slice of the height map: its height, its mask and the mask's bounding box."""

    height_mm: float
    mask: np.ndarray  # float32, (r1 - r0, c1 - c0)
    box: tuple[int, int, int, int]  # r0, r1, c0, c1


def height_layers(height: np.ndarray, step_mm: float) -> list[HeightLayer]:
    """Cut the height map (mm) into layers ``step_mm`` thick (the stage plane is one)."""
    bins = np.rint(height / step_mm).astype(np.int32)
    layers = []
    for b in np.unique(bins):
        m = bins == b
        rows = np.flatnonzero(m.any(axis=1))
        cols = np.flatnonzero(m.any(axis=0))
        r0, r1, c0, c1 = int(rows[0]), int(rows[-1]) + 1, int(cols[0]), int(cols[-1]) + 1
        crop = m[r0:r1, c0:c1]
        h = float(height[r0:r1, c0:c1][crop].mean())
        layers.append(HeightLayer(h, crop.astype(np.float32), (r0, r1, c0, c1)))
    return layers


def blur_sigma_px(camera: CameraModel, focal_height_mm: float, height_mm: float) -> float:
    """Gaussian sigma (pixels) of a surface at ``height_mm`` with focus at ``focal_height_mm``."""
    c = camera.blur_per_mm_value * abs(focal_height_mm - height_mm)
    s = c / 4 / camera.pixel_size_mm
    return math.hypot(s, camera.blur_floor_px)


def focal_height(camera: CameraModel, z_mm: float) -> float:
    """Height above the stage surface of the plane in focus with the z stage at ``z_mm``."""
    return z_mm + camera.focal_height_at_zero_mm


def defocus(images: np.ndarray, layers: list[HeightLayer], sigmas: list[float]) -> np.ndarray:
    """Blur ``images`` (rows, cols) or (rows, cols, channels) layer by layer.

    ``sigmas[i]`` is the Gaussian sigma in pixels of ``layers[i]``. Linear in ``images``.
    """
    if len(layers) != len(sigmas):
        raise ValueError("need one sigma per layer")
    rows, cols = images.shape[:2]
    out = np.zeros(images.shape, np.float32)
    groups: dict[int, list[int]] = {}
    for i, s in enumerate(sigmas):
        groups.setdefault(round(s / SIGMA_STEP_PX), []).append(i)
    for key, members in groups.items():
        sigma = key * SIGMA_STEP_PX
        r0 = min(layers[i].box[0] for i in members)
        r1 = max(layers[i].box[1] for i in members)
        c0 = min(layers[i].box[2] for i in members)
        c1 = max(layers[i].box[3] for i in members)
        margin = math.ceil(4 * sigma) + 1 if sigma >= _MIN_SIGMA_PX else 0
        R0, R1 = max(r0 - margin, 0), min(r1 + margin, rows)
        C0, C1 = max(c0 - margin, 0), min(c1 + margin, cols)
        mask = np.zeros((R1 - R0, C1 - C0), np.float32)
        for i in members:
            a0, a1, b0, b1 = layers[i].box
            mask[a0 - R0 : a1 - R0, b0 - C0 : b1 - C0] += layers[i].mask
        crop = images[R0:R1, C0:C1]
        part = crop * (mask[..., None] if crop.ndim == 3 else mask)
        if sigma >= _MIN_SIGMA_PX:
            part = cv2.GaussianBlur(part, (0, 0), sigma, borderType=cv2.BORDER_REFLECT)
            if part.ndim != crop.ndim:  # cv2 drops a single channel
                part = part[..., None]
        out[R0:R1, C0:C1] += part
    return out
