"""Part geometry: height map, surface normals and material per pixel.

Each package kind of :mod:`flexinspect.sim.parts` is built from a few primitives in the
part's local (u, v) coordinates (mm). A primitive gives, for points (u, v), whether it
covers them, its top-surface height there and the height's analytic gradient; a part is
the upper envelope of its primitives (a z-buffer), and the scene is the upper envelope of
its parts over the stage plane (height 0). All of it is vectorised over pixels.

Projection: orthographic, one pixel = ``pixel_size_mm`` on the object side at every
height. The parts here are at most 5.4 mm tall under a working distance of about 150 mm,
so a true pinhole would scale a part's top by at most 1 / (1 - 5.4/150) = 1.037 about the
optical axis; the leads, which are what is measured, lie within 0.2 mm of the stage
plane, where the difference is below 0.2 %. The view *directions* used for shading do
come from the pinhole (see :mod:`flexinspect.sim.render`).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from flexinspect.sim.parts import CanFamily, ChipFamily, Family, GullWingFamily
from flexinspect.sim.scene import (
    BentLead,
    CameraModel,
    Defect,
    LeadWidth,
    MissingLead,
    PartPlacement,
    envelope_half_extents,
)

_MAX_SLOPE = 6.0  # tan of the steepest facet the profiles produce (80.5 degrees)

Eval = tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]  # mask, h, dh/du, dh/dv


def _round_profile(e: np.ndarray, top: float, radius: float) -> tuple[np.ndarray, np.ndarray]:
    """Height and d(height)/d(e) of a top surface rounded with ``radius`` at its edge.

    ``e`` is the distance inward from the edge; beyond ``radius`` the surface is flat
    at ``top``; at the edge it has fallen by ``radius`` (a quarter circle).
    """
    h = np.full(e.shape, top, dtype=np.float32)
    slope = np.zeros(e.shape, dtype=np.float32)
    if radius <= 0:
        return h, slope
    zone = e < radius
    q = (radius - e[zone]).astype(np.float32)
    root = np.sqrt(np.maximum(radius * radius - q * q, 0.0)).astype(np.float32)
    h[zone] = top - radius + root
    slope[zone] = np.minimum(q / np.maximum(root, 1e-6), _MAX_SLOPE)
    return h, slope


@dataclass(frozen=True)
class RoundedBox:
    """A flat-topped block with rounded top edges and optionally chamfered corners."""

    u0: float
    u1: float
    v0: float
    v1: float
    top: float
    radius: float
    material: str
    chamfer: float = 0.0
    corners: tuple[str, ...] = ()

    def evaluate(self, u: np.ndarray, v: np.ndarray) -> Eval:
        planes = [
            (1.0, 0.0, u - self.u0),
            (-1.0, 0.0, self.u1 - u),
            (0.0, 1.0, v - self.v0),
            (0.0, -1.0, self.v1 - v),
        ]
        r2 = 1 / math.sqrt(2)
        for corner in self.corners if self.chamfer > 0 else ():
            su = 1.0 if corner[0] == "+" else -1.0
            sv = 1.0 if corner[1] == "+" else -1.0
            cu = self.u1 if su > 0 else self.u0
            cv = self.v1 if sv > 0 else self.v0
            nu, nv = -su * r2, -sv * r2
            pu, pv = cu - su * self.chamfer, cv
            planes.append((nu, nv, nu * (u - pu) + nv * (v - pv)))
        dist = np.stack([p[2] for p in planes])
        nearest = np.argmin(dist, axis=0)
        e = np.take_along_axis(dist, nearest[None], axis=0)[0]
        mask = e >= 0
        h, slope = _round_profile(np.maximum(e, 0), self.top, self.radius)
        nus = np.array([p[0] for p in planes], dtype=np.float32)[nearest]
        nvs = np.array([p[1] for p in planes], dtype=np.float32)[nearest]
        return mask, h, slope * nus, slope * nvs


@dataclass(frozen=True)
class Cylinder:
    """A round can with a rounded top edge and an optional vent cross on its top."""

    cu: float
    cv: float
    radius: float
    top: float
    edge_radius: float
    material: str
    vent_width: float = 0.0
    vent_depth: float = 0.0

    def evaluate(self, u: np.ndarray, v: np.ndarray) -> Eval:
        du, dv = u - self.cu, v - self.cv
        rho = np.hypot(du, dv)
        e = self.radius - rho
        mask = e >= 0
        h, slope = _round_profile(np.maximum(e, 0), self.top, self.edge_radius)
        inv = 1.0 / np.maximum(rho, 1e-6)
        hu = (-slope * du * inv).astype(np.float32)
        hv = (-slope * dv * inv).astype(np.float32)
        if self.vent_width > 0 and self.vent_depth > 0:
            half = self.vent_width / 2
            groove = ((np.abs(du) < half) | (np.abs(dv) < half)) & (e > self.edge_radius + half)
            h = np.where(groove, h - self.vent_depth, h).astype(np.float32)
        return mask, h, hu, hv


@dataclass(frozen=True)
class GullWingLead:
    """One gull-wing lead leaving the body side at ``|v| = edge`` on side ``sign``."""

    sign: float  # +1: the +v row, -1: the -v row
    u_center: float
    width: float
    edge: float
    reach: float
    shoulder_height: float
    foot_height: float
    shoulder: float
    bend: float
    material: str
    offset: float = 0.0  # lateral offset of the tip (a bent lead)

    def evaluate(self, u: np.ndarray, v: np.ndarray) -> Eval:
        s = self.sign * v - self.edge
        frac = np.clip(s / self.reach, 0.0, 1.0)
        t = u - self.u_center - self.offset * frac
        mask = (s >= -0.05) & (s <= self.reach) & (np.abs(t) <= self.width / 2)
        x = np.clip((s - self.shoulder) / self.bend, 0.0, 1.0)
        drop = self.shoulder_height - self.foot_height
        h = (self.shoulder_height - drop * (3 * x * x - 2 * x**3)).astype(np.float32)
        dhds = (-drop * (6 * x - 6 * x * x) / self.bend).astype(np.float32)
        # d(h)/du through the bend's offset is zero: h depends on s only.
        return mask, h, np.zeros_like(h), (self.sign * dhds).astype(np.float32)


Primitive = RoundedBox | Cylinder | GullWingLead


@dataclass(frozen=True)
class Lead:
    """One lead (or terminal) of a part, in local mm."""

    index: int
    side: str  # "-v", "+v", "-u" or "+u"
    center_uv: tuple[float, float]
    width_mm: float
    length_mm: float
    present: bool = True


@dataclass
class PartGeometry:
    """A part's primitives in local (u, v) mm and what the truth reports of it."""

    family: str
    kind: str
    primitives: list[Primitive]
    leads: list[Lead]
    pitch_mm: float
    top_mm: float
    lead_plane_mm: float
    focus: str
    half_extents: tuple[float, float]
    meta: dict[str, object] = field(default_factory=dict)

    @property
    def focus_height_mm(self) -> float:
        """Height above the part's seat of the surface the part is focused on."""
        return self.lead_plane_mm if self.focus == "leads" else self.top_mm


