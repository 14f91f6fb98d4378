"""The paper's Fig. 4-5: a 2 cm hemisphere under each LED layer (Roh et al. 2002, 3.3).

The object is a hemisphere of radius 20 mm at the centre of the stage, with the paper's
coefficients K_diff = 21.8, K_spec = 214, k_g = 1.25 and Phi = 0.007, lit by one ring
layer at a time with the LED deviation angle 15 degrees (Fig. 4) or 30 degrees (Fig. 5),
and imaged by a pinhole camera (eq. 1-3 and 10, :mod:`flexinspect.sim.optics`). The paper
does not give the ring geometry; :func:`default_layers` states ours. The
background (the stage) is left black, as in the paper's figures.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from flexinspect.sim.optics import ring_sources, shade
from flexinspect.sim.scene import LedLayer

PAPER_K_DIFF = 21.8
PAPER_K_SPEC = 214.0
PAPER_K_G = 1.25
PAPER_PHI = 0.007
PAPER_DEVIATIONS_DEG = (15.0, 30.0)
RADIUS_MM = 20.0


@dataclass(frozen=True)
class HemisphereImage:
    """A rendered hemisphere: radiance (float32), the sphere's mask and the setting."""

    radiance: np.ndarray
    mask: np.ndarray
    layer: int
    deviation_deg: float

    def spread(self, level: float = 0.5) -> float:
        """Fraction of the hemisphere's pixels brighter than ``level`` times its peak."""
        values = self.radiance[self.mask]
        peak = float(values.max())
        return float((values > level * peak).mean()) if peak > 0 else 0.0

    @property
    def peak(self) -> float:
        return float(self.radiance[self.mask].max())


def default_layers() -> tuple[LedLayer, ...]:
    """The ring layers of the figures: about 60 mm from the hemisphere, at 15, 42 and 72
    degrees from the vertical (top, middle, low), aimed at the stage centre, Phi = 0.007.

    The paper does not give its ring geometry; at this distance the 2 cm hemisphere spans
    about +-18 degrees of each LED's emission, so the deviation angle shows.
    """
    return (
        LedLayer(radius_mm=16.0, height_mm=60.0, leds=12, power=PAPER_PHI),
        LedLayer(radius_mm=40.0, height_mm=45.0, leds=16, power=PAPER_PHI),
        LedLayer(radius_mm=58.0, height_mm=19.0, leds=24, power=PAPER_PHI),
    )


def render_hemisphere(
    layer: LedLayer,
    deviation_deg: float,
    *,
    size_px: int = 161,
    radius_mm: float = RADIUS_MM,
    working_distance_mm: float = 150.0,
    layer_number: int = 0,
) -> HemisphereImage:
    """The hemisphere lit by ``layer`` with every LED at ``deviation_deg``.

    Parameters
    ----------
    layer : LedLayer
        The ring (radius, height, LED count, tilt, Phi); its deviation is replaced.
    deviation_deg : float
        The LED deviation angle sigma of eq. 1, degrees.
    size_px : int
        Image width and height; the hemisphere fills 90 % of it.

    References
    ----------
    Roh et al. 2002, section 3.3, Fig. 4-5.
    """
    if size_px < 8:
        raise ValueError(f"size_px must be at least 8 (got {size_px})")
    lay = layer.model_copy(
        update={"deviation_deg": deviation_deg, "diffused_deviation_deg": deviation_deg}
    )
    p = 2 * radius_mm / (0.9 * size_px)
    axis = ((np.arange(size_px) - (size_px - 1) / 2) * p).astype(np.float32)
    x = np.broadcast_to(axis[None, :], (size_px, size_px))
    y = np.broadcast_to(-axis[:, None], (size_px, size_px))
    rho2 = x * x + y * y
    mask = rho2 < radius_mm**2
    px, py = x[mask], y[mask]
    pz = np.sqrt(radius_mm**2 - rho2[mask]).astype(np.float32)
    normals = (px / radius_mm, py / radius_mm, pz / radius_mm)
    dz = np.float32(working_distance_mm) - pz
    inv = 1.0 / np.sqrt(px * px + py * py + dz * dz)
    view = (-px * inv, -py * inv, dz * inv)
    values = shade(
        (px, py, pz),
        normals,
        view,
        PAPER_K_DIFF,
        PAPER_K_SPEC,
        PAPER_K_G,
        ring_sources(lay, diffused=False),
    )
    img = np.zeros((size_px, size_px), np.float32)
    img[mask] = values
    return HemisphereImage(img, mask, layer_number, deviation_deg)


def figures(size_px: int = 161) -> list[HemisphereImage]:
    """Fig. 4 (15 deg) then Fig. 5 (30 deg), layers 1-3 each."""
    out = []
    for dev in PAPER_DEVIATIONS_DEG:
        for k, layer in enumerate(default_layers(), start=1):
            out.append(render_hemisphere(layer, dev, size_px=size_px, layer_number=k))
    return out
