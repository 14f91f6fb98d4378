"""The illumination step over a grab callable: exhaustive, superposition, continuous."""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest

from flexinspect.errors import InputError
from flexinspect.illumination_search import (
    DEFAULT_MAX_CONFIRM,
    optimise_levels,
    search_illumination,
)
from flexinspect.lighting import DEFAULT_MAX_REGRABS, Basis, BasisFrame, compose
from flexinspect.lightstate import LightState
from flexinspect.procedure import match_recipe
from flexinspect.recipe import Illumination, LoadedRecipe, load_recipe, load_recipes
from flexinspect.report import IlluminationReport
from flexinspect.sim.scene import load_scene
from flexinspect.station.base import Station
from flexinspect.station.simulated import SimulatedStation
from flexinspect.vision import leads as vl
from flexinspect.vision.illumination import best_first, binarization_quality, quality_of_values
from flexinspect.vision.segment import segment

ROOT = Path(__file__).resolve().parent.parent
RECIPES = sorted((ROOT / "recipes").glob("*.yaml"))


@dataclass
class Chip:
    recipe: LoadedRecipe
    window: tuple[int, int, int, int]
    mask: np.ndarray | None
    z_mm: float
    verify: object
    n_leads: int


def scene_chips(station: Station, recipes: list[LoadedRecipe]) -> list[Chip]:
    """The parts as the procedure sees them (segmented, matched, the leads' mask), each
    with its focus z from the truth and a verification by lead measurement."""
    ps = station.pixel_size_mm
    seg = recipes[0].recipe.segmentation
    station.lights.apply(seg.lights)
    frame = station.camera.grab()
    result = segment(frame, seg.threshold, polarity=seg.polarity,
                     min_area_px=int(1.0 / ps**2), margin_px=round(0.6 / ps),
                     full_scale=station.saturation)  # fmt: skip
    truth = station.truth
    assert truth is not None
    chips = []
    for blob in result.blobs:
        match = match_recipe(blob, recipes, ps)
        assert match.recipe is not None, match.reason
        geometry = match.recipe.recipe.lead_geometry()
        margin = max(2.0, 0.5 * min(geometry.lead_width_mm, geometry.lead_length_mm) / ps)
        full = vl.lead_mask(frame.shape, geometry, blob.centroid_px, blob.angle_deg, ps,
                            margin_px=margin)  # fmt: skip
        x, y, w, h = blob.window_px
        part = min(
            truth["parts"],
            key=lambda p: np.hypot(*np.subtract(p["centroid_px"], blob.centroid_px)),
        )

        def verify(crop: np.ndarray, blob=blob, geometry=geometry) -> vl.LeadMeasurement:  # type: ignore[no-untyped-def]
            img = np.zeros(frame.shape, crop.dtype)
            bx, by, bw, bh = blob.window_px
            img[by : by + bh, bx : bx + bw] = crop
            return vl.measure_leads(
                img, geometry, blob.centroid_px, blob.angle_deg, ps,
                window=blob.window_px, full_scale=station.saturation,
            )  # fmt: skip

        chips.append(Chip(match.recipe, blob.window_px, full[y : y + h, x : x + w],
                          float(part["focus_z_mm"]), verify, geometry.n_leads))  # fmt: skip
    return chips


class Counting:
    """``grab(state)`` on a station, counted."""

    def __init__(self, station: Station) -> None:
        self.station = station
        self.grabs = 0
        self.states: list[LightState] = []

    def __call__(self, state: LightState) -> np.ndarray:
        self.grabs += 1
        self.states.append(state)
        self.station.lights.apply(state)
        return self.station.camera.grab()


def run(station: Station, chip: Chip, **update: object):  # type: ignore[no-untyped-def]
    cfg = chip.recipe.recipe.illumination.model_copy(update=update)
    grab = Counting(station)
    station.stage.move_z(chip.z_mm)
    outcome = search_illumination(
        grab, station.lights.n_layers, chip.window, chip.mask, cfg, chip.verify,  # type: ignore[arg-type]
        expected_leads=chip.n_leads, saturation=station.saturation, black=2.0,
    )  # fmt: skip
    return outcome, grab


@pytest.fixture(scope="module")
def three() -> tuple[Station, list[Chip]]:
    scene, _ = load_scene(ROOT / "fixtures/scenes/small-three-parts.yaml")
    station = SimulatedStation.from_scene(scene, noise=False)
    return station, scene_chips(station, load_recipes(RECIPES))


