"""The tray plan's pieces: the backlight sweep, the choice of each part's sharpest frame,
height clusters and the frame cache (flexinspect.tray)."""

from __future__ import annotations

import itertools

import cv2
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from flexinspect import tray
from flexinspect.lightstate import LightState
from flexinspect.vision.segment import segment

SHAPE = (160, 360)
#: blur sigma (px) per mm of defocus
BLUR_PER_MM = 3.0


class Backlit:
    """A backlight field of dark parts at their own heights: a body with thin leads on
    its long sides (they fade out of the silhouette far from focus)."""

    def __init__(self, parts: list[tuple[int, int, float]], start: float = 0.0) -> None:
        self.parts = parts  # (x centre, y centre, height mm)
        self.z = start
        self.moves: list[float] = []
        self.grabs = 0

    def move(self, z: float) -> float:
        self.z = float(z)
        self.moves.append(self.z)
        return self.z

    def grab(self) -> np.ndarray:
        self.grabs += 1
        out = np.full(SHAPE, 220.0, np.float32)
        for x, y, h in self.parts:
            layer = np.zeros(SHAPE, np.float32)
            cv2.rectangle(layer, (x - 20, y - 12), (x + 20, y + 12), 1.0, -1)
            for k in range(-16, 17, 10):  # four leads per side, 4 px wide
                cv2.rectangle(layer, (x + k - 1, y - 22), (x + k + 2, y - 13), 1.0, -1)
                cv2.rectangle(layer, (x + k - 1, y + 13), (x + k + 2, y + 22), 1.0, -1)
            sigma = 0.5 + BLUR_PER_MM * abs(self.z - h)
            layer = cv2.GaussianBlur(layer, (0, 0), sigma)
            out = out * (1 - layer) + 20.0 * layer
        return np.clip(out, 0, 255).astype(np.uint8)


def seg(image: np.ndarray):  # type: ignore[no-untyped-def]
    return segment(image, "isodata", min_area_px=50, margin_px=4)


def run(field: Backlit, *, step: float = 0.8, travel=(-3.0, 5.0), **kw):  # type: ignore[no-untyped-def]
    return tray.backlight_sweep(
        field.move, field.grab, seg, start_mm=field.z, travel_mm=travel, step_mm=step, **kw
    )


def test_each_part_from_its_sharpest_frame_with_its_height() -> None:
    field = Backlit([(70, 80, 0.0), (180, 80, 1.6), (290, 80, 3.2)], start=-2.5)
    sweep = run(field)
    assert sweep.stopped == "bracketed"
    assert field.grabs == len(sweep.frames)  # one grab per frame, every part measured in it
    parts = tray.choose_parts(sweep)
    assert len(parts) == 3
    for part, (_x, _y, h) in zip(parts, field.parts, strict=True):
        z = sweep.frames[part.frame].z_mm
        assert abs(z - h) <= 0.4 + 1e-9  # the frame nearest the part's height
        height = sweep.height_of(part.blob.window_px)
        assert height is not None and abs(height - h) < 0.25
        # sharp: the thin leads are in the silhouette (the box spans lead tip to tip)
        assert part.blob.bbox_px[3] >= 42


def test_a_blurred_start_still_finds_sharp_silhouettes() -> None:
    """The case of the issue: the stage starts far below the parts, where thin leads
    blur out of the silhouette; the part is taken where it is sharp."""
    field = Backlit([(90, 80, 1.0), (250, 80, 1.2)], start=0.0)
    first = seg(field.grab())
    assert all(b.bbox_px[3] < 40 for b in first.blobs)  # leads faded at the start
    field.grabs = 0
    parts = tray.choose_parts(run(field))
    assert len(parts) == 2
    assert all(p.blob.bbox_px[3] >= 42 for p in parts)


