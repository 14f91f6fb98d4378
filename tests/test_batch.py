"""``flexinspect replay``: many stacks in worker processes, a broken stack and a changed
recipe among good ones, goldens, JUnit read back with junitparser, the CSV read back.

One recording of a one-part simulated scene is made per module and copied: every copy
replays to the same report, so what differs is what the test changed.
"""

from __future__ import annotations

import csv
import json
import shutil
from pathlib import Path
from typing import Any

import pytest
from click.testing import CliRunner
from junitparser import Error, Failure, JUnitXml

from flexinspect.batch import CSV_COLUMNS, find_stacks
from flexinspect.cli import main
from flexinspect.errors import HardwareError, InputError
from flexinspect.report import Report
from tests.conftest import FIXTURES, ROOT

SCENE = """\
format: flexinspect-scene/1
name: one-soic
camera:
  image_size: [240, 200]
  pixel_size_mm: 0.06
  working_distance_mm: 150.0
  aperture_mm: 18.0
  blur_per_mm: 0.4
  blur_floor_px: 0.5
  defocus_layer_mm: 0.1
sensor: {gain: 1.0, black_level: 2, read_noise: 1.0, shot_noise: 0.05, bit_depth: 8, seed: 3}
stage: {travel_mm: [-2.0, 8.0], start_z_mm: 0.0}
illumination:
  layers:
    - {radius_mm: 20, height_mm: 150, leds: 12}
    - {radius_mm: 50, height_mm: 60, leds: 16}
    - {radius_mm: 60, height_mm: 20, leds: 24}
parts:
  - {id: soic, family: soic-8, x_mm: 0.5, y_mm: 0.3, rotation_deg: 3}
"""


def cli(*args: str) -> tuple[int, str, str]:
    result = CliRunner().invoke(main, list(args))
    return result.exit_code, result.stdout, result.stderr


