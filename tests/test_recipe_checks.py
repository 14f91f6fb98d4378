"""A recipe that loads never fails later for a recipe reason: plausibility with unit
hints, whole-recipe consistency, the station's limits, recipes told apart."""

from __future__ import annotations

import math
import re
from pathlib import Path
from types import SimpleNamespace
from typing import Any

import numpy as np
import pytest
import yaml
from click.testing import CliRunner
from hypothesis import HealthCheck, event, given, settings
from hypothesis import strategies as st

from flexinspect.cli import main
from flexinspect.judge import judge_leads
from flexinspect.procedure import lead_geometry
from flexinspect.recipe import (
    FAIL_ON,
    FAILURES,
    RANGES,
    LoadedRecipe,
    Recipe,
    Silhouette,
    check_station,
    load_recipe,
    load_recipes,
)
from flexinspect.report import CHECKS
from flexinspect.vision import autofocus as af
from flexinspect.vision import leads as vl
from flexinspect.yamlio import DocumentError
from tests.conftest import FIXTURES, ROOT

RECIPES = sorted((ROOT / "recipes").glob("*.yaml"))
SOIC = (ROOT / "recipes" / "soic-8.yaml").read_text()
CHIP = (ROOT / "recipes" / "chip-1206.yaml").read_text()

PITCH = "pitch_mm: {min: 1.22, nom: 1.27, max: 1.32}"
WIDTH = "width_mm: {min: 0.31, nom: 0.41, max: 0.51}"


def write(tmp_path: Path, text: str, name: str = "r.yaml") -> Path:
    p = tmp_path / name
    p.write_text(text)
    return p


def soic(tmp_path: Path, *edits: tuple[str, str], name: str = "r.yaml") -> Path:
    text = SOIC
    for old, new in edits:
        assert old in text, old
        text = text.replace(old, new)
    return write(tmp_path, text, name)


def errors_of(path: Path) -> list[str]:
    with pytest.raises(DocumentError) as info:
        load_recipe(path)
    return info.value.messages


def check(*args: str) -> tuple[int, str, str]:
    result = CliRunner().invoke(main, ["recipe", "check", *args])
    return result.exit_code, result.stdout, result.stderr


# -- plausibility: each value on its own ---------------------------------------------------


@pytest.mark.parametrize(
    ("edit", "message"),
    [
        (
            (PITCH, "pitch_mm: {min: 1220, nom: 1270, max: 1320}"),
            "31:5: inspection.leads.pitch_mm: 1270 mm is not a plausible lead pitch "
            "(0.3 .. 2.54 mm); it looks like micrometres (1.27 mm)",
        ),
        (
            (PITCH, "pitch_mm: {min: 48, nom: 50, max: 52}"),
            "31:5: inspection.leads.pitch_mm: 50 mm is not a plausible lead pitch "
            "(0.3 .. 2.54 mm); it looks like mils (1.27 mm)",
        ),
        (
            (PITCH, "pitch_mm: {min: 0.048, nom: 0.05, max: 0.052}"),
            "31:5: inspection.leads.pitch_mm: 0.05 mm is not a plausible lead pitch "
            "(0.3 .. 2.54 mm); it looks like inches (1.27 mm)",
        ),
        (
            (PITCH, "pitch_mm: {min: 1.22, nom: 1.27, max: 1320}"),
            "31:5: inspection.leads.pitch_mm: max 1320 mm is not a plausible upper limit of a "
            "lead pitch (at most 5.08 mm); it looks like micrometres (1.32 mm)",
        ),
        (
            ("fine_step_mm: 0.2", "fine_step_mm: 200"),
            "20:3: autofocus.fine_step_mm: 200 mm is not a plausible focus step "
            "(0.001 .. 2 mm); it looks like micrometres (0.2 mm) (got 200)",
        ),
        (
            ("margin_mm: 0.6", "margin_mm: 600"),
            "15:3: segmentation.margin_mm: 600 mm is not a plausible window margin "
            "(at most 10 mm); it looks like micrometres (0.6 mm) (got 600)",
        ),
        (
            ("length_mm: 6.00", "length_mm: 6000"),
            "6:3: silhouette.length_mm: 6000 mm is not a plausible silhouette length "
            "(0.4 .. 80 mm); it looks like micrometres (6 mm) (got 6000)",
        ),
        (
            ("tolerance_mm: 0.40", "tolerance_mm: 4.9"),
            "8:3: silhouette.tolerance_mm: must be below width_mm (4.9): a tolerance as large "
            "as a side matches specks of dust (got 4.9)",
        ),
        (
            ("max_acquisitions: 40", "max_acquisitions: 5000"),
            "21:3: autofocus.max_acquisitions: Input should be less than or equal to 1000 "
            "(got 5000)",
        ),
        (
            ("length_mm: {min: 0.85, nom: 1.05, max: 1.25}", "length_mm: {nom: 1.05}"),
            "33:5: inspection.leads.length_mm: min and max are both 1.05: no measurement "
            "equals a number exactly; expected a tolerance band, min < max",
        ),
        (
            ("length_mm: {min: 0.85, nom: 1.05, max: 1.25}", "length_mm: {min: -1, nom: 1.05}"),
            "33:5: inspection.leads.length_mm: min (-1) must be >= 0: a size is never negative",
        ),
    ],
)
def test_implausible_value(tmp_path: Path, edit: tuple[str, str], message: str) -> None:
    p = soic(tmp_path, edit)
    assert errors_of(p) == [f"{p}:{message}"]


