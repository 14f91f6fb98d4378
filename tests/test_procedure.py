"""The Fig. 10 procedure end to end on simulated scenes with ground truth."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from click.testing import CliRunner

from flexinspect.cli import main
from flexinspect.errors import HardwareError
from flexinspect.job import run_job
from flexinspect.lightstate import LightState
from flexinspect.recipe import load_recipe
from flexinspect.report import Report, Source
from flexinspect.stack import StackWriter
from flexinspect.station.base import Station
from flexinspect.station.open import open_replay, open_simulated
from tests.conftest import FIXTURES, ROOT

RECIPES = [str(p) for p in sorted((ROOT / "recipes").glob("*.yaml"))]
SCENES = FIXTURES / "scenes"


def run_scene(tmp: Path, scene: str, **kw: Any) -> tuple[Report, int, Station]:
    holder: dict[str, Station] = {}

    def opener() -> Station:
        holder["station"] = open_simulated(SCENES / scene)
        return holder["station"]

    result = run_job(RECIPES, opener, Source(kind="simulate", path=scene), tmp / "r.json", **kw)
    return result.report, result.exit_code, holder["station"]


def pair(report: Report, truth: list[dict[str, Any]]) -> list[tuple[Any, dict[str, Any]]]:
    """Each truth part with the chip whose centroid is nearest."""
    out = []
    for part in truth:
        cx, cy = part["centroid_px"]
        chip = min(
            report.chips, key=lambda c: np.hypot(c.centroid_px[0] - cx, c.centroid_px[1] - cy)
        )
        out.append((chip, part))
    return out


@pytest.fixture(scope="module")
def good(tmp_path_factory: pytest.TempPathFactory) -> tuple[Report, int, list[dict[str, Any]]]:
    report, code, station = run_scene(tmp_path_factory.mktemp("good"), "inspect-good.yaml")
    return report, code, station.truth["parts"]


@pytest.fixture(scope="module")
def defects(tmp_path_factory: pytest.TempPathFactory) -> tuple[Report, int]:
    report, code, _ = run_scene(tmp_path_factory.mktemp("defects"), "inspect-defects.yaml")
    return report, code


def test_every_part_found_once_and_nothing_else(good: Any) -> None:
    report, code, truth = good
    assert len(report.chips) == len(truth)
    chips = [c for c, _ in pair(report, truth)]
    assert len({c.id for c in chips}) == len(truth)
    assert code == 0
    assert report.summary.passed == len(truth)


def test_right_family_focus_and_leads(good: Any) -> None:
    report, _, truth = good
    for chip, part in pair(report, truth):
        recipe = load_recipe(ROOT / "recipes" / f"{part['family']}.yaml").recipe
        assert chip.family == part["family"]
        assert chip.verdict == "pass", chip.failures
        # focus on the leads: within one fine step of the lead plane
        assert chip.focus is not None and chip.focus.focused
        fine = recipe.autofocus.fine_step_mm
        assert abs(chip.focus.z_mm - part["lead_plane_z_mm"]) <= fine, part["id"]
        assert chip.leads is not None
        assert chip.leads.count == part["leads"]["count"]
        nominal = recipe.inspection.leads
        if nominal.pitch_mm is not None:
            assert chip.leads.pitch_mm.mean == pytest.approx(nominal.pitch_mm.nom, abs=0.02)
            assert chip.leads.pitch_mm.max - chip.leads.pitch_mm.min < 0.02
        for lead in chip.leads.leads:
            if part["family"] == "soic-8":
                assert lead.width_mm == pytest.approx(nominal.width_mm.nom, abs=0.03)
            elif part["family"] == "alcap-6.3":
                assert lead.width_mm == pytest.approx(nominal.width_mm.nom, abs=0.05)
            else:  # a chip's rounded termination edges reflect away (see the README)
                assert nominal.width_mm.contains(lead.width_mm)


def test_orientation_is_measured(good: Any) -> None:
    report, _, truth = good
    for chip, part in pair(report, truth):
        assert chip.body is not None
        # the image's y axis points down: the sim's counter-clockwise r reads as -r
        diff = (chip.body.angle_deg + part["rotation_deg"] + 90) % 180 - 90
        assert abs(diff) < 0.5, (part["id"], chip.body.angle_deg)


def test_candidates_are_reported_with_their_terms(good: Any) -> None:
    report, _, _ = good
    for chip in report.chips:
        illum = chip.illumination
        assert illum is not None and len(illum.candidates) == 26
        assert illum.search == "superposition" and illum.quality == illum.measured_quality
        # the chosen state is rated at least as high as the best of those that showed the
        # most leads on their synthesis; one that showed a lead fewer there is settled on a
        # real grab, which then shows them all
        most = max(c.leads_found or 0 for c in illum.candidates)
        best = max(c.quality for c in illum.candidates if c.leads_found == most)
        chosen = next(c for c in illum.candidates if c.lights == illum.chosen)
        assert chosen.quality >= best and (chosen.leads_found or 0) >= most - 1
        assert chip.leads is not None and chip.leads.count >= most
        for c in illum.candidates:
            assert c.quality == pytest.approx(
                (c.h_w - c.h_b) + 100 / (max(c.sigma_w, 0.2887) * max(c.sigma_b, 0.2887)), rel=1e-6
            )


def test_defects_fail_with_the_right_reason(defects: Any) -> None:
    report, code = defects
    assert code == 1
    failures = [" | ".join(c.failures) for c in report.chips]
    assert any("lead -v3 missing" in f for f in failures), failures
    assert any("lead +v6 bent: 0.2" in f for f in failures), failures
    assert any("lead -v2 width 0.6" in f for f in failures), failures
    assert [c.verdict for c in report.chips].count("pass") == 1
    missing = next(c for c in report.chips if any("missing" in f for f in c.failures))
    assert missing.leads is not None and missing.leads.count == 7
    assert missing.leads.missing == [{"side": "-v", "position": 3}]


def test_unknown_part_is_reported_not_guessed(tmp_path: Path) -> None:
    report, code, _ = run_scene(tmp_path, "inspect-unknown.yaml")
    unknown = [c for c in report.chips if c.family is None]
    assert len(unknown) == 1
    assert unknown[0].verdict == "error"
    assert "matches no recipe" in unknown[0].failures[0]
    assert unknown[0].focus is None
    assert code == 1


def test_empty_stage_gives_zero_chips_and_exit_1(tmp_path: Path) -> None:
    result = CliRunner().invoke(
        main,
        [
            "run",
            *RECIPES,
            "--simulate",
            str(SCENES / "inspect-empty.yaml"),
            "--out",
            str(tmp_path / "r.json"),
        ],
    )
    assert result.exit_code == 1
    assert "no object found in the backlight image" in result.stderr
    data = json.loads((tmp_path / "r.json").read_text())
    assert data["chips"] == [] and data["summary"]["total"] == 0


def backlit_stack(tmp_path: Path) -> Path:
    """A recorded backlight frame whose one dark blob touches the image border."""
    img = np.full((120, 160), 220, np.uint8)
    img[40:90, 0:60] = 10
    d = tmp_path / "border"
    with StackWriter(d, pixel_size_mm=0.1) as w:
        w.add(img, 0.0, LightState(backlight=100))
    return d


def test_a_blob_touching_the_border_is_reported_not_inspected(tmp_path: Path) -> None:
    stack = backlit_stack(tmp_path)
    result = run_job(
        RECIPES,
        lambda: open_replay(stack),
        Source(kind="replay", path=str(stack)),
        tmp_path / "r.json",
    )
    (chip,) = result.report.chips
    assert chip.touches_border and chip.verdict == "error"
    assert chip.failures == ["touches the image border: not inspected"]
    assert result.exit_code == 1


class FailingCamera:
    """The simulated camera, with a communication fault at grab number ``fail_at``."""

    def __init__(self, camera: Any, fail_at: int, exc: BaseException) -> None:
        self.camera, self.fail_at, self.exc, self.grabs = camera, fail_at, exc, 0

    def grab(self) -> np.ndarray:
        self.grabs += 1
        if self.grabs == self.fail_at:
            raise self.exc
        return self.camera.grab()


@pytest.mark.parametrize(
    "exc", [HardwareError("camera: frame grabber timed out"), KeyboardInterrupt()]
)
def test_a_fault_mid_run_keeps_the_chips_already_inspected(
    tmp_path: Path, exc: BaseException
) -> None:
    station = open_simulated(SCENES / "inspect-defects.yaml")
    # inside chip 3 with the chip plan (a backlight sweep of 3 frames, then about 15
    # frames per chip)
    station.camera = FailingCamera(station.camera, fail_at=36, exc=exc)
    out = tmp_path / "r.json"
    with pytest.raises(type(exc)):
        run_job(RECIPES, lambda: station, Source(kind="simulate", path="x"), out, plan="chip")
    data = json.loads(out.read_text())
    assert data["interrupted"] is True
    assert [c["id"] for c in data["chips"]] == [1, 2, 3, 4]  # every part segmented is kept
    done, rest = data["chips"][:2], data["chips"][2:]
    assert all(c["verdict"] in ("pass", "fail") for c in done)  # chips 1 and 2 were done
    for c in rest:  # what was measured of the others is kept, judged error
        assert c["verdict"] == "error"
        assert [f["check"] for f in c["findings"]] == ["interrupted"]
    assert station.lights.state.is_off()  # switched off on the way out
    assert data["error"]


@pytest.mark.parametrize("fail_at", [2, 6, 12, 17])  # of 18: sweep, focus, light
def test_a_fault_in_a_tray_run_keeps_every_part(tmp_path: Path, fail_at: int) -> None:
    """With the tray plan a chip is done only after its group's shared steps: a fault
    anywhere keeps every part segmented so far, the done ones judged, the rest error
    with what was measured of them."""
    station = open_simulated(SCENES / "inspect-defects.yaml")
    station.camera = FailingCamera(station.camera, fail_at=fail_at, exc=HardwareError("lost"))
    out = tmp_path / "r.json"
    with pytest.raises(HardwareError):
        run_job(RECIPES, lambda: station, Source(kind="simulate", path="x"), out)
    data = json.loads(out.read_text())
    assert data["interrupted"] is True and data["plan"] == "tray"
    ids = [c["id"] for c in data["chips"]]
    assert ids == sorted(ids)
    if data["segmentation"] is not None:
        assert len(ids) == data["segmentation"]["blobs"]
    for c in data["chips"]:
        if c["verdict"] == "error":
            assert "interrupted" in [f["check"] for f in c["findings"]]
    assert station.lights.state.is_off()


def test_cli_run_writes_report_and_images(tmp_path: Path) -> None:
    out, images = tmp_path / "report.json", tmp_path / "img"
    result = CliRunner().invoke(
        main,
        [
            "run",
            *RECIPES,
            "--simulate",
            str(SCENES / "inspect-good.yaml"),
            "--out",
            str(out),
            "--images",
            str(images),
        ],
    )
    assert result.exit_code == 0, result.stderr
    lines = result.stderr.strip().splitlines()
    assert sum(line.startswith("chip ") for line in lines) == 4
    report = Report.model_validate_json(out.read_text())
    assert report.schema_ == "flexinspect-report/1"
    assert {r.family for r in report.recipes} == {"soic-8", "chip-1206", "alcap-6.3"}
    for chip in report.chips:
        for kind in ("window", "overlay", "focus_curve"):
            assert Path(chip.images[kind]).read_bytes()[:4] == b"\x89PNG"


def test_cli_run_needs_exactly_one_source(tmp_path: Path) -> None:
    result = CliRunner().invoke(main, ["run", RECIPES[0], "--out", str(tmp_path / "r.json")])
    assert result.exit_code == 2
    assert "give exactly one of --simulate SCENE, --replay STACK or --station STATION" in (
        result.stderr
    )


def test_bad_recipe_stops_before_anything_runs(tmp_path: Path) -> None:
    bad = tmp_path / "bad.yaml"
    bad.write_text(Path(RECIPES[0]).read_text().replace("fine_step_mm", "fine_stepmm"))
    result = CliRunner().invoke(
        main,
        [
            "run",
            str(bad),
            "--simulate",
            str(SCENES / "inspect-empty.yaml"),
            "--out",
            str(tmp_path / "r.json"),
        ],
    )
    assert result.exit_code == 2
    assert "autofocus.fine_stepmm: unknown key" in result.stderr
    assert not (tmp_path / "r.json").exists()


def test_an_unwritable_report_path_is_refused_before_the_run(tmp_path: Path) -> None:
    blocked = tmp_path / "file"
    blocked.write_text("")
    out = blocked / "sub" / "r.json"  # a directory cannot be made below a file
    result = CliRunner().invoke(
        main, ["run", *RECIPES, "--simulate", str(SCENES / "inspect-empty.yaml"), "--out", str(out)]
    )
    assert result.exit_code == 2
    assert result.stderr.strip().startswith(f"flexinspect: error: --out: cannot create {blocked}")
    assert "segmented" not in result.stderr  # nothing ran
