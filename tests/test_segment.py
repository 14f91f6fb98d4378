from __future__ import annotations

import math
from typing import Any

import cv2
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from flexinspect.lightstate import LightState
from flexinspect.sim.scene import parse_scene
from flexinspect.station.simulated import SimulatedCamera, SimulatedStation
from flexinspect.vision.leads import LeadGeometry, measure_leads
from flexinspect.vision.segment import reading_order, segment, threshold_level


def backlight_with(rects: list[tuple[float, float, float, float, float]]) -> np.ndarray:
    """Bright stage, dark rotated rectangles (cx, cy, length, width, angle_deg)."""
    k = 8  # supersampling: exact area coverage at the edges
    big = np.full((200 * k, 300 * k), 230, np.uint8)
    for cx, cy, length, width, angle in rects:
        # pixel centres are at integer coordinates: pixel i covers [i - 0.5, i + 0.5), so
        # sub-pixel j covers [j, j + 1) / k in big coordinates centred at j (cv2's own)
        centre = ((cx + 0.5) * k - 0.5, (cy + 0.5) * k - 0.5)
        box = cv2.boxPoints((centre, (length * k, width * k), angle))
        cv2.fillPoly(big, [np.round(box * 16).astype(np.int32)], 20, cv2.LINE_8, shift=4)
    return cv2.resize(big, (300, 200), interpolation=cv2.INTER_AREA)


@settings(max_examples=30, deadline=None)
@given(st.floats(30, 80), st.floats(12, 28), st.floats(-89, 89), st.floats(-5, 5), st.floats(-5, 5))
def test_rotated_rectangle_size_and_angle(
    length: float, width: float, angle: float, dx: float, dy: float
) -> None:
    img = backlight_with([(150 + dx, 100 + dy, length, width, angle)])
    seg = segment(img, margin_px=5)
    assert len(seg.blobs) == 1
    blob = seg.blobs[0]
    # the test's rasteriser fills its boundary sub-pixels (+1/8 px a side), and a
    # near-axis edge's iso-contour has corner chamfers: within 3/4 of a pixel
    assert blob.length_px == pytest.approx(length, abs=0.75)
    assert blob.width_px == pytest.approx(width, abs=0.75)
    diff = (blob.angle_deg - angle + 90) % 180 - 90
    if length - width > 4:
        assert abs(diff) < 1.0
    # the centroid is weighted by coverage: sub-pixel
    assert blob.centroid_px == pytest.approx((150 + dx, 100 + dy), abs=0.1)
    x, y, w, h = blob.window_px
    bx, by, bw, bh = blob.bbox_px
    assert (x, y, w, h) == (bx - 5, by - 5, bw + 10, bh + 10)
    assert not blob.touches_border


def test_several_parts_border_and_area_filter() -> None:
    img = backlight_with([(50, 50, 40, 20, 0), (200, 120, 60, 30, 30), (5, 180, 30, 20, 0)])
    img[100:102, 100:102] = 20  # a speck
    seg = segment(img, min_area_px=50, margin_px=3)
    assert len(seg.blobs) == 3
    assert [b.touches_border for b in seg.blobs] == [False, False, True]
    assert len(seg.rejected) == 1 and "area 4 px < 50 px" in seg.rejected[0][2]
    assert segment(img, open_px=2).blobs.__len__() == 3  # opening removes the speck


def test_polarity_and_fixed_threshold() -> None:
    img = 255 - backlight_with([(150, 100, 40, 20, 0)])
    assert len(segment(img, polarity="bright").blobs) == 1
    assert threshold_level(img, 77.0) == 77.0
    assert 20 < threshold_level(img, "otsu") < 235
    with pytest.raises(ValueError, match="unknown threshold"):
        threshold_level(img, "median")  # type: ignore[arg-type]


def test_empty_stage_has_no_blobs() -> None:
    assert segment(np.full((50, 60), 230, np.uint8)).blobs == []
    noisy = np.random.default_rng(0).normal(230, 3, (50, 60)).clip(0, 255).astype(np.uint8)
    assert segment(noisy).blobs == []  # noise alone is no contrast


