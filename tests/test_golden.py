"""Golden comparison on reports made by hand: chips matched by position, what must be
equal, what must agree within tolerances, volatile fields that never count, and the
tolerances file."""

from __future__ import annotations

import random
from pathlib import Path

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from flexinspect.golden import Tolerances, compare_reports, load_tolerances, match_chips
from flexinspect.recipe import load_recipe
from flexinspect.report import (
    BodyReport,
    CandidateReport,
    ChipReport,
    Finding,
    FocusReport,
    IlluminationReport,
    LeadsReport,
    RecipeRef,
    Report,
    Source,
    Stats,
    Tool,
)
from flexinspect.yamlio import DocumentError
from tests.conftest import ROOT

SOIC = load_recipe(ROOT / "recipes" / "soic-8.yaml")
RECIPES = {"soic-8": SOIC.recipe}
# soic-8: width band 0.31 .. 0.51 mm -> 0.02 mm; fine step 0.2 mm -> z 0.1 mm.


def chip(k: int, x: float, y: float, *, width: float = 0.41, z: float = 0.5) -> ChipReport:
    lights = {"leds": [100, 100, 100]}
    return ChipReport(
        id=k,
        family="soic-8",
        bbox_px=(0, 0, 10, 10),
        window_px=(0, 0, 10, 10),
        centroid_px=(x / 0.03, y / 0.03),
        centroid_mm=(x, y),
        area_mm2=20.0,
        silhouette_mm=(6.0, 4.9),
        angle_deg=0.0,
        focus=FocusReport(
            window_px=(0, 0, 10, 10),
            z_mm=z,
            measure="sobel_variance",
            search="hill",
            acquisitions=9,
            curve=[(z, 1.0)],
            travel_mm=2.0,
            reversals=1,
            confidence=0.9,
            focused=True,
        ),
        illumination=IlluminationReport(
            chosen=lights,
            quality=0.8,
            region="leads",
            candidates=[
                CandidateReport(
                    lights=lights, quality=0.8, h_w=1, h_b=1, sigma_w=1, sigma_b=1, threshold=100
                )
            ],
        ),
        leads=LeadsReport(
            count=8,
            expected=8,
            per_side={"-v": 4, "+v": 4},
            pitch_mm=Stats.of([1.27, 1.27, 1.28]),
            width_mm=Stats.of([width] * 8),
            length_mm=Stats.of([1.0] * 8),
            leads=[],
        ),
        body=BodyReport(length_mm=4.9, width_mm=3.9, angle_deg=0.0),
        verdict="pass",
        durations_s={"focus": 1.0},
    )


def report(chips: list[ChipReport], **extra: object) -> Report:
    return Report(
        tool=Tool(version="0.1.0"),
        recipes=[RecipeRef(family="soic-8", path="recipes/soic-8.yaml", sha256="0" * 64)],
        source=Source(kind="replay", path="stacks/a"),
        started_at="2026-01-01T00:00:00+00:00",
        chips=chips,
        **extra,  # type: ignore[arg-type]
    )


def three() -> list[ChipReport]:
    return [chip(1, 5.0, 5.0), chip(2, 15.0, 5.0), chip(3, 5.0, 15.0)]


def test_a_report_equals_itself_and_volatile_fields_never_count() -> None:
    golden = report(three())
    now = report(three(), durations_s={"total": 99.0}, profile_s={"grab": {"n": 3.0}})
    now.started_at = "2030-12-31T23:59:59+00:00"
    now.tool.version = "9.9.9"
    now.source.path = "/elsewhere/a"
    now.recipes[0].path = "/elsewhere/soic-8.yaml"
    for c in now.chips:
        c.durations_s = {"focus": 123.0}
    assert compare_reports(golden, now, RECIPES) == []


@settings(max_examples=30, deadline=None)
@given(st.permutations([0, 1, 2]), st.lists(st.floats(-0.5, 0.5), min_size=6, max_size=6))
def test_chips_are_matched_by_position_not_by_id(order: list[int], shifts: list[float]) -> None:
    golden = three()
    now = [three()[i] for i in order]
    for k, c in enumerate(now):
        c.id = k + 1  # renumbered
        x, y = c.centroid_mm or (0.0, 0.0)
        c.centroid_mm = (x + shifts[2 * k], y + shifts[2 * k + 1])  # < half of 4.9 mm
    pairs, lost, extra = match_chips(golden, now)
    assert (lost, extra) == ([], [])
    assert all(g.centroid_mm is not None for g, _ in pairs)
    for g, c in pairs:
        assert g.centroid_mm is not None and c.centroid_mm is not None
        assert abs(g.centroid_mm[0] - c.centroid_mm[0]) <= 0.5
    assert compare_reports(report(golden), report(now), RECIPES) == []


