"""``record --crop windows``: crops in the stack, replayed as the full recording was;
``stack.yaml`` read by libyaml; recording memory flat in the number of frames."""

from __future__ import annotations

import json
import shutil
import tracemalloc
from pathlib import Path

import numpy as np
import pytest
import yaml
from click.testing import CliRunner
from hypothesis import given, settings
from hypothesis import strategies as st

from flexinspect.cli import main
from flexinspect.errors import InputError, ReplayError
from flexinspect.images import read_image, write_image
from flexinspect.lightstate import LightState
from flexinspect.record import RecordingCamera, tell_windows
from flexinspect.report import Report
from flexinspect.stack import STACK_FILE, StackSpec, StackWriter, covered, open_stack
from flexinspect.station.base import MemoryLights, MemoryStage
from flexinspect.station.replay import replay_station
from flexinspect.yamlio import load_yaml, validate
from tests.conftest import FIXTURES, ROOT, TWO_HEIGHTS

RECIPES = [str(p) for p in sorted((ROOT / "recipes").glob("*.yaml"))]
SCENE = str(FIXTURES / "scenes" / "small-three-parts.yaml")
BACKLIGHT = LightState(backlight=100)
RING = LightState(leds=(100.0, 100.0, 100.0))


def _record(out: Path, *extra: str) -> Report:
    result = CliRunner().invoke(
        main, ["record", *RECIPES, "--simulate", SCENE, "--out", str(out), "--quiet", *extra]
    )
    assert result.exit_code in (0, 1), result.output
    return Report.model_validate_json((out / "report.json").read_text())


@pytest.fixture(scope="module")
def recordings(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Report, Path, Report]:
    base = tmp_path_factory.mktemp("crop")
    full, crop = base / "full", base / "crop"
    return full, _record(full), crop, _record(crop, "--crop", "windows")


def _key(report: Report) -> list[tuple[object, ...]]:
    return [
        (
            c.family,
            c.verdict,
            tuple(c.failures),
            round(c.focus.z_mm, 9) if c.focus else None,
            c.leads.count if c.leads else None,
        )
        for c in report.chips
    ]


def test_crop_replay_gives_the_full_recordings_report(
    recordings: tuple[Path, Report, Path, Report], tmp_path: Path
) -> None:
    _, full_report, crop, crop_report = recordings
    assert full_report.chips and _key(crop_report) == _key(full_report)
    out = tmp_path / "replay.json"
    result = CliRunner().invoke(
        main, ["run", *RECIPES, "--replay", str(crop), "--out", str(out), "--quiet"]
    )
    assert result.exit_code in (0, 1), result.output
    replay = Report.model_validate_json(out.read_text())
    assert _key(replay) == _key(full_report)
    assert all(c.replay is not None and c.replay.nearest == 0 for c in replay.chips)


def test_crop_keeps_the_sweep_whole_and_only_windows_later(
    recordings: tuple[Path, Report, Path, Report],
) -> None:
    full, _, crop, crop_report = recordings
    stack = open_stack(crop)
    whole = [f for f in stack.frames if f.roi_px is None]
    crops = [f for f in stack.frames if f.roi_px is not None]
    assert whole and crops
    assert {f.lights for f in whole} == {BACKLIGHT}  # the sweep
    rows, cols = stack.shape
    assert all(f.roi_px is not None and f.roi_px[2] * f.roi_px[3] < rows * cols for f in crops)
    windows = [tuple(c.window_px) for c in crop_report.chips]
    assert all(covered(w, stack.crop_windows()) for w in windows)  # type: ignore[arg-type]
    size = sum(p.stat().st_size for p in (crop / "frames").iterdir())
    assert size < sum(p.stat().st_size for p in (full / "frames").iterdir())


def test_a_grab_outside_the_crops_is_an_error_naming_it(
    recordings: tuple[Path, Report, Path, Report],
) -> None:
    _, _, crop, _ = recordings
    station = replay_station(crop)
    stack = open_stack(crop)
    cropped = next(f for f in stack.frames if f.roi_px is not None)
    station.lights.apply(cropped.lights)
    station.stage.move_z(cropped.z_mm)
    rows, cols = stack.shape
    outside = next(
        (x, y, 8, 8)
        for y in range(0, rows - 8, 8)
        for x in range(0, cols - 8, 8)
        if not covered((x, y, 8, 8), stack.crop_windows())
    )
    with pytest.raises(ReplayError, match="are not known"):
        station.camera.grab()  # before segmentation: no crop may answer
    tell_windows(station.camera, [outside])
    with pytest.raises(ReplayError, match=rf"needs the window \[{outside[0]}, {outside[1]},"):
        station.camera.grab()
    inside = stack.crop_windows()[0]
    tell_windows(station.camera, [inside])
    image = station.camera.grab()
    x, y, w, h = inside
    assert image.shape == (rows, cols) and image[y : y + h, x : x + w].any()