@pytest.mark.parametrize(
    ("edit", "message"),
    [
        (
            ("lights: {leds: [100, 100, 100]}", "lights: {leds: [1.0, 1.0, 1.0]}"),
            "17:3: autofocus.lights: leds=[1,1,1]: every lit source is at 1 % or less, "
            "which looks like a fraction; light levels are percent 0-100",
        ),
        (
            ("lights: {backlight: 100}", "lights: {backlight: 0.5}"),
            "10:3: segmentation.lights: backlight=0.5: every lit source is at 0.5 % or less, "
            "which looks like a fraction; light levels are percent 0-100",
        ),
        (
            ("lights: {leds: [100, 100, 100]}", "lights: {leds: [100], diffusers: [1]}"),
            "17:3: autofocus.lights: diffusers[0]: 1 % looks like a fraction (or true); "
            "diffuser levels are percent 0-100 (100: fully diffused)",
        ),
        (
            (
                "  candidates: {on_off: all}",
                "  candidates:\n    - {leds: [100]}\n    - {leds: [1]}",
            ),
            "25:7: illumination.candidates[1]: leds=[1]: every lit source is at 1 % or less, "
            "which looks like a fraction; light levels are percent 0-100",
        ),
    ],
)
def test_light_levels_written_as_fractions(
    tmp_path: Path, edit: tuple[str, str], message: str
) -> None:
    p = soic(tmp_path, edit)
    assert errors_of(p) == [f"{p}:{message}"]


def test_light_levels_written_as_booleans_are_refused_where_written(tmp_path: Path) -> None:
    p = soic(tmp_path, ("lights: {leds: [100, 100, 100]}", "lights: {leds: [true, true]}"))
    assert errors_of(p) == [
        f"{p}:17:19: autofocus.lights.leds[0]: expected a number (got true, a YAML boolean)",
        f"{p}:17:25: autofocus.lights.leds[1]: expected a number (got true, a YAML boolean)",
    ]


def test_low_but_not_fractional_light_levels_pass(tmp_path: Path) -> None:
    p = soic(tmp_path, ("lights: {leds: [100, 100, 100]}", "lights: {leds: [1, 30, 0]}"))
    assert load_recipe(p).recipe.autofocus.lights.leds[:2] == (1.0, 30.0)


_HINT = re.compile(r"it looks like (.*)$")


def _hinted(message: str) -> dict[str, float]:
    """{unit: mm} of the hint of an implausibility message."""
    match = _HINT.search(message)
    assert match, message
    out = {}
    for part in match[1].split(" or "):
        hint = re.fullmatch(r"(.+) \((\S+) mm2?\)", part)
        assert hint, message
        out[hint[1]] = float(hint[2])
    return out


@pytest.mark.parametrize("key", sorted(RANGES))
@given(u=st.floats(0.0, 1.0))
def test_values_inside_the_ranges_pass(key: str, u: float) -> None:
    rng = RANGES[key]
    value = rng.lo + u * (rng.hi - rng.lo)
    assert rng.problem(value) is None


# (unit, the number a person writes for v mm in that unit)
UNIT_MISTAKES = [
    ("micrometres", 1000.0),
    ("mils", 1 / 0.0254),
    ("inches", 1 / 25.4),
]


@pytest.mark.parametrize(("unit", "factor"), UNIT_MISTAKES)
@pytest.mark.parametrize("key", sorted(k for k in RANGES if not RANGES[k].area))
@given(u=st.floats(0.0, 1.0))
def test_values_in_another_unit_are_refused_with_the_unit(
    key: str, unit: str, factor: float, u: float
) -> None:
    rng = RANGES[key]
    lo = max(rng.lo, 1e-3)
    value = lo * (rng.hi / lo) ** u  # log-uniform inside the range
    written = value * factor
    problem = rng.problem(written)
    if rng.contains(written):  # e.g. a 3 mm width in inches, 0.118: plausible as mm
        assert problem is None
        return
    assert problem is not None
    assert problem.startswith(f"{float(f'{written:.4g}'):.12g} mm is not a plausible {rng.what}")
    hints = _hinted(problem)
    assert unit in hints, problem
    assert math.isclose(hints[unit], value, rel_tol=1e-3), problem


@given(u=st.floats(0.0, 1.0), unit=st.sampled_from(UNIT_MISTAKES))
@settings(suppress_health_check=[HealthCheck.function_scoped_fixture], max_examples=40)
def test_a_pitch_in_another_unit_is_refused_where_it_is_written(
    tmp_path: Path, u: float, unit: tuple[str, float]
) -> None:
    name, factor = unit
    nom = 0.3 * (2.54 / 0.3) ** u
    written = nom * factor
    pitch = f"pitch_mm: {{min: {written * 0.97!r}, nom: {written!r}, max: {written * 1.03!r}}}"
    p = soic(tmp_path, (PITCH, pitch))
    if RANGES["pitch"].contains(written):
        return
    (line,) = errors_of(p)
    assert line.startswith(f"{p}:31:5: inspection.leads.pitch_mm: ")
    assert math.isclose(_hinted(line)[name], nom, rel_tol=1e-3)


