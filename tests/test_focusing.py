"""The focus step's policy (flexinspect.focusing): search, then the pattern projector.

Synthetic sources check the policy itself (when the projector is used, what is applied,
what is counted); the simulated scene ``fixtures/scenes/textureless.yaml`` checks that the
difference is real: a 2512 resistor's plain overglaze top is not in focus under the ring
light and is in focus, within one fine step of the simulator's truth, under the
projector; an SOIC's lead row never needs it.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from flexinspect import focusing
from flexinspect.errors import InputError
from flexinspect.job import run_job
from flexinspect.lightstate import LightState
from flexinspect.recipe import Recipe, load_recipe
from flexinspect.report import Report, Source
from flexinspect.station.base import Station
from flexinspect.station.open import open_simulated
from flexinspect.station.simulated import SimulatedStation
from flexinspect.vision import autofocus as af
from flexinspect.vision.leads import LeadGeometry
from tests.conftest import FIXTURES, ROOT

SCENE = FIXTURES / "scenes" / "textureless.yaml"
TOP_RECIPE = FIXTURES / "recipes" / "chip-2512-top.yaml"
SOIC_RECIPE = ROOT / "recipes" / "soic-8.yaml"
LEDS = LightState.all_leds(3)

# --------------------------------------------------------------- a synthetic station


class FakeStation:
    """A stage, a camera and lights: a textured surface in focus at ``z0`` that shows
    its texture under ``textured_by`` ('projector' or 'leds') only; otherwise a plain
    grey level. Fresh seeded noise per grab."""

    def __init__(self, z0: float, textured_by: str, *, travel: tuple[float, float] = (0, 8)):
        self.z0 = z0
        self.textured_by = textured_by
        self.travel_mm = travel
        self.z_mm = travel[0]
        self.state = LightState()
        self.applied: list[LightState] = []
        self.grabs = 0
        rng = np.random.default_rng(3)
        self.texture = rng.uniform(0, 120, (48, 48)).astype(np.float32)
        self.rng = np.random.default_rng(4)

    def move_z(self, z: float) -> float:
        self.z_mm = float(z)
        return self.z_mm

    def apply(self, state: LightState) -> None:
        self.state = state
        self.applied.append(state)

    def grab(self) -> np.ndarray:
        self.grabs += 1
        lit = self.state.projector > 0 if self.textured_by == "projector" else any(self.state.leds)
        if lit:
            sigma = 0.5 + 1.0 * abs(self.z_mm - self.z0)
            img = 60.0 + cv2.GaussianBlur(self.texture, (0, 0), sigma)
        else:
            img = np.full(self.texture.shape, 90.0, np.float32)
        img = img + 1.5 * self.rng.standard_normal(img.shape)
        return np.clip(np.round(img), 0, 255).astype(np.uint8)


PARAMS: dict[str, Any] = {"coarse_step_mm": 0.5, "fine_step_mm": 0.1, "max_acquisitions": 40}


def test_a_plain_surface_is_searched_again_under_the_projector() -> None:
    s = FakeStation(3.3, "projector")
    out = focusing.focus_window(s, s, s.apply, lights=LEDS, start_mm=1.0, **PARAMS)
    assert out.fallback == "projector"
    assert [a.lights for a in out.attempts] == [LEDS, focusing.PROJECTOR_FOCUS]
    assert s.applied == [LEDS, focusing.PROJECTOR_FOCUS]
    first, second = (a.result for a in out.attempts)
    assert not first.focused and focusing.needs_projector(first)
    assert out.fallback_reason == first.reason
    assert out.result is second and second.focused
    assert abs(second.z_mm - 3.3) <= PARAMS["fine_step_mm"]
    assert s.z_mm == second.z_mm  # the stage is where the result used says
    assert out.grabs == first.acquisitions + second.acquisitions == s.grabs
    assert out.lights == focusing.PROJECTOR_FOCUS
    # both searches start where they were told
    assert first.params["start_mm"] == second.params["start_mm"] == 1.0
    fields = out.report_fields()
    assert fields["fallback"] == "projector" and fields["fallback_reason"] == first.reason
    assert [a["acquisitions"] for a in fields["attempts"]] == [
        first.acquisitions,
        second.acquisitions,
    ]


def test_no_fallback_leaves_a_plain_surface_unfocused() -> None:
    s = FakeStation(3.3, "projector")
    out = focusing.focus_window(s, s, s.apply, lights=LEDS, fallback="none", **PARAMS)
    assert out.fallback is None and len(out.attempts) == 1
    assert not out.result.focused
    assert s.applied == [LEDS]
    assert out.grabs == out.result.acquisitions == s.grabs
    assert out.report_fields() == {"fallback": None, "fallback_reason": None, "attempts": None}


def test_texture_under_the_focus_lights_never_uses_the_projector() -> None:
    s = FakeStation(5.2, "leds")
    out = focusing.focus_window(s, s, s.apply, lights=LEDS, **PARAMS)
    assert out.fallback is None and len(out.attempts) == 1
    assert out.result.focused and abs(out.result.z_mm - 5.2) <= PARAMS["fine_step_mm"]
    assert s.applied == [LEDS]
    assert all(state.projector == 0 for state in s.applied)
    assert out.grabs == out.result.acquisitions == s.grabs


def test_the_start_defaults_to_where_the_stage_was() -> None:
    s = FakeStation(3.3, "projector")
    s.move_z(6.0)
    out = focusing.focus_window(s, s, s.apply, lights=LEDS, **PARAMS)
    assert [a.result.params["start_mm"] for a in out.attempts] == [6.0, 6.0]


def test_an_unknown_fallback_is_refused_before_anything_moves() -> None:
    s = FakeStation(3.3, "projector")
    with pytest.raises(ValueError, match="fallback: expected one of projector, none"):
        focusing.focus_window(s, s, s.apply, lights=LEDS, fallback="laser", **PARAMS)  # type: ignore[arg-type]
    assert s.applied == [] and s.grabs == 0


def _result(reason: str | None, snr: float | None) -> af.FocusResult:
    return af.FocusResult(
        z_mm=1.0,
        measure="sobel_variance",
        search="bracket",
        acquisitions=9,
        curve=[],
        travel_mm=1.0,
        reversals=0,
        confidence=0.5,
        focused=reason is None,
        reason=reason,
        peak_value=1.0,
        snr=snr,
    )


@pytest.mark.parametrize(
    ("reason", "snr", "expected"),
    [
        (None, 300.0, False),
        (f"{af.REASON_FLAT}: all 9 measured values are equal", None, True),
        (f"{af.REASON_WEAK}: the curve rises 3.1 x the spread", 3.1, True),
        (f"{af.REASON_WEAK}: confidence 0.050 < min_confidence 0.1", 40.0, True),
        (f"{af.REASON_LIMIT} z = 8 mm (travel [0, 8] mm)", 2.0, True),
        (f"{af.REASON_LIMIT} z = 8 mm (travel [0, 8] mm)", 500.0, False),
        (f"{af.REASON_BUDGET} (40 of 40)", None, True),
        (f"{af.REASON_BUDGET} (40 of 40)", 90.0, False),
        (f"{af.REASON_BRACKET} (0.2 mm)", 1.0, False),
    ],
)
def test_when_the_projector_can_help(reason: str | None, snr: float | None, expected: bool) -> None:
    assert focusing.needs_projector(_result(reason, snr)) is expected


# ------------------------------------------------------------------ the top's window


@settings(max_examples=200, deadline=None)
@given(
    cx=st.floats(450, 550),
    cy=st.floats(450, 550),
    angle=st.floats(-180, 180),
    hu=st.floats(6, 90),
    hv=st.floats(6, 60),
    margin=st.floats(0, 5),
)
def test_the_top_window_lies_inside_the_top(
    cx: float, cy: float, angle: float, hu: float, hv: float, margin: float
) -> None:
    win = focusing.top_window((1000, 1000), (cx, cy), angle, (hu, hv), margin_px=margin)
    a, b = hu - margin, hv - margin
    if win is None:
        # only when too little is left: the largest centred square inside the top is
        # too small to keep MIN_TOP_PX on a side after rounding to whole pixels
        t = math.radians(angle)
        side = 2 * min(a, b) / (abs(math.cos(t)) + abs(math.sin(t)))
        assert side < focusing.MIN_TOP_PX + 2.1
        return
    x, y, w, h = win
    assert w >= focusing.MIN_TOP_PX and h >= focusing.MIN_TOP_PX
    t = math.radians(angle)
    for px in (x, x + w):
        for py in (y, y + h):
            du, dv = px - cx, py - cy
            u = du * math.cos(t) + dv * math.sin(t)
            v = -du * math.sin(t) + dv * math.cos(t)
            assert abs(u) <= a + 1e-6 and abs(v) <= b + 1e-6
    # not a token window: axis-aligned, it is the whole top less a pixel of rounding
    # on each side; turned, at least as large as the largest centred square
    if abs(math.sin(2 * t)) < 1e-9:
        along_x = abs(math.cos(t)) > 0.5
        assert w >= 2 * (a if along_x else b) - 2 and h >= 2 * (b if along_x else a) - 2
    square = 2 * min(a, b) / (abs(math.cos(t)) + abs(math.sin(t)))
    assert w * h >= (square - 2) ** 2 * 0.99


def test_the_top_of_a_chip_is_between_its_terminations() -> None:
    chip = LeadGeometry("two-terminal", 1, None, 3.2, 0.6, 6.3, 3.2)
    x, y, w, h = focusing.plain_top_window((540, 720), chip, (360.0, 270.0), 0.0, 0.03) or (0,) * 4
    # u: 6.3 / 2 - 0.6 - 0.5 = 2.05 mm each side, v: 1.6 - 0.5 = 1.1 mm
    assert abs(w * 0.03 - 4.1) <= 0.06 and abs(h * 0.03 - 2.2) <= 0.06
    assert abs(x + w / 2 - 360) <= 1 and abs(y + h / 2 - 270) <= 1
    # an SOIC's silhouette is longest across its rows: the window turns with the body
    soic = LeadGeometry("dual", 4, 1.27, 0.41, 1.05, 4.90, 3.90)
    _, _, ws, hs = (
        focusing.plain_top_window((540, 720), soic, (360.0, 270.0), 90.0, 0.03) or (0,) * 4
    )
    assert abs(ws * 0.03 - 3.9) <= 0.06 and abs(hs * 0.03 - 2.9) <= 0.06
    # a 1206 leaves too little between its terminations at this margin
    c1206 = LeadGeometry("two-terminal", 1, None, 1.6, 0.5, 3.2, 1.6)
    assert (
        focusing.plain_top_window((540, 720), c1206, (360.0, 270.0), 0.0, 0.03, margin_mm=0.8)
        is None
    )


# ---------------------------------------------------------------- the recipe's keys


def _recipe_text(**autofocus: str) -> str:
    text = TOP_RECIPE.read_text()
    for key, value in autofocus.items():
        text = text.replace(f"  {key}: ", f"  {key}: {value}  # was: ", 1)
    return text


def test_the_fallback_is_on_by_default_and_checked(tmp_path: Path) -> None:
    soic = load_recipe(SOIC_RECIPE).recipe
    assert soic.autofocus.fallback == "projector" and soic.autofocus.region == "leads"
    bad = tmp_path / "r.yaml"
    bad.write_text(_recipe_text(fallback="laser"))
    with pytest.raises(InputError, match=r"r\.yaml:\d+:\d+: autofocus\.fallback: .*'projector'"):
        load_recipe(bad)


def test_a_candidate_lighting_the_projector_is_refused(tmp_path: Path) -> None:
    text = TOP_RECIPE.read_text().replace(
        "candidates: {on_off: all}",
        "candidates: [{leds: [100, 100, 0]}, {leds: [100], projector: 50}]",
    )
    bad = tmp_path / "r.yaml"
    bad.write_text(text)
    with pytest.raises(InputError, match=r"candidates\[1\]: the projector is lit \(50 %\)"):
        load_recipe(bad)


# ---------------------------------------------------------- the simulated scene


@pytest.fixture(scope="module")
def scene_station() -> Station:
    return SimulatedStation.from_scene(SCENE)


@pytest.fixture(scope="module")
def top_recipe() -> Recipe:
    return load_recipe(TOP_RECIPE).recipe


def _resistors(station: Station) -> list[dict[str, Any]]:
    return [p for p in station.truth["parts"] if p["family"] == "chip-2512"]


def _search(recipe: Recipe) -> dict[str, Any]:
    cfg = recipe.autofocus
    return {
        "search": cfg.search,
        "measure": cfg.measure,
        "coarse_step_mm": cfg.coarse_step_mm,
        "fine_step_mm": cfg.fine_step_mm,
        "max_acquisitions": cfg.max_acquisitions,
    }


@pytest.mark.parametrize("start", [0.0, 7.5])
def test_a_plain_top_is_focused_under_the_projector(
    scene_station: Station, top_recipe: Recipe, start: float
) -> None:
    station = scene_station
    geometry = top_recipe.lead_geometry()
    fine = top_recipe.autofocus.fine_step_mm
    for part in _resistors(station):
        window = focusing.plain_top_window(
            (540, 720), geometry, tuple(part["centroid_px"]), -part["rotation_deg"], 0.03
        )
        assert window is not None
        station.stage.move_z(start)
        without = focusing.focus_window(
            station.stage,
            station.camera,
            station.lights.apply,
            lights=top_recipe.autofocus.lights,
            fallback="none",
            window=window,
            **_search(top_recipe),
        )
        assert not without.result.focused, (part["id"], without.result.z_mm)
        assert without.result.snr is not None and without.result.snr < af.DEFAULT_MIN_SNR
        station.stage.move_z(start)
        out = focusing.focus_window(
            station.stage,
            station.camera,
            station.lights.apply,
            lights=top_recipe.autofocus.lights,
            fallback=top_recipe.autofocus.fallback,
            window=window,
            **_search(top_recipe),
        )
        assert out.fallback == "projector"
        assert out.result.focused, out.result.reason
        assert abs(out.result.z_mm - part["focus_z_mm"]) <= fine, (part["id"], out.result.z_mm)
        assert out.result.snr is not None and out.result.snr > 10 * af.DEFAULT_MIN_SNR


def test_the_projector_does_not_reach_the_illumination_frames() -> None:
    station = SimulatedStation.from_scene(SCENE, noise=False)
    recipe = load_recipe(TOP_RECIPE).recipe
    part = _resistors(station)[0]
    window = focusing.plain_top_window(
        (540, 720), recipe.lead_geometry(), tuple(part["centroid_px"]), -part["rotation_deg"], 0.03
    )
    z = part["focus_z_mm"]
    states = recipe.illumination.states(3)
    station.stage.move_z(z)
    before = []
    for state in states:
        station.lights.apply(state)
        before.append(station.camera.grab())
    out = focusing.focus_window(
        station.stage, station.camera, station.lights.apply, lights=LEDS, window=window,
        **_search(recipe),
    )  # fmt: skip
    assert out.fallback == "projector"
    assert all(state.projector == 0 for state in states)
    station.stage.move_z(z)
    for state, frame in zip(states, before, strict=True):
        station.lights.apply(state)
        assert np.array_equal(station.camera.grab(), frame), state.describe()


# ------------------------------------------- the procedure with the focus step wired


@pytest.fixture
def wired(monkeypatch: pytest.MonkeyPatch) -> list[focusing.FocusOutcome]:
    """Every outcome of the procedure's focus step, which calls
    ``flexinspect.focusing.focus_window`` for a window alone and ``focus_group`` for a
    group of windows (``region: top`` on ``plain_top_window``): spies that record
    them."""
    outcomes: list[focusing.FocusOutcome] = []
    real = focusing.focus_window
    real_group = focusing.focus_group

    def spy(*args: Any, **kwargs: Any) -> focusing.FocusOutcome:
        out = real(*args, **kwargs)
        outcomes.append(out)
        return out

    def spy_group(*args: Any, **kwargs: Any) -> list[focusing.FocusOutcome]:
        out = real_group(*args, **kwargs)
        outcomes.extend(out)
        return out

    monkeypatch.setattr(focusing, "focus_window", spy)
    monkeypatch.setattr(focusing, "focus_group", spy_group)
    return outcomes


def _run(tmp: Path, recipes: list[Path]) -> tuple[Report, list[dict[str, Any]]]:
    holder: dict[str, Station] = {}

    def opener() -> Station:
        holder["station"] = open_simulated(SCENE)
        return holder["station"]

    result = run_job(
        [str(p) for p in recipes], opener, Source(kind="simulate", path=str(SCENE)), tmp / "r.json"
    )
    return result.report, holder["station"].truth["parts"]


def _chip_of(report: Report, part: dict[str, Any]) -> Any:
    cx, cy = part["centroid_px"]
    return min(report.chips, key=lambda c: math.hypot(c.centroid_px[0] - cx, c.centroid_px[1] - cy))


def test_the_textureless_scene_passes_with_the_projector(
    tmp_path: Path, wired: list[focusing.FocusOutcome]
) -> None:
    report, truth = _run(tmp_path, [TOP_RECIPE, SOIC_RECIPE])
    assert len(report.chips) == len(truth) == 3
    by_family = {
        "chip-2512": load_recipe(TOP_RECIPE).recipe,
        "soic-8": load_recipe(SOIC_RECIPE).recipe,
    }
    assert len(wired) == 3
    for part in truth:
        chip = _chip_of(report, part)
        fine = by_family[part["family"]].autofocus.fine_step_mm
        assert chip.family == part["family"]
        assert chip.verdict == "pass", (part["id"], chip.failures)
        assert chip.focus is not None and chip.focus.focused
        assert abs(chip.focus.z_mm - part["focus_z_mm"]) <= fine, (part["id"], chip.focus.z_mm)
    used = sorted(o.fallback or "-" for o in wired)
    assert used == ["-", "projector", "projector"]
    # the SOIC's lead row has texture: one search, no extra grabs
    (soic,) = [o for o in wired if o.fallback is None]
    assert len(soic.attempts) == 1 and soic.grabs == soic.result.acquisitions
    # every chosen illumination keeps the projector off
    assert all(
        c.illumination is not None and not c.illumination.chosen.get("projector")
        for c in report.chips
    )


def test_without_the_projector_a_plain_top_is_not_in_focus(
    tmp_path: Path, wired: list[focusing.FocusOutcome]
) -> None:
    recipe = tmp_path / "chip-2512-top.yaml"
    recipe.write_text(_recipe_text(fallback="none"))
    assert load_recipe(recipe).recipe.autofocus.fallback == "none"
    report, truth = _run(tmp_path, [recipe, SOIC_RECIPE])
    for part in truth:
        chip = _chip_of(report, part)
        if part["family"] == "soic-8":
            assert chip.verdict == "pass"
            continue
        assert chip.verdict == "error", part["id"]
        assert chip.focus is not None and not chip.focus.focused
        assert chip.findings[0].check == "focus" and chip.findings[0].severity == "error"
    assert all(o.fallback is None for o in wired)


@pytest.mark.slow
def test_the_shipped_recipes_never_need_the_projector_on_a_good_scene(
    tmp_path: Path, wired: list[focusing.FocusOutcome]
) -> None:
    recipes = sorted((ROOT / "recipes").glob("*.yaml"))
    scene = FIXTURES / "scenes" / "inspect-good.yaml"
    result = run_job(
        [str(p) for p in recipes],
        lambda: open_simulated(scene),
        Source(kind="simulate", path=str(scene)),
        tmp_path / "r.json",
    )
    report = result.report
    assert report.summary.total == 4 and report.summary.passed == 4
    assert len(wired) == 4
    for out, chip in zip(wired, report.chips, strict=True):
        # their focus regions (lead rows, terminals) have texture under the ring light
        assert out.fallback is None and len(out.attempts) == 1
        assert out.grabs == out.result.acquisitions
        assert chip.focus is not None and chip.focus.acquisitions == out.grabs
