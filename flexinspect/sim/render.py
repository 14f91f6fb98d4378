"""The renderer: one radiance image per basis source, defocused per z, composed per state.

Light transport is linear, so the renderer shades each *basis source* once (backlight;
LED layer k clear; layer k diffused; projector: the names of
:func:`flexinspect.lightstate.basis_sources`) at level 100 %, defocuses it for
the z asked (per height layer, :mod:`flexinspect.sim.defocus`), caches the result, and
composes any light state as ``sum_i w_i * basis_i`` with the weights of
:meth:`LightState.source_weights`. The sensor (noise, black level, quantisation,
saturation) comes after, in :class:`flexinspect.sim.sensor.Sensor`.

Shading (eq. 1-10, :mod:`flexinspect.sim.optics`): the pixels of parts are shaded at full
resolution; the flat stage plate, whose irradiance varies slowly, on a grid 8 times
coarser, resized back. Pixels crossed by a geometric edge (``camera.supersample`` k > 1,
:class:`flexinspect.sim.geometry.EdgeSamples`) get the mean radiance of k x k
multi-jittered sub-samples, each shaded like a pixel: area-coverage anti-aliasing, so an
edge's position in the image is not quantised to pixel centres; the defocus layers take
such a pixel sub-sample by sub-sample, each at its own height. View directions are
those of a pinhole at the camera's working distance above the optical axis; positions
project orthographically (see :mod:`flexinspect.sim.geometry`). The lights are fixed to
the station frame and the lens's view directions are taken at the nominal working
distance, so the radiance does not depend on z; only the defocus does. Not modelled:
shadows, inter-reflections, the change of magnification with z.
"""

from __future__ import annotations

import math
from collections import OrderedDict
from dataclasses import dataclass

import cv2
import numpy as np

from flexinspect.lightstate import BACKLIGHT, PROJECTOR, LightState, basis_sources
from flexinspect.sim.defocus import (
    HeightLayer,
    LayerLight,
    blur_sigma_px,
    defocus,
    focal_height,
    height_layers,
    layer_light,
)
from flexinspect.sim.geometry import PartGeometry, SceneRasters, build_part, rasterize
from flexinspect.sim.optics import ring_sources, shade
from flexinspect.sim.scene import Scene

_COARSE = 8
_DEFAULT_CACHE_BYTES = 512 * 2**20


@dataclass(frozen=True)
class _MaterialTable:
    k_diff: np.ndarray
    k_spec: np.ndarray
    k_g: np.ndarray