# -- the recipe as a whole ----------------------------------------------------------------


@pytest.mark.parametrize(
    ("edits", "message"),
    [
        (
            [(WIDTH, "width_mm: {min: 1.2, nom: 1.3, max: 1.4}")],
            "32:5: inspection.leads.width_mm: 1.3 mm is not below the lead pitch (1.27 mm); "
            "expected leads narrower than their pitch",
        ),
        (
            [(WIDTH, "width_mm: {min: 0.31, nom: 0.41, max: 1.25}")],
            "32:5: inspection.leads.width_mm: max 1.25 mm reaches the smallest pitch (1.22 mm), "
            "where neighbouring leads touch; expected max below pitch_mm.min",
        ),
        (
            [("count: 8", "count: 14"), ("per_side: 4", "per_side: 7")],
            "36:5: inspection.body.length_mm: the body (5 mm at most) is shorter than its row "
            "of 7 leads (8.03 mm: 6 x pitch + width); expected a body at least as long as the "
            "row",
        ),
        (
            [("max_offset_mm: 0.10", "max_offset_mm: 0.7")],
            "34:5: inspection.leads.max_offset_mm: 0.7 mm is half the pitch or more: a lead "
            "bent that far lies on its neighbour's place; expected less than 0.635 mm",
        ),
        (
            [("length_mm: {min: 4.80, nom: 4.90, max: 5.00}", "length_mm: {nom: 7.9, max: 8}")],
            "35:3: inspection.body: the body, 7.9 x 3.9 mm, does not fit in the silhouette "
            "(6.0 x 4.9 mm +- 0.4); expected a body inside the silhouette",
        ),
        (
            [("length_mm: 6.00", "length_mm: 7.00")],
            "5:1: silhouette: 7.0 x 4.9 mm +- 0.4 does not match the part the leads and the "
            "body make, 6.0 x 4.9 mm (body width + 2 x lead length, and the body or the row "
            "of leads); expected the silhouette of that part",
        ),
        (
            [("min_area_mm2: 1.0", "min_area_mm2: 25")],
            "13:3: segmentation.min_area_mm2: 25 mm2 would reject parts of this family, whose "
            "silhouette can cover as little as 15.75 mm2 (the body 4.9 x 3.9 mm less the "
            "tolerance); expected at most 15.75 mm2",
        ),
        (
            [("max_area_mm2: 200", "max_area_mm2: 20")],
            "14:3: segmentation.max_area_mm2: 20 mm2 would reject parts of this family, whose "
            "silhouette (6.0 x 4.9 mm +- 0.4) can cover up to 33.92 mm2; expected at least "
            "33.92 mm2",
        ),
        (
            [("  fine_step_mm: 0.2", "  fine_step_mm: 0.2\n  travel_mm: [0, 2]")],
            "19:3: autofocus.coarse_step_mm: 0.8 mm is more than a quarter of travel_mm "
            "(0 .. 2 mm); expected at most 0.5 mm",
        ),
        (
            [("  fine_step_mm: 0.2", "  fine_step_mm: 0.2\n  travel_mm: [0, 10000]")],
            "21:3: autofocus.travel_mm: [0, 10000]: a span of 10000 mm is not a plausible z "
            "travel (0.1 .. 300 mm); it looks like micrometres (10 mm) or mils (254 mm)",
        ),
        (
            [("  fine_step_mm: 0.2", "  fine_step_mm: 0.2\n  travel_mm: [0, 8]\n  start_mm: 9")],
            "22:3: autofocus.start_mm: 9 mm lies outside travel_mm (0 .. 8 mm); expected a "
            "start inside the travel",
        ),
        (
            [
                ("measure: sobel_variance", "measure: sobel_variance\n  search: scan"),
                ("  fine_step_mm: 0.2", "  fine_step_mm: 0.2\n  travel_mm: [0, 10]"),
            ],
            "23:3: autofocus.max_acquisitions: 40 is fewer than the 51 acquisitions a scan of "
            "travel_mm (0 .. 10 mm) at fine_step_mm (0.2) needs; expected at least 51, or a "
            "coarser fine step",
        ),
    ],
)
def test_inconsistent_recipe(tmp_path: Path, edits: list[tuple[str, str]], message: str) -> None:
    p = soic(tmp_path, *edits)
    assert errors_of(p) == [f"{p}:{message}"]


def test_dual_leads_longer_than_half_the_silhouette(tmp_path: Path) -> None:
    text = SOIC.split("  body:")[0].replace(
        "length_mm: {min: 0.85, nom: 1.05, max: 1.25}", "length_mm: {min: 3, nom: 3.1, max: 3.2}"
    )
    p = write(tmp_path, text)
    assert errors_of(p) == [
        f"{p}:33:5: inspection.leads.length_mm: two leads of 3.1 mm leave no body within the "
        "silhouette length (6 mm, lead tip to lead tip); expected length_mm below 3 mm, or an "
        "inspection.body section"
    ]