def test_a_chip_too_far_away_is_missing_and_another_is_extra() -> None:
    now = three()
    now[1].centroid_mm = (15.0, 5.0 + 2.5)  # more than half of 4.9 mm away
    found = compare_reports(report(three()), report(now), RECIPES)
    assert [(d.chip, d.characteristic) for d in found] == [("golden 2", "chip"), ("2", "chip")]


@pytest.mark.parametrize(
    ("change", "characteristic"),
    [
        (lambda c: setattr(c, "verdict", "fail"), "verdict"),
        (lambda c: setattr(c, "family", None), "family"),
        (lambda c: setattr(c.leads, "count", 7), "lead count"),
        (lambda c: setattr(c.leads, "per_side", {"-v": 3, "+v": 5}), "leads per side"),
        (
            lambda c: c.findings.append(
                Finding(check="pitch", severity="failure", message="pitch out")
            ),
            "failure categories",
        ),
        (lambda c: setattr(c.focus, "z_mm", 0.5 + 0.11), "focus z_mm"),
        (lambda c: setattr(c.leads, "width_mm", Stats.of([0.41] * 7 + [0.44])), "width max (mm)"),
        (lambda c: setattr(c.body, "width_mm", 3.9 + 0.1), "body width (mm)"),
        (lambda c: setattr(c.illumination, "quality", 0.8 * 0.9), "quality Q"),
        (lambda c: setattr(c, "leads", None), "lead count"),
    ],
)
def test_each_change_beyond_its_tolerance_is_named(change: object, characteristic: str) -> None:
    now = three()
    change(now[2])  # type: ignore[operator]
    found = compare_reports(report(three()), report(now), RECIPES)
    assert found and {d.chip for d in found} == {"3"}
    assert characteristic in {d.characteristic for d in found}, found


def test_a_note_is_no_failure_category() -> None:
    now = three()
    now[0].findings.append(Finding(check="drift", severity="note", message="a note"))
    assert compare_reports(report(three()), report(now), RECIPES) == []


@settings(max_examples=40, deadline=None)
@given(st.floats(-1.0, 1.0))
def test_width_within_ten_percent_of_the_band(frac: float) -> None:
    band = SOIC.recipe.inspection.leads.width_mm
    limit = 0.1 * (band.hi - band.lo)
    delta = frac * 2 * limit
    now = three()
    now[0] = chip(1, 5.0, 5.0, width=0.41 + delta)
    found = compare_reports(report(three()), report(now), RECIPES)
    assert bool(found) == (abs(delta) > limit + 1e-12), (delta, found)


def test_z_tolerance_and_quality_tolerance_are_settable() -> None:
    now = three()
    now[0].focus.z_mm += 0.3  # type: ignore[union-attr]
    now[0].illumination.quality *= 0.9  # type: ignore[union-attr]
    golden = report(three())
    assert {d.characteristic for d in compare_reports(golden, report(now), RECIPES)} == {
        "focus z_mm",
        "quality Q",
    }
    loose = Tolerances(z_mm=0.5, quality=0.2)
    assert compare_reports(golden, report(now), RECIPES, loose) == []


def test_an_interrupted_replay_differs() -> None:
    now = report(three()[:1], interrupted=True, error="S: --strict: no frame")
    found = compare_reports(report(three()), now, RECIPES)
    assert found[0].characteristic == "interrupted"
    assert "no frame" in found[0].now
    assert sum(d.characteristic == "chip" for d in found) == 2


def test_tolerances_file(tmp_path: Path) -> None:
    assert load_tolerances(tmp_path) == Tolerances()
    (tmp_path / "tolerances.yaml").write_text("width_mm: 0.05\nband_fraction: 0.2\n")
    tol = load_tolerances(tmp_path)
    assert (tol.width_mm, tol.band_fraction, tol.pitch_mm) == (0.05, 0.2, None)
    (tmp_path / "tolerances.yaml").write_text("z_mm: -1\n")
    with pytest.raises(
        DocumentError, match=r"tolerances.yaml:1:1: z_mm: Input should be greater than 0"
    ):
        load_tolerances(tmp_path)


def test_match_is_greedy_nearest_first() -> None:
    golden = [chip(1, 0.0, 0.0), chip(2, 2.0, 0.0)]
    now = [chip(1, 1.9, 0.0), chip(2, 0.9, 0.0)]
    random.Random(0).shuffle(now)
    pairs, lost, extra = match_chips(golden, now)
    assert sorted((g.id, c.centroid_mm) for g, c in pairs) == [(1, (0.9, 0.0)), (2, (1.9, 0.0))]
    assert (lost, extra) == ([], [])