def build_part(name: str, family: Family, defects: Sequence[Defect] = ()) -> PartGeometry:
    """The primitives and leads of one part of ``family`` with its lead defects."""
    missing = {d.lead for d in defects if isinstance(d, MissingLead)}
    widths = {d.lead: d.width_mm for d in defects if isinstance(d, LeadWidth)}
    bends = {d.lead: d.offset_mm for d in defects if isinstance(d, BentLead)}
    half = envelope_half_extents(family, defects)
    if isinstance(family, GullWingFamily):
        return _gull_wing(name, family, missing, widths, bends, half)
    if isinstance(family, ChipFamily):
        return _chip(name, family, missing, widths, half)
    return _can(name, family, missing, widths, half)


def _gull_wing(
    name: str,
    fam: GullWingFamily,
    missing: set[int],
    widths: dict[int, float],
    bends: dict[int, float],
    half: tuple[float, float],
) -> PartGeometry:
    b, ld = fam.body, fam.leads
    prims: list[Primitive] = [
        RoundedBox(
            -b.length_mm / 2,
            b.length_mm / 2,
            -b.width_mm / 2,
            b.width_mm / 2,
            b.height_mm,
            b.bevel_mm,
            b.material,
        )
    ]
    n = ld.per_side
    reach = (ld.span_mm - b.width_mm) / 2
    leads = []
    for k in range(2 * n):
        index = k + 1
        if k < n:  # -v row, pin 1 at -u
            sign, u_c = -1.0, (k - (n - 1) / 2) * ld.pitch_mm
        else:  # +v row, from +u back to -u
            sign, u_c = 1.0, ((n - 1) / 2 - (k - n)) * ld.pitch_mm
        width = widths.get(index, ld.width_mm)
        offset = bends.get(index, 0.0)
        present = index not in missing
        if present:
            prims.append(
                GullWingLead(
                    sign=sign,
                    u_center=u_c,
                    width=width,
                    edge=b.width_mm / 2,
                    reach=reach,
                    shoulder_height=ld.shoulder_height_mm,
                    foot_height=ld.thickness_mm,
                    shoulder=ld.shoulder_mm,
                    bend=ld.bend_mm,
                    material=ld.material,
                    offset=offset,
                )
            )
        leads.append(
            Lead(
                index=index,
                side="+v" if sign > 0 else "-v",
                center_uv=(u_c + offset / 2, sign * (b.width_mm / 2 + reach / 2)),
                width_mm=width,
                length_mm=reach,
                present=present,
            )
        )
    return PartGeometry(
        family=name,
        kind=fam.kind,
        primitives=prims,
        leads=leads,
        pitch_mm=ld.pitch_mm,
        top_mm=b.height_mm,
        lead_plane_mm=ld.thickness_mm,
        focus=fam.focus,
        half_extents=half,
    )


