"""Recording a run and replaying it reproduces the report."""

from __future__ import annotations

import hashlib
import json
from pathlib import Path
from types import SimpleNamespace
from typing import Any

import numpy as np
import pytest
from click.testing import CliRunner

from flexinspect.cli import main
from flexinspect.errors import ReplayError
from flexinspect.lightstate import LightState
from flexinspect.record import basis_states, recipe_drift, recorded_tolerance_mm
from flexinspect.report import ReplayReport, Report
from flexinspect.stack import EXACT_Z_MM, open_stack
from flexinspect.station.base import MemoryStage
from tests.conftest import FIXTURES, ROOT

RECIPES = [str(p) for p in sorted((ROOT / "recipes").glob("*.yaml"))]
SCENE = str(FIXTURES / "scenes" / "inspect-defects.yaml")


@pytest.fixture(scope="module")
def recorded(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Report]:
    out = tmp_path_factory.mktemp("rec") / "stack"
    result = CliRunner().invoke(
        main, ["record", *RECIPES, "--simulate", SCENE, "--out", str(out), "--basis", "--quiet"]
    )
    assert result.exit_code == 1, result.stderr  # the scene has defective parts
    return out, Report.model_validate_json((out / "report.json").read_text())


def test_replay_reproduces_the_report(recorded: tuple[Path, Report], tmp_path: Path) -> None:
    stack, live = recorded
    out = tmp_path / "replay.json"
    result = CliRunner().invoke(
        main, ["run", *RECIPES, "--replay", str(stack), "--out", str(out), "--quiet"]
    )
    assert result.exit_code == 1
    replay = Report.model_validate_json(out.read_text())
    assert len(replay.chips) == len(live.chips) == 4
    for a, b in zip(live.chips, replay.chips, strict=True):
        assert (a.family, a.verdict, a.failures) == (b.family, b.verdict, b.failures)
        assert a.focus is not None and b.focus is not None
        assert b.focus.z_mm == pytest.approx(a.focus.z_mm, abs=1e-6)
        assert a.illumination is not None and b.illumination is not None
        assert a.illumination.chosen == b.illumination.chosen
        assert a.leads is not None and b.leads is not None
        assert b.leads.pitch_mm.mean == pytest.approx(a.leads.pitch_mm.mean, abs=1e-9)


def test_the_stack_keeps_every_grab_with_its_state_and_z(recorded: tuple[Path, Report]) -> None:
    stack_dir, live = recorded
    stack = open_stack(stack_dir)
    grabs = sum(c.acquisitions for c in live.chips) + 1  # + the backlight image
    basis = len(basis_states(3)) * len(live.chips)
    # a repeated (state, z) is recorded once; the basis frames come on top
    assert len(stack.frames) <= grabs + basis
    assert stack.truth is not None and len(stack.truth["parts"]) == 4
    assert stack.travel_mm == (-2.0, 8.0)


def test_basis_frames_let_replay_compose_other_states(recorded: tuple[Path, Report]) -> None:
    stack_dir, live = recorded
    stack = open_stack(stack_dir)
    z = live.chips[0].focus.served_z_mm  # type: ignore[union-attr]  # where it was lit
    half = LightState(leds=(50, 50, 0), diffusers=(0, 30, 0))
    assert stack.lookup(half, z) is None  # never grabbed ...
    image = stack.render(half, z)  # ... but composed from the basis
    assert image.shape == stack.shape and image.dtype == np.uint8
    with pytest.raises(ReplayError):
        stack.render(half, 7.5)  # no single-source frame near there


def test_the_recording_keeps_the_stage_resolution_as_its_tolerance(
    recorded: tuple[Path, Report],
) -> None:
    stack = open_stack(recorded[0])
    assert stack.spec.z_tolerance_mm == EXACT_Z_MM  # the simulated stage lands exactly