def test_replay_with_other_windows_fails_naming_the_window(
    recordings: tuple[Path, Report, Path, Report], tmp_path: Path
) -> None:
    """Crops that do not hold the windows the replay segments: an error, not zeros."""
    _, _, crop, _ = recordings
    moved = tmp_path / "moved"
    shutil.copytree(crop, moved)
    data = yaml.safe_load((moved / STACK_FILE).read_text())
    m = 12  # more than the recorder's padding of these windows (at most 9 px)
    for frame in data["frames"]:
        if "roi_px" in frame:  # every crop loses its border: its pixels stay the same
            x, y, w, h = frame["roi_px"]
            path = moved / frame["image"]
            write_image(path, read_image(path)[m : h - m, m : w - m])
            frame["roi_px"] = [x + m, y + m, w - 2 * m, h - 2 * m]
    (moved / STACK_FILE).write_text(yaml.safe_dump(data, sort_keys=False))
    result = CliRunner().invoke(
        main, ["run", *RECIPES, "--replay", str(moved), "--out", str(tmp_path / "r.json")]
    )
    assert result.exit_code == 2
    assert "the grab needs the window [" in result.output
    assert "which lies outside them" in result.output and "roi_px" in result.output


def test_a_stack_without_roi_px_replays() -> None:
    stack = open_stack(TWO_HEIGHTS)
    assert all(f.roi_px is None for f in stack.frames) and stack.crop_windows() == []
    station = replay_station(stack)
    frame = stack.frames[0]
    station.lights.apply(frame.lights)
    station.stage.move_z(frame.z_mm)
    assert station.camera.grab().shape == stack.shape  # no windows told: full frames answer


# -- the stack format -----------------------------------------------------------------


def _stack(tmp_path: Path, crops: list[tuple[int, int, int, int]]) -> Path:
    rng = np.random.default_rng(1)
    full = rng.integers(0, 255, (40, 60), dtype=np.uint8)
    with StackWriter(tmp_path, pixel_size_mm=0.05) as writer:
        writer.add(full, 0.0, BACKLIGHT)
        for x, y, w, h in crops:
            writer.add(full[y : y + h, x : x + w], 0.5, RING, roi_px=(x, y, w, h))
    return tmp_path


def test_crops_of_one_grab_are_pasted_into_a_full_frame(tmp_path: Path) -> None:
    stack = open_stack(_stack(tmp_path, [(2, 3, 10, 8), (30, 20, 12, 12)]))
    image, answer = stack.answer(RING, 0.5, windows=[(4, 4, 4, 4)], check_windows=True)
    full = stack.image(0)
    assert answer.kind == "exact" and image.shape == full.shape
    assert (image[3:11, 2:12] == full[3:11, 2:12]).all()
    assert (image[20:32, 30:42] == full[20:32, 30:42]).all()
    mask = np.zeros(full.shape, bool)
    mask[3:11, 2:12] = mask[20:32, 30:42] = True
    assert not image[~mask].any()
    assert stack.decodes == 3  # the full frame and the two crops, once each


