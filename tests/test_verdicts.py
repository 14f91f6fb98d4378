"""A verdict is earned: every check measured, the part in focus, any camera depth.

Issue 8, "Never pass what was not measured" and "Every camera depth": the body is
measured on the backlight silhouette where the lit image cannot show it, an unmeasured
required characteristic makes the verdict ``error``, findings are structured, one pitch
definition, focus is judged against the frames' own noise, and 8- to 16-bit cameras give
the same verdicts.
"""

from __future__ import annotations

import dataclasses
import re
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import yaml
from hypothesis import given, settings
from hypothesis import strategies as st

from flexinspect.errors import InputError
from flexinspect.job import run_job
from flexinspect.judge import judge_leads, verdict_of
from flexinspect.procedure import MAX_CANDIDATES, check_candidates
from flexinspect.recipe import load_recipe
from flexinspect.report import CHECKS, Report, Source
from flexinspect.station.open import open_replay, open_simulated
from flexinspect.vision import autofocus as af
from flexinspect.vision.leads import Lead, LeadGeometry, LeadMeasurement, Pitch, silhouette_body
from tests.conftest import FIXTURES, ROOT

RECIPES = sorted((ROOT / "recipes").glob("*.yaml"))
SCENES = FIXTURES / "scenes"


def run(tmp: Path, scene: Path, recipes: list[Path] | None = None) -> Report:
    result = run_job(
        [str(p) for p in (recipes or RECIPES)],
        lambda: open_simulated(scene),
        Source(kind="simulate", path=str(scene)),
        tmp / "report.json",
    )
    return result.report


def write_recipe(tmp: Path, name: str, edit: dict[str, Any] | None = None) -> Path:
    """A shipped recipe with ``edit`` applied (``a.b.c`` keys), written to ``tmp``."""
    data = yaml.safe_load((ROOT / "recipes" / f"{name}.yaml").read_text())
    for dotted, value in (edit or {}).items():
        *path, last = dotted.split(".")
        node = data
        for key in path:
            node = node.setdefault(key, {})
        if value is None:
            node.pop(last, None)
        else:
            node[last] = value
    out = tmp / f"{data['family']}.yaml"
    out.write_text(yaml.safe_dump(data, sort_keys=False))
    return out


@pytest.fixture(scope="module")
def paper(tmp_path_factory: pytest.TempPathFactory) -> Report:
    return run(tmp_path_factory.mktemp("paper"), SCENES / "paper-fig11.yaml")


# -- the body, from the silhouette where the lit image cannot show it ------------------


def test_soic_body_measured_on_the_silhouette(paper: Report) -> None:
    soic = next(c for c in paper.chips if c.family == "soic-8")
    assert soic.body is not None
    assert soic.body.length_source == "silhouette"
    assert soic.body.width_source == "silhouette"
    assert soic.body.length_mm == pytest.approx(4.90, abs=0.03)
    assert soic.body.width_mm == pytest.approx(3.90, abs=0.03)
    assert soic.verdict == "pass"
    for chip in paper.chips:  # every body side a recipe checks was measured
        assert chip.body is not None and chip.body.length_mm is not None, chip.family
        assert chip.body.width_mm is not None, chip.family


def test_an_soic14_with_an_soic8_body_fails_on_its_body_length(tmp_path: Path) -> None:
    # A recipe copied from soic-8.yaml: silhouette and leads changed, the body forgotten,
    # is refused where the mistake is (recipe.py); one whose body is merely too short
    # for the part (8.2 mm of 8.65, within what the silhouette allows) fails on it.
    edit: dict[str, Any] = {
        "family": "soic-14-copied",
        "silhouette.length_mm": 8.65,
        "silhouette.width_mm": 6.00,
        "inspection.leads.count": 14,
        "inspection.leads.per_side": 7,
    }
    copied = write_recipe(tmp_path, "soic-8", edit)
    with pytest.raises(InputError, match=r"inspection\.body\.length_mm: the body \(5 mm at most\)"):
        load_recipe(copied)
    edit["silhouette.tolerance_mm"] = 0.5
    edit["inspection.body.length_mm"] = {"min": 8.0, "nom": 8.2, "max": 8.4}
    recipe = write_recipe(tmp_path, "soic-8", edit)
    report = run(tmp_path, SCENES / "inspect-unknown.yaml", [recipe])
    chip = next(c for c in report.chips if c.family == "soic-14-copied")
    assert chip.verdict == "fail"
    body = [f for f in chip.findings if f.check == "body_length"]
    assert len(body) == 1 and body[0].severity == "failure"
    assert body[0].measured == pytest.approx(8.65, abs=0.05)
    assert (body[0].min, body[0].max, body[0].unit) == (8.0, 8.4, "mm")