def test_two_terminal_silhouette_matches_chip_or_can(tmp_path: Path) -> None:
    # a 1206 whose silhouette is neither its body (a chip) nor body + terminals (a can)
    p = write(tmp_path, CHIP.replace("length_mm: 3.20", "length_mm: 3.80"))
    assert errors_of(p) == [
        f"{p}:5:1: silhouette: 3.8 x 1.6 mm +- 0.3 does not match the part the leads and the "
        "body make, 3.2 x 1.6 mm (terminations within the body) or 4.2 x 1.6 mm (terminals "
        "beyond the body: body length + 2 x lead length); expected the silhouette of that part"
    ]


def test_dual_rows_longer_than_the_silhouette_width_need_a_body(tmp_path: Path) -> None:
    # TSOP-II-like: leads on the long sides, the row longer than tip to tip
    text = SOIC.split("  body:")[0]
    text = text.replace("count: 8", "count: 40").replace("per_side: 4", "per_side: 20")
    p = write(tmp_path, text)
    assert errors_of(p) == [
        f"{p}:27:3: inspection.leads: the row of leads (24.54 mm) is longer than the "
        "silhouette's width (4.9 mm), so the body cannot be derived from the silhouette; "
        "expected an inspection.body section (length_mm along the rows)"
    ]


def test_several_problems_are_all_reported(tmp_path: Path) -> None:
    p = soic(
        tmp_path,
        ("min_area_mm2: 1.0", "min_area_mm2: 25"),
        ("max_area_mm2: 200", "max_area_mm2: 26"),
    )
    assert [m.split(": ")[1] for m in errors_of(p)] == [
        "segmentation.min_area_mm2",
        "segmentation.max_area_mm2",
    ]


def test_the_model_refuses_too_when_built_in_code() -> None:
    data = yaml.safe_load(SOIC)
    data["segmentation"]["min_area_mm2"] = 25
    with pytest.raises(ValueError, match=r"segmentation\.min_area_mm2: 25 mm2 would reject"):
        Recipe.model_validate(data)


# -- fail_on ------------------------------------------------------------------------------


def body_severities(path: Path) -> dict[str, str]:
    """The severity of each body finding of a chip whose body is 5.5 x 4.5 mm."""
    recipe = load_recipe(path).recipe
    m = SimpleNamespace(
        missing=[], extra=[], leads=[], pitches=[], notes=[], body_length_mm=5.5, body_width_mm=4.5
    )
    return {f.check: f.severity for f in judge_leads(recipe, m) if f.check.startswith("body")}


def test_fail_on_body_stands_for_both_body_checks(tmp_path: Path) -> None:
    p = soic(tmp_path, ("max_offset_mm: 0.10", "max_offset_mm: 0.10\n  fail_on: [width, body]"))
    assert body_severities(p) == {"body_length": "failure", "body_width": "failure"}


def test_fail_on_takes_the_report_names(tmp_path: Path) -> None:
    p = soic(tmp_path, ("max_offset_mm: 0.10", "max_offset_mm: 0.10\n  fail_on: [body_width]"))
    assert body_severities(p) == {"body_length": "note", "body_width": "failure"}
    assert set(FAIL_ON) - {"body"} <= set(CHECKS)


def test_default_fail_on_fails_every_check() -> None:
    assert body_severities(ROOT / "recipes" / "soic-8.yaml") == {
        "body_length": "failure",
        "body_width": "failure",
    }
    spec = load_recipe(ROOT / "recipes" / "soic-8.yaml").recipe.inspection
    assert set(spec.fail_on) == set(FAILURES)


def test_a_dual_row_of_one_lead_has_no_pitch(tmp_path: Path) -> None:
    text = (
        SOIC.split("  body:")[0]
        .replace("count: 8", "count: 2")
        .replace("per_side: 4", "per_side: 1")
    )
    p = write(tmp_path, text)
    assert errors_of(p) == [
        f"{p}:31:5: inspection.leads.pitch_mm: a row of one lead has no pitch to measure (every "
        "chip would be unmeasured); expected no pitch_mm, or per_side above 1"
    ]


@pytest.mark.parametrize(
    ("fail_on", "message"),
    [
        ("[width, width]", "fail_on[1]: 'width' is listed twice; expected each check once"),
        (
            "[pitch, body]",
            "fail_on[1]: 'body' needs an inspection.body section (length_mm and width_mm); "
            "expected a body section, or 'body' left out",
        ),
    ],
)
def test_fail_on_rules(tmp_path: Path, fail_on: str, message: str) -> None:
    text = SOIC.split("  body:")[0] + f"  fail_on: {fail_on}\n"
    p = write(tmp_path, text)
    (line,) = errors_of(p)
    assert line.endswith(f": inspection.{message}")
    assert line.startswith(f"{p}:35:")


def test_fail_on_pitch_needs_a_pitch(tmp_path: Path) -> None:
    p = write(tmp_path, CHIP + "  fail_on: [width, pitch]\n")
    (line,) = errors_of(p)
    assert line.endswith(
        "inspection.fail_on[1]: 'pitch' needs inspection.leads.pitch_mm; expected a pitch_mm, "
        "or 'pitch' left out"
    )


