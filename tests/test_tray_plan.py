"""The tray plan end to end on the simulator: right from any start, one grab for many
parts, the same verdicts as chip by chip (docs/tray.md)."""

from __future__ import annotations

from pathlib import Path

import pytest

from flexinspect.job import inspect_into, new_report
from flexinspect.procedure import Procedure
from flexinspect.recipe import load_recipes
from flexinspect.report import Report, Source
from flexinspect.sim.scene import load_scene
from flexinspect.station.open import open_simulated
from tests.conftest import FIXTURES, ROOT

RECIPES = load_recipes(sorted((ROOT / "recipes").glob("*.yaml")))
SCENES = FIXTURES / "scenes"


def inspect(scene: Path, plan: str, start_mm: float | None = None) -> Report:
    station = open_simulated(scene)
    if start_mm is not None:
        station.stage.move_z(start_mm)
    report = new_report(RECIPES, Source(kind="simulate", path=str(scene)))
    inspect_into(report, Procedure(station, RECIPES, plan=plan))  # type: ignore[arg-type]
    return report


def truth_families(scene: Path) -> list[str]:
    return sorted(p.family for p in load_scene(scene)[0].parts)


@pytest.fixture(scope="module")
def paper() -> dict[str, Report]:
    scene = SCENES / "paper-fig11.yaml"
    return {plan: inspect(scene, plan) for plan in ("tray", "chip")}


def test_the_tray_plan_gives_the_chip_plans_verdicts_in_fewer_frames(
    paper: dict[str, Report],
) -> None:
    tray, chip = paper["tray"], paper["chip"]
    assert tray.plan == "tray" and chip.plan == "chip"
    assert [(c.family, c.verdict) for c in tray.chips] == [
        (c.family, c.verdict) for c in chip.chips
    ]
    assert all(c.verdict == "pass" for c in tray.chips)
    assert tray.grabs is not None and chip.grabs is not None
    assert tray.grabs <= 10 * len(tray.chips)  # the goal on the paper scene
    assert tray.grabs < chip.grabs
    for a, b in zip(tray.chips, chip.chips, strict=True):
        assert a.focus is not None and b.focus is not None
        assert abs(a.focus.z_mm - b.focus.z_mm) <= 0.2  # within a fine step


def test_a_chips_frames_are_those_that_served_it(paper: dict[str, Report]) -> None:
    tray = paper["tray"]
    assert tray.segmentation is not None and tray.segmentation.sweep is not None
    n_sweep = len(tray.segmentation.sweep.z_mm)
    for c in tray.chips:
        assert c.frames["sweep"] == n_sweep
        assert c.focus is not None and c.illumination is not None
        assert c.frames["focus"] == c.focus.acquisitions
        assert c.frames["illumination"] == c.illumination.grabs
        assert c.acquisitions == sum(c.frames.values())
        # lit where the window keeps at least 0.9 of its own peak sharpness
        assert c.focus.served_z_mm is not None
        assert c.focus.relative_sharpness is not None and c.focus.relative_sharpness >= 0.9
    # shared frames: the chips' sums exceed the run's own count
    assert sum(c.acquisitions for c in tray.chips) > (tray.grabs or 0)


def test_the_chip_plan_lights_each_chip_at_its_own_z(paper: dict[str, Report]) -> None:
    for c in paper["chip"].chips:
        assert c.focus is not None and c.focus.served_z_mm is not None
        assert c.focus.served_z_mm == pytest.approx(c.focus.z_mm, abs=1e-6)
        assert c.focus.relative_sharpness == pytest.approx(1.0, abs=1e-6)


def test_a_shallow_depth_of_field_matches_every_family() -> None:
    """The issue's case: the stage starts 1.5 mm below the parts; before the sweep three
    of four good SOIC-8 matched no recipe."""
    scene = SCENES / "shallow-dof.yaml"
    report = inspect(scene, "tray")
    assert sorted(str(c.family) for c in report.chips) == truth_families(scene)
    assert all(c.verdict == "pass" for c in report.chips), [c.failures for c in report.chips]


@pytest.mark.slow
@pytest.mark.parametrize("start", [-3.0, 2.5, 8.0])
def test_family_matching_from_anywhere_in_the_travel(start: float) -> None:
    scene = SCENES / "shallow-dof.yaml"
    report = inspect(scene, "tray", start)
    assert sorted(str(c.family) for c in report.chips) == truth_families(scene)
