"""The tray benchmark's harness (bench/tray.py), not its figures: start heights, pairing
chips to the truth's parts, verdict differences, the frames a report counts, the plan
detection, and the record-and-replay of a run's frames that its repeats rely on."""

from __future__ import annotations

import importlib.util
import itertools
import random
import sys
from pathlib import Path
from types import ModuleType, SimpleNamespace
from typing import Any, cast

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from flexinspect.job import new_report
from flexinspect.lightstate import LightState
from flexinspect.recipe import load_recipes
from flexinspect.report import ChipReport, Report, Source
from flexinspect.station.base import MemoryLights, MemoryStage
from tests.conftest import FIXTURES, ROOT


def _load() -> ModuleType:
    spec = importlib.util.spec_from_file_location("bench_tray", ROOT / "bench" / "tray.py")
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    sys.modules["bench_tray"] = module  # dataclasses look their module up
    spec.loader.exec_module(module)
    return module


tray = _load()
RECIPES = load_recipes(sorted((ROOT / "recipes").glob("*.yaml")))


@given(
    lo=st.floats(-20, 20),
    span=st.floats(0.1, 30),
    n=st.integers(2, 40),
)
def test_starts_span_the_travel_evenly(lo: float, span: float, n: int) -> None:
    zs = tray.start_zs((lo, lo + span), n)
    assert len(zs) == n
    assert zs[0] == pytest.approx(lo) and zs[-1] == pytest.approx(lo + span)
    steps = np.diff(zs)
    assert np.allclose(steps, span / (n - 1))


def test_one_start_is_the_middle_and_none_is_none() -> None:
    assert tray.start_zs((-3.0, 8.0), 1) == [2.5]
    assert tray.start_zs((-3.0, 8.0), 0) == []


def _chip(k: int, centroid: tuple[float, float], verdict: str = "pass",
          family: str | None = "soic-8", acquisitions: int = 0) -> ChipReport:  # fmt: skip
    return ChipReport(
        id=k, family=family, bbox_px=(0, 0, 1, 1), window_px=(0, 0, 1, 1),
        centroid_px=centroid, area_mm2=1.0, silhouette_mm=(1.0, 1.0), angle_deg=0.0,
        verdict=verdict, acquisitions=acquisitions,
    )  # fmt: skip


@settings(max_examples=50, deadline=None)
@given(
    rows=st.integers(1, 5),
    cols=st.integers(1, 5),
    seed=st.integers(0, 2**32 - 1),
    strays=st.integers(0, 3),
)
def test_chips_pair_with_their_parts_in_any_order(
    rows: int, cols: int, seed: int, strays: int
) -> None:
    """Chips a little off their parts, shuffled, with stray blobs between the parts:
    each part gets its own chip, no stray one."""
    rng = random.Random(seed)
    parts = [
        tray.Part(f"p{i}{j}", "soic-8", (100.0 * i, 80.0 * j), 30.0)
        for i, j in itertools.product(range(cols), range(rows))
    ]
    chips = [
        (p.centroid_px[0] + rng.uniform(-9, 9), p.centroid_px[1] + rng.uniform(-9, 9))
        for p in parts
    ]
    truth = {p.id: c for p, c in zip(parts, chips, strict=True)}
    stray = [(100.0 * rng.randrange(cols) + 50.0, 80.0 * rng.randrange(rows) + 40.0)
             for _ in range(strays)]  # fmt: skip
    order = chips + stray
    rng.shuffle(order)
    pairs = tray.pair_chips(order, parts)
    assert {pid: order[k] for pid, k in pairs.items()} == truth


def test_a_chip_is_one_parts_and_only_within_its_radius() -> None:
    parts = [
        tray.Part("a", "soic-8", (0.0, 0.0), 10.0),
        tray.Part("b", "soic-8", (15.0, 0.0), 10.0),
    ]
    assert tray.pair_chips([(6.0, 0.0)], parts) == {"a": 0}  # nearer a; b gets none
    assert tray.pair_chips([(6.0, 0.0), (14.0, 0.0)], parts) == {"a": 0, "b": 1}
    assert tray.pair_chips([(40.0, 0.0)], parts) == {}


def test_truth_parts_and_the_families_and_verdicts_of_a_report() -> None:
    truth = {"parts": [
        {"id": "s", "family": "soic-8", "bbox_px": [0, 0, 60, 40], "centroid_px": [30, 20]},
        {"id": "c", "family": "chip-1206", "bbox_px": [100, 0, 8, 4], "centroid_px": [104, 2]},
    ]}  # fmt: skip
    parts = tray.truth_parts(truth)
    assert [(p.id, p.radius_px) for p in parts] == [("s", 30.0), ("c", 5.0)]
    report = new_report(RECIPES, Source(kind="simulate", path="x"))
    report.chips = [_chip(1, (31.0, 22.0), "fail", None), _chip(2, (300.0, 2.0))]
    assert tray.families_by_part(report, parts) == {"s": None, "c": None}
    report.chips[0].failures.append("matches no recipe")
    assert tray.failures_by_part(report, parts) == {"s": "matches no recipe"}
    assert tray.verdicts_by_part(report, parts) == {"s": "fail", "c": None}


def test_verdict_differences_name_the_parts_and_ways() -> None:
    verdicts = {
        "exhaustive": {"p1": "pass", "p2": "pass", "p3": None},
        "tray": {"p1": "pass", "p2": "fail", "p3": None},
    }
    assert tray.verdict_differences(verdicts) == {"p2": "exhaustive pass, tray fail"}
    verdicts["tray"]["p3"] = "pass"
    assert tray.verdict_differences(verdicts)["p3"] == "exhaustive no chip, tray pass"