@pytest.fixture(scope="module")
def tree(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """A directory of stacks: ``a``, ``sub/b`` (good), ``changed`` (its recipe file was
    edited after the recording), ``broken`` (its stack.yaml is not a stack)."""
    base = tmp_path_factory.mktemp("batch")
    scene = base / "one-soic.yaml"
    scene.write_text(SCENE)
    recipe = base / "recipes" / "soic-8.yaml"
    recipe.parent.mkdir()
    # Not the shipped file (another sha256): the recording's own path must be found.
    recipe.write_text((ROOT / "recipes" / "soic-8.yaml").read_text() + "# the test's copy\n")
    rec = base / "rec"
    code, _, err = cli(
        "record", str(recipe), "--simulate", str(scene), "--out", str(rec), "--quiet"
    )
    assert code == 0, err
    root = base / "tree"
    for name in ("a", "sub/b", "changed", "broken"):
        shutil.copytree(rec, root / name)
    edited = base / "edited" / "soic-8.yaml"
    edited.parent.mkdir()
    edited.write_text(recipe.read_text().replace("max_offset_mm: 0.1", "max_offset_mm: 0.12"))
    assert edited.read_text() != recipe.read_text()
    report = root / "changed" / "report.json"
    report.write_text(report.read_text().replace(str(recipe), str(edited)))
    (root / "broken" / "stack.yaml").write_text("format: flexinspect-stack/9\n")
    return {"base": base, "root": root, "recipe": recipe, "recorded": rec}


@pytest.fixture(scope="module")
def batch(tree: dict[str, Path]) -> dict[str, Any]:
    """One replay of the whole tree with two workers, JUnit and CSV."""
    out = tree["base"] / "out"
    junit = tree["base"] / "junit.xml"
    table = tree["base"] / "spc.csv"
    code, stdout, err = cli(
        "replay", str(tree["root"]), "--jobs", "2", "--out", str(out), "--junit", str(junit),
        "--csv", str(table),
    )  # fmt: skip
    summary = json.loads((out / "summary.json").read_text())
    return {"code": code, "stdout": stdout, "err": err, "out": out, "junit": junit,
            "csv": table, "summary": summary}  # fmt: skip


def test_every_stack_is_found_recursively_and_named_by_its_relative_path(
    tree: dict[str, Path],
) -> None:
    names = [r.rel.as_posix() for r in find_stacks([tree["root"]])]
    assert names == ["a", "broken", "changed", "sub/b"]
    assert [r.rel.as_posix() for r in find_stacks([tree["root"] / "a"])] == ["a"]


def test_a_broken_stack_and_a_changed_recipe_are_listed_the_others_done(
    batch: dict[str, Any], tree: dict[str, Path]
) -> None:
    assert batch["code"] == 1, batch["err"]
    stacks = {s["name"]: s for s in batch["summary"]["stacks"]}
    assert {k: v["status"] for k, v in stacks.items()} == {
        "a": "pass",
        "sub/b": "pass",
        "changed": "error",
        "broken": "error",
    }
    assert "recipe soic-8: no file with the sha256" in stacks["changed"]["error"]
    assert "edited/soic-8.yaml has sha256" in stacks["changed"]["error"]
    assert "flexinspect-stack/9" in stacks["broken"]["error"]
    recorded = Report.model_validate_json((tree["recorded"] / "report.json").read_text())
    for name in ("a", "sub/b"):
        report = Report.model_validate_json((batch["out"] / name / "report.json").read_text())
        assert report.source.kind == "replay"
        assert [(c.family, c.verdict) for c in report.chips] == [
            (c.family, c.verdict) for c in recorded.chips
        ]
        assert report.chips[0].replay is not None and report.chips[0].replay.nearest == 0
    assert not (batch["out"] / "changed").exists()
    lines = [ln for ln in batch["err"].splitlines() if ln.startswith("[")]
    assert len(lines) == 4 and all("/4] " in ln for ln in lines)
    assert batch["summary"]["totals"] == {
        "stacks": 4, "pass": 2, "fail": 0, "differs": 0, "error": 2, "chips": 2,
        "differences": 0,
    }  # fmt: skip
    assert batch["summary"]["exit_code"] == 1


def test_the_junit_xml_reads_back(batch: dict[str, Any]) -> None:
    xml = JUnitXml.fromfile(str(batch["junit"]))
    suites = {s.name: s for s in xml}
    assert set(suites) == {"a", "sub/b", "changed", "broken"}
    for name in ("a", "sub/b"):
        cases = list(suites[name])
        assert [c.name for c in cases] == ["chip 1 soic-8"]
        assert cases[0].is_passed
    for name in ("changed", "broken"):
        (case,) = list(suites[name])
        assert case.name == "replay"
        (result,) = case.result
        assert isinstance(result, Error)
    (changed,) = list(suites["changed"])
    assert "sha256" in changed.result[0].message
    assert xml.errors == 2 and xml.failures == 0 and xml.tests == 4


def test_the_csv_reads_back(batch: dict[str, Any]) -> None:
    with batch["csv"].open(newline="") as fh:
        rows = list(csv.DictReader(fh))
    assert rows and tuple(rows[0]) == CSV_COLUMNS
    assert {r["stack"] for r in rows} == {"a", "sub/b"}
    a = [r for r in rows if r["stack"] == "a"]
    widths = [r for r in a if r["characteristic"] == "lead_width"]
    assert len(widths) == 8 and {r["side"] for r in widths} == {"-v", "+v"}
    for r in a:
        if r["lower_limit"] and r["measured"]:
            inside = float(r["lower_limit"]) <= float(r["measured"]) <= float(r["upper_limit"])
            assert r["in_tolerance"] == str(inside).lower()
            assert float(r["deviation"]) == pytest.approx(
                float(r["measured"]) - float(r["nominal"]), abs=1e-5
            )
    (count,) = [r for r in a if r["characteristic"] == "lead_count"]
    assert (count["measured"], count["nominal"], count["unit"]) == ("8", "8", "leads")
    report = Report.model_validate_json((batch["out"] / "a" / "report.json").read_text())
    leads = report.chips[0].leads
    assert leads is not None and leads.width_mm.mean is not None
    mean = sum(float(r["measured"]) for r in widths) / len(widths)
    assert mean == pytest.approx(leads.width_mm.mean, rel=1e-4)


def test_goldens_written_equal_and_changed(tree: dict[str, Path]) -> None:
    golden = tree["base"] / "golden"
    out = tree["base"] / "out-golden"
    stack = str(tree["root"] / "a")
    code, _, err = cli(
        "replay", stack, "--jobs", "1", "--out", str(out), "--expect", str(golden),
        "--update-golden", "--quiet",
    )  # fmt: skip
    assert code == 0, err
    assert "1 golden report(s) changed" in err
    assert (golden / "a" / "report.json").is_file()

    code, _, err = cli("replay", stack, "--jobs", "1", "--out", str(out), "--expect", str(golden))
    assert code == 0, err
    assert "as its golden" in err

    path = golden / "a" / "report.json"
    data = json.loads(path.read_text())
    chip = data["chips"][0]
    chip["verdict"] = "fail"
    chip["leads"]["count"] = 7
    chip["focus"]["z_mm"] += 0.15  # the recipe's fine step is 0.2: tolerance 0.1
    data["started_at"] = "1999-01-01T00:00:00+00:00"  # volatile: never a difference
    data["durations_s"] = {"total": 1e6}
    path.write_text(json.dumps(data))
    junit = tree["base"] / "golden.xml"
    code, _, err = cli(
        "replay", stack, "--jobs", "1", "--out", str(out), "--expect", str(golden),
        "--junit", str(junit),
    )  # fmt: skip
    assert code == 1
    lines = [ln for ln in err.splitlines() if ln.startswith("flexinspect: a: chip 1:")]
    assert sorted(ln.split(": ")[3] for ln in lines) == ["focus z_mm", "lead count", "verdict"]
    assert "verdict: golden fail, now pass" in err
    summary = json.loads((out / "summary.json").read_text())
    (entry,) = summary["stacks"]
    assert entry["status"] == "differs"
    assert {d["characteristic"] for d in entry["differences"]} == {
        "verdict", "lead count", "focus z_mm",
    }  # fmt: skip
    (case,) = list(next(iter(JUnitXml.fromfile(str(junit)))))
    (failure,) = case.result
    assert isinstance(failure, Failure) and "lead count: golden 7, now 8" in failure.message

    (golden / "tolerances.yaml").write_text("z_mm: 0.5\n")  # z is no longer a difference
    code, _, err = cli(
        "replay", stack, "--jobs", "1", "--out", str(out), "--expect", str(golden),
        "--update-golden", "--quiet",
    )  # fmt: skip
    assert code == 0, err
    assert "1 golden report(s) changed" in err
    assert json.loads(path.read_text())["chips"][0]["verdict"] == "pass"


def test_a_tolerances_file_with_an_unknown_key_is_bad_input(tree: dict[str, Path]) -> None:
    golden = tree["base"] / "golden-bad"
    golden.mkdir()
    (golden / "tolerances.yaml").write_text("z_mm: 0.5\npich_mm: 0.01\n")
    code, _, err = cli(
        "replay", str(tree["root"] / "a"), "--out", str(tree["base"] / "o"), "--expect",
        str(golden),
    )  # fmt: skip
    assert code == 2
    assert err.startswith(f"flexinspect: error: {golden / 'tolerances.yaml'}:2:1: pich_mm")


@pytest.mark.parametrize(
    ("args", "expected"),
    [
        (["nowhere"], "nowhere: no such file or directory"),
        ([str(FIXTURES / "scenes")], "no stack.yaml below it"),
        (["{root}/a", "--update-golden"], "--update-golden: needs --expect"),
        (["{root}/a", "--out", "{root}/a/out"], "inside the stack"),
        (["{root}/a", "--expect", "{root}/nowhere"], "--expect: "),
    ],
)
def test_bad_input_is_exit_2_in_one_line(
    tree: dict[str, Path], args: list[str], expected: str
) -> None:
    args = [a.format(root=tree["root"]) for a in args]
    if "--out" not in args:
        args += ["--out", str(tree["base"] / "o2")]
    code, _, err = cli("replay", *args)
    assert code == 2, err
    assert len(err.splitlines()) == 1 and expected in err, err
    assert not (tree["root"] / "a" / "out").exists()


def test_find_stacks_refuses_two_stacks_of_one_name(tree: dict[str, Path]) -> None:
    other = tree["base"] / "elsewhere" / "a"
    other.parent.mkdir(exist_ok=True)
    if not other.exists():
        other.symlink_to(tree["root"] / "sub" / "b", target_is_directory=True)
    with pytest.raises(InputError, match="would be named a"):
        find_stacks([tree["root"] / "a", other])
    # The same stack named twice is replayed once.
    assert len(find_stacks([tree["root"] / "sub", tree["root"] / "sub" / "b"])) == 1


def test_recipes_override_the_recorded_ones_with_a_warning(tree: dict[str, Path]) -> None:
    out = tree["base"] / "out-override"
    edited = tree["base"] / "edited"
    code, _, err = cli(
        "replay", str(tree["root"] / "changed"), "--recipes", str(edited), "--jobs", "1",
        "--out", str(out), "--quiet",
    )  # fmt: skip
    assert code == 0, err
    report = Report.model_validate_json((out / "changed" / "report.json").read_text())
    assert [r.path for r in report.recipes] == [str(edited / "soic-8.yaml")]
    (warning,) = report.warnings
    assert "differs from the one the stack was recorded with" in warning


def test_an_internal_error_of_one_stack_is_exit_4_and_the_others_are_listed(
    tree: dict[str, Path], monkeypatch: pytest.MonkeyPatch
) -> None:
    import flexinspect.job

    def broken(_recipes: Any, _opener: Any, source: Any, *_a: Any, **_k: Any) -> Any:
        if source.path.endswith("/a"):
            raise RuntimeError("a bug")
        raise HardwareError("the camera went away")

    monkeypatch.setattr(flexinspect.job, "run_job", broken)
    out = tree["base"] / "out-bug"
    code, _, err = cli(
        "replay", str(tree["root"] / "a"), str(tree["root"] / "sub"), "--jobs", "1", "--out",
        str(out),
    )  # fmt: skip
    assert code == 4
    assert "[1/2] a: error: internal error: RuntimeError: a bug" in err
    assert "[2/2] b: error: the camera went away" in err
    summary = json.loads((out / "summary.json").read_text())
    assert [s["status"] for s in summary["stacks"]] == ["error", "error"]
    assert summary["exit_code"] == 4
