"""The tray scenes (tools/make_tray_scene.py) and parts at the field's edges and corners.

The committed tray scenes are what the generator makes; its trays are valid scenes for
any seed, with the outer parts at the field's edges. On a small station scaled from the
tray's (its corners see the tray corners' light), defect-free parts in the corners pass
and parts with a missing lead still fail.
"""

from __future__ import annotations

import importlib.util
import math
import sys
from pathlib import Path
from types import ModuleType
from typing import Any

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from flexinspect.job import run_job
from flexinspect.report import Report, Source
from flexinspect.sim.scene import footprint_corners, parse_scene
from flexinspect.station.open import open_simulated
from tests.conftest import FIXTURES, ROOT

RECIPES = [str(p) for p in sorted((ROOT / "recipes").glob("*.yaml"))]


def _generator() -> ModuleType:
    spec = importlib.util.spec_from_file_location(
        "make_tray_scene", ROOT / "tools" / "make_tray_scene.py"
    )
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    sys.modules.setdefault("make_tray_scene", module)  # its dataclasses look it up
    spec.loader.exec_module(module)
    return module


GEN = _generator()


def test_the_committed_scenes_are_what_the_generator_makes() -> None:
    for name, text in GEN.committed().items():
        assert (FIXTURES / "scenes" / name).read_text() == text, name


@settings(max_examples=20, deadline=None)
@given(rows=st.integers(2, 6), cols=st.integers(2, 6), seed=st.integers(0, 2**31 - 1))
def test_a_tray_is_a_valid_scene_with_parts_at_the_edges(rows: int, cols: int, seed: int) -> None:
    text = GEN.tray_yaml(rows, cols, seed, "t")
    scene, _ = parse_scene(text, "t.yaml")  # no overlap, every part within the field
    assert len(scene.parts) == rows * cols
    assert {p.family for p in scene.parts} == set(GEN.FAMILIES) or rows * cols < 3
    x0, x1, y0, y1 = scene.camera.field_mm
    lib = scene.library()
    gaps = []
    for part in scene.parts:
        corners = footprint_corners(lib.families[part.family], part)
        gaps.append(
            min(
                min(c[0] for c in corners) - x0,
                x1 - max(c[0] for c in corners),
                min(c[1] for c in corners) - y0,
                y1 - max(c[1] for c in corners),
            )
        )
    lo, hi = GEN.EDGE_MARGIN_MM
    # every part of an outer cell ends 0.4 .. 1.0 mm from the border; none touches it
    # (the scene file gives positions to 0.001 mm: a gap may miss its range by 0.0005)
    outer = [g for g in gaps if g <= hi + 1e-3]
    assert len(outer) == 2 * rows + 2 * cols - 4
    assert min(gaps) >= lo - 1e-3
    assert GEN.tray_yaml(rows, cols, seed, "t") == text  # seeded


def test_the_shallow_scene_has_the_issues_depth_of_field() -> None:
    scene, _ = parse_scene((FIXTURES / "scenes" / "shallow-dof.yaml").read_text(), "s.yaml")
    sigma = scene.camera.blur_per_mm_value * 1.5 / 4  # sigma of the pillbox, mm
    assert sigma == pytest.approx(0.27, rel=1e-6)
    assert scene.stage.start_z_mm == -1.5
    families = sorted(p.family for p in scene.parts)
    assert families == ["alcap-6.3", "chip-1206"] + ["soic-8"] * 4


CORNERS = [("a", "chip-1206", 0.0), ("b", "chip-1206", 2.0), ("c", "soic-8", 1.5),
           ("d", "chip-1206", 178.0)]  # fmt: skip


def _run(tmp: Path, text: str) -> Report:
    scene = tmp / "edge.yaml"
    scene.write_text(text)
    result = run_job(
        RECIPES, lambda: open_simulated(scene), Source(kind="simulate", path=str(scene)),
        tmp / "r.json",
    )  # fmt: skip
    return result.report


def _by_place(report: Report, text: str) -> dict[str, Any]:
    scene, _ = parse_scene(text, "edge.yaml")
    p = scene.camera.pixel_size_mm
    w, h = scene.camera.image_size
    out = {}
    for part in scene.parts:
        col = part.x_mm / p + (w - 1) / 2
        row = -part.y_mm / p + (h - 1) / 2
        out[str(part.id)] = min(
            report.chips, key=lambda c: math.hypot(c.centroid_px[0] - col, c.centroid_px[1] - row)
        )
    return out


@pytest.mark.slow
def test_defect_free_parts_in_the_corners_pass(tmp_path: Path) -> None:
    """Terminations at the corners are barely brighter than the chip's white body (the
    1206s failed with a 'missing' termination before the lead measurement adapted to
    the local contrast)."""
    text = GEN.edge_yaml(CORNERS)
    report = _run(tmp_path, text)
    chips = _by_place(report, text)
    for pid, chip in chips.items():
        assert chip.verdict == "pass", (pid, chip.failures)


@pytest.mark.slow
def test_a_missing_lead_in_a_corner_still_fails(tmp_path: Path) -> None:
    text = GEN.edge_yaml(CORNERS, missing={"a": 1, "b": 2, "c": 3, "d": 1})
    report = _run(tmp_path, text)
    chips = _by_place(report, text)
    for pid, chip in chips.items():
        assert chip.verdict == "fail", pid
        assert any("missing" in f for f in chip.failures), (pid, chip.failures)
        assert chip.leads is not None and chip.leads.count == chip.leads.expected - 1


@pytest.mark.slow
def test_a_turned_chip_in_the_top_right_corner_passes(tmp_path: Path) -> None:
    """Turned a quarter turn in the top-right corner, a 1206 is lit far less on one side
    across its width: a cross profile's half level would cut its termination to a fifth
    of its width (and turn the pose by 12 degrees)."""
    text = GEN.edge_yaml([("a", "chip-1206", 0.0), ("b", "chip-1206", 92.0)])
    report = _run(tmp_path, text)
    assert _by_place(report, text)["b"].verdict == "pass"
