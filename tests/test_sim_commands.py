"""``flexinspect simulate``: stacks with truth, and bad input as exit status 2."""

from __future__ import annotations

from pathlib import Path

import click
import pytest
from click.testing import CliRunner

from flexinspect.errors import FlexinspectError
from flexinspect.lightstate import LightState
from flexinspect.sim.commands import scene_json_schema, simulate_command
from flexinspect.sim.simulate import parse_states, parse_z_range
from flexinspect.stack import open_stack

SCENE = """\
camera: {image_size: [96, 64], pixel_size_mm: 0.06}
stage: {travel_mm: [-1.0, 3.0]}
parts:
  - {family: chip-1206, x_mm: 0.5}
"""


class _Group(click.Group):
    """Stands in for the CLI group: FlexinspectError -> one line, its exit status."""

    def invoke(self, ctx: click.Context) -> object:
        try:
            return super().invoke(ctx)
        except FlexinspectError as exc:
            click.echo(f"flexinspect: error: {exc}", err=True)
            ctx.exit(exc.exit_code)


@click.group(cls=_Group)
def cli() -> None:
    pass


cli.add_command(simulate_command)


@pytest.fixture
def scene(tmp_path: Path) -> Path:
    path = tmp_path / "scene.yaml"
    path.write_text(SCENE, encoding="utf-8")
    return path


def run(*args: str) -> tuple[int, str, str]:
    result = CliRunner().invoke(cli, ["simulate", *args])
    if result.exception and not isinstance(result.exception, SystemExit):
        raise result.exception
    return result.exit_code, result.stdout, result.stderr


def test_basis_stack_with_truth(scene: Path, tmp_path: Path) -> None:
    out = tmp_path / "stack"
    code, stdout, _ = run(str(scene), "--out", str(out))
    assert code == 0 and "wrote 8 frames" in stdout
    stack = open_stack(out)
    assert len(stack.frames) == 8
    assert stack.frames[0].lights == LightState.backlight_only()
    assert stack.pixel_size_mm == 0.06
    truth = stack.truth
    assert truth is not None
    (part,) = truth["parts"]
    assert part["family"] == "chip-1206"
    assert part["leads"]["count"] == 2 and part["leads"]["pitch_mm"] == 2.7
    assert part["focus_z_mm"] == 0.57
    _, _, w, h = part["bbox_px"]
    assert abs(w - 3.2 / 0.06) <= 1.5 and abs(h - 1.6 / 0.06) <= 1.5
    assert stack.image(0).shape == (64, 96)


def test_z_range_and_states(scene: Path, tmp_path: Path) -> None:
    out = tmp_path / "stack"
    code, _, _ = run(
        str(scene),
        "--out",
        str(out),
        "--z",
        "0:1:0.5",
        "--states",
        '{"leds": [100, 100, 100]}',
        "--states",
        "basis",
    )
    assert code == 0
    stack = open_stack(out)
    assert len(stack.frames) == 3 * 9
    assert sorted({f.z_mm for f in stack.frames}) == [0.0, 0.5, 1.0]


def test_on_off_states() -> None:
    states = parse_states(["on-off"], 3)
    assert len(states) == 1 + 26 + 1
    assert parse_z_range("0:1:0.25") == [0.0, 0.25, 0.5, 0.75, 1.0]
    assert parse_z_range("2.5") == [2.5]


@pytest.mark.parametrize(
    ("args", "expected"),
    [
        (["--z", "0:1:0"], "--z: STEP must be > 0"),
        (["--z", "0:9:1"], "--z: 4 mm is beyond the stage travel -1..3 mm"),
        (["--states", "{bad"], "--states: expected basis, on-off or a JSON light state"),
        (["--states", '{"leds": [0, 0, 0, 100]}'], "lights layer 4, but the scene has 3"),
    ],
)
def test_bad_flags_exit_2(scene: Path, tmp_path: Path, args: list[str], expected: str) -> None:
    code, _, stderr = run(str(scene), "--out", str(tmp_path / "s"), *args)
    assert code == 2
    assert expected in stderr
    assert len(stderr.strip().splitlines()) == 1


def test_bad_scene_exit_2_naming_file_line_and_field(scene: Path, tmp_path: Path) -> None:
    scene.write_text(SCENE.replace("chip-1206", "qfp-44"), encoding="utf-8")
    code, _, stderr = run(str(scene), "--out", str(tmp_path / "s"))
    assert code == 2
    assert stderr.strip().splitlines() == [
        f"flexinspect: error: {scene}:4:6: parts[0].family: unknown family 'qfp-44' "
        "(known: alcap-6.3, chip-1206, chip-2512, soic-14, soic-8)"
    ]


def test_missing_scene_exit_2(tmp_path: Path) -> None:
    code, _, stderr = run(str(tmp_path / "nope.yaml"), "--out", str(tmp_path / "s"))
    assert code == 2 and "no such scene" in stderr


def test_schema_export() -> None:
    assert scene_json_schema()["title"] == "flexinspect scene"
