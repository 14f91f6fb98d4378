"""Outputs never destroy inputs: conflicts, special targets, permissions, stdout, JSON."""

from __future__ import annotations

import json
import math
import os
import shutil
import stat
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from click.testing import CliRunner
from hypothesis import given
from hypothesis import strategies as st

from flexinspect.cli import main
from flexinspect.errors import InputError
from flexinspect.fsio import check_output_file, umask_mode, write_atomic
from flexinspect.job import new_report
from flexinspect.lightstate import LightState
from flexinspect.recipe import load_recipes
from flexinspect.report import ChipReport, FocusReport, Report, Source
from flexinspect.stack import StackWriter
from tests.conftest import FIXTURES, ROOT

RECIPE = ROOT / "recipes" / "soic-8.yaml"
EMPTY = FIXTURES / "scenes" / "inspect-empty.yaml"
SMALL = FIXTURES / "scenes" / "small-three-parts.yaml"


def cli(*args: str | Path) -> tuple[int, str, str]:
    result = CliRunner().invoke(main, [str(a) for a in args])
    return result.exit_code, result.stdout, result.stderr


def one_error(err: str) -> str:
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    return lines[0]


@pytest.fixture
def work(tmp_path: Path) -> dict[str, Path]:
    """A recipe, a scene, a stack and a station file that replays the stack, all in
    tmp_path, so that a test can aim outputs at them."""
    recipe = tmp_path / "soic-8.yaml"
    shutil.copy(RECIPE, recipe)
    scene = tmp_path / "scene.yaml"
    shutil.copy(EMPTY, scene)
    stack = tmp_path / "stack"
    with StackWriter(stack, pixel_size_mm=0.1) as w:
        w.add(np.full((60, 80), 200, np.uint8), 0.0, LightState(backlight=100))
    station = tmp_path / "station.yaml"
    station.write_text(
        "modbus: {host: 127.0.0.1, port: 1, device_id: 1, map: default}\ncamera: {replay: stack}\n"
    )
    return {"recipe": recipe, "scene": scene, "stack": stack, "station": station, "dir": tmp_path}


def _snapshot(root: Path) -> dict[str, bytes]:
    return {str(p): p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file()}


CONFLICTS: list[tuple[str, list[str], str]] = [
    (
        "the report replaces the recipe",
        ["run", "{recipe}", "--simulate", "{scene}", "--out", "{recipe}"],
        "--out: {recipe} is the recipe {recipe}; the report would replace it",
    ),
    (
        "the report replaces the scene",
        ["run", "{recipe}", "--simulate", "{scene}", "--out", "{scene}"],
        "--out: {scene} is the scene {scene}; the report would replace it",
    ),
    (
        "the report replaces the station file",
        ["run", "{recipe}", "--station", "{station}", "--out", "{station}"],
        "--out: {station} is the station file {station}; the report would replace it",
    ),
    (
        "the report goes into the replayed stack",
        ["run", "{recipe}", "--replay", "{stack}", "--out", "{stack}/report.json"],
        "--out: {stack}/report.json is inside the stack {stack}, an input of the run; "
        "nothing is written into an input stack",
    ),
    (
        "the report replaces the stack file, by way of the station's camera",
        ["run", "{recipe}", "--station", "{station}", "--out", "{stack}/stack.yaml"],
        "--out: {stack}/stack.yaml is inside the stack {dir}/stack, an input of the run; "
        "nothing is written into an input stack",
    ),
    (
        "the pictures go into the replayed stack",
        ["run", "{recipe}", "--replay", "{stack}", "--out", "{dir}/r.json", "--images", "{stack}"],
        "--images: {stack} is the stack {stack}, an input of the run; "
        "nothing is written into an input stack",
    ),
    (
        "the report is named like a picture",
        ["run", "{recipe}", "--simulate", "{scene}", "--out", "{dir}/img/chip-1-overlay.png",
         "--images", "{dir}/img"],
        "--out: {dir}/img/chip-1-overlay.png is the name of a picture --images writes; "
        "choose another name",
    ),
    (
        "the report and the pictures are one place",
        ["run", "{recipe}", "--simulate", "{scene}", "--out", "{dir}/same", "--images",
         "{dir}/same"],
        "--out: {dir}/same is also --images; choose two different places",
    ),
    (
        "a recording's report replaces its stack file",
        ["record", "{recipe}", "--simulate", "{scene}", "--out", "{dir}/rec", "--report",
         "{dir}/rec/stack.yaml"],
        "--report: {dir}/rec/stack.yaml is inside the stack {dir}/rec being recorded; "
        "there the report may only be {dir}/rec/report.json",
    ),
    (
        "a recording replaces the stack its station replays",
        ["record", "{recipe}", "--station", "{station}", "--out", "{stack}", "--overwrite"],
        "--out: {stack} is the stack {dir}/stack, an input of the run; "
        "nothing is written into an input stack",
    ),
    (
        "a recording goes where its recipe is",
        ["record", "{recipe}", "--simulate", "{scene}", "--out", "{dir}", "--overwrite"],
        "--out: {dir} holds the recipe {recipe}, an input of the run; "
        "a stack is recorded into a directory of its own",
    ),
    (
        "a recording over an existing stack without --overwrite",
        ["record", "{recipe}", "--simulate", "{scene}", "--out", "{dir}/old"],
        "--out: {dir}/old: a stack is already there; choose another --out, remove it first "
        "or give --overwrite",
    ),
]  # fmt: skip