@pytest.mark.parametrize(
    ("stage", "expected"),
    [
        (MemoryStage((0.0, 5.0), 0.0, resolution_mm=0.005), 0.005),
        (MemoryStage((0.0, 5.0), 0.0), EXACT_Z_MM),
        (SimpleNamespace(z_mm=0.0, travel_mm=(0.0, 5.0)), None),  # says nothing
    ],
)
def test_recorded_tolerance(stage: Any, expected: float | None) -> None:
    assert recorded_tolerance_mm(stage) == expected


def test_a_replay_counts_how_each_chip_was_answered(
    recorded: tuple[Path, Report], tmp_path: Path
) -> None:
    stack, _ = recorded
    out = tmp_path / "replay.json"
    result = CliRunner().invoke(
        main,
        ["run", *RECIPES, "--replay", str(stack), "--out", str(out), "--quiet", "--strict"],
    )
    assert result.exit_code == 1, result.stderr
    assert result.stderr == ""  # same recipes: no warning
    replay = Report.model_validate_json(out.read_text())
    assert replay.warnings == []
    for chip in replay.chips:
        assert chip.replay is not None
        # the same moves as the recording: every grab answered by its own frame (a chip
        # of a light group may grab nothing of its own: its group's frames served it)
        assert chip.replay == ReplayReport(exact=chip.replay.exact)
    assert replay.grabs == recorded[1].grabs  # the run asked for what was recorded


def test_a_replay_warns_when_a_recipe_differs_from_the_recorded_one(
    recorded: tuple[Path, Report], tmp_path: Path
) -> None:
    stack, live = recorded
    changed = tmp_path / "soic-8.yaml"
    original = ROOT / "recipes" / "soic-8.yaml"
    changed.write_text(original.read_text() + "# tuned by hand\n")
    recipes = [r if not r.endswith("soic-8.yaml") else str(changed) for r in RECIPES]
    out = tmp_path / "replay.json"
    result = CliRunner().invoke(
        main, ["run", *recipes, "--replay", str(stack), "--out", str(out), "--quiet"]
    )
    assert result.exit_code == 1, result.stderr
    recorded_sha = next(r.sha256 for r in live.recipes if r.family == "soic-8")
    new_sha = hashlib.sha256(changed.read_bytes()).hexdigest()
    line = (
        f"{changed}: recipe soic-8 (sha256 {new_sha[:12]}) differs from the one the stack was "
        f"recorded with ({original}, sha256 {recorded_sha[:12]}, in {stack / 'report.json'}); "
        "the replay need not reproduce the recording"
    )
    assert result.stderr == f"flexinspect: warning: {line}\n"
    assert Report.model_validate_json(out.read_text()).warnings == [line]


def test_recipe_drift_without_or_with_a_broken_report(tmp_path: Path) -> None:
    recipe = SimpleNamespace(family="soic-8", path=Path("r/soic-8.yaml"), sha256="ab" * 32)
    assert recipe_drift(tmp_path, [recipe]) == []  # a simulated stack: nothing recorded
    (tmp_path / "report.json").write_text("{not json")
    (warning,) = recipe_drift(tmp_path, [recipe])
    assert warning.startswith(f"{tmp_path / 'report.json'}: cannot read the recipes the stack")
    (tmp_path / "report.json").write_text(
        json.dumps({"recipes": [{"family": "chip-1206", "path": "x", "sha256": "cd" * 32}]})
    )
    assert recipe_drift(tmp_path, [recipe]) == [
        f"r/soic-8.yaml: recipe soic-8 was not used by the recording ({tmp_path / 'report.json'}"
        " lists chip-1206); the replay may answer what the recording never grabbed"
    ]


def test_a_recording_has_the_usual_permissions(recorded: tuple[Path, Report]) -> None:
    from flexinspect.fsio import umask_mode

    stack, _ = recorded
    expected = umask_mode()  # 0o644 under the default umask 022, never 0o600
    frame = next((stack / "frames").iterdir())
    for path in (stack / "stack.yaml", stack / "report.json", frame):
        assert path.stat().st_mode & 0o777 == expected, path
