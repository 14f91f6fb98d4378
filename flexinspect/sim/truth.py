"""Ground truth of a rendered scene, in the stack's ``truth`` format (DESIGN.md).

Per part: ``family``, ``bbox_px`` ``[x, y, w, h]`` (the axis-aligned box of its
silhouette in pixels, leads included: x = first column, y = first row), ``focus_z_mm``
(the stage z at which the part's *focus surface* is in focus: its lead plane for
families with ``focus: leads`` such as the SOIC, its top for ``focus: top`` such as the
chip and the capacitor; ``lead_plane_z_mm`` and ``top_z_mm`` give both), ``leads``
(``count`` after defects, i.e. a missing lead lowers it, nominal ``pitch_mm``,
``expected``, and each present lead's centre in pixels), plus ``id``,
``centroid_px`` (of the silhouette, [column, row]), ``center_px`` (of the placement),
``rotation_deg`` (actual), ``height_mm`` (top above the stage) and ``defects``.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from flexinspect.sim.geometry import stage_to_pixel
from flexinspect.sim.render import SceneRenderer
from flexinspect.sim.scene import lead_count


def _r(x: float, nd: int = 4) -> float:
    return round(float(x), nd)


def scene_truth(renderer: SceneRenderer) -> dict[str, Any]:
    """The ``truth`` mapping of a stack rendered from ``renderer``'s scene."""
    scene = renderer.scene
    cam = scene.camera
    label = renderer.rasters.label
    parts = []
    for k, (place, geom) in enumerate(zip(scene.parts, renderer.parts, strict=True)):
        mask = label == k + 1
        rows = np.flatnonzero(mask.any(axis=1))
        cols = np.flatnonzero(mask.any(axis=0))
        if len(rows):
            bbox = [
                int(cols[0]),
                int(rows[0]),
                int(cols[-1] - cols[0] + 1),
                int(rows[-1] - rows[0] + 1),
            ]
            rr, cc = np.nonzero(mask)
            centroid = [_r(cc.mean(), 2), _r(rr.mean(), 2)]
            area = float(mask.sum()) * cam.pixel_size_mm**2
        else:
            bbox, centroid, area = [0, 0, 0, 0], [0.0, 0.0], 0.0
        x0, y0, rot = place.pose
        c, s = math.cos(math.radians(rot)), math.sin(math.radians(rot))
        leads = []
        for lead in geom.leads:
            if not lead.present:
                continue
            u, v = lead.center_uv
            col, row = stage_to_pixel(cam, x0 + c * u - s * v, y0 + s * u + c * v)
            leads.append(
                {
                    "index": lead.index,
                    "side": lead.side,
                    "center_px": [_r(col, 2), _r(row, 2)],
                    "width_mm": _r(lead.width_mm),
                    "length_mm": _r(lead.length_mm),
                }
            )
        family = renderer.library.families[place.family]
        center = stage_to_pixel(cam, x0, y0)
        off = cam.focal_height_at_zero_mm
        parts.append(
            {
                "id": place.id if place.id is not None else f"part{k + 1}",
                "family": place.family,
                "bbox_px": bbox,
                "centroid_px": centroid,
                "center_px": [_r(center[0], 2), _r(center[1], 2)],
                "area_mm2": _r(area, 3),
                "rotation_deg": _r(rot),
                "focus_z_mm": _r(renderer.focus_z(k)),
                "focus_surface": geom.focus,
                "lead_plane_z_mm": _r(geom.lead_plane_mm + place.z_offset_mm - off),
                "top_z_mm": _r(geom.top_mm + place.z_offset_mm - off),
                "height_mm": _r(geom.top_mm + place.z_offset_mm),
                "leads": {
                    "count": len(leads),
                    "expected": lead_count(family),
                    "pitch_mm": _r(geom.pitch_mm),
                    "list": leads,
                },
                "defects": [d.model_dump() for d in place.defects],
            }
        )
    return {"scene": scene.name, "parts": parts}