def test_silhouette_body_of_a_drawn_part() -> None:
    # A dark 200 x 100 px body with four 20 px leads per side on a bright stage.
    img = np.full((300, 400), 200, np.float32)
    img[100:200, 100:300] = 20  # body: u along x (200 px), v along y (100 px)
    for k in range(4):
        x = 125 + 50 * k
        img[70:100, x - 10 : x + 10] = 20
        img[200:230, x - 10 : x + 10] = 20
    g = LeadGeometry("dual", 4, 0.5, 0.2, 0.3, 2.0, 1.0)  # 0.01 mm / px
    length, width = silhouette_body(img, g, (199.5, 149.5), 0.0, 0.01, full_scale=255)
    assert length == pytest.approx(2.0, abs=0.01)
    assert width == pytest.approx(1.0, abs=0.01)
    flat = np.full_like(img, 200)
    assert silhouette_body(flat, g, (199.5, 149.5), 0.0, 0.01, full_scale=255) == (None, None)


# -- judgement: findings, unmeasured, optional, one pitch --------------------------------


def _lead(side: str, index: int, u: float, width: float = 0.41) -> Lead:
    return Lead(side, index, (0.0, 0.0), (u, 0.0), (0.0, 0.0), width, 1.05, 0, 0, 0, 0, 0, 50)


def _measurement(**kw: Any) -> LeadMeasurement:
    leads = [_lead("-v", k + 1, (k - 1.5) * 1.27) for k in range(4)]
    leads += [_lead("+v", 5 + k, (1.5 - k) * 1.27) for k in range(4)]
    base = LeadMeasurement(
        angle_deg=0.0,
        center_px=(0.0, 0.0),
        pixel_size_mm=0.02,
        expected=8,
        leads=leads,
        per_side={"-v": 4, "+v": 4},
        pitch_mm=[1.27] * 6,
        missing=[],
        extra=[],
        body_length_mm=4.9,
        body_width_mm=3.9,
        pitches=[
            Pitch(s, a, a + 1, 1.27) for s, r in (("-v", 1), ("+v", 5)) for a in range(r, r + 3)
        ],
    )
    return dataclasses.replace(base, **kw)


@pytest.fixture(scope="module")
def soic() -> Any:
    return load_recipe(ROOT / "recipes" / "soic-8.yaml").recipe


def test_a_good_measurement_passes_with_no_findings(soic: Any) -> None:
    findings = judge_leads(soic, _measurement())
    assert findings == [] and verdict_of(findings) == "pass"


def test_an_unmeasured_required_body_makes_the_verdict_error(soic: Any) -> None:
    findings = judge_leads(soic, _measurement(body_length_mm=None))
    assert [(f.check, f.severity) for f in findings] == [("unmeasured", "error")]
    assert "body length not measured" in findings[0].message
    assert verdict_of(findings) == "error"
    # A definite failure outranks it: a chip with a bad lead fails.
    bad = _measurement(body_length_mm=None, leads=[_lead("-v", 1, -1.905, width=0.7)])
    assert verdict_of(judge_leads(soic, bad)) == "fail"


def test_an_optional_characteristic_unmeasured_is_a_note(soic: Any) -> None:
    recipe = soic.model_copy(deep=True)
    recipe.inspection.body.length_mm.optional = True
    findings = judge_leads(recipe, _measurement(body_length_mm=None))
    assert [(f.check, f.severity) for f in findings] == [("unmeasured", "note")]
    assert verdict_of(findings) == "pass"


def test_pitch_findings_name_the_pair_and_the_limits(soic: Any) -> None:
    pitches = [Pitch("-v", 1, 2, 1.27), Pitch("-v", 2, 3, 1.40)]
    findings = judge_leads(soic, _measurement(pitches=pitches))
    (f,) = findings
    assert (f.check, f.severity, f.measured, f.min, f.max, f.unit) == (
        "pitch", "failure", 1.40, 1.22, 1.32, "mm"
    )  # fmt: skip
    assert f.lead is not None and (f.lead.side, f.lead.index) == ("-v", 3)
    assert f.message.startswith("pitch 1.400 mm between leads -v2 and -v3 outside 1.22 .. 1.32")