def test_the_frames_of_a_report() -> None:
    report = new_report(RECIPES, Source(kind="simulate", path="x"))
    report.chips = [_chip(1, (0, 0), acquisitions=7), _chip(2, (9, 9), acquisitions=5)]
    assert tray.report_grabs(report) == 12  # no top-level grabs: the chips' frames
    later = cast(Report, SimpleNamespace(grabs=9, chips=report.chips))
    assert tray.report_grabs(later) == 9  # the tray plan's report counts the run's frames


def test_plans_are_detected_from_the_signature() -> None:
    def today(station: Any, recipes: Any, *, progress: Any = None) -> None: ...

    def later(station: Any, recipes: Any, *, plan: str = "tray") -> None: ...

    assert not tray.has_plans(today)
    assert tray.has_plans(later)
    way = tray.WAYS[0]
    assert tray.procedure_options(way, False) == {}
    assert tray.procedure_options(way, True) == {"plan": "chip"}
    assert [(w.label, w.search, w.plan) for w in tray.WAYS] == [
        ("exhaustive", "exhaustive", "chip"),
        ("superposition", "superposition", "chip"),
        ("tray", "superposition", "tray"),
    ]


def test_with_search_changes_only_the_search() -> None:
    for search in ("exhaustive", "superposition"):
        items = tray.with_search(RECIPES, search)
        for new, old in zip(items, RECIPES, strict=True):
            assert new.recipe.illumination.search == search
            assert new.recipe.illumination.model_copy(update={"search": "x"}) == (
                old.recipe.illumination.model_copy(update={"search": "x"})
            )
            assert new.recipe.autofocus == old.recipe.autofocus and new.sha256 == old.sha256


class _CountingCamera:
    def __init__(self) -> None:
        self.n = 0

    def grab(self) -> np.ndarray:
        self.n += 1
        return np.full((3, 4), self.n, np.uint8)


def test_a_replay_answers_the_recorded_frames_and_refuses_others(tmp_path: Path) -> None:
    lights, stage = MemoryLights(3), MemoryStage((0.0, 5.0), 0.0)
    log = tray.FrameLog(tmp_path)
    camera = tray.RecordingCamera(_CountingCamera(), lights, stage, log)
    plan = [(LightState.backlight_only(), 0.0), (LightState.all_leds(3), 1.5),
            (LightState.all_leds(3), 1.5)]  # fmt: skip
    recorded = []
    for state, z in plan:
        lights.apply(state)
        stage.move_z(z)
        recorded.append(camera.grab())
    lights, stage = MemoryLights(3), MemoryStage((0.0, 5.0), 0.0)
    replay = tray.ReplayingCamera(lights, stage, log)
    for (state, z), frame in zip(plan, recorded, strict=True):
        lights.apply(state)
        stage.move_z(z)
        assert np.array_equal(replay.grab(), frame)
    with pytest.raises(tray.Diverged, match="grab 4"):
        replay.grab()  # the first run grabbed no fourth frame
    replay = tray.ReplayingCamera(MemoryLights(3), MemoryStage((0.0, 5.0), 2.0), log)
    with pytest.raises(tray.Diverged, match="grab 1"):
        replay.grab()  # another z than the first run's


def test_fresh_stations_of_a_scene_grab_the_same_frames() -> None:
    """The repeats replay the first run: two fresh stations sharing the renderer give
    the same noisy frames for the same requests (the noise is the scene's seeded
    sequence), and the start z is the one asked."""
    stations = tray.SceneStations(FIXTURES / "scenes" / "small-three-parts.yaml")
    frames = []
    for _ in range(2):
        station = stations.fresh(start_z_mm=1.25)
        assert station.stage.z_mm == 1.25
        station.lights.apply(LightState.all_leds(3))
        frames.append([station.camera.grab() for _ in range(2)])
    assert np.array_equal(frames[0][0], frames[1][0])
    assert np.array_equal(frames[0][1], frames[1][1])
    assert not np.array_equal(frames[0][0], frames[0][1])  # noise on: each grab is fresh
    assert stations.fresh().stage.z_mm == stations.scene.stage.start_z_mm


TINY = """format: flexinspect-scene/1
name: tiny
camera: {image_size: [128, 96], pixel_size_mm: 0.06, working_distance_mm: 150.0,
         aperture_mm: 18.0, blur_floor_px: 0.5}
sensor: {gain: 1.0, black_level: 2, read_noise: 1.0, shot_noise: 0.05, bit_depth: 8, seed: 3}
stage: {travel_mm: [-2.0, 8.0], start_z_mm: 0.0}
parts:
  - {id: chip, family: chip-1206, x_mm: 0.3, y_mm: -0.2, rotation_deg: 4}
"""


def test_a_repeated_way_replays_its_first_run(tmp_path: Path) -> None:
    """On a scene of one chip the repeat answers every grab from the first run's
    frames, the CPU of each run is counted, and the station's frames include the
    report's."""
    scene = tmp_path / "tiny.yaml"
    scene.write_text(TINY)
    stations = tray.SceneStations(scene)
    figures = tray.run_way(stations, RECIPES, tray.WAYS[1], tray.has_plans(), repeat=2)
    assert figures.notes == []
    assert len(figures.cpu_s) == 2 and all(c > 0 for c in figures.cpu_s)
    run = figures.run
    assert 0 < tray.report_grabs(run.report) <= run.tally.grabs
    assert figures.chips == len(run.report.chips) == 1
    assert tray.families_by_part(run.report, tray.truth_parts(stations.truth)) == {
        "chip": "chip-1206"
    }
    assert figures.station_s > 0.040 * run.tally.grabs
    line = tray.figures_line(figures, figures, 5.0)
    assert line.startswith("superposition") and "goal <= 5 frames/chip" in line