def test_the_schema_and_the_checks_of_roi_px(tmp_path: Path) -> None:
    assert "roi_px" in StackSpec.model_json_schema()["$defs"]["FrameSpec"]["properties"]
    schema = json.loads((ROOT / "schemas" / "stack.json").read_text())
    assert "roi_px" in schema["$defs"]["FrameSpec"]["properties"]
    with pytest.raises(ValueError, match="already in"):
        _stack(tmp_path / "a", [(0, 0, 4, 4), (0, 0, 4, 4)])
    bad = _stack(tmp_path / "b", [(0, 0, 4, 4)])
    data = yaml.safe_load((bad / STACK_FILE).read_text())
    data["frames"][1]["roi_px"] = [58, 0, 4, 4]  # beyond the 60 px of the full frames
    (bad / STACK_FILE).write_text(yaml.safe_dump(data, sort_keys=False))
    with pytest.raises(InputError, match=r"roi_px \[58, 0, 4, 4\] reaches beyond"):
        open_stack(bad).check_headers()
    data["frames"][1]["roi_px"] = [0, 0, 5, 4]  # not the crop's size
    (bad / STACK_FILE).write_text(yaml.safe_dump(data, sort_keys=False))
    with pytest.raises(InputError, match="expected the image of its window"):
        open_stack(bad).check_headers()
    data["frames"] = data["frames"][1:]  # crops only: no size to paste them into
    (bad / STACK_FILE).write_text(yaml.safe_dump(data, sort_keys=False))
    with pytest.raises(InputError, match=r"stack\.yaml:\d+:\d+: .*at least one full frame"):
        open_stack(bad)


@settings(max_examples=60, deadline=None)
@given(
    window=st.tuples(
        st.integers(0, 20), st.integers(0, 20), st.integers(1, 12), st.integers(1, 12)
    ),
    rois=st.lists(
        st.tuples(st.integers(0, 25), st.integers(0, 25), st.integers(1, 15), st.integers(1, 15)),
        max_size=4,
    ),
)
def test_covered_is_the_union_of_the_crops(
    window: tuple[int, int, int, int], rois: list[tuple[int, int, int, int]]
) -> None:
    mask = np.zeros((60, 60), bool)
    for x, y, w, h in rois:
        mask[y : y + h, x : x + w] = True
    x, y, w, h = window
    assert covered(window, rois) == bool(mask[y : y + h, x : x + w].all())


# -- stack.yaml by libyaml -------------------------------------------------------------


def test_the_fast_loader_reads_what_the_positioned_one_reads(tmp_path: Path) -> None:
    stack = _stack(tmp_path, [(2, 3, 10, 8)])
    fast = open_stack(stack)
    slow = validate(load_yaml(stack / STACK_FILE, what="stack file"), StackSpec)
    assert fast.spec == slow
    assert fast.doc.positions == {}  # positions are found only when a message needs them
    assert fast.doc.where(("frames", 1)).startswith(f"{stack / STACK_FILE}:")


@pytest.mark.parametrize(
    ("edit", "message"),
    [
        (lambda t: t.replace("pixel_size_mm: 0.05", "pixel_size_mm: -0.05"), r":2:\d+: "),
        (lambda t: t + "black_level: 1.0\n", "given twice"),
        (lambda t: t.replace("pixel_size_mm: 0.05", "pixel_size_mm: .nan"), "finite"),
        (lambda t: t.replace("pixel_size_mm: 0.05", "pixel_size_mm: nan"), "finite"),
    ],
)
def test_a_bad_stack_file_is_refused_with_its_position(
    tmp_path: Path, edit: object, message: str
) -> None:
    stack = _stack(tmp_path, [(2, 3, 10, 8)])
    path = stack / STACK_FILE
    assert callable(edit)
    path.write_text(edit(path.read_text()))
    with pytest.raises(InputError, match=message):
        open_stack(stack)


# -- memory ----------------------------------------------------------------------------


class _Camera:
    """A camera giving a fresh 200 x 200 frame per grab."""

    def __init__(self) -> None:
        self.rng = np.random.default_rng(0)

    def grab(self) -> np.ndarray:
        return self.rng.integers(0, 255, (200, 200), dtype=np.uint8)


def _peak_recording(tmp_path: Path, n: int) -> int:
    lights, stage = MemoryLights(3), MemoryStage((0.0, 10.0), 0.0)
    writer = StackWriter(tmp_path / f"n{n}", pixel_size_mm=0.05)
    camera = RecordingCamera(_Camera(), lights, stage, writer)
    tracemalloc.start()
    try:
        for k in range(n):
            stage.move_z(k * 0.01)
            camera.grab()
            camera.grab()  # a second grab there: read back from the stack
        return tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()


def test_recording_memory_is_flat_in_the_number_of_frames(tmp_path: Path) -> None:
    frame = 200 * 200
    few, many = _peak_recording(tmp_path, 10), _peak_recording(tmp_path, 100)
    # 90 more frames kept in memory would be 90 x 40 kB; keys and file names are not.
    assert many - few < 4 * frame, (few, many)