def test_measurement_notes_and_fail_on_reach_the_findings(soic: Any) -> None:
    recipe = soic.model_copy(deep=True)
    recipe.inspection.fail_on = ["missing_lead"]
    m = _measurement(notes=["orientation: a quarter turn"], body_width_mm=4.5)
    findings = judge_leads(recipe, m)
    assert {(f.check, f.severity) for f in findings} == {
        ("body_width", "note"),
        ("measurement", "note"),
    }
    assert verdict_of(findings) == "pass"


def test_every_finding_of_a_defect_scene_is_structured(tmp_path: Path) -> None:
    report = run(tmp_path, SCENES / "inspect-defects.yaml")
    checks = set()
    for chip in report.chips:
        assert [f.message for f in chip.findings if f.severity != "note"] == chip.failures
        assert [f.message for f in chip.findings if f.severity == "note"] == chip.notes
        for f in chip.findings:
            assert f.check in CHECKS
            if f.check in ("missing_lead", "width", "bent_lead"):
                assert f.lead is not None
        checks |= {f.check for f in chip.findings if f.severity == "failure"}
    assert {"missing_lead", "width", "bent_lead"} <= checks


def test_reported_pitch_is_the_judged_pitch(paper: Report) -> None:
    soic = next(c for c in paper.chips if c.family == "soic-8")
    assert soic.leads is not None and soic.leads.pitch_mm.n == 6
    assert soic.leads.pitch_mm.mean == pytest.approx(1.27, abs=0.01)
    chip = next(c for c in paper.chips if c.family == "chip-1206")
    assert chip.leads is not None and chip.leads.pitch_mm.n == 1  # the terminals' spacing
    assert 2.3 < (chip.leads.pitch_mm.mean or 0) < 3.2


# -- focus must be earned --------------------------------------------------------------


@given(seed=st.integers(0, 2**16), side=st.integers(16, 96), sigma=st.floats(0.5, 20))
@settings(max_examples=25, deadline=None)
def test_a_window_of_pure_noise_is_never_in_focus(seed: int, side: int, sigma: float) -> None:
    rng = np.random.default_rng(seed)

    def image_at(z: float) -> np.ndarray:
        return np.clip(100 + sigma * rng.standard_normal((side, side)), 0, 255).astype(np.uint8)

    for search in af.SEARCHES:
        r = af.autofocus(image_at, search=search, travel_mm=(0.0, 10.0), start_mm=3.0,
                         coarse_step_mm=0.5, fine_step_mm=0.1)  # fmt: skip
        assert not r.focused, (search, r.snr, r.confidence)


def test_the_noise_floor_follows_the_frames_noise() -> None:
    rng = np.random.default_rng(1)
    texture = rng.uniform(0, 1, (96, 96)).astype(np.float32)
    import cv2

    def image_at(z: float, amplitude: float, sigma: float = 1.5) -> np.ndarray:
        blurred = cv2.GaussianBlur(texture, (0, 0), 0.5 + 3 * abs(z - 4.0))
        img = 60 + amplitude * blurred + sigma * rng.standard_normal(texture.shape)
        return np.clip(img, 0, 255).astype(np.uint8)

    bright = af.autofocus(lambda z: image_at(z, 150.0), travel_mm=(0.0, 10.0), start_mm=2.0)
    assert bright.focused and bright.snr is not None and bright.snr > 100
    assert bright.noise_sigma == pytest.approx(1.5, rel=0.3)
    dim = af.autofocus(lambda z: image_at(z, 1.5), travel_mm=(0.0, 10.0), start_mm=2.0)
    assert not dim.focused and dim.reason is not None
    assert dim.reason.startswith(af.REASON_WEAK)
    coarse = af.autofocus(
        lambda z: image_at(z, 150.0),
        travel_mm=(0.0, 10.0),
        start_mm=2.0,
        coarse_step_mm=8.0,
        fine_step_mm=4.0,
    )
    assert not coarse.focused and "quarter of the travel" in str(coarse.reason), coarse.reason


