"""Recording a run and replaying it reproduces the report."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

from flexinspect.cli import main
from flexinspect.errors import ReplayError
from flexinspect.record import basis_states
from flexinspect.report import Report
from flexinspect.stack import open_stack
from flexinspect.station.lightstate import LightState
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
    z = live.chips[0].focus.z_mm  # type: ignore[union-attr]
    half = LightState(leds=(50, 50, 0), diffusers=(0, 30, 0))
    assert stack.lookup(half, z) is None  # never grabbed ...
    image = stack.render(half, z)  # ... but composed from the basis
    assert image.shape == stack.shape and image.dtype == np.uint8
    with pytest.raises(ReplayError):
        stack.render(half, 7.5)  # no single-source frame near there