# -- recipes together ---------------------------------------------------------------------

A = """family: a
silhouette:
  length_mm: {l}
  width_mm: {w}
  tolerance_mm: 0.5
inspection:
  leads:
    layout: two-terminal
    count: 2
    per_side: 1
    width_mm: {{min: 1.0, nom: 1.5, max: 2.0}}
    length_mm: {{min: 0.5, nom: 1.0, max: 1.5}}
"""


def two_terminal(tmp_path: Path, name: str, length: float, width: float) -> Path:
    text = A.format(l=length, w=width).replace("family: a", f"family: {name}")
    return write(tmp_path, text, f"{name}.yaml")


def test_silhouettes_that_cannot_be_told_apart(tmp_path: Path) -> None:
    a = two_terminal(tmp_path, "a", 6.0, 5.0)
    b = two_terminal(tmp_path, "b", 6.2, 5.1)
    expected = (
        f"{a}:2:1: silhouette: 6.0 x 5.0 mm +- 0.5 cannot be told apart from {b} "
        "(6.2 x 5.1 mm +- 0.5); expected tolerances that do not overlap"
    )
    with pytest.raises(DocumentError) as info:
        load_recipes([a, b])
    assert info.value.messages == [expected]
    code, out, err = check(str(a), str(b))
    assert code == 2
    assert err.splitlines() == [expected]
    assert out == ""
    c = two_terminal(tmp_path, "c", 7.2, 5.0)  # 1.2 apart: 6.5 .. 6.7 fits neither
    assert [r.family for r in load_recipes([a, c])] == ["a", "c"]


def test_shipped_recipes_are_told_apart() -> None:
    loaded = load_recipes(RECIPES)
    sils = [r.recipe.silhouette for r in loaded]
    assert not any(a.overlaps(b) for i, a in enumerate(sils) for b in sils[i + 1 :])


sides = st.floats(0.4, 20.0)
tols = st.floats(0.01, 2.0)


@given(l1=sides, w1=sides, t1=tols, l2=sides, w2=sides, t2=tols, u=st.floats(0, 1))
def test_overlap_means_some_part_fits_both(
    l1: float, w1: float, t1: float, l2: float, w2: float, t2: float, u: float
) -> None:
    a = Silhouette.model_construct(length_mm=max(l1, w1), width_mm=min(l1, w1), tolerance_mm=t1)
    b = Silhouette.model_construct(length_mm=max(l2, w2), width_mm=min(l2, w2), tolerance_mm=t2)
    assert a.overlaps(b) == b.overlaps(a)

    def fits(s: Silhouette, long: float, short: float) -> bool:
        slack = s.tolerance_mm + 1e-9  # 0.41 - 0.40 is 0.010000000000000009
        return abs(long - s.length_mm) <= slack and abs(short - s.width_mm) <= slack

    # a part on the line between the centres of the two boxes
    long = a.length_mm + u * (b.length_mm - a.length_mm)
    short = min(long, a.width_mm + u * (b.width_mm - a.width_mm))
    if fits(a, long, short) and fits(b, long, short):
        assert a.overlaps(b)
    if a.overlaps(b):  # the corner of the intersection fits both
        long = max(a.length_mm - a.tolerance_mm, b.length_mm - b.tolerance_mm)
        short = max(a.width_mm - a.tolerance_mm, b.width_mm - b.tolerance_mm)
        assert fits(a, long + 1e-12, short + 1e-12) or fits(a, long, short)
        assert fits(b, long, short) or fits(b, long + 1e-12, short + 1e-12)


# -- the recipe against a station ---------------------------------------------------------


def loaded(tmp_path: Path, *edits: tuple[str, str]) -> LoadedRecipe:
    return load_recipe(soic(tmp_path, *edits))


def station_errors(item: LoadedRecipe, **kw: Any) -> list[str]:
    with pytest.raises(DocumentError) as info:
        check_station(item, **{"n_layers": 3, **kw})
    return info.value.messages


def test_shipped_recipes_fit_the_fixture_stations() -> None:
    for item in load_recipes(RECIPES):
        for scene in ("inspect-good", "small-three-parts", "paper-fig11"):
            data = yaml.safe_load((FIXTURES / "scenes" / f"{scene}.yaml").read_text())
            check_station(
                item,
                n_layers=3,
                travel_mm=tuple(data["stage"]["travel_mm"]),
                pixel_size_mm=data["camera"]["pixel_size_mm"],
                saturation=255,
                field_px=tuple(data["camera"]["image_size"]),
            )


