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
    """One slice of the height map: its height, its mask and the mask's bounding box.

    With anti-aliased edge pixels, those pixels are 0 in ``mask``; the layer holds instead
    the ones its sub-samples reach (``edge_index`` into the edge pixels, at
    ``edge_rows``, ``edge_cols``) and each sub-sample's weight in this layer,
    ``edge_weight`` (n, k2): 1 / k2 where the sample lies in the layer, else 0.
    """

    height_mm: float
    mask: np.ndarray  # float32, (r1 - r0, c1 - c0)
    box: tuple[int, int, int, int]  # r0, r1, c0, c1
    edge_index: np.ndarray | None = None
    edge_rows: np.ndarray | None = None
    edge_cols: np.ndarray | None = None
    edge_weight: np.ndarray | None = None


def height_layers(
    height: np.ndarray,
    step_mm: float,
    edges: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None,
) -> list[HeightLayer]:
    """Cut the height map (mm) into layers ``step_mm`` thick (the stage plane is one).

    ``edges``, optional, is ``(rows, cols, heights)`` of the anti-aliased edge pixels,
    ``heights`` of shape (n, k2) the heights of each pixel's sub-samples: each sub-sample
    belongs to the layer of its own height (see :class:`HeightLayer`), so the light of
    an edge pixel is blurred by the defocus of the surface it comes from.
    """
    bins = np.rint(height / step_mm).astype(np.int32)
    sub_bins = None
    values = np.unique(bins)
    if edges is not None and len(edges[0]):
        rr, cc, sub_h = edges
        sub_bins = np.rint(sub_h / step_mm).astype(np.int32)
        values = np.union1d(values, np.unique(sub_bins))
        k2 = sub_bins.shape[1]
    layers = []
    for b in values:
        m = bins == b
        if sub_bins is None:
            m_any = m
        else:
            m[rr, cc] = False
            inside = sub_bins == b
            idx = np.flatnonzero(inside.any(axis=1))
            m_any = m.copy()
            m_any[rr[idx], cc[idx]] = True
        rows = np.flatnonzero(m_any.any(axis=1))
        cols = np.flatnonzero(m_any.any(axis=0))
        r0, r1, c0, c1 = int(rows[0]), int(rows[-1]) + 1, int(cols[0]), int(cols[-1]) + 1
        crop = m[r0:r1, c0:c1].astype(np.float32)
        if sub_bins is None:
            layers.append(HeightLayer(float(height[m].mean()), crop, (r0, r1, c0, c1)))
            continue
        weight = inside[idx].astype(np.float32) / np.float32(k2)
        h = float(height[m].mean()) if m.any() else float(sub_h[inside].mean())
        layers.append(HeightLayer(h, crop, (r0, r1, c0, c1), idx, rr[idx], cc[idx], weight))
    return layers


def blur_sigma_px(camera: CameraModel, focal_height_mm: float, height_mm: float) -> float:
    """Gaussian sigma (pixels) of a surface at ``height_mm`` with focus at ``focal_height_mm``."""
    c = camera.blur_per_mm_value * abs(focal_height_mm - height_mm)
    s = c / 4 / camera.pixel_size_mm
    return math.hypot(s, camera.blur_floor_px)


def focal_height(camera: CameraModel, z_mm: float) -> float:
    """Height above the stage surface of the plane in focus with the z stage at ``z_mm``."""
    return z_mm + camera.focal_height_at_zero_mm


def defocus(
    images: np.ndarray,
    layers: list[HeightLayer],
    sigmas: list[float],
    edge_samples: np.ndarray | None = None,
) -> np.ndarray:
    """Blur ``images`` (rows, cols) or (rows, cols, channels) layer by layer.

    ``sigmas[i]`` is the Gaussian sigma in pixels of ``layers[i]``. ``edge_samples``
    (n, k2), for a 2-D image, is the radiance of the sub-samples of the anti-aliased
    edge pixels the layers refer to; without it an edge pixel's value is shared among
    the layers by their coverage. Linear in ``images`` (and ``edge_samples``).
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
        for i in members:
            layer = layers[i]
            if layer.edge_weight is None or layer.edge_index is None:
                continue
            assert layer.edge_rows is not None and layer.edge_cols is not None
            er, ec = layer.edge_rows - R0, layer.edge_cols - C0
            if edge_samples is not None and crop.ndim == 2:
                value = (edge_samples[layer.edge_index] * layer.edge_weight).sum(axis=1)
            else:
                cover = layer.edge_weight.sum(axis=1)
                value = crop[er, ec] * (cover[:, None] if crop.ndim == 3 else cover)
            part[er, ec] += value
        if sigma >= _MIN_SIGMA_PX:
            part = cv2.GaussianBlur(part, (0, 0), sigma, borderType=cv2.BORDER_REFLECT)
            if part.ndim != crop.ndim:  # cv2 drops a single channel
                part = part[..., None]
        out[R0:R1, C0:C1] += part
    return out