# -- reading order ----------------------------------------------------------------------


def test_reading_order_of_the_docstring() -> None:
    assert reading_order([(50, 12), (10, 10), (30, 48), (90, 8)], row_tolerance_px=10) == [
        1,
        0,
        3,
        2,
    ]
    assert reading_order([], 5.0) == []


@pytest.mark.parametrize("tol", [-1.0, float("nan"), float("inf")])
def test_reading_order_refuses_a_bad_tolerance(tol: float) -> None:
    with pytest.raises(ValueError, match="row_tolerance_px: must be finite and >= 0"):
        reading_order([(0.0, 0.0)], tol)


def test_reading_order_refuses_a_non_finite_centroid() -> None:
    with pytest.raises(ValueError, match="centroids: must be finite"):
        reading_order([(0.0, float("nan"))], 1.0)


@st.composite
def tray(draw: st.DrawFn) -> tuple[list[tuple[float, float]], list[tuple[int, int]], float]:
    """Centroids in rows (row, column) of a tray: rows apart by more than 3 tolerances,
    neighbours within a row apart by more than one, each row slanted and wavy by less
    than half a tolerance from one neighbour to the next."""
    tol = draw(st.floats(4.0, 40.0))
    n_rows = draw(st.integers(1, 4))
    points, cells = [], []
    y = draw(st.floats(-100.0, 100.0))
    for r in range(n_rows):
        n_cols = draw(st.integers(1, 5))
        x, yy = draw(st.floats(-100.0, 100.0)), y
        for c in range(n_cols):
            points.append((x, yy))
            cells.append((r, c))
            x += draw(st.floats(1.2 * tol, 6 * tol))
            yy += draw(st.floats(-0.4 * tol, 0.4 * tol))
        low = max(p[1] for p in points)
        y = low + draw(st.floats(3.5 * tol, 8 * tol))
    return points, cells, tol


@settings(max_examples=150, deadline=None)
@given(tray(), st.randoms(use_true_random=False), st.data())
def test_reading_order_is_rows_then_columns_whatever_the_input_order_and_jitter(
    layout: tuple[list[tuple[float, float]], list[tuple[int, int]], float],
    rnd: Any,
    data: st.DataObject,
) -> None:
    points, cells, tol = layout
    # a row may slant: its first point need not be its highest one
    perm = list(range(len(points)))
    rnd.shuffle(perm)
    j = 0.24 * tol
    jitter = data.draw(
        st.lists(
            st.tuples(st.floats(-j, j), st.floats(-j, j)),
            min_size=len(points),
            max_size=len(points),
        )
    )
    moved = [
        (points[i][0] + dx, points[i][1] + dy) for i, (dx, dy) in zip(perm, jitter, strict=True)
    ]
    order = reading_order(moved, tol)
    assert [cells[perm[i]] for i in order] == sorted(cells)


def test_segment_numbers_the_blobs_in_reading_order_not_in_scan_order() -> None:
    # the right part is turned: its top corner is the highest pixel of all, so the
    # connected-component scan meets it first; reading order puts it second
    img = backlight_with([(70, 60, 60, 30, 0), (200, 64, 60, 30, 35), (130, 150, 60, 30, 0)])
    seg = segment(img, margin_px=2)
    by_label = sorted(seg.blobs, key=lambda b: b.label)
    assert by_label[0].centroid_px[0] > 150  # the scan's first is the turned one
    assert [b.id for b in seg.blobs] == [1, 2, 3]
    xs = [round(b.centroid_px[0]) for b in seg.blobs]
    assert xs == [70, 200, 130]
    # a tolerance smaller than the rows' difference in height splits them
    split = segment(img, margin_px=2, row_tolerance_px=2.0)
    assert [round(b.centroid_px[0]) for b in split.blobs] == [70, 200, 130]
    one_row = segment(img, margin_px=2, row_tolerance_px=200.0)
    assert [round(b.centroid_px[0]) for b in one_row.blobs] == [70, 130, 200]


# -- angle conventions ------------------------------------------------------------------