@pytest.mark.parametrize(
    ("edits", "kw", "message"),
    [
        (
            [],
            {"travel_mm": (0.0, 2.0)},
            "19:3: autofocus.coarse_step_mm: 0.8 mm is more than a quarter of the station's "
            "travel (0 .. 2 mm); expected at most 0.5 mm",
        ),
        (
            [("  fine_step_mm: 0.2", "  fine_step_mm: 0.2\n  travel_mm: [0, 12]")],
            {"travel_mm": (-2.0, 8.0)},
            "21:3: autofocus.travel_mm: [0, 12] reaches outside the station's travel "
            "(-2 .. 8 mm); expected a travel within it",
        ),
        (
            [("  fine_step_mm: 0.2", "  fine_step_mm: 0.2\n  start_mm: 9.5")],
            {"travel_mm": (-2.0, 8.0)},
            "21:3: autofocus.start_mm: 9.5 mm lies outside the station's travel (-2 .. 8 mm); "
            "expected a start inside it",
        ),
        (
            [("  polarity: dark", "  polarity: dark\n  z_mm: -3")],
            {"travel_mm": (-2.0, 8.0)},
            "13:3: segmentation.z_mm: -3 mm lies outside the station's travel (-2 .. 8 mm); "
            "expected a z inside it",
        ),
        (
            [],
            {"pixel_size_mm": 0.3},
            "32:5: inspection.leads.width_mm: 0.41 mm is 1.367 px at 0.3 mm per pixel, too few "
            "to find a lead's edges; expected at least 2 px (0.6 mm), or a finer pixel size",
        ),
        (
            [],
            {"pixel_size_mm": 0.05, "field_px": (100, 90)},
            "5:1: silhouette: 6.0 x 4.9 mm +- 0.4 does not fit in the camera's field "
            "(5 x 4.5 mm, 100 x 90 px at 0.05 mm per pixel); expected a part smaller than the "
            "field",
        ),
        (
            [("threshold: isodata", "threshold: 255")],
            {"saturation": 255.0},
            "11:3: segmentation.threshold: level 255 is not below the camera's saturation "
            "(255): every pixel falls on one side; expected a level in 0 .. 255, or isodata / "
            "otsu",
        ),
        (
            [("lights: {leds: [100, 100, 100]}", "lights: {leds: [100, 100, 100, 50]}")],
            {},
            "17:3: autofocus.lights: lights LED layer 4, but the station has 3 layers",
        ),
    ],
)
def test_check_station(
    tmp_path: Path, edits: list[tuple[str, str]], kw: dict[str, Any], message: str
) -> None:
    item = loaded(tmp_path, *edits)
    assert station_errors(item, **kw) == [f"{item.path}:{message}"]


def test_check_station_tolerance_in_pixels(tmp_path: Path) -> None:
    item = loaded(tmp_path, ("tolerance_mm: 0.40", "tolerance_mm: 0.1"))
    lines = station_errors(item, pixel_size_mm=0.25)
    assert [line.split(": ")[1] for line in lines] == [
        "inspection.leads.width_mm",
        "silhouette.tolerance_mm",
    ]
    assert lines[1] == (
        f"{item.path}:8:3: silhouette.tolerance_mm: 0.1 mm is under one pixel at 0.25 mm per "
        "pixel: no part would match reliably; expected at least 0.25 mm"
    )


def test_check_station_gap_between_leads_in_pixels(tmp_path: Path) -> None:
    item = loaded(tmp_path, (WIDTH, "width_mm: {min: 0.95, nom: 1.0, max: 1.05}"))
    assert station_errors(item, pixel_size_mm=0.3) == [
        f"{item.path}:31:5: inspection.leads.pitch_mm: the gap between neighbouring leads, "
        "0.27 mm, is under one pixel at 0.3 mm per pixel, so neighbours merge; expected a gap "
        "of at least 0.3 mm"
    ]


# -- recipe check -------------------------------------------------------------------------


def test_recipe_check_with_travel_and_pixel_size(tmp_path: Path) -> None:
    code, out, err = check(*map(str, RECIPES), "--travel", "-2,8", "--pixel-size", "0.03")
    assert (code, err) == (0, "")
    assert out.count(": ok (") == 3
    code, out, err = check(str(RECIPES[2]), "--travel", "0,2")
    assert code == 2
    assert err.splitlines() == [
        f"{RECIPES[2]}:19:3: autofocus.coarse_step_mm: 0.8 mm is more than a quarter of the "
        "station's travel (0 .. 2 mm); expected at most 0.5 mm"
    ]


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (
            ["--travel", "8,2"],
            "flexinspect: error: --travel: expected LO,HI in mm with LO < HI, e.g. 0,10 "
            "(got '8,2')",
        ),
        (
            ["--travel", "zero,ten"],
            "flexinspect: error: --travel: expected LO,HI in mm with LO < HI, e.g. 0,10 "
            "(got 'zero,ten')",
        ),
        (
            ["--travel", "0,nan"],
            "flexinspect: error: --travel: expected LO,HI in mm with LO < HI, e.g. 0,10 "
            "(got '0,nan')",
        ),
        (
            ["--pixel-size", "0"],
            "flexinspect: error: --pixel-size: expected a size in mm > 0 (got 0)",
        ),
        (
            ["--pixel-size", "20"],
            "flexinspect: error: --pixel-size: 20 mm is not a plausible pixel size "
            "(0.0005 .. 2 mm); it looks like micrometres (0.02 mm) or mils (0.508 mm)",
        ),
        (
            ["--travel", "0,1e9"],
            "flexinspect: error: --travel: 0,1e9: a span of 1000000000 mm is not a plausible z "
            "travel (0.1 .. 300 mm)",
        ),
        (
            ["--layers", "0"],
            "flexinspect: error: --layers: expected a number of LED layers >= 1 (got 0)",
        ),
    ],
)
def test_recipe_check_bad_flags(args: list[str], message: str) -> None:
    code, out, err = check(str(RECIPES[0]), *args)
    assert (code, out) == (2, "")
    assert err.splitlines() == [message]


