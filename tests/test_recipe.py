from __future__ import annotations

from pathlib import Path

import pytest
from click.testing import CliRunner

from flexinspect.cli import main
from flexinspect.errors import InputError
from flexinspect.recipe import load_recipe, load_recipes
from flexinspect.yamlio import DocumentError
from tests.conftest import ROOT

RECIPES = sorted((ROOT / "recipes").glob("*.yaml"))
GOOD = (ROOT / "recipes" / "soic-8.yaml").read_text()


def write(tmp_path: Path, text: str, name: str = "r.yaml") -> Path:
    p = tmp_path / name
    p.write_text(text)
    return p


def errors_of(path: Path) -> list[str]:
    with pytest.raises(DocumentError) as info:
        load_recipe(path)
    return info.value.messages


def test_shipped_recipes_are_valid() -> None:
    loaded = load_recipes(list(RECIPES), n_layers=3)
    assert {r.family for r in loaded} == {"soic-8", "chip-1206", "alcap-6.3"}
    soic = next(r.recipe for r in loaded if r.family == "soic-8")
    assert soic.inspection.leads.count == 8
    assert soic.inspection.leads.pitch_mm is not None
    assert soic.inspection.leads.pitch_mm.nom == 1.27
    assert len(soic.illumination.states()) == 26
    assert all(len(r.sha256) == 64 for r in loaded)


def test_unknown_key_points_at_it(tmp_path: Path) -> None:
    p = write(tmp_path, GOOD.replace("  coarse_step_mm: 0.8", "  coarse_step: 0.8"))
    assert errors_of(p) == [
        f"{p}:19:3: autofocus.coarse_step: unknown key (did you mean 'coarse_step_mm'?)"
    ]


def test_non_positive_step(tmp_path: Path) -> None:
    p = write(tmp_path, GOOD.replace("coarse_step_mm: 0.8", "coarse_step_mm: -0.5"))
    assert errors_of(p) == [
        f"{p}:19:3: autofocus.coarse_step_mm: Input should be greater than 0 (got -0.5)"
    ]


def test_wrong_type(tmp_path: Path) -> None:
    p = write(tmp_path, GOOD.replace("per_side: 4", "per_side: four"))
    assert errors_of(p) == [
        f"{p}:30:5: inspection.leads.per_side: Input should be a valid integer, unable to "
        "parse string as an integer (got 'four')"
    ]


def test_min_above_max(tmp_path: Path) -> None:
    p = write(
        tmp_path,
        GOOD.replace("{min: 1.22, nom: 1.27, max: 1.32}", "{min: 1.4, nom: 1.27, max: 1.32}"),
    )
    assert errors_of(p) == [
        f"{p}:31:5: inspection.leads.pitch_mm: min (1.4) must not exceed max (1.32)"
    ]


def test_fine_step_above_coarse(tmp_path: Path) -> None:
    p = write(tmp_path, GOOD.replace("fine_step_mm: 0.2", "fine_step_mm: 0.9"))
    assert errors_of(p) == [
        f"{p}:20:3: autofocus.fine_step_mm: must not exceed coarse_step_mm (0.8) (got 0.9)"
    ]


def test_count_must_match_layout(tmp_path: Path) -> None:
    p = write(tmp_path, GOOD.replace("count: 8", "count: 7"))
    assert errors_of(p) == [
        f"{p}:30:5: inspection.leads.per_side: count (7) must be 2 x per_side (4) for the dual "
        "layout (got 4)"
    ]


def test_unknown_measure(tmp_path: Path) -> None:
    p = write(tmp_path, GOOD.replace("measure: sobel_variance", "measure: sharpness"))
    (msg,) = errors_of(p)
    assert msg.startswith(f"{p}:18:3: autofocus.measure: unknown focus measure 'sharpness'")


def test_candidate_naming_a_missing_layer(tmp_path: Path) -> None:
    p = write(
        tmp_path,
        GOOD.replace(
            "  candidates: {on_off: all}",
            "  candidates:\n    - {leds: [100]}\n    - {leds: [0, 0, 0, 100]}",
        ),
    )
    with pytest.raises(InputError) as info:
        load_recipes([p], n_layers=3)
    assert str(info.value) == (
        f"{p}:25:7: illumination.candidates[1]: lights LED layer 4, but the station has 3 layers"
    )


def test_duplicate_family(tmp_path: Path) -> None:
    a, b = write(tmp_path, GOOD, "a.yaml"), write(tmp_path, GOOD, "b.yaml")
    with pytest.raises(InputError, match=r"b.yaml:2:1: family: 'soic-8' is also the family of"):
        load_recipes([a, b])


def test_recipe_check_command(tmp_path: Path) -> None:
    bad = write(tmp_path, GOOD.replace("coarse_step_mm: 0.8", "coarse_step_mm: 0"))
    result = CliRunner().invoke(main, ["recipe", "check", str(RECIPES[0]), str(bad)])
    assert result.exit_code == 2
    assert "ok (alcap-6.3" in result.stdout
    assert result.stderr.strip() == (
        f"{bad}:19:3: autofocus.coarse_step_mm: Input should be greater than 0 (got 0)"
    )
    ok = CliRunner().invoke(main, ["recipe", "check", *map(str, RECIPES)])
    assert ok.exit_code == 0


def test_not_yaml(tmp_path: Path) -> None:
    p = write(tmp_path, "family: [x\n")
    with pytest.raises(InputError, match=r"r.yaml:2:1: the recipe is not valid YAML"):
        load_recipe(p)