_TERMINAL_RISE = 0.02  # metallisation above the chip body's top, mm


def _chip(
    name: str,
    fam: ChipFamily,
    missing: set[int],
    widths: dict[int, float],
    half: tuple[float, float],
) -> PartGeometry:
    b, t = fam.body, fam.terminals
    hl, hw = b.length_mm / 2, b.width_mm / 2
    prims: list[Primitive] = [
        RoundedBox(-hl, hl, -hw, hw, b.height_mm, b.edge_radius_mm, b.material)
    ]
    top = b.height_mm + _TERMINAL_RISE
    leads = []
    for index, sign in ((1, -1.0), (2, 1.0)):
        w = widths.get(index, b.width_mm)
        inner = sign * (hl - t.length_mm)
        u0, u1 = sorted((inner, sign * hl))
        present = index not in missing
        if present:
            prims.append(
                RoundedBox(u0, u1, -w / 2, w / 2, top, max(b.edge_radius_mm, 0.1), t.material)
            )
        leads.append(
            Lead(
                index=index,
                side="+u" if sign > 0 else "-u",
                center_uv=((u0 + u1) / 2, 0.0),
                width_mm=w,
                length_mm=t.length_mm,
                present=present,
            )
        )
    return PartGeometry(
        family=name,
        kind=fam.kind,
        primitives=prims,
        leads=leads,
        pitch_mm=b.length_mm - t.length_mm,
        top_mm=top,
        lead_plane_mm=top,
        focus=fam.focus,
        half_extents=half,
    )