def test_superposition_chooses_what_exhaustive_chooses(three: tuple[Station, list[Chip]]) -> None:
    station, chips = three
    assert {c.recipe.family for c in chips} == {"alcap-6.3", "soic-8", "chip-1206"}
    for chip in chips:
        ex, ex_grab = run(station, chip, search="exhaustive")
        sp, sp_grab = run(station, chip, search="superposition")
        assert sp.chosen == ex.chosen, chip.recipe.family
        assert (ex.grabs, sp.grabs) == (ex_grab.grabs, sp_grab.grabs)
        regrabs = sum(len(v) - 1 for v in sp.basis_levels.values())
        assert ex.grabs == 26 and sp.grabs == 6 + regrabs + sp.confirmations
        assert 1 <= sp.confirmations <= DEFAULT_MAX_CONFIRM
        assert sp.grabs <= 6 * (1 + DEFAULT_MAX_REGRABS) + DEFAULT_MAX_CONFIRM
        assert sp.confirmed[: sp.confirmations] == sp_grab.states[-sp.confirmations :]
        # the basis comes first, every source at 100 % before any regrab
        assert [s.single_source() for s in sp_grab.states[:6]] == [
            (f"led{k}.{t}", 1.0) for k in (1, 2, 3) for t in ("clear", "diffused")
        ]
        # every candidate's predicted Q is its measured Q (noise off: rounding only)
        measured = {c.state: c.quality.q for c in ex.candidates}
        for c in sp.candidates:
            assert c.predicted and c.quality.q == pytest.approx(measured[c.state], abs=2.0)
        assert sp.predicted_quality == pytest.approx(sp.measured_quality, abs=2.0)
        assert sp.measurement is not None and ex.measurement is not None
        assert sp.measurement.count == ex.measurement.count  # the same real frame
        assert sp_grab.states[-1] == sp.chosen  # the confirming real grab
        assert ex.predicted_quality is None and ex.measured_quality == ex.quality.q


def test_dark_frame_when_the_black_level_is_unknown(three: tuple[Station, list[Chip]]) -> None:
    station, chips = three
    chip = chips[0]
    cfg = chip.recipe.recipe.illumination
    grab = Counting(station)
    out = search_illumination(grab, 3, chip.window, chip.mask, cfg, None,
                              saturation=station.saturation)  # fmt: skip
    assert LightState() in grab.states and out.black == pytest.approx(2.0, abs=0.5)
    regrabs = sum(len(v) - 1 for v in out.basis_levels.values())
    # sources, their regrabs, the dark frame, the confirmations
    assert out.grabs == grab.grabs == 6 + regrabs + 1 + out.confirmations
    assert out.measurement is None


def test_continuous_levels_never_lose_to_the_best_on_off(
    three: tuple[Station, list[Chip]],
) -> None:
    station, chips = three
    for chip in chips:
        out, grab = run(station, chip, search="superposition", levels="continuous")
        c = out.continuous
        assert c is not None
        assert c.predicted_quality >= c.baseline_predicted
        assert out.grabs == grab.grabs
        if c.kept:
            assert out.chosen == c.state and c.measured_quality >= c.baseline_measured
        report = IlluminationReport.of(out, "leads")
        assert report.continuous is not None and report.continuous.kept == c.kept


def test_continuous_finds_a_dimmed_level_that_beats_on_off() -> None:
    # Layer 1 lights the leads to 200 and the background to 10; layer 2 adds 100 to the
    # leads and 60 to the background. Eq. 17 is best with the leads just saturated (a
    # uniform white class) and the background as dark as can be, which no on/off state does.
    rng = np.random.default_rng(0)
    leads = np.zeros((40, 40), bool)
    leads[:, :20] = True
    a = np.where(leads, 200.0, 10.0) + rng.normal(0, 1, leads.shape)
    b = np.where(leads, 100.0, 60.0) + rng.normal(0, 1, leads.shape)
    basis = Basis({"led1.clear": BasisFrame("led1.clear", a, 1.0),
                   "led2.clear": BasisFrame("led2.clear", b, 1.0)}, 0.0, 255.0)  # fmt: skip
    on_off = [LightState(leds=(100,)), LightState(leds=(0, 100)), LightState(leds=(100, 100))]
    q_on_off = max(quality_of_values(compose(basis, s)).q for s in on_off)
    state, evaluations = optimise_levels(basis, LightState(leds=(100, 100)), n_layers=2)
    q_opt = quality_of_values(compose(basis, state)).q
    assert 0 < evaluations <= 400
    assert q_opt > q_on_off + 10
    assert any(0 < state.led(k) < 100 for k in (1, 2))  # a dimmed layer, not on/off
    assert compose(basis, state)[leads].min() >= 250  # the leads just saturate