def test_a_dim_focus_light_is_not_in_focus(tmp_path: Path) -> None:
    # Light levels written as fractions (1.0 = 1 %) are refused (recipe.py); a light
    # nearly as dim (1.5 %) runs, and the leads hardly show.
    fraction = write_recipe(tmp_path, "soic-8", {"autofocus.lights": {"leds": [1.0, 1.0, 1.0]}})
    with pytest.raises(InputError, match="looks like a fraction"):
        load_recipe(fraction)
    # Without the projector's fallback (autofocus.fallback, flexinspect.focusing), which
    # would search again under the projector's own light.
    recipe = write_recipe(
        tmp_path,
        "soic-8",
        {"autofocus.lights": {"leds": [1.5, 1.5, 1.5]}, "autofocus.fallback": "none"},
    )
    report = run(tmp_path, SCENES / "small-three-parts.yaml", [recipe])
    soic = next(c for c in report.chips if c.family == "soic-8")
    assert soic.focus is not None and not soic.focus.focused
    assert soic.verdict == "error"
    assert soic.findings[0].check == "focus" and soic.findings[0].severity == "error"


# -- one full scale: every camera depth gives the same verdicts --------------------------


def _scene_at_depth(tmp: Path, bits: int) -> Path:
    data = yaml.safe_load((SCENES / "small-three-parts.yaml").read_text())
    g = 2.0 ** (bits - 8)
    sensor = data["sensor"]
    sensor.update(
        gain=g,
        black_level=sensor["black_level"] * g,
        read_noise=sensor["read_noise"] * g,
        shot_noise=sensor["shot_noise"] * g,
        bit_depth=bits,
    )
    out = tmp / f"small-{bits}.yaml"
    out.write_text(yaml.safe_dump(data))
    return out


def test_every_camera_depth_gives_the_same_verdicts(tmp_path: Path) -> None:
    outcomes = {}
    for bits in (8, 10, 12, 14, 16):
        report = run(tmp_path, _scene_at_depth(tmp_path, bits))
        outcomes[bits] = [
            (c.family, c.verdict, c.leads.count if c.leads else None, tuple(c.failures))
            for c in report.chips
        ]
    assert len(outcomes[8]) == 3
    assert all(chip[1] == "pass" for chip in outcomes[8]), outcomes[8]
    for bits, got in outcomes.items():
        assert got == outcomes[8], bits


# -- bounded light candidates, a stack of one z -------------------------------------------


def test_on_off_candidates_are_bounded_before_anything_moves(tmp_path: Path) -> None:
    item = load_recipe(ROOT / "recipes" / "soic-8.yaml")
    check_candidates(item, 6)  # 728 states: allowed
    with pytest.raises(InputError) as err:
        check_candidates(item, 7)
    text = str(err.value)
    assert re.match(r".*soic-8\.yaml:\d+:\d+: illumination\.candidates: ", text)
    assert f"2186 light states per chip; at most {MAX_CANDIDATES}" in text


def test_a_stack_of_one_z_is_inspected_there_with_a_note(tmp_path: Path) -> None:
    from click.testing import CliRunner

    from flexinspect.cli import main

    stack = tmp_path / "one-z"
    res = CliRunner().invoke(
        main,
        ["simulate", str(SCENES / "small-three-parts.yaml"), "--out", str(stack), "--z", "0.2",
         "--states", "basis"],
    )  # fmt: skip
    assert res.exit_code == 0, res.output
    result = run_job(
        [str(p) for p in RECIPES],
        lambda: open_replay(stack),
        Source(kind="replay", path=str(stack)),
        tmp_path / "r.json",
    )
    assert len(result.report.chips) == 3
    for chip in result.report.chips:
        assert chip.focus is not None and chip.focus.search == "none"
        assert chip.focus.z_mm == pytest.approx(0.2)
        note = chip.findings[0]
        assert (note.check, note.severity) == ("focus", "note")
        assert note.message.startswith("focus not searched: the stage has one z (0.2000 mm)")
        assert chip.verdict in ("pass", "fail")


def test_focus_steps_too_large_for_the_station_are_refused_before_anything_moves(
    tmp_path: Path,
) -> None:
    data = yaml.safe_load((SCENES / "small-three-parts.yaml").read_text())
    data["stage"] = {"travel_mm": [0.0, 2.0], "start_z_mm": 0.0}
    scene = tmp_path / "short-travel.yaml"
    scene.write_text(yaml.safe_dump(data))
    with pytest.raises(InputError) as err:
        run(tmp_path, scene, [ROOT / "recipes" / "soic-8.yaml"])
    assert re.search(
        r"soic-8\.yaml:\d+:\d+: autofocus\.coarse_step_mm: 0\.8 mm is more than a quarter of "
        r"the station's travel",
        str(err.value),
    ), str(err.value)
    report = Report.model_validate_json((tmp_path / "report.json").read_text())
    assert report.interrupted and report.segmentation is None and report.chips == []
