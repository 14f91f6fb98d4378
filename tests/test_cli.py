from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest
from click.testing import CliRunner

from flexinspect.cli import main
from tests.conftest import TWO_HEIGHTS

STACK = str(TWO_HEIGHTS)


def run(*args: str) -> tuple[int, str, str]:
    result = CliRunner().invoke(main, list(args))
    return result.exit_code, result.stdout, result.stderr


def test_focus_json_has_the_contract_keys() -> None:
    code, out, _ = run("focus", STACK, "--roi", "64,0,64,96", "--json")
    assert code == 0
    data = json.loads(out)
    keys = {"z_mm", "measure", "search", "acquisitions", "curve", "travel_mm", "reversals",
            "confidence", "focused"}  # fmt: skip
    assert keys <= set(data)
    assert all(len(p) == 2 for p in data["curve"])
    assert data["focused"] is True
    assert abs(data["z_mm"] - 2.75) <= 0.25  # within one fine step of the truth


@pytest.mark.parametrize("search", ["hill_climb", "bracket"])
@pytest.mark.parametrize(("roi", "truth"), [("0,0,64,96", 1.5), ("64,0,64,96", 2.75)])
@pytest.mark.parametrize("start", ["0", "4"])
def test_focus_finds_each_region_from_either_end(
    search: str, roi: str, truth: float, start: str
) -> None:
    code, out, err = run(
        "focus", STACK, "--roi", roi, "--search", search, "--start", start, "--json"
    )
    assert code == 0, err
    assert abs(json.loads(out)["z_mm"] - truth) <= 0.25


def test_focus_text_output() -> None:
    code, out, _ = run("focus", STACK, "--roi", "0,0,64,96", "--measure", "brenner")
    assert code == 0
    assert "focused" in out and "measure brenner" in out


def test_curve_json_and_plot(tmp_path: Path) -> None:
    plot = tmp_path / "curve.png"
    code, out, _ = run(
        "curve", STACK, "--roi", "0,0,64,96", "--measure", "sobel_variance",
        "--measure", "normalized_variance", "--json", "--plot", str(plot),
    )  # fmt: skip
    assert code == 0
    data = json.loads(out)
    assert len(data["z_mm"]) == 17
    for name in ("sobel_variance", "normalized_variance"):
        m = data["measures"][name]
        assert len(m["raw"]) == len(m["normalized"]) == 17
        assert max(m["normalized"]) == 1.0
        assert m["best_z_mm"] == 1.5
    assert plot.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_curve_all_measures_table() -> None:
    code, out, _ = run("curve", STACK, "--measure", "all")
    assert code == 0
    assert "weighted_median_variance" in out and "best z:" in out


def test_curve_by_superposition_at_one_z() -> None:
    code, out, err = run("curve", STACK, "--lights", '{"backlight": 100, "leds": [100]}', "--json")
    assert code == 0, err
    assert json.loads(out)["z_mm"] == [2.0]


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["focus", STACK, "--roi", "1,2,3"], "--roi: expected X,Y,W,H as four whole numbers"),
        (["focus", STACK, "--roi", "100,0,64,96"], "--roi: window 100,0,64,96 does not fit in "
                                                   "the 128 x 96 px frames"),
        (["focus", STACK, "--measure", "sharpness"], "--measure: unknown focus measure"),
        (["focus", STACK, "--search", "random"], "--search: unknown search 'random'"),
        (["focus", STACK, "--start", "9"], "--start: 9 mm is outside the recorded z range"),
        (["focus", STACK, "--fine-step", "-1"], "--fine-step: must be > 0"),
        (["focus", STACK, "--lights", "{oops"], "--lights: light state is not JSON"),
        (["focus", STACK, "--lights", '{"leds": [0, 0, 100]}'], "no frame for leds=[0,0,100]"),
        (["focus", "/nonexistent/stack"], "/nonexistent/stack: no such stack directory"),
        (["curve", STACK, "--lights", '{"projector": 100}'], "no frame for projector=100"),
    ],
)  # fmt: skip
def test_bad_input_is_one_line_and_exit_2(args: list[str], message: str) -> None:
    code, _, err = run(*args)
    assert code == 2
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    assert lines[0].startswith("flexinspect: error: ")
    assert message in lines[0]


def test_usage_errors_exit_2() -> None:
    code, _, err = run("focus")
    assert code == 2
    assert "Missing argument 'STACK'" in err


def test_schema_stack() -> None:
    code, out, _ = run("schema", "stack")
    assert code == 0
    assert json.loads(out)["title"] == "flexinspect-stack/1"


def test_no_traceback_unless_debug(tmp_path: Path) -> None:
    (tmp_path / "stack.yaml").write_text("format: flexinspect-stack/1\nframes: [\n")
    cmd = [sys.executable, "-m", "flexinspect", "focus", str(tmp_path)]
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=60, check=False)
    assert proc.returncode == 2
    assert proc.stderr.count("\n") == 1
    assert "Traceback" not in proc.stderr
    assert f"{tmp_path}/stack.yaml:3:1: the stack file is not valid YAML" in proc.stderr
    cmd.insert(3, "--debug")
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=60, check=False)
    assert "Traceback" in proc.stderr