@pytest.mark.parametrize(("what", "args", "message"), CONFLICTS, ids=[c[0] for c in CONFLICTS])
def test_an_output_that_names_an_input_is_refused_before_anything_runs(
    work: dict[str, Path], what: str, args: list[str], message: str
) -> None:
    old = work["dir"] / "old"
    with StackWriter(old, pixel_size_mm=0.1) as w:
        w.add(np.zeros((8, 8), np.uint8), 0.0, LightState(backlight=100))
    (old / "report.json").write_text("{}\n")
    names = {k: str(v) for k, v in work.items()}
    before = _snapshot(work["dir"])
    code, out, err = cli(*(a.format(**names) for a in args))
    assert code == 2, err
    assert one_error(err) == "flexinspect: error: " + message.format(**names)
    assert out == ""
    assert _snapshot(work["dir"]) == before  # nothing written, nothing replaced
    assert not (work["dir"] / "img").exists()


def test_a_hard_link_of_an_input_is_refused(work: dict[str, Path]) -> None:
    link = work["dir"] / "report.json"
    os.link(work["recipe"], link)
    code, _, err = cli("run", work["recipe"], "--simulate", work["scene"], "--out", link)
    assert code == 2
    assert one_error(err) == (
        f"flexinspect: error: --out: {link} is a hard link of the recipe {work['recipe']} "
        "(the same file); the report would replace it"
    )
    assert work["recipe"].read_bytes() == RECIPE.read_bytes()


def test_a_hard_link_of_a_stack_frame_is_refused(work: dict[str, Path]) -> None:
    link = work["dir"] / "report.json"
    os.link(work["stack"] / "frames" / "0000.png", link)
    code, _, err = cli("run", work["recipe"], "--replay", work["stack"], "--out", link)
    assert code == 2
    assert f"is a hard link of the stack {work['stack']}" in one_error(err)


def test_pictures_would_replace_an_input_in_the_images_dir(work: dict[str, Path]) -> None:
    picture_named = work["dir"] / "img" / "chip-1-window.png"
    picture_named.parent.mkdir()
    shutil.copy(RECIPE, picture_named)  # a recipe is a recipe, whatever its name
    code, _, err = cli(
        "run", picture_named, "--simulate", work["scene"], "--out", work["dir"] / "r.json",
        "--images", picture_named.parent,
    )  # fmt: skip
    assert code == 2
    assert one_error(err) == (
        f"flexinspect: error: --images: {picture_named.parent} holds the recipe "
        f"{picture_named}, which a picture would replace"
    )


def test_inputs_in_the_images_dir_that_no_picture_would_replace_are_fine(
    work: dict[str, Path],
) -> None:
    out = work["dir"] / "r.json"
    code, _, err = cli(
        "run", work["recipe"], "--simulate", work["scene"], "--out", out, "--images", work["dir"],
        "--quiet",
    )  # fmt: skip
    assert code == 1, err  # the empty scene has no chip
    assert json.loads(out.read_text())["chips"] == []