class SceneRenderer:
    """Radiance images of a scene's basis sources, defocused for a z and cached.

    Parameters
    ----------
    scene : Scene
        A scene checked by :func:`flexinspect.sim.scene.check_scene`.
    cache_bytes : int
        Bound of the LRU cache of defocused basis images (per source and z).
    """

    # The defocus of one basis image (``bench/simulate.py`` swaps in the former one).
    _defocus = staticmethod(defocus)

    def __init__(self, scene: Scene, *, cache_bytes: int = _DEFAULT_CACHE_BYTES) -> None:
        self.scene = scene
        self.library = scene.library()
        self.sources = basis_sources(len(scene.illumination.layers))
        self.parts: list[PartGeometry] = [
            build_part(p.family, self.library.families[p.family], p.defects) for p in scene.parts
        ]
        self.rasters: SceneRasters = rasterize(
            scene.camera, scene.stage.material, scene.parts, self.parts
        )
        self.layers = self._height_layers()
        self._radiance: dict[str, np.ndarray] = {}
        self._edge_radiance: dict[str, np.ndarray | None] = {}
        self._light: dict[str, LayerLight] = {}
        self._cache: OrderedDict[tuple[str, float], np.ndarray] = OrderedDict()
        self._cache_bytes = 0
        self.cache_limit = int(cache_bytes)
        self._table = self._materials()

    @property
    def shape(self) -> tuple[int, int]:
        """(rows, cols) of the images."""
        w, h = self.scene.camera.image_size
        return h, w

    # -- shading ----------------------------------------------------------------------

    def _materials(self) -> _MaterialTable:
        mats = [self.library.materials[name] for name in self.rasters.materials]
        return _MaterialTable(
            np.array([m.k_diff for m in mats], np.float32),
            np.array([m.k_spec for m in mats], np.float32),
            np.array([m.k_g for m in mats], np.float32),
        )

    def _view(
        self, x: np.ndarray, y: np.ndarray, z: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        cam = self.scene.camera
        cx, cy = cam.center_mm
        dx = np.float32(cx) - x
        dy = np.float32(cy) - y
        dz = np.float32(cam.working_distance_mm) - z
        inv = 1.0 / np.sqrt(dx * dx + dy * dy + dz * dz)
        return dx * inv, dy * inv, dz * inv

    def radiance(self, source: str) -> np.ndarray:
        """The in-focus radiance image of ``source`` at level 100 % (float32, read-only)."""
        if source not in self.sources:
            raise KeyError(f"unknown source {source!r} (sources: {', '.join(self.sources)})")
        img = self._radiance.get(source)
        if img is None:
            img, samples = self._shade_source(source)
            img.setflags(write=False)
            self._radiance[source] = img
            self._edge_radiance[source] = samples
        return img

    def edge_radiance(self, source: str) -> np.ndarray | None:
        """Radiance (n, k2) of the sub-samples of the anti-aliased edge pixels, or None."""
        self.radiance(source)
        return self._edge_radiance[source]

    def _edge_mean(self, out: np.ndarray, samples: np.ndarray) -> np.ndarray:
        """Write the edge pixels' mean of ``samples`` (n * k2,) into ``out``; (n, k2)."""
        e = self.rasters.edges
        assert e is not None
        out[e.rows, e.cols] = e.pixel_mean(samples)
        return samples.reshape(len(e), e.k2)

    def _shade_source(self, source: str) -> tuple[np.ndarray, np.ndarray | None]:
        if source == BACKLIGHT:
            return self._backlight()
        if source == PROJECTOR:
            return self._projector()
        k = int(source.split(".")[0].removeprefix("led"))
        diffused = source.endswith(".diffused")
        layer = self.scene.illumination.layers[k - 1]
        sources = ring_sources(layer, diffused=diffused, center=self.scene.camera.center_mm)
        r = self.rasters
        t = self._table
        out = np.empty(self.shape, np.float32)
        # The stage plate: flat, on a coarse grid.
        gx, gy = self._coarse_axes()
        X, Y = np.meshgrid(gx, gy)
        Z = np.zeros_like(X)
        one, zero = np.ones_like(X), np.zeros_like(X)
        m0 = 0  # the stage material is index 0
        coarse = shade(
            (X, Y, Z),
            (zero, zero, one),
            self._view(X, Y, Z),
            float(t.k_diff[m0]),
            float(t.k_spec[m0]),
            float(t.k_g[m0]),
            sources,
        )
        rows, cols = self.shape
        out[:] = cv2.resize(coarse, (cols, rows), interpolation=cv2.INTER_LINEAR)
        # The parts: every covered pixel.
        rr, cc = np.nonzero(r.label)
        if len(rr):
            px = r.x_mm[cc]
            py = r.y_mm[rr]
            pz = r.height[rr, cc]
            n = (r.normal[0, rr, cc], r.normal[1, rr, cc], r.normal[2, rr, cc])
            mi = r.material[rr, cc]
            out[rr, cc] = shade(
                (px, py, pz),
                n,
                self._view(px, py, pz),
                t.k_diff[mi],
                t.k_spec[mi],
                t.k_g[mi],
                sources,
            )
        e = r.edges
        if e is None:
            return out, None
        # Anti-aliased edge pixels: the mean radiance of their sub-samples.
        samples = shade(
            (e.x_mm, e.y_mm, e.height),
            (e.normal[0], e.normal[1], e.normal[2]),
            self._view(e.x_mm, e.y_mm, e.height),
            t.k_diff[e.material],
            t.k_spec[e.material],
            t.k_g[e.material],
            sources,
        )
        return out, self._edge_mean(out, samples)

    def _coarse_axes(self) -> tuple[np.ndarray, np.ndarray]:
        # Sample where cv2.resize (INTER_LINEAR, half-pixel centres) will read them back.
        rows, cols = self.shape
        gw, gh = math.ceil(cols / _COARSE), math.ceil(rows / _COARSE)
        jc = (np.arange(gw) + 0.5) * (cols / gw) - 0.5
        jr = (np.arange(gh) + 0.5) * (rows / gh) - 0.5
        r = self.rasters
        p = self.scene.camera.pixel_size_mm
        x = r.x_mm[0] + jc * p
        y = r.y_mm[0] - jr * p
        return x.astype(np.float32), y.astype(np.float32)

    def _backlight(self) -> tuple[np.ndarray, np.ndarray | None]:
        """The stage is translucent and lit from below; parts are opaque silhouettes."""
        bl = self.scene.illumination.backlight
        cam = self.scene.camera
        r = self.rasters
        x0, x1, y0, y1 = cam.field_mm
        half_diag = math.hypot(x1 - x0, y1 - y0) / 2
        cx, cy = cam.center_mm
        rho2 = ((r.x_mm[None, :] - cx) ** 2 + (r.y_mm[:, None] - cy) ** 2) / half_diag**2
        img = bl.radiance * (1.0 - bl.falloff * rho2)
        out = np.where(r.label == 0, img, 0.0).astype(np.float32)
        e = r.edges
        if e is None:
            return out, None
        # The sub-samples of an edge pixel on the bare stage see the backlight.
        samples = np.repeat(img[e.rows, e.cols].astype(np.float32), e.k2) * (e.label == 0)
        return out, self._edge_mean(out, samples.astype(np.float32))

    def _projector(self) -> tuple[np.ndarray, np.ndarray | None]:
        """A random binary texture projected along ``angle_deg`` from the vertical.

        The texture is fixed to the projector, so a surface at height h sees it shifted
        by h tan(angle) along x (the parallax that lets the texture follow the surface).
        """
        r = self.rasters
        X = np.broadcast_to(r.x_mm[None, :], r.height.shape)
        Y = np.broadcast_to(r.y_mm[:, None], r.height.shape)
        out = self._projected(X, Y, r.height, (r.normal[0], r.normal[1], r.normal[2]), r.material)
        e = r.edges
        if e is None:
            return out, None
        samples = self._projected(
            e.x_mm, e.y_mm, e.height, (e.normal[0], e.normal[1], e.normal[2]), e.material
        )
        return out, self._edge_mean(out, samples)

    def _projected(
        self,
        x: np.ndarray,
        y: np.ndarray,
        height: np.ndarray,
        normal: tuple[np.ndarray, np.ndarray, np.ndarray],
        material: np.ndarray,
    ) -> np.ndarray:
        """The projector's radiance at stage points (x, y, height) of the given normals."""
        from flexinspect.sim.optics import reflectance

        pr = self.scene.illumination.projector
        r = self.rasters
        t = self._table
        rng = np.random.default_rng(pr.seed)
        x0, x1, y0, y1 = self.scene.camera.field_mm
        tan = math.tan(math.radians(pr.angle_deg))
        top = float(r.height.max())
        if r.edges is not None and len(r.edges):
            top = max(top, float(r.edges.height.max()))
        nx = math.ceil((x1 - x0 + top * tan) / pr.period_mm) + 2
        ny = math.ceil((y1 - y0) / pr.period_mm) + 2
        cells = (rng.random((ny, nx)) < pr.fill).astype(np.float32)
        xs = x - height * tan - (x0 - top * tan)
        ys = y - y0
        ix = np.clip((xs / pr.period_mm).astype(np.int32), 0, nx - 1)
        iy = np.clip((ys / pr.period_mm).astype(np.int32), 0, ny - 1)
        pattern = cells[iy, ix]
        ang = math.radians(pr.angle_deg)
        light = (
            np.full(height.shape, -math.sin(ang), np.float32),
            np.zeros(height.shape, np.float32),
            np.full(height.shape, math.cos(ang), np.float32),
        )
        refl = reflectance(
            normal,
            light,
            self._view(x, y, height),
            t.k_diff[material],
            t.k_spec[material],
            t.k_g[material],
        )
        return (pr.irradiance * pattern * refl).astype(np.float32)

    # -- defocus and cache ------------------------------------------------------------

    def _height_layers(self) -> list[HeightLayer]:
        """The defocus layers, split per part: each part's layers blur over its own box.

        The owner of a pixel is its part label (0 = the stage); an edge pixel belongs to
        the highest label among its centre and its sub-samples, so a part's piece also
        holds the edge pixels whose centre falls on the stage.
        """
        r = self.rasters
        e = r.edges
        owner = r.label.astype(np.int32)
        if e is None:
            return height_layers(r.height, self.scene.camera.defocus_layer_mm, owner=owner)
        sub_labels = e.label.reshape(-1, e.k2).max(axis=1)
        owner[e.rows, e.cols] = np.maximum(owner[e.rows, e.cols], sub_labels)
        return height_layers(
            r.height,
            self.scene.camera.defocus_layer_mm,
            (e.rows, e.cols, e.height.reshape(-1, e.k2)),
            owner=owner,
        )

    def sigmas(self, z_mm: float) -> list[float]:
        """Blur sigma (pixels) of each height layer with the z stage at ``z_mm``."""
        cam = self.scene.camera
        f = focal_height(cam, z_mm)
        return [blur_sigma_px(cam, f, layer.height_mm) for layer in self.layers]

    def _light_of(self, source: str) -> LayerLight:
        """What ``source`` puts into each piece of the layers (the same at every z)."""
        light = self._light.get(source)
        if light is None:
            light = layer_light(self.radiance(source), self.layers, self.edge_radiance(source))
            self._light[source] = light
        return light

    def basis(self, source: str, z_mm: float) -> np.ndarray:
        """The defocused radiance image of ``source`` at 100 % with the stage at ``z_mm``."""
        key = (source, round(float(z_mm), 6))
        img = self._cache.get(key)
        if img is not None:
            self._cache.move_to_end(key)
            return img
        img = self._defocus(
            self.radiance(source),
            self.layers,
            self.sigmas(z_mm),
            self.edge_radiance(source),
            light=self._light_of(source),
        )
        img.setflags(write=False)
        self._cache[key] = img
        self._cache_bytes += img.nbytes
        while self._cache_bytes > self.cache_limit and len(self._cache) > 1:
            _, old = self._cache.popitem(last=False)
            self._cache_bytes -= old.nbytes
        return img

    def compose(self, state: LightState, z_mm: float) -> np.ndarray:
        """Noise-free radiance under ``state`` at ``z_mm``: ``sum_i w_i basis_i``."""
        weights = state.source_weights()
        out: np.ndarray | None = None
        for name, w in weights.items():
            if name not in self.sources:
                raise KeyError(f"the scene has no source {name!r}")
            b = self.basis(name, z_mm)
            out = cv2.multiply(b, w) if out is None else cv2.scaleAdd(b, w, out)
        if out is None:
            return np.zeros(self.shape, np.float32)
        return out

    def focus_z(self, part_index: int) -> float:
        """Stage z at which part ``part_index``'s focus surface is in focus (see truth)."""
        geom = self.parts[part_index]
        place = self.scene.parts[part_index]
        height = geom.focus_height_mm + place.z_offset_mm
        return height - self.scene.camera.focal_height_at_zero_mm
