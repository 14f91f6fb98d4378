"""The illumination and reflection model of Roh et al. 2002, section 3 (eq. 1-10).

Every function is vectorised over points (any array shape, float32); loops run over light
sources (tens of LEDs), never over pixels.

Readings of the printed equations (the extracted text of eq. 1, 2, 8 and 10 is garbled):

Eq. 1, LED emission (a point source with a symmetric Gaussian angular distribution)::

    I(eta) = Phi / (2 pi sigma^2) * exp(-eta^2 / (2 sigma^2))

with eta the angle from the LED's axis and sigma the *deviation angle*, both in radians.
The printed exponent has lost its minus sign and the factor 2; without the minus the
intensity would grow away from the axis. The normalisation keeps the emitted power fixed,
so a larger deviation spreads the light wider and dimmer (Fig. 4-6).

Eq. 2-3, irradiance at a surface point O from LED i at distance l, summed over LEDs::

    E_i = I(eta_i) cos(phi_i) / l_i^2,   E = sum_i E_i

with l in metres (so that the paper's coefficients give grey levels of the order of the
sensor's range) and cos(phi) = N.L. We split E_i into the irradiance across the ray,
I / l^2, and the cosine, and count the cosine once: it is the (N.L) of eq. 4 and 10
(taken literally, eq. 4 with eq. 2 would apply the cosine twice).

Eq. 5-9, Torrance-Sparrow specular reflection: facet distribution P, geometric
attenuation G = min{1, 2(N.H)(N.V)/(V.H), 2(N.H)(N.L)/(V.H)} (eq. 6), Fresnel F folded
into K_spec = k1 F. The facet distribution of eq. 8 prints as ``k1 exp(-k2 N.(V+L)/g)``,
which does not peak at the mirror direction; we read the operator as the cross product,
the sine of the angle alpha between N and H (the small-angle form of eq. 5's
exp(-alpha^2/g^2) read linearly)::

    P = k1 exp(-k_g |N x (V + L)|),   k_g = k2 / g

|N x (V+L)| = |V+L| sin(alpha) is zero at the mirror direction and grows away from it.

Eq. 10, the total reflected radiance (diffuse + specular) for one source::

    L_r = [K_diff (N.L) + K_spec exp(-k_g |N x (V+L)|) G / (N.V)] * I / l^2

with L (to the light), V (to the camera) and N unit vectors; N.L <= 0 gives nothing.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from flexinspect.sim.scene import LedLayer

Vec = tuple[np.ndarray, np.ndarray, np.ndarray]


def led_intensity(eta: np.ndarray, sigma: float, phi: float) -> np.ndarray:
    """Eq. 1: intensity of an LED at angle ``eta`` (rad) from its axis.

    Parameters
    ----------
    eta : ndarray
        Divergence angle from the LED's central ray, radians.
    sigma : float
        Deviation angle of the LED's distribution, radians (> 0).
    phi : float
        Emitting intensity of the LED.

    References
    ----------
    Roh et al. 2002, eq. 1.
    """
    if sigma <= 0:
        raise ValueError(f"sigma must be > 0 (got {sigma})")
    eta = np.asarray(eta, dtype=np.float32)
    scale = np.float32(phi / (2 * math.pi * sigma * sigma))
    return (scale * np.exp(eta * eta * np.float32(-0.5 / (sigma * sigma)))).astype(np.float32)


@dataclass(frozen=True)
class PointSources:
    """Point light sources: positions (n, 3) mm, unit axes (n, 3), sigma (rad), power."""

    positions: np.ndarray
    axes: np.ndarray
    sigma: float
    power: np.ndarray  # (n,) Phi of each source
    lobe_spread: float = 0.0  # angular radius (rad) of each source: 0 = a point

    def __len__(self) -> int:
        return len(self.positions)


def ring_sources(
    layer: LedLayer,
    *,
    diffused: bool,
    center: tuple[float, float] = (0.0, 0.0),
) -> PointSources:
    """The LEDs of one ring layer as point sources, clear or behind the diffuser.

    Clear: one source per LED with the layer's ``deviation_deg`` and ``power``. Diffused:
    the diffuser turns each LED into a lit patch that emits with the wider
    ``diffused_deviation_deg`` and ``diffuser_transmission`` of the power, and that, seen
    from the stage, is ``diffuser_spread_deg`` in angular radius: an extended source,
    which broadens every specular lobe it lights (:func:`broadened_lobe`).
    """
    n = layer.leds
    psi = np.radians(layer.azimuth_deg) + 2 * np.pi * np.arange(n) / n
    tilt = math.radians(layer.tilt_value_deg)
    pos = np.stack(
        [
            center[0] + layer.radius_mm * np.cos(psi),
            center[1] + layer.radius_mm * np.sin(psi),
            np.full(n, layer.height_mm),
        ],
        axis=1,
    )
    axes = np.stack(
        [-math.sin(tilt) * np.cos(psi), -math.sin(tilt) * np.sin(psi), np.full(n, -math.cos(tilt))],
        axis=1,
    )
    if not diffused:
        return PointSources(
            pos.astype(np.float64),
            axes.astype(np.float64),
            math.radians(layer.deviation_deg),
            np.full(n, layer.power),
        )
    return PointSources(
        pos.astype(np.float64),
        axes.astype(np.float64),
        math.radians(layer.diffused_deviation_deg),
        np.full(n, layer.power * layer.diffuser_transmission),
        lobe_spread=math.radians(layer.diffuser_spread_deg),
    )


def broadened_lobe(k_spec: Any, k_g: Any, spread: float) -> tuple[Any, Any]:
    """K_spec and k_g of the specular lobe seen under an extended source.

    The lobe exp(-k_g |N x (V+L)|) ~ exp(-2 k_g alpha) is 1 / (2 k_g) wide in the
    half-vector angle alpha; a source of angular radius ``spread`` (rad) moves the half
    vector by up to spread / 2, so the lobe widens to 1 / (2 k_g) + spread / 2, i.e.
    ``k_g' = k_g / (1 + k_g spread)``, and, to keep the reflected power, its height falls
    by ``(k_g' / k_g)^2`` (the lobe is two-dimensional).
    """
    if spread <= 0:
        return k_spec, k_g
    k_eff = k_g / (1.0 + k_g * np.float32(spread))
    return k_spec * (k_eff / k_g) ** 2, k_eff


def reflectance(
    n: Vec,
    light: Vec,
    view: Vec,
    k_diff: np.ndarray | float,
    k_spec: np.ndarray | float,
    k_g: np.ndarray | float,
) -> np.ndarray:
    """Eq. 10 without the irradiance: radiance per unit ray irradiance I / l^2.

    ``n``, ``light`` and ``view`` are unit vectors as (x, y, z) arrays of one shape (the
    surface normal N, the direction to the light L, the direction to the camera V).

    References
    ----------
    Roh et al. 2002, eq. 4-10 (see the module docstring for the reading of eq. 8).
    """
    nx, ny, nz = n
    lx, ly, lz = light
    vx, vy, vz = view
    nl = nx * lx + ny * ly + nz * lz
    nv = np.maximum(nx * vx + ny * vy + nz * vz, np.float32(1e-3))
    vl = vx * lx + vy * ly + vz * lz
    w2 = np.maximum(2.0 + 2.0 * vl, np.float32(1e-8))  # |V + L|^2
    w = np.sqrt(w2)
    nw = nv + nl  # N.(V + L)
    cross = np.sqrt(np.maximum(w2 - nw * nw, 0.0))  # |N x (V + L)|
    nh = nw / w
    vh = (1.0 + vl) / w
    inv_vh = 2.0 * nh / np.maximum(vh, np.float32(1e-6))
    g = np.minimum(np.minimum(np.float32(1.0), inv_vh * nv), inv_vh * np.maximum(nl, 0.0))
    spec = k_spec * np.exp(-k_g * cross) * g / nv
    out = k_diff * nl + spec
    return np.where(nl > 0, out, np.float32(0.0)).astype(np.float32)


def shade(
    points: Vec,
    normals: Vec,
    view: Vec,
    k_diff: np.ndarray | float,
    k_spec: np.ndarray | float,
    k_g: np.ndarray | float,
    sources: PointSources,
) -> np.ndarray:
    """Eq. 3 and 10: radiance at ``points`` (mm) lit by all of ``sources``.

    Parameters
    ----------
    points, normals, view : tuple of three ndarray
        Stage coordinates (mm), unit surface normals and unit directions to the camera,
        each as (x, y, z) arrays of one shape.
    k_diff, k_spec, k_g : ndarray or float
        Material coefficients per point (eq. 10).
    sources : PointSources
        The LEDs (eq. 1-2).

    References
    ----------
    Roh et al. 2002, eq. 1-3 and 10.
    """
    px, py, pz = points
    total = np.zeros(np.shape(px), np.float32)
    k_spec, k_g = broadened_lobe(k_spec, k_g, sources.lobe_spread)
    inv_2s2 = np.float32(-0.5 / (sources.sigma**2))
    for (sx, sy, sz), (ax, ay, az), phi in zip(
        sources.positions, sources.axes, sources.power, strict=True
    ):
        dx = np.float32(sx) - px
        dy = np.float32(sy) - py
        dz = np.float32(sz) - pz
        l2 = dx * dx + dy * dy + dz * dz
        inv_l = 1.0 / np.sqrt(l2)
        lx, ly, lz = dx * inv_l, dy * inv_l, dz * inv_l
        cos_eta = np.clip(-(lx * np.float32(ax) + ly * np.float32(ay) + lz * np.float32(az)), -1, 1)
        eta = np.arccos(cos_eta)
        scale = np.float32(phi / (2 * math.pi * sources.sigma**2) * 1e6)  # l in metres
        e_ray = scale * np.exp(eta * eta * inv_2s2) / l2
        total += reflectance(normals, (lx, ly, lz), view, k_diff, k_spec, k_g) * e_ray
    return total
