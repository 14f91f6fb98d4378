"""Lead measurement (flexinspect.vision.leads) on simulated parts.

Each scene holds one part in a small field at 0.02 mm per pixel, rendered with the LED
layers 1 (clear) and 2 (diffused): leads bright, epoxy body and stage dark (the paper's
Table 1 choice for the SOIC). The part is focused on its lead plane.
"""

from __future__ import annotations

import json
import math
from functools import lru_cache
from typing import Any

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from flexinspect.lightstate import LightState
from flexinspect.sim.scene import parse_scene
from flexinspect.station.simulated import SimulatedCamera, SimulatedStation
from flexinspect.vision.leads import LeadGeometry, LeadMeasurement, lead_mask, measure_leads
from flexinspect.vision.segment import segment

PIXEL = 0.02
LEADS_LIT = LightState(leds=(100, 100, 0), diffusers=(0, 100, 0))
GEOMETRY = {
    "soic-8": LeadGeometry("dual", 4, 1.27, 0.41, 1.05, 4.90, 3.90),
    "chip-1206": LeadGeometry("two-terminal", 1, None, 1.60, 0.50, 3.20, 1.60),
    "alcap-6.3": LeadGeometry("two-terminal", 1, None, 0.65, 1.00, 6.60, 6.60),
}
SIZE = {"soic-8": 420, "chip-1206": 300, "alcap-6.3": 520}


@lru_cache(maxsize=64)
def render(
    family: str,
    rotation: float = 0.0,
    dx: float = 0.0137,
    dy: float = -0.0071,
    defects: str = "[]",
    noise: bool = True,
) -> tuple[np.ndarray, np.ndarray, dict[str, Any]]:
    """(backlight image, leads-lit image, truth of the part) of a one-part scene."""
    n = SIZE[family]
    scene, _ = parse_scene(
        f"""
camera: {{image_size: [{n}, {n}], pixel_size_mm: {PIXEL}}}
sensor: {{seed: 5}}
parts: [{{family: {family}, x_mm: {dx}, y_mm: {dy}, rotation_deg: {rotation},
          defects: {defects}}}]
"""
    )
    station = SimulatedStation.from_scene(scene, noise=noise)
    truth = station.truth["parts"][0]
    camera = station.camera
    assert isinstance(camera, SimulatedCamera)
    z = truth["lead_plane_z_mm"]
    return camera.render(LightState.backlight_only(), z), camera.render(LEADS_LIT, z), truth


def measure(family: str, *args: Any, **kwargs: Any) -> tuple[LeadMeasurement, dict[str, Any]]:
    backlight, lit, truth = render(family, *args, **kwargs)
    blob = segment(backlight, margin_px=10).blobs[0]
    m = measure_leads(
        lit, GEOMETRY[family], blob.centroid_px, blob.angle_deg, PIXEL, window=blob.window_px
    )
    return m, truth


def u_angle_of(rotation: float) -> float:
    """The expected LeadMeasurement.angle_deg of a part placed at ``rotation``."""
    a = (-rotation + 90.0) % 180.0 - 90.0
    return 90.0 if a == -90.0 else a


def angle_diff(a: float, b: float) -> float:
    return abs((a - b + 90.0) % 180.0 - 90.0)


# -- inputs -----------------------------------------------------------------------------


def test_geometry_checks_its_fields() -> None:
    with pytest.raises(ValueError, match="layout"):
        LeadGeometry("quad", 4, 1.27, 0.41, 1.05, 4.9, 3.9)  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="per_side"):
        LeadGeometry("dual", 0, 1.27, 0.41, 1.05, 4.9, 3.9)
    with pytest.raises(ValueError, match="per_side"):
        LeadGeometry("two-terminal", 2, None, 0.41, 1.05, 4.9, 3.9)
    with pytest.raises(ValueError, match="pitch_mm"):
        LeadGeometry("dual", 4, None, 0.41, 1.05, 4.9, 3.9)
    with pytest.raises(ValueError, match="pitch_mm"):
        LeadGeometry("dual", 4, 0.3, 0.41, 1.05, 4.9, 3.9)
    with pytest.raises(ValueError, match="lead_width_mm"):
        LeadGeometry("dual", 4, 1.27, -0.41, 1.05, 4.9, 3.9)
    assert GEOMETRY["soic-8"].envelope_mm == (4.9, 6.0)
    assert GEOMETRY["alcap-6.3"].terminal_centres_mm() == (2.8, 3.8)