@pytest.mark.parametrize("kind", ["symlink", "fifo", "device", "directory link"])
def test_a_target_that_is_not_a_regular_file_is_refused(tmp_path: Path, kind: str) -> None:
    target = tmp_path / "report.json"
    victim = tmp_path / "victim.json"
    victim.write_text("keep me\n")
    if kind == "symlink":
        target.symlink_to(victim)
        what = "a symbolic link"
    elif kind == "fifo":
        os.mkfifo(target)
        what = "a FIFO"
    elif kind == "device":
        target = Path("/dev/null")
        what = "a character device"
    else:
        (tmp_path / "d").mkdir()
        target.symlink_to(tmp_path / "d")
        what = "a symbolic link"
    code, _, err = cli("run", RECIPE, "--simulate", EMPTY, "--out", target)
    assert code == 2, err
    if kind == "directory link":  # click's own check, which follows the link
        assert f"Invalid value for '--out': File '{target}' is a directory" in one_error(err)
        return
    assert one_error(err) == (
        f"flexinspect: error: --out: {target} is {what}, not a regular file; nothing is "
        "written over it; '--out -' writes to stdout"
    )
    assert victim.read_text() == "keep me\n"
    assert not stat.S_ISREG(os.lstat(target).st_mode)  # still what it was


def test_a_target_that_became_a_link_during_the_run_is_not_renamed_over(tmp_path: Path) -> None:
    target = tmp_path / "r.json"
    check_output_file(target, "--out")  # before the run: fine
    victim = tmp_path / "victim"
    victim.write_text("keep me\n")
    target.symlink_to(victim)  # meanwhile
    with pytest.raises(InputError, match=r"r\.json is a symbolic link, not a regular file"):
        write_atomic(target, "{}\n")
    assert target.is_symlink() and victim.read_text() == "keep me\n"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["r.json", "victim"]  # no temp left


def test_the_writability_check_creates_and_removes_a_file(tmp_path: Path) -> None:
    target = tmp_path / "sub" / "r.json"
    check_output_file(target, "--out")
    assert (tmp_path / "sub").is_dir() and list((tmp_path / "sub").iterdir()) == []
    # /proc takes no new file even for root, for whom os.access() says yes
    with pytest.raises(InputError, match=r"^--out: cannot write into /proc "):
        check_output_file(Path("/proc/flexinspect-report.json"), "--out")


def test_an_unusable_report_place_fails_before_the_run() -> None:
    code, _, err = cli("run", RECIPE, "--simulate", SMALL, "--out", "/proc/r.json")
    assert code == 2
    assert one_error(err).startswith("flexinspect: error: --out: cannot write into /proc ")
    assert "segmented" not in err


@pytest.mark.parametrize(("mask", "mode"), [(0o022, 0o644), (0o077, 0o600), (0o002, 0o664)])
def test_reports_get_the_usual_permissions(tmp_path: Path, mask: int, mode: int) -> None:
    old = os.umask(mask)
    try:
        assert umask_mode() == mode
        path = write_atomic(tmp_path / "r.json", "{}\n")
    finally:
        os.umask(old)
    assert stat.S_IMODE(path.stat().st_mode) == mode


def test_a_run_report_is_0644_under_the_default_umask(tmp_path: Path) -> None:
    old = os.umask(0o022)
    try:
        out = tmp_path / "r.json"
        code, _, err = cli("run", RECIPE, "--simulate", EMPTY, "--out", out, "--quiet")
    finally:
        os.umask(old)
    assert code == 1, err
    assert stat.S_IMODE(out.stat().st_mode) == 0o644


def test_out_dash_writes_the_report_to_stdout_and_the_rest_to_stderr() -> None:
    code, out, err = cli("run", RECIPE, "--simulate", SMALL, "--out", "-")
    assert code in (0, 1), err
    report = json.loads(out)  # stdout is the report and nothing else
    assert report["schema"] == "flexinspect-report/1"
    assert len(report["chips"]) == 3
    assert err.splitlines()[0].startswith("segmented 3 object(s)")
    s = report["summary"]
    assert err.splitlines()[-1] == (
        f"3 chip(s): {s['pass']} pass, {s['fail']} fail, {s['error']} error; "
        "report written to stdout"
    )
    assert "segmented" not in out


def _strict_json(text: str) -> Any:
    def refuse(name: str) -> Any:
        raise ValueError(f"not JSON: {name}")

    return json.loads(text, parse_constant=refuse)