def test_recipe_check_reads_the_station_file(tmp_path: Path) -> None:
    scene = FIXTURES / "scenes" / "small-three-parts.yaml"  # 320 x 240 px at 0.06 mm
    station = write(
        tmp_path,
        "modbus: {host: 127.0.0.1, port: 1502, map: default, n_layers: 2, travel_mm: [0, 2]}\n"
        f"camera: {{simulated: {scene}}}\n",
        "station.yaml",
    )
    code, out, err = check(str(RECIPES[2]), "--station", str(station))
    assert (code, out) == (2, "")
    assert err.splitlines() == [
        f"{RECIPES[2]}:17:3: autofocus.lights: lights LED layer 3, but the station has 2 layers",
        f"{RECIPES[2]}:19:3: autofocus.coarse_step_mm: 0.8 mm is more than a quarter of the "
        "station's travel (0 .. 2 mm); expected at most 0.5 mm",
    ]
    # the flags override the file
    code, out, err = check(str(RECIPES[2]), "--station", str(station), "--layers", "3",
                           "--travel", "0,10")  # fmt: skip
    assert (code, err) == (0, "")
    code, _, err = check(str(RECIPES[2]), "--station", str(tmp_path / "none.yaml"))
    assert code == 2
    assert err.startswith(f"flexinspect: error: {tmp_path / 'none.yaml'}: no such station file")


# -- what load_recipe accepts never fails later ---------------------------------------------


def _tol(nom: float, rel: float) -> dict[str, float]:
    return {"min": nom * (1 - rel), "nom": nom, "max": nom * (1 + rel)}


@st.composite
def real_recipes(draw: st.DrawFn) -> tuple[dict[str, Any], dict[str, Any]]:
    """A recipe of a part as real ones are, and a station that can inspect it."""
    layout = draw(st.sampled_from(["dual", "two-terminal"]))
    rel = draw(st.floats(0.01, 0.15))
    if layout == "dual":
        pitch = draw(st.floats(0.3, 2.54))
        width = draw(st.floats(max(0.1, 0.25 * pitch), 0.6 * pitch))
        per_side = draw(st.integers(2, min(40, int((55 - width) / pitch) + 1)))
        length = draw(st.floats(0.1, 3.0))
        row = (per_side - 1) * pitch + width
        body_l = min(60.0, row + draw(st.floats(0.0, 3.0)))
        body_w = draw(st.floats(0.5, 30.0))
        across = (max(body_l, row), body_w + 2 * length)
        leads: dict[str, Any] = {
            "layout": "dual", "count": 2 * per_side, "per_side": per_side,
            "pitch_mm": _tol(pitch, 0.02), "width_mm": _tol(width, rel),
            "max_offset_mm": draw(st.floats(0.01, 0.45 * pitch)),
        }  # fmt: skip
    else:
        body_l = draw(st.floats(0.4, 40.0))
        body_w = draw(st.floats(0.2, min(body_l, 20.0)))
        width = draw(st.floats(max(0.1, 0.5 * body_w), body_w))
        length = draw(st.floats(max(0.05, 0.1 * body_l), max(0.05, 0.3 * body_l)))
        length = min(length, 6.0)
        can = draw(st.booleans())
        across = (body_l + 2 * length if can else body_l, body_w)
        leads = {
            "layout": "two-terminal", "count": 2, "per_side": 1, "width_mm": _tol(width, rel),
            "max_offset_mm": draw(st.floats(0.01, 1.0)),
        }  # fmt: skip
    leads["length_mm"] = _tol(length, rel)
    sil_l, sil_w = max(across), min(across)
    tol = draw(st.floats(0.005, min(5.0, 0.9 * sil_w)))
    area_lo = max(0.0, body_l - tol) * max(0.0, body_w - tol)
    area_hi = (sil_l + tol) * (sil_w + tol)
    fine = draw(st.floats(0.001, 2.0))
    coarse = draw(st.floats(fine, 2.0))
    span = draw(st.floats(max(0.1, 4 * coarse), 300.0))
    z0 = draw(st.floats(-50.0, 50.0))
    search = draw(st.sampled_from(sorted(af.SEARCHES)))
    if search == "scan" and span / fine + 2 > 1000:
        search = "bracket"
    need = math.floor(span / fine + 1e-9) + 1 if search == "scan" else 3
    recipe: dict[str, Any] = {
        "family": "x",
        "silhouette": {"length_mm": sil_l, "width_mm": sil_w, "tolerance_mm": tol},
        "segmentation": {
            "min_area_mm2": area_lo * draw(st.floats(0.0, 0.99)),
            "max_area_mm2": min(10000.0, area_hi * draw(st.floats(1.01, 3.0))),
            "margin_mm": draw(st.floats(0.0, 10.0)),
        },
        "autofocus": {
            "coarse_step_mm": coarse,
            "fine_step_mm": fine,
            "search": search,
            "max_acquisitions": draw(st.integers(min(need + 1, 1000), 1000)),
            "travel_mm": [z0, z0 + span] if draw(st.booleans()) else None,
        },
        "inspection": {"leads": leads},
    }
    # a dual part whose rows are longer than tip to tip (TSOP-II) needs its body
    if draw(st.booleans()) or (layout == "dual" and across[0] > across[1]):
        recipe["inspection"]["body"] = {
            "length_mm": _tol(body_l, rel),
            "width_mm": _tol(body_w, rel),
        }
    smallest = min(width, length, tol, pitch - width if layout == "dual" else width)
    more = (0.0, 0.0) if search == "scan" else (draw(st.floats(0, 10)), draw(st.floats(0, 10)))
    station = {
        "n_layers": 3,
        "travel_mm": (z0 - more[0], z0 + span + more[1]),
        "pixel_size_mm": smallest / draw(st.floats(2.0, 10.0)),
        "saturation": 255.0,
    }
    return recipe, station