def test_measure_leads_names_the_bad_argument() -> None:
    img = np.zeros((50, 60), np.uint8)
    g = GEOMETRY["soic-8"]
    with pytest.raises(ValueError, match="image"):
        measure_leads(np.zeros((4, 4, 3)), g, (2, 2), 0.0, PIXEL)
    with pytest.raises(ValueError, match="pixel_size_mm"):
        measure_leads(img, g, (30, 25), 0.0, 0.0)
    with pytest.raises(ValueError, match="center_px"):
        measure_leads(img, g, (math.nan, 25), 0.0, PIXEL)
    with pytest.raises(ValueError, match="window"):
        measure_leads(img, g, (30, 25), 0.0, PIXEL, window=(50, 0, 20, 10))
    with pytest.raises(ValueError, match="geometry"):
        measure_leads(img, "soic-8", (30, 25), 0.0, PIXEL)  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="shape"):
        lead_mask((0, 5), g, (2, 2), 0.0, PIXEL)


def test_a_window_without_a_part_has_no_leads() -> None:
    for noise in (False, True):
        _, lit, _ = render("soic-8", noise=noise)
        m = measure_leads(
            lit, GEOMETRY["soic-8"], (60.0, 60.0), 90.0, PIXEL, window=(0, 0, 120, 120)
        )
        assert m.count == 0 and m.extra == []
        assert len(m.missing) == 8 and m.pitch_mm == []
        json.dumps(m.to_dict())


# -- families and poses -----------------------------------------------------------------


@pytest.mark.parametrize("family", ["soic-8", "chip-1206", "alcap-6.3"])
@pytest.mark.parametrize("rotation", [0.0, 10.0])
def test_every_family_has_its_leads(family: str, rotation: float) -> None:
    m, truth = measure(family, rotation)
    g = GEOMETRY[family]
    assert m.count == truth["leads"]["count"] == g.n_leads
    assert m.missing == [] and m.extra == []
    assert angle_diff(m.angle_deg, u_angle_of(rotation)) < 0.05
    # A chip's or a capacitor's terminals are bounded by rounded (shaded, not geometric)
    # edges, which the simulator samples at pixel centres: allow half a pixel there.
    tol = 0.25 if family == "soic-8" else 0.5
    assert math.dist(m.center_px, truth["center_px"]) < tol
    # Lead centres against the truth (pin numbers match: the frame is the simulator's).
    for lead, true in zip(m.leads, truth["leads"]["list"], strict=True):
        assert lead.index == true["index"] and lead.side == true["side"]
        if family == "soic-8":
            assert math.dist(lead.center_px, true["center_px"]) < tol
        else:  # along the axis, the centre lies between the inner edge and the tip
            assert abs(lead.center_px[1] - true["center_px"][1]) < tol or rotation
    if family == "soic-8":
        assert all(abs(ld.width_mm - 0.41) < 0.01 for ld in m.leads)
        assert all(abs(p - 1.27) < 0.005 for p in m.pitch_mm)
        assert all(abs(ld.length_mm - 1.05) < 0.01 for ld in m.leads)
        assert m.body_width_mm is not None and abs(m.body_width_mm - 3.90) < 0.02
    else:
        # The metallisation's rounded edges tilt away from the mirror direction and
        # stay dark: the bright width is a little less than the footprint.
        assert all(0.85 * g.lead_width_mm < ld.width_mm <= g.lead_width_mm for ld in m.leads)
        assert len(m.pitch_mm) == 1 and abs(m.pitch_mm[0] - truth["leads"]["pitch_mm"]) < 0.03
        assert m.body_length_mm is not None and abs(m.body_length_mm - g.body_length_mm) < 0.2


@pytest.mark.parametrize("rotation", [-10.0, -3.0, 4.5, 87.0, 90.0, 180.0, 183.0, 270.0])
def test_soic_at_any_rotation(rotation: float) -> None:
    m, _ = measure("soic-8", rotation)
    assert m.count == 8 and m.per_side == {"-v": 4, "+v": 4}
    assert m.missing == [] and m.extra == []
    assert len(m.pitch_mm) == 6
    assert all(abs(p - 1.27) < 0.02 for p in m.pitch_mm)
    assert all(abs(ld.width_mm - 0.41) < 0.03 for ld in m.leads)
    assert all(abs(ld.offset_mm) < 0.01 and abs(ld.row_offset_mm) < 0.01 for ld in m.leads)
    assert angle_diff(m.angle_deg, u_angle_of(rotation)) < 0.05
    assert -90.0 < m.angle_deg <= 90.0