def test_report_fields(three: tuple[Station, list[Chip]]) -> None:
    station, chips = three
    out, _ = run(station, chips[0], search="superposition")
    report = IlluminationReport.of(out, "leads")
    data = json.loads(report.model_dump_json())
    assert data["search"] == "superposition" and data["grabs"] == out.grabs
    assert data["predicted_quality"] == pytest.approx(out.predicted_quality)
    assert data["measured_quality"] == pytest.approx(out.measured_quality)
    assert set(data["basis_levels"]) == {
        f"led{k}.{t}" for k in (1, 2, 3) for t in ("clear", "diffused")
    }
    assert len(data["candidates"]) == 26
    ex, _ = run(station, chips[0], search="exhaustive")
    data = json.loads(IlluminationReport.of(ex, "window").model_dump_json())
    assert data["search"] == "exhaustive" and data["predicted_quality"] is None
    assert data["grabs"] == 26 and data["basis_levels"] is None


def test_without_verify_the_best_predicted_state_is_chosen(
    three: tuple[Station, list[Chip]],
) -> None:
    station, chips = three
    out, _ = run(station, chips[1], search="superposition", verify=False)
    qualities = [c.quality for c in out.candidates]
    assert out.chosen == out.candidates[best_first(qualities)[0]].state
    assert all(c.leads_found is None for c in out.candidates)


def test_recipe_keys(tmp_path: Path) -> None:
    assert Illumination().search == "superposition" and Illumination().levels == "candidates"
    src = (ROOT / "recipes/soic-8.yaml").read_text()
    head = "illumination:\n"
    assert head in src
    path = tmp_path / "r.yaml"
    path.write_text(src.replace(head, head + "  search: exhaustive\n  levels: continuous\n"))
    with pytest.raises(InputError, match=r"r\.yaml:\d+:\d+: .*expected search: superposition"):
        load_recipe(path)
    path.write_text(src.replace(head, head + "  levels: continuous\n"))
    assert load_recipe(path).recipe.illumination.levels == "continuous"
    path.write_text(src.replace(head, head + "  search: exhaustiv\n"))
    with pytest.raises(InputError, match=r"r\.yaml:\d+:\d+: illumination\.search"):
        load_recipe(path)


def test_quality_of_values_is_eq17_of_the_masked_pixels() -> None:
    rng = np.random.default_rng(4)
    img = rng.integers(0, 255, (30, 30)).astype(np.uint8)
    mask = rng.random(img.shape) < 0.4
    assert quality_of_values(img[mask]) == binarization_quality(img, mask)
    qs = [quality_of_values(np.array(v, float)) for v in ([0, 10], [0, 50], [0, 10])]
    assert best_first(qs) == [1, 0, 2]
    with pytest.raises(ValueError, match="mask: shape"):
        binarization_quality(img, np.ones((3, 3), bool))


@dataclass(frozen=True)
class Count:
    count: int


def test_a_lead_at_the_edge_of_detection_is_decided_on_a_real_grab() -> None:
    # The best-rated state (both layers) synthesises one lead short, its real grab shows
    # both (the fake verification reads a mark that only real grabs of two layers
    # carry); a lower-rated state (layer 1) synthesises both. The real grab decides.
    leads = np.zeros((20, 20), bool)
    leads[:, :10] = True
    radiance = {"led1.clear": np.where(leads, 100.0, 5.0), "led2.clear": np.where(leads, 60.0, 5.0)}
    grabbed: list[LightState] = []

    def grab(state: LightState) -> np.ndarray:
        grabbed.append(state)
        acc = np.full(leads.shape, 2.0)
        for name, w in state.source_weights().items():
            acc = acc + w * radiance[name]
        img = np.clip(np.rint(acc), 0, 255).astype(np.uint8)
        if len(state.source_weights()) == 2:
            img[0, 19] += 1  # a mark on the background that a synthesis lacks
        return img

    def verify(crop: np.ndarray) -> Count:
        if crop[0, 19] == 13:
            return Count(2)
        return Count(1 if crop[5, 5] > 150 else 2)

    both, one = LightState(leds=(100, 100)), LightState(leds=(100,))
    cfg = Illumination(candidates=[one, both])
    out = search_illumination(grab, 2, (0, 0, 20, 20), None, cfg, verify,
                              expected_leads=2, black=2.0)  # fmt: skip
    by_state = {c.state: c for c in out.candidates}
    assert by_state[both].quality.q > by_state[one].quality.q
    assert (by_state[both].leads_found, by_state[one].leads_found) == (1, 2)
    assert out.chosen == both and out.measurement == Count(2)
    assert out.confirmations == 1 and grabbed[-1] == both
    assert out.grabs == len(grabbed) == 2 + 1
    ex = search_illumination(grab, 2, (0, 0, 20, 20), None,
                             cfg.model_copy(update={"search": "exhaustive"}), verify,
                             expected_leads=2)  # fmt: skip
    assert ex.chosen == out.chosen
