"""The paper's Table 1 on the simulated paper scene: the light state chosen per family.

Runs the procedure on ``fixtures/scenes/paper-fig11.yaml`` with every on/off combination
of the three LED layers and their diffusers as candidates (26 states), under three
criteria, and prints the chosen configuration per family beside the paper's:

* ``paper``: eq. 17 on the whole window (Roh et al. 2002, as printed);
* ``leads``: eq. 17 on where the leads should be;
* ``leads + verify`` (the shipped recipes): the best of ``leads`` on which every lead is
  found by the measurement.

Usage: ``python bench/table1.py``. Prints, never asserts.
"""

from __future__ import annotations

from pathlib import Path

from flexinspect.job import inspect_into, new_report
from flexinspect.procedure import Procedure
from flexinspect.recipe import LoadedRecipe, load_recipes
from flexinspect.report import Source
from flexinspect.station.open import open_simulated

ROOT = Path(__file__).resolve().parent.parent
SCENE = ROOT / "fixtures/scenes/paper-fig11.yaml"

#: Roh et al. 2002, Table 1: (LED, diffuser) of layers 1, 2, 3.
PAPER = {
    "alcap-6.3": (("on", "off"), ("on", "on"), ("on", "on")),
    "soic-8": (("on", "off"), ("on", "on"), ("off", "off")),
    "chip-1206": (("on", "on"), ("on", "on"), ("off", "off")),
}


def layers(state: dict[str, list[float]]) -> tuple[tuple[str, str], ...]:
    leds = [*list(state.get("leds", [])), 0, 0, 0]
    diff = [*list(state.get("diffusers", [])), 0, 0, 0]
    return tuple(
        ("on" if leds[k] else "off", "on" if leds[k] and diff[k] else "off") for k in range(3)
    )


def text(cfg: tuple[tuple[str, str], ...]) -> str:
    return "  ".join(f"L{k + 1} {led:>3}/{d:<3}" for k, (led, d) in enumerate(cfg))


def with_criterion(items: list[LoadedRecipe], region: str, verify: bool) -> list[LoadedRecipe]:
    """The recipes with the criterion of a Table 1 column; every candidate is grabbed
    (``search: exhaustive``), as the paper rates them."""
    out = []
    for item in items:
        illum = item.recipe.illumination.model_copy(
            update={"region": region, "verify": verify, "search": "exhaustive"}
        )
        recipe = item.recipe.model_copy(update={"illumination": illum})
        out.append(LoadedRecipe(recipe, item.doc, item.sha256))
    return out


def main() -> None:
    recipes = load_recipes(sorted((ROOT / "recipes").glob("*.yaml")))
    results: dict[str, dict[str, tuple[tuple[str, str], ...]]] = {}
    for label, region, verify in (
        ("paper", "window", False),
        ("leads", "leads", False),
        ("leads + verify", "leads", True),
    ):
        station = open_simulated(SCENE)
        report = new_report(recipes, Source(kind="simulate", path=str(SCENE)))
        inspect_into(
            report, Procedure(station, with_criterion(recipes, region, verify), plan="chip")
        )
        for chip in report.chips:
            if chip.family and chip.illumination:
                results.setdefault(chip.family, {})[label] = layers(chip.illumination.chosen)
    print("Table 1 on the simulated paper scene (LED/diffuser per layer; on/off)")
    for family, paper in PAPER.items():
        print(f"\n{family}")
        print(f"  {'Roh et al. 2002':<16} {text(paper)}")
        for label, cfg in results.get(family, {}).items():
            same = sum(a == b for a, b in zip(cfg, paper, strict=True))
            print(f"  {label:<16} {text(cfg)}   ({same}/3 layers as in the paper)")


if __name__ == "__main__":
    main()