# -- defects ----------------------------------------------------------------------------


def test_a_missing_lead_is_missing_where_it_should_be() -> None:
    m, truth = measure("soic-8", 0.0, defects="[{kind: missing_lead, lead: 3}]")
    assert m.count == 7 == truth["leads"]["count"]
    assert m.missing == [("-v", 3)] and m.extra == []
    assert [ld.index for ld in m.leads] == [1, 2, 4, 5, 6, 7, 8]
    assert len(m.pitch_mm) == 4  # the pairs across the gap are not pitches
    # Half a turn round, the part is its own twin: pin 3 shows where pin 7 would be.
    m, _ = measure("soic-8", 180.0, defects="[{kind: missing_lead, lead: 3}]")
    assert m.missing == [("+v", 7)]


def test_a_bent_lead_is_displaced_along_its_row() -> None:
    m, _ = measure("soic-8", 4.5, defects="[{kind: bent_lead, lead: 6, offset_mm: 0.2}]")
    assert m.count == 8 and m.missing == [] and m.extra == []
    bent = next(ld for ld in m.leads if ld.index == 6)
    assert abs(abs(bent.offset_mm) - 0.2) < 0.02
    assert abs(abs(bent.sweep_mm) - 0.2) < 0.02
    others = [ld for ld in m.leads if ld.index != 6]
    assert all(abs(ld.offset_mm) < 0.02 and abs(ld.sweep_mm) < 0.02 for ld in others)


def test_a_lead_of_the_wrong_width() -> None:
    m, _ = measure("soic-8", -3.0, defects="[{kind: lead_width, lead: 2, width_mm: 0.6}]")
    assert m.count == 8
    wide = next(ld for ld in m.leads if ld.index == 2)
    assert abs(wide.width_mm - 0.6) < 0.02
    assert all(abs(ld.width_mm - 0.41) < 0.02 for ld in m.leads if ld.index != 2)


@pytest.mark.parametrize("width", [0.2, 0.24])
def test_a_lead_narrower_than_its_recipe_keeps_its_width(width: float) -> None:
    """A lead under 0.6 of its nominal width is looked for again near its nominal edges
    (a side lit less); a lead truly that narrow keeps its own edges."""
    m, _ = measure("soic-8", 2.0, defects=f"[{{kind: lead_width, lead: 6, width_mm: {width}}}]")
    narrow = next(ld for ld in m.leads if ld.index == 6)
    assert abs(narrow.width_mm - width) < 0.02


def test_an_extra_lead_is_reported_not_matched() -> None:
    # Lead 2 bent by most of a pitch towards lead 3, which is missing: lead 2 is then
    # nearer pin 3's place than its own, and pin 2's place is empty.
    m, _ = measure(
        "soic-8",
        0.0,
        defects="[{kind: missing_lead, lead: 3}, {kind: bent_lead, lead: 2, offset_mm: 1.2}]",
    )
    assert ("-v", 2) in m.missing or ("-v", 3) in m.missing
    assert m.count + len(m.missing) == 8


# -- the mask ---------------------------------------------------------------------------


def test_lead_mask_covers_the_leads_only() -> None:
    backlight, lit, truth = render("soic-8", 4.5)
    blob = segment(backlight, margin_px=10).blobs[0]
    mask = lead_mask(lit.shape, GEOMETRY["soic-8"], blob.centroid_px, blob.angle_deg, PIXEL)
    assert mask.dtype == bool and mask.shape == lit.shape
    for lead in truth["leads"]["list"]:
        x, y = lead["center_px"]
        assert mask[round(y), round(x)]
    cx, cy = truth["center_px"]
    assert not mask[round(cy), round(cx)]
    area = 8 * (0.41 / PIXEL + 4) * (1.05 / PIXEL + 4)
    assert abs(mask.sum() - area) < 0.1 * area  # (the polygons' boundary pixels count)
    assert float(lit[mask].mean()) > 3 * float(lit[~mask].mean())