def _report_with(value: float) -> Report:
    report = new_report(load_recipes([RECIPE]), Source(kind="simulate", path="x"))
    focus = FocusReport(
        window_px=(0, 0, 4, 4), z_mm=1.0, measure="m", search="s", acquisitions=3,
        curve=[(0.0, 1.0), (0.5, value)], travel_mm=1.0, reversals=0, confidence=value,
        focused=True,
    )  # fmt: skip
    chip = dict(
        id=1, family="soic-8", bbox_px=(0, 0, 4, 4), window_px=(0, 0, 4, 4),
        centroid_px=(2.0, 2.0), area_mm2=1.0, silhouette_mm=(1.0, 1.0), angle_deg=0.0,
        verdict="pass",
    )  # fmt: skip
    report.chips.append(ChipReport.model_validate({**chip, "focus": focus}))
    return report


@pytest.mark.parametrize("value", [math.nan, math.inf, -math.inf])
def test_a_non_finite_value_is_written_as_null_and_named(value: float) -> None:
    report = _report_with(value)
    data = _strict_json(report.to_json())
    focus = data["chips"][0]["focus"]
    assert focus["confidence"] is None and focus["curve"][1] == [0.5, None]
    assert data["message"] == (
        "non-finite value(s) written as null (a bug; please report it): "
        "chips[0].focus.curve[1][1], chips[0].focus.confidence"
    )
    assert report.message == data["message"]  # so the CLI prints it
    assert _strict_json(report.to_json())["message"] == data["message"]  # said once


finite_or_not = st.floats(allow_nan=True, allow_infinity=True)


@given(values=st.lists(finite_or_not, max_size=6), total=finite_or_not)
def test_a_report_is_always_json(values: list[float], total: float) -> None:
    report = _report_with(1.0)
    report.chips[0].durations_s = {f"d{i}": v for i, v in enumerate(values)}
    report.durations_s["total"] = total
    data = _strict_json(report.to_json())
    bad = [v for v in [*values, total] if not math.isfinite(v)]
    assert (data["message"] is not None) == bool(bad)
    for i, v in enumerate(values):
        assert data["chips"][0]["durations_s"][f"d{i}"] == (v if math.isfinite(v) else None)
    expected_total = total if math.isfinite(total) else None
    assert data["durations_s"]["total"] == expected_total


@pytest.mark.parametrize("link", ["symbolic", "hard"])
def test_a_picture_that_is_a_link_of_an_input_is_refused(work: dict[str, Path], link: str) -> None:
    images = work["dir"] / "img"
    images.mkdir()
    picture = images / "chip-2-focus.png"
    if link == "symbolic":
        picture.symlink_to(work["recipe"])
        said = f"{picture} leads to the recipe {work['recipe']}"
    else:
        os.link(work["recipe"], picture)
        said = f"{picture} is a hard link of the recipe {work['recipe']} (the same file)"
    code, _, err = cli(
        "run", work["recipe"], "--simulate", work["scene"], "--out", work["dir"] / "r.json",
        "--images", images,
    )  # fmt: skip
    assert code == 2
    assert one_error(err) == (
        f"flexinspect: error: --images: {said}; writing the picture would replace it"
    )
    assert work["recipe"].read_bytes() == RECIPE.read_bytes()


@given(
    hops=st.lists(st.sampled_from([".", "sub/..", "alias/..", "alias/../sub/.."]), max_size=4),
    via_alias=st.booleans(),
)
def test_any_spelling_of_an_input_is_the_input(
    tmp_path_factory: pytest.TempPathFactory, hops: list[str], via_alias: bool
) -> None:
    from flexinspect.fsio import InputPath, OutputPath, check_outputs

    root = tmp_path_factory.getbasetemp() / "spellings"
    if not root.exists():
        (root / "sub").mkdir(parents=True)
        (root / "alias").symlink_to(root / "sub")
        (root / "sub" / "recipe.yaml").write_text("family: x\n")
    inputs = [InputPath("recipe", root / "sub" / "recipe.yaml")]
    spelled = root.joinpath(*hops, "alias" if via_alias else "sub", "recipe.yaml")
    with pytest.raises(InputError, match=r"is the recipe .*; the report would replace it"):
        check_outputs([OutputPath("--out", spelled)], inputs)
    check_outputs([OutputPath("--out", spelled.with_name("report.json"))], inputs)  # fine
