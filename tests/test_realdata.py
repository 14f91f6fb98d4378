"""The real PCB focus sweep of ../shared/data/pcb-focus-sweep (skipped when absent).

No best-focus label ships with the data, so "in focus" for a window is established from
the images: the frame where the exhaustive curve of the focus measure peaks. The windows
below hold one kind of surface each (board, the switch's sides and leads, the top of
the switch button); a window over the switch top also holds a strong secondary maximum
two frames earlier (its rim), the local maximum a search starting from z = 0 meets.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from flexinspect import sweep
from flexinspect.stack import open_stack

pytestmark = pytest.mark.realdata

# (x, y, w, h) in full-resolution pixels of the 2048 x 1536 frames.
BOARD = (0, 1280, 512, 256)
LEAD_RIGHT = (1280, 768, 256, 256)
SWITCH_SIDE = (512, 1024, 256, 256)
BUTTON_TOP = (1024, 768, 256, 256)
BUTTON_RIM = (768, 768, 256, 256)  # two maxima: frame 4 (rim) and frame 6 (top)
WINDOWS = {
    "board": BOARD,
    "lead": LEAD_RIGHT,
    "switch-side": SWITCH_SIDE,
    "button-top": BUTTON_TOP,
    "button-rim": BUTTON_RIM,
}


@pytest.fixture(scope="module")
def stack(pcb_sweep: Path):  # type: ignore[no-untyped-def]
    return open_stack(pcb_sweep)


@pytest.fixture(scope="module")
def best_frames(stack) -> dict[str, float]:  # type: ignore[no-untyped-def]
    curve = {}
    for name, window in WINDOWS.items():
        c = sweep.focus_curve(stack, ["sobel_variance"], window=window)
        curve[name] = c.best_z("sobel_variance")
    return curve


def test_regions_have_different_best_frames(best_frames: dict[str, float]) -> None:
    assert len(set(best_frames.values())) >= 3, best_frames
    assert best_frames["board"] < best_frames["lead"] < best_frames["button-top"]


def test_measures_agree_on_the_best_frame_of_a_clean_window(stack) -> None:  # type: ignore[no-untyped-def]
    c = sweep.focus_curve(
        stack, ["sobel_variance", "weighted_median_variance", "tenengrad"], window=LEAD_RIGHT
    )
    assert len({c.best_z(m) for m in c.raw}) == 1


def test_a_window_with_a_local_maximum(stack) -> None:  # type: ignore[no-untyped-def]
    raw = np.asarray(sweep.focus_curve(stack, window=BUTTON_RIM).raw["sobel_variance"])
    peaks = [i for i in range(1, len(raw) - 1) if raw[i - 1] < raw[i] > raw[i + 1]]
    assert len(peaks) >= 2, raw


@pytest.mark.parametrize("name", list(WINDOWS))
@pytest.mark.parametrize("start", [0.0, 9.0])
def test_default_search_finds_the_best_frame_from_either_end(
    stack,
    best_frames: dict[str, float],
    name: str,
    start: float,  # type: ignore[no-untyped-def]
) -> None:
    result = sweep.focus_stack(stack, window=WINDOWS[name], start_mm=start)
    assert result.focused, result.reason
    assert round(result.z_mm) == best_frames[name], result.curve
    assert result.acquisitions < len(stack.frames) + 4


def test_the_papers_hill_climb_stops_at_the_local_maximum(stack) -> None:  # type: ignore[no-untyped-def]
    """Why hill climbing is not the default: from z = 0 over the button rim it stops at
    the rim's maximum (frame 4), two frames before the best one (frame 6)."""
    result = sweep.focus_stack(stack, window=BUTTON_RIM, start_mm=0.0, search="hill_climb")
    assert round(result.z_mm) == 4
    again = sweep.focus_stack(stack, window=BUTTON_RIM, start_mm=0.0, search="bracket")
    assert round(again.z_mm) == 6