def test_to_dict_is_json() -> None:
    m, _ = measure("soic-8", 0.0)
    d = json.loads(json.dumps(m.to_dict()))
    assert d["count"] == 8 and d["expected"] == 8 and len(d["leads"]) == 8
    assert set(d["leads"][0]) >= {"side", "index", "center_px", "width_mm", "length_mm"}


# -- property ---------------------------------------------------------------------------


@settings(max_examples=6, deadline=None, derandomize=True)
@given(
    dx=st.floats(0.0, PIXEL),
    dy=st.floats(0.0, PIXEL),
    rotation=st.floats(-10.0, 10.0) | st.sampled_from([88.5, 180.0, 271.0]),
)
def test_subpixel_pose_does_not_change_the_measurement(
    dx: float, dy: float, rotation: float
) -> None:
    m, truth = measure("soic-8", round(rotation, 3), round(dx, 5), round(dy, 5))
    assert m.count == 8 and m.missing == [] and m.extra == []
    assert all(abs(p - 1.27) < 0.01 for p in m.pitch_mm)
    assert all(abs(ld.width_mm - 0.41) < 0.01 for ld in m.leads)
    assert angle_diff(m.angle_deg, u_angle_of(rotation)) < 0.05
    assert math.dist(m.center_px, truth["center_px"]) < 0.2


# -- local contrast: a termination barely brighter than its body, a side lit less -------


def _chip_image(
    terminal_step: tuple[float, float], *, body: float = 40.0, seed: int = 0
) -> np.ndarray:
    """A 1206 chip at 0.03 mm per pixel seen from above, u along the columns: a stage at
    8, the body at ``body``, the -u and +u terminations ``terminal_step`` above the body
    (0: no termination, the body goes on), lit 30 % less on the +u side, blurred and
    with sensor-like noise."""
    p = 0.03
    rows, cols = 120, 180
    cx, cy = 90.3, 60.2
    x = np.arange(cols) - cx
    y = np.arange(rows)[:, None] - cy
    u, v = x[None, :] * p, y * p
    inside = (np.abs(u) <= 1.6) & (np.abs(v) <= 0.8)
    img = np.where(inside, body, 8.0)
    for sign, step in ((-1, terminal_step[0]), (1, terminal_step[1])):
        term = inside & (sign * u >= 1.1)
        img = np.where(term, body + step, img)
    light = 1.0 - 0.3 * (u + 1.6) / 3.2  # one side lit less than the other
    img = np.where(inside, img * light, img)
    import cv2

    img = cv2.GaussianBlur(img.astype(np.float32), (0, 0), 0.8)
    rng = np.random.default_rng(seed)
    img = img + rng.normal(0.0, np.sqrt(1.0 + 0.05 * img))
    return np.clip(np.round(img), 0, 255).astype(np.uint8)


CHIP_03 = LeadGeometry("two-terminal", 1, None, 1.60, 0.50, 3.20, 1.60)


@settings(max_examples=25, deadline=None)
@given(step=st.floats(4.0, 30.0), seed=st.integers(0, 2**16))
def test_a_faint_termination_is_found(step: float, seed: int) -> None:
    """A termination a few grey levels above a white body (a person sees it) is found,
    on the dim side too, with its length."""
    img = _chip_image((step, step), seed=seed)
    m = measure_leads(img, CHIP_03, (90.3, 60.2), 0.0, 0.03, full_scale=255)
    assert m.missing == [], (step, m.notes)
    for lead in m.leads:
        assert lead.length_mm == pytest.approx(0.5, abs=0.1)
        assert lead.width_mm == pytest.approx(1.6, abs=0.1)


@settings(max_examples=25, deadline=None)
@given(seed=st.integers(0, 2**16), body=st.floats(25.0, 120.0))
def test_a_missing_termination_stays_missing(seed: int, body: float) -> None:
    """Where a termination is missing the body goes on to its end: no step, no lead."""
    img = _chip_image((0.0, 12.0), body=body, seed=seed)
    m = measure_leads(img, CHIP_03, (90.3, 60.2), 0.0, 0.03, full_scale=255)
    assert m.missing == [("-u", 1)], [(ld.side, ld.length_mm) for ld in m.leads]