def _scratch(factory: pytest.TempPathFactory, name: str) -> Path:
    """One directory for all examples (mktemp per example grows slower with each)."""
    d = factory.getbasetemp() / name
    d.mkdir(exist_ok=True)
    return d


def _dump(recipe: dict[str, Any]) -> str:
    return yaml.safe_dump(recipe, sort_keys=False)


def _runs_later(item: LoadedRecipe, station: dict[str, Any]) -> None:
    """What the procedure does with a recipe before any image: the lead geometry, the
    focus window's mask, the autofocus configuration (a search on a tiny picture)."""
    recipe = item.recipe
    geometry = lead_geometry(recipe)
    assert geometry == recipe.lead_geometry()
    ps = station["pixel_size_mm"]
    side = int(min(400, max(16, 1.5 * max(geometry.envelope_mm) / ps)))
    vl.lead_mask((side, side), geometry, (side / 2, side / 2), 10.0, ps, margin_px=3.0)
    cfg = recipe.autofocus
    lo, hi = station["travel_mm"]
    travel = cfg.travel_mm or (lo, hi)
    travel = (max(travel[0], lo), min(travel[1], hi))
    start = cfg.start_mm if cfg.start_mm is not None else 0.5 * (lo + hi)
    start = min(max(start, travel[0]), travel[1])
    rng = np.random.default_rng(0)
    texture = rng.uniform(0, 255, (8, 8))
    focus = 0.5 * (travel[0] + travel[1])
    af.autofocus(
        lambda z: texture / (1.0 + abs(z - focus)),
        search=cfg.search,
        measure=cfg.measure,
        start_mm=start,
        coarse_step_mm=cfg.coarse_step_mm,
        fine_step_mm=cfg.fine_step_mm,
        travel_mm=travel,
        max_acquisitions=min(cfg.max_acquisitions, 60),
    )


@given(case=real_recipes())
@settings(max_examples=60, deadline=None)
def test_real_recipes_are_accepted_and_run(
    tmp_path_factory: pytest.TempPathFactory, case: tuple[dict[str, Any], dict[str, Any]]
) -> None:
    recipe, station = case
    p = _scratch(tmp_path_factory, "real") / "r.yaml"
    p.write_text(_dump(recipe))
    item = load_recipe(p)
    check_station(item, **station)
    _runs_later(item, station)


MISTAKES = [1000.0, 1e-3, 25.4, 1 / 25.4, 1 / 0.0254, 0.5, 2.0, -1.0, 0.0]


@st.composite
def mistaken_recipes(draw: st.DrawFn) -> tuple[dict[str, Any], dict[str, Any]]:
    """A real recipe with some numbers multiplied by a unit factor or off by a few."""
    recipe, station = draw(real_recipes())
    numbers: list[tuple[Any, Any]] = []

    def collect(node: Any) -> None:
        items = node.items() if isinstance(node, dict) else enumerate(node)
        for key, value in items:
            if isinstance(value, dict | list):
                collect(value)
            elif isinstance(value, float) and not isinstance(value, bool):
                numbers.append((node, key))

    collect(recipe)
    for _ in range(draw(st.integers(1, 3))):
        node, key = draw(st.sampled_from(numbers))
        node[key] = node[key] * draw(st.sampled_from([*MISTAKES, draw(st.floats(0.1, 10.0))]))
    return recipe, station


@given(case=mistaken_recipes())
@settings(max_examples=150, deadline=None)
def test_what_load_recipe_accepts_never_fails_later(
    tmp_path_factory: pytest.TempPathFactory, case: tuple[dict[str, Any], dict[str, Any]]
) -> None:
    recipe, station = case
    p = _scratch(tmp_path_factory, "mistaken") / "r.yaml"
    p.write_text(_dump(recipe))
    try:
        item = load_recipe(p)
        check_station(item, **station)
    except DocumentError as exc:
        event("refused")
        for line in exc.messages:  # refused: one positioned line each, saying what is expected
            assert line.startswith(f"{p}:"), line
            assert re.match(rf"{re.escape(str(p))}:\d+:\d+: [a-z_.\[\]0-9]+: ", line), line
        return
    event("accepted")
    _runs_later(item, station)