def _can(
    name: str,
    fam: CanFamily,
    missing: set[int],
    widths: dict[int, float],
    half: tuple[float, float],
) -> PartGeometry:
    base, can, term = fam.base, fam.can, fam.terminals
    hs = base.size_mm / 2
    prims: list[Primitive] = [
        RoundedBox(
            -hs,
            hs,
            -hs,
            hs,
            base.height_mm,
            0.1,
            base.material,
            chamfer=base.chamfer_mm,
            corners=tuple(base.chamfered_corners),
        ),
        Cylinder(
            0.0,
            0.0,
            can.diameter_mm / 2,
            can.top_mm,
            can.edge_radius_mm,
            can.material,
            vent_width=can.vent_width_mm,
            vent_depth=can.vent_depth_mm,
        ),
    ]
    leads = []
    for index, sign in ((1, -1.0), (2, 1.0)):
        w = widths.get(index, term.width_mm)
        u0, u1 = sorted((sign * (hs - 1.0), sign * (hs + term.protrusion_mm)))
        present = index not in missing
        if present:
            prims.append(RoundedBox(u0, u1, -w / 2, w / 2, term.thickness_mm, 0.03, term.material))
        leads.append(
            Lead(
                index=index,
                side="+u" if sign > 0 else "-u",
                center_uv=(sign * (hs + term.protrusion_mm / 2), 0.0),
                width_mm=w,
                length_mm=term.protrusion_mm,
                present=present,
            )
        )
    return PartGeometry(
        family=name,
        kind=fam.kind,
        primitives=prims,
        leads=leads,
        pitch_mm=base.size_mm + term.protrusion_mm,
        top_mm=can.top_mm,
        lead_plane_mm=term.thickness_mm,
        focus=fam.focus,
        half_extents=half,
    )


# -- rasterisation ----------------------------------------------------------------------


@dataclass
class EdgeSamples:
    """Sub-samples of the pixels that a geometric edge crosses (area-coverage anti-aliasing).

    Pixel ``i`` (at ``rows[i], cols[i]``) has ``k2`` sub-samples, stored pixel-major:
    sample ``j`` of pixel ``i`` is element ``i * k2 + j`` of the flat arrays. The renderer
    shades every sub-sample like a pixel and gives the pixel their mean (a box filter
    over the pixel's footprint, linear in the radiance, so superposition still holds).
    """

    rows: np.ndarray  # intp (n,)
    cols: np.ndarray  # intp (n,)
    k2: int
    x_mm: np.ndarray  # float32 (n * k2,)
    y_mm: np.ndarray  # float32 (n * k2,)
    height: np.ndarray  # float32 (n * k2,)
    normal: np.ndarray  # float32 (3, n * k2)
    material: np.ndarray  # uint8 (n * k2,)
    label: np.ndarray  # int16 (n * k2,)

    def __len__(self) -> int:
        return len(self.rows)

    def pixel_mean(self, values: np.ndarray) -> np.ndarray:
        """Mean of per-sample ``values`` (n * k2,) over each pixel's sub-samples, (n,)."""
        return values.reshape(len(self.rows), self.k2).mean(axis=1, dtype=np.float32)


@dataclass
class SceneRasters:
    """Per-pixel geometry of a scene: everything the renderer shades."""

    height: np.ndarray  # float32 (rows, cols), mm above the stage surface
    normal: np.ndarray  # float32 (3, rows, cols), unit normals (x, y, z)
    material: np.ndarray  # uint8 (rows, cols), index into ``materials``
    label: np.ndarray  # int16 (rows, cols), 0 = stage, k + 1 = part k
    materials: list[str]
    x_mm: np.ndarray  # float32 (cols,), stage x of each column's centre
    y_mm: np.ndarray  # float32 (rows,), stage y of each row's centre
    edges: EdgeSamples | None = None  # sub-samples of edge pixels (camera.supersample > 1)


def pixel_axes(camera: CameraModel) -> tuple[np.ndarray, np.ndarray]:
    """Stage x of each column centre and stage y of each row centre (rows grow with -y)."""
    w, h = camera.image_size
    p = camera.pixel_size_mm
    cx, cy = camera.center_mm
    x = cx + (np.arange(w, dtype=np.float64) - (w - 1) / 2) * p
    y = cy - (np.arange(h, dtype=np.float64) - (h - 1) / 2) * p
    return x.astype(np.float32), y.astype(np.float32)


def stage_to_pixel(camera: CameraModel, x_mm: float, y_mm: float) -> tuple[float, float]:
    """(column, row) of a stage point, in pixels (pixel centres at integers)."""
    w, h = camera.image_size
    p = camera.pixel_size_mm
    cx, cy = camera.center_mm
    return (x_mm - cx) / p + (w - 1) / 2, -(y_mm - cy) / p + (h - 1) / 2