@settings(max_examples=25, deadline=None)
@given(
    start=st.floats(-3.0, 5.0),
    heights=st.lists(st.floats(-2.0, 4.0), min_size=1, max_size=3),
)
def test_any_start_finds_every_part_once(start: float, heights: list[float]) -> None:
    xs = [70, 180, 290][: len(heights)]
    field = Backlit([(x, 80, h) for x, h in zip(xs, heights, strict=True)], start=start)
    sweep = run(field)
    parts = tray.choose_parts(sweep)
    assert len(parts) == len(heights)
    assert [round(p.blob.centroid_px[0] / 10) for p in parts] == [x // 10 for x in xs]
    for part, h in zip(parts, heights, strict=True):
        # taken within one step of its height (0.8 mm: blur sigma <= 1.7 px at the nearer frame)
        assert abs(sweep.frames[part.frame].z_mm - h) <= 0.8 + 1e-9
        assert part.blob.bbox_px[3] >= 42
    lo, hi = -3.0, 5.0
    assert all(lo - 1e-9 <= z <= hi + 1e-9 for z in sweep.z_mm)
    assert len(sweep.frames) <= int((hi - lo) / 0.8) + 3


def test_one_recorded_z_is_one_frame() -> None:
    field = Backlit([(90, 80, 1.0)], start=0.3)
    sweep = run(field, z_choices=[0.3])
    assert sweep.z_mm == [0.3] and sweep.stopped == "one z"


def test_recorded_z_only() -> None:
    field = Backlit([(90, 80, 2.0)], start=0.0)
    choices = [-1.0, 0.0, 0.5, 1.0, 1.5, 2.0, 2.5, 3.0]
    sweep = run(field, z_choices=choices)
    assert set(sweep.z_mm) <= set(choices)
    assert len(set(sweep.z_mm)) == len(sweep.z_mm)
    best = tray.choose_parts(sweep)[0]
    assert sweep.frames[best.frame].z_mm == 2.0


def test_the_budget_stops_the_sweep() -> None:
    field = Backlit([(90, 80, 4.9)], start=-3.0)
    sweep = run(field, step=0.5, max_frames=4)
    assert len(sweep.frames) == 4 and sweep.stopped == "budget"


def test_an_empty_stage_looks_over_the_whole_travel() -> None:
    field = Backlit([], start=0.0)
    sweep = run(field, step=2.0)
    assert tray.choose_parts(sweep) == []
    assert min(sweep.z_mm) == -3.0 and max(sweep.z_mm) == 5.0


def test_two_parts_blurred_into_one_are_taken_apart() -> None:
    """Far from focus two close parts merge into one blob; the parts are taken from the
    frame where they are apart, and the merged blob is dropped."""
    field = Backlit([(150, 80, 0.0), (200, 80, 0.0)], start=4.5)
    merged = seg(field.grab())
    assert len(merged.blobs) == 1
    parts = tray.choose_parts(run(field))
    assert len(parts) == 2


def test_cluster_heights() -> None:
    assert tray.cluster_heights([0.0, 0.1, 2.0, 2.2, None], 1.0) == [[0, 1, 4], [2, 3]]
    assert tray.cluster_heights([None, None], 1.0) == [[0, 1]]
    assert tray.cluster_heights([], 1.0) == []


@given(st.lists(st.one_of(st.none(), st.floats(-10, 10)), max_size=12), st.floats(0.01, 5))
def test_cluster_heights_partition(heights: list[float | None], gap: float) -> None:
    groups = tray.cluster_heights(heights, gap)
    flat = sorted(i for g in groups for i in g)
    assert flat == list(range(len(heights)))
    for g in groups:
        known = sorted(h for i in g if (h := heights[i]) is not None)
        assert all(b - a <= gap for a, b in itertools.pairwise(known))


def test_frame_cache_grabs_each_state_once() -> None:
    applied: list[LightState] = []
    frames = iter(range(100))

    def grab() -> np.ndarray:
        return np.full((2, 2), next(frames), np.uint8)

    cache = tray.FrameCache(applied.append, grab)
    a, b = LightState(leds=[100.0]), LightState(leds=[0.0, 100.0])
    first = cache(a)
    assert cache(a) is first
    cache(b)
    assert cache.grabs == 2 and applied == [a, b] and len(cache) == 2


def test_the_step_must_be_positive() -> None:
    with pytest.raises(ValueError, match="step_mm"):
        run(Backlit([]), step=0.0)
