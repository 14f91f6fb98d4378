from __future__ import annotations

import cv2
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from flexinspect.vision.segment import segment, threshold_level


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
