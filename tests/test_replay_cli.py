"""The command line of replay: one source each, --strict, stacks at one z, and bad
frames that end in one line on stderr."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

from flexinspect.cli import main
from flexinspect.lightstate import LightState
from flexinspect.stack import write_image, write_stack
from tests.conftest import ROOT, TWO_HEIGHTS

RECIPE = str(ROOT / "recipes" / "soic-8.yaml")
SCENE = str(ROOT / "fixtures" / "scenes" / "paper-fig11.yaml")
ALL_ON = LightState.all_leds(3)


def run(*args: str) -> tuple[int, str, str]:
    result = CliRunner().invoke(main, list(args))
    return result.exit_code, result.stdout, result.stderr


def one_z_stack(tmp_path: Path) -> Path:
    rng = np.random.default_rng(1)
    frames = [
        (rng.integers(0, 255, (40, 60)).astype(np.uint8), 0.3, state)
        for state in (LightState(backlight=100), ALL_ON)
    ]
    write_stack(tmp_path / "one", frames, pixel_size_mm=0.05)
    return tmp_path / "one"


@pytest.mark.parametrize(
    ("option", "values"),
    [
        ("--replay", [str(TWO_HEIGHTS), str(TWO_HEIGHTS)]),
        ("--simulate", [SCENE, SCENE]),
        ("--station", ["a.yaml", "b.yaml"]),
        ("--out", ["a.json", "b.json"]),
    ],
)
def test_run_refuses_an_option_given_twice(tmp_path: Path, option: str, values: list[str]) -> None:
    args = ["run", RECIPE]
    for value in values:
        args += [option, value]
    if option != "--out":
        args += ["--out", str(tmp_path / "r.json")]
    if option not in ("--replay", "--simulate", "--station"):
        args += ["--replay", str(TWO_HEIGHTS)]
    code, out, err = run(*args)
    assert (code, out) == (2, "")
    assert err == (
        f"flexinspect: error: {option}: given twice; expected it once (a second {option} "
        "would silently replace the first)\n"
    )
    assert not (tmp_path / "r.json").exists()


def test_three_times_and_the_equals_spelling_count_too(tmp_path: Path) -> None:
    code, _, err = run(
        "focus", str(TWO_HEIGHTS), "--roi", "0,0,8,8", "--roi=0,0,9,9", "--roi", "1,1,4,4"
    )
    assert code == 2
    assert err.startswith("flexinspect: error: --roi: given 3 times; expected it once")


def test_repeatable_options_and_flags_stay_repeatable() -> None:
    code, out, err = run(
        "curve", str(TWO_HEIGHTS), "--measure", "brenner", "--measure", "tenengrad", "--json",
        "--json",
    )  # fmt: skip
    assert code == 0, err
    assert set(json.loads(out)["measures"]) == {"brenner", "tenengrad"}


def test_strict_is_for_replay_only(tmp_path: Path) -> None:
    code, _, err = run(
        "run", RECIPE, "--simulate", SCENE, "--strict", "--out", str(tmp_path / "r.json")
    )
    assert code == 2
    assert err == (
        "flexinspect: error: --strict: applies to --replay STACK only (how a recorded stack "
        "answers); not to --simulate\n"
    )


def test_focus_strict_names_the_z_and_the_light_state() -> None:
    code, _, lenient = run("focus", str(TWO_HEIGHTS), "--roi", "64,0,64,96")
    assert code == 0, lenient  # answered from the nearest frames, silently
    code, out, err = run("focus", str(TWO_HEIGHTS), "--roi", "64,0,64,96", "--strict")
    assert (code, out) == (2, "")
    assert err.startswith(
        f"flexinspect: error: {TWO_HEIGHTS / 'stack.yaml'}: --strict: no frame for "
        "leds=[100,100,100] at z = "
    )
    assert "tolerance 0.001 mm: --strict, the stack gives no z_tolerance_mm" in err
    assert err.count("\n") == 1


def test_curve_strict_answers_the_recorded_z() -> None:
    code, out, err = run("curve", str(TWO_HEIGHTS), "--roi", "0,0,64,96", "--strict", "--json")
    assert code == 0, err
    assert len(json.loads(out)["z_mm"]) == 17


def test_focus_on_a_stack_at_one_z_says_so(tmp_path: Path) -> None:
    stack = one_z_stack(tmp_path)
    code, out, err = run("focus", str(stack))
    assert (code, out) == (2, "")
    assert err == (
        f"flexinspect: error: {stack / 'stack.yaml'}: the stack has frames at one z only "
        "(z = 0.3 mm): there is no focus to search; expected frames at two z or more "
        "(flexinspect curve gives the focus measure at that z)\n"
    )
    code, out, err = run("curve", str(stack), "--json")
    assert code == 0, err
    data = json.loads(out)
    assert data["z_mm"] == [0.3]
    assert data["measures"]["sobel_variance"]["best_z_mm"] == 0.3


def test_a_truncated_frame_is_one_line_on_stderr(tmp_path: Path) -> None:
    """End to end, in a process of its own: libpng's complaint never reaches stderr."""
    stack = one_z_stack(tmp_path)
    frame = stack / "frames" / "0001.png"
    data = frame.read_bytes()
    frame.write_bytes(data[: len(data) // 2])
    proc = subprocess.run(
        [sys.executable, "-m", "flexinspect", "curve", str(stack)],
        capture_output=True,
        text=True,
        timeout=120,
        check=False,
    )
    assert proc.returncode == 2
    head, _, tail = proc.stderr.partition(": cannot decode the PNG image")
    assert head == f"flexinspect: error: {frame}"
    assert tail.endswith(
        f"; the file is truncated or corrupt (frames[1] of {stack / 'stack.yaml'})\n"
    )
    assert proc.stderr.count("\n") == 1


def test_a_huge_frame_is_refused_before_the_run_starts(tmp_path: Path) -> None:
    stack = one_z_stack(tmp_path)
    big = np.zeros((9000, 8000), np.uint8)  # 72 megapixels, compresses to almost nothing
    write_image(stack / "frames" / "0001.png", big)
    out = tmp_path / "r.json"
    code, _, err = run("run", RECIPE, "--replay", str(stack), "--out", str(out))
    assert code == 2
    assert err == (
        f"flexinspect: error: {stack / 'frames' / '0001.png'}: the PNG header declares "
        "8000 x 9000 px (72 megapixels), more than the limit of 64 megapixels; expected a "
        "smaller image (a station file raises the limit with limits: {max_image_pixels: N}) "
        f"(frames[1] of {stack / 'stack.yaml'})\n"
    )