def multi_jitter_offsets(k: int) -> tuple[np.ndarray, np.ndarray]:
    """The k x k sub-sample offsets (pixels, in [-0.5, 0.5)) of one pixel: (columns, rows).

    The canonical arrangement of multi-jittered sampling (Chiu, Shirley and Wang 1994):
    one sample in each of the k x k cells, and each of the k^2 sub-columns and sub-rows
    holds exactly one sample, so an edge along a pixel axis sees k^2 coverage levels
    (not k + 1 as with a regular grid) and a slanted one about k.
    """
    i, j = np.meshgrid(np.arange(k), np.arange(k), indexing="ij")
    ox = (i + (j + 0.5) / k) / k - 0.5
    oy = (j + (i + 0.5) / k) / k - 0.5
    return ox.ravel().astype(np.float32), oy.ravel().astype(np.float32)


def _part_surface(
    place: PartPlacement,
    geom: PartGeometry,
    dx: np.ndarray,
    dy: np.ndarray,
    materials: list[str],
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The part's upper envelope at stage offsets (dx, dy) mm from its centre.

    Returns covered (bool), height above the stage (mm, 0 where not covered), the
    height's gradient along stage x and y, and the material index (into ``materials``,
    extended as new materials appear).
    """
    _, _, rot = place.pose
    c, s = math.cos(math.radians(rot)), math.sin(math.radians(rot))
    u = (c * dx + s * dy).astype(np.float32)
    v = (-s * dx + c * dy).astype(np.float32)
    ph = np.full(u.shape, -np.inf, np.float32)
    phu = np.zeros(u.shape, np.float32)
    phv = np.zeros(u.shape, np.float32)
    pm = np.zeros(u.shape, np.uint8)
    for prim in geom.primitives:
        if prim.material not in materials:
            materials.append(prim.material)
        mi = materials.index(prim.material)
        mask, ht, hu, hv = prim.evaluate(u, v)
        take = mask & (ht > ph)
        ph[take] = ht[take]
        phu[take] = hu[take]
        phv[take] = hv[take]
        pm[take] = mi
    covered = np.isfinite(ph)
    ph_abs = np.where(covered, ph + place.z_offset_mm, 0.0).astype(np.float32)
    gx = (phu * c - phv * s).astype(np.float32)
    gy = (phu * s + phv * c).astype(np.float32)
    return covered, ph_abs, gx, gy, pm


def _unit_normals(gx: np.ndarray, gy: np.ndarray) -> np.ndarray:
    norm = np.sqrt(gx * gx + gy * gy + 1.0)
    return np.stack([-gx / norm, -gy / norm, 1.0 / norm]).astype(np.float32)


def rasterize(
    camera: CameraModel,
    stage_material: str,
    placements: Sequence[PartPlacement],
    parts: Sequence[PartGeometry],
) -> SceneRasters:
    """Height, normals, material and part label per pixel of the whole field.

    Every pixel is sampled at its centre; with ``camera.supersample`` k > 1 the pixels
    on a geometric edge (see :func:`edge_pixels`) are sampled again at k x k
    multi-jittered sub-samples (:class:`EdgeSamples`) for area-coverage anti-aliasing.
    """
    w, h = camera.image_size
    xs, ys = pixel_axes(camera)
    materials = [stage_material]
    height = np.zeros((h, w), np.float32)
    gx = np.zeros((h, w), np.float32)
    gy = np.zeros((h, w), np.float32)
    material = np.zeros((h, w), np.uint8)
    label = np.zeros((h, w), np.int16)
    p = camera.pixel_size_mm
    for k, (place, geom) in enumerate(zip(placements, parts, strict=True)):
        x0, y0, _ = place.pose
        reach = math.hypot(*geom.half_extents) + 2 * p
        c0, r0 = stage_to_pixel(camera, x0 - reach, y0 + reach)
        c1, r1 = stage_to_pixel(camera, x0 + reach, y0 - reach)
        cs = slice(max(math.floor(c0), 0), min(math.ceil(c1) + 1, w))
        rs = slice(max(math.floor(r0), 0), min(math.ceil(r1) + 1, h))
        if cs.start >= cs.stop or rs.start >= rs.stop:
            continue
        dx = (xs[cs] - x0)[None, :]
        dy = (ys[rs] - y0)[:, None]
        covered, ph_abs, pgx, pgy, pm = _part_surface(place, geom, dx, dy, materials)
        win = covered & (ph_abs > height[rs, cs])
        height[rs, cs][win] = ph_abs[win]
        gx[rs, cs][win] = pgx[win]
        gy[rs, cs][win] = pgy[win]
        material[rs, cs][win] = pm[win]
        label[rs, cs][win] = k + 1
    normal = _unit_normals(gx, gy)
    edges = None
    if camera.supersample > 1 and len(parts):
        rr, cc = np.nonzero(edge_pixels(height, material, label, p))
        if len(rr):
            edges = _edge_samples(
                camera, rr, cc, xs, ys, placements, parts, materials, camera.supersample
            )
    return SceneRasters(height, normal, material, label, materials, xs, ys, edges)


def edge_pixels(
    height: np.ndarray, material: np.ndarray, label: np.ndarray, pixel_size_mm: float
) -> np.ndarray:
    """Pixels whose 8-neighbourhood holds another part, another material or a depth step.

    A depth step is a height difference steeper than the steepest facet the profiles
    produce (``_MAX_SLOPE``) between neighbouring pixel centres. An edge that crosses a
    pixel's footprint separates its centre from a neighbour's, so these are the pixels an
    edge can cross (features thinner than a pixel excepted). Not included: shading edges
    within one smooth surface (a narrow specular highlight on a rounded edge is still
    sampled at pixel centres).
    """
    rows, cols = height.shape
    out = np.zeros((rows, cols), bool)
    jump = 1.5 * _MAX_SLOPE * pixel_size_mm
    for dr, dc in ((0, 1), (1, 0), (1, 1), (1, -1)):
        a = (slice(0, rows - dr), slice(max(-dc, 0), cols - max(dc, 0)))
        b = (slice(dr, rows), slice(max(dc, 0), cols - max(-dc, 0)))
        d = (
            (label[a] != label[b])
            | (material[a] != material[b])
            | (np.abs(height[a] - height[b]) > jump * (1.414 if dr and dc else 1.0))
        )
        out[a] |= d
        out[b] |= d
    return out


def _edge_samples(
    camera: CameraModel,
    rr: np.ndarray,
    cc: np.ndarray,
    xs: np.ndarray,
    ys: np.ndarray,
    placements: Sequence[PartPlacement],
    parts: Sequence[PartGeometry],
    materials: list[str],
    k: int,
) -> EdgeSamples:
    p = camera.pixel_size_mm
    ox, oy = multi_jitter_offsets(k)
    x = (xs[cc][:, None] + ox[None, :] * p).ravel().astype(np.float32)
    y = (ys[rr][:, None] - oy[None, :] * p).ravel().astype(np.float32)
    n = len(x)
    height = np.zeros(n, np.float32)
    gx = np.zeros(n, np.float32)
    gy = np.zeros(n, np.float32)
    material = np.zeros(n, np.uint8)
    label = np.zeros(n, np.int16)
    for k_part, (place, geom) in enumerate(zip(placements, parts, strict=True)):
        x0, y0, _ = place.pose
        reach = math.hypot(*geom.half_extents) + 2 * p
        near = np.flatnonzero((np.abs(x - x0) <= reach) & (np.abs(y - y0) <= reach))
        if not len(near):
            continue
        covered, ph_abs, pgx, pgy, pm = _part_surface(
            place, geom, x[near] - np.float32(x0), y[near] - np.float32(y0), materials
        )
        win = covered & (ph_abs > height[near])
        idx = near[win]
        height[idx] = ph_abs[win]
        gx[idx] = pgx[win]
        gy[idx] = pgy[win]
        material[idx] = pm[win]
        label[idx] = k_part + 1
    return EdgeSamples(
        rows=rr,
        cols=cc,
        k2=k * k,
        x_mm=x,
        y_mm=y,
        height=height,
        normal=_unit_normals(gx, gy),
        material=material,
        label=label,
    )