def test_a_positive_angle_turns_clockwise_on_the_screen() -> None:
    # a bar drawn from upper left to lower right (y down): +45 degrees
    img = np.full((200, 300), 230, np.uint8)
    cv2.line(img, (100, 50), (200, 150), 20, 12)
    (blob,) = segment(img).blobs
    assert blob.angle_deg == pytest.approx(45.0, abs=1.0)
    img = np.full((200, 300), 230, np.uint8)
    cv2.line(img, (100, 150), (200, 50), 20, 12)  # lower left to upper right
    (blob,) = segment(img).blobs
    assert blob.angle_deg == pytest.approx(-45.0, abs=1.0)
    img = np.full((200, 300), 230, np.uint8)
    img[40:160, 140:160] = 20  # a vertical bar: 90, never -90
    (blob,) = segment(img).blobs
    assert blob.angle_deg == 90.0


SIM_GEOMETRY = {
    "soic-8": LeadGeometry("dual", 4, 1.27, 0.41, 1.05, 4.90, 3.90),
    "chip-1206": LeadGeometry("two-terminal", 1, None, 1.60, 0.50, 3.20, 1.60),
}


def wrap(angle: float) -> float:
    """``angle`` plus a multiple of 180 in (-90, 90]."""
    a = (angle + 90.0) % 180.0 - 90.0
    return 90.0 if a == -90.0 else a


@pytest.mark.parametrize(
    ("family", "rotation"),
    [("soic-8", 30.0), ("soic-8", -60.0), ("soic-8", 100.0), ("chip-1206", 30.0),
     ("chip-1206", 120.0), ("chip-1206", -170.0)],
)  # fmt: skip
def test_angle_conventions_on_simulated_parts(family: str, rotation: float) -> None:
    """The conventions the report documents, on parts the simulator turned by known
    angles (counter-clockwise on its stage, y up)."""
    scene, _ = parse_scene(
        f"""
camera: {{image_size: [300, 300], pixel_size_mm: 0.03}}
sensor: {{seed: 5}}
parts: [{{family: {family}, x_mm: 0.013, y_mm: -0.021, rotation_deg: {rotation}}}]
"""
    )
    station = SimulatedStation.from_scene(scene, noise=True)
    truth = station.truth["parts"][0]
    camera = station.camera
    assert isinstance(camera, SimulatedCamera)
    z = truth["lead_plane_z_mm"]
    backlight = camera.render(LightState.backlight_only(), z)
    lit = camera.render(LightState(leds=(100, 100, 0), diffusers=(0, 100, 0)), z)
    (blob,) = segment(backlight, margin_px=10).blobs
    geometry = SIM_GEOMETRY[family]
    m = measure_leads(lit, geometry, blob.centroid_px, blob.angle_deg, 0.03, window=blob.window_px)
    # body.angle_deg: the u axis, -rotation, in (-90, 90]
    assert -90.0 < m.angle_deg <= 90.0
    assert abs(wrap(m.angle_deg + rotation)) < 0.5
    # angle_deg (the silhouette's long side): the u axis for a chip, across it for a SOIC
    assert -90.0 < blob.angle_deg <= 90.0
    across = 90.0 if family == "soic-8" else 0.0
    assert abs(wrap(blob.angle_deg - m.angle_deg - across)) < 0.5
    # pin 1 lies at the -u end (and for a SOIC on the -v side), +v a quarter turn
    # counter-clockwise from +u on the screen: v = (sin, -cos) with y down
    t = math.radians(m.angle_deg)
    u_dir, v_dir = np.array([math.cos(t), math.sin(t)]), np.array([math.sin(t), -math.cos(t)])
    twin = abs(wrap(-rotation) - (-rotation)) > 1e-9  # turned by a half turn to fit the range
    n = geometry.per_side
    pins = {lead["index"]: np.array(lead["center_px"]) for lead in truth["leads"]["list"]}
    pin1 = pins[n + 1] if twin else pins[1]
    rel = pin1 - np.array(m.center_px)
    assert rel @ u_dir < 0
    if family == "soic-8":
        assert rel @ v_dir < 0
    measured1 = next(lead for lead in m.leads if lead.index == 1)
    assert np.hypot(*(np.array(measured1.center_px) - pin1)) < 1.0
