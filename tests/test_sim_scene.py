"""Scene files and the part library: validation, errors that point at the place."""

from __future__ import annotations

from pathlib import Path

import pytest

from flexinspect.errors import InputError
from flexinspect.sim.geometry import build_part
from flexinspect.sim.parts import CanFamily, ChipFamily, GullWingFamily, default_library
from flexinspect.sim.scene import envelope_half_extents, lead_count, load_scene, scene_json_schema

ROOT = Path(__file__).resolve().parent.parent
SCENES = ROOT / "fixtures" / "scenes"

BASE = """\
name: t
camera:
  image_size: [200, 150]
  pixel_size_mm: 0.1
parts:
  - family: soic-8
    x_mm: -4.0
    y_mm: 0.0
  - family: chip-1206
    x_mm: 4.0
    y_mm: 1.0
"""


def write(tmp_path: Path, text: str) -> Path:
    path = tmp_path / "scene.yaml"
    path.write_text(text, encoding="utf-8")
    return path


def error_of(tmp_path: Path, text: str) -> str:
    path = write(tmp_path, text)
    with pytest.raises(InputError) as info:
        load_scene(path)
    message = str(info.value)
    assert "\n" not in message
    return message.replace(str(path), "scene.yaml")


def test_fixture_scenes_load() -> None:
    for path in sorted(SCENES.glob("*.yaml")):
        scene, _ = load_scene(path)
        assert scene.parts or path.name == "inspect-empty.yaml"


def test_library_has_the_nominal_dimensions() -> None:
    lib = default_library()
    soic = lib.families["soic-8"]
    assert isinstance(soic, GullWingFamily)
    assert (soic.body.length_mm, soic.body.width_mm, soic.body.height_mm) == (4.90, 3.90, 1.50)
    assert (soic.leads.per_side, soic.leads.pitch_mm) == (4, 1.27)
    assert (soic.leads.width_mm, soic.leads.span_mm) == (0.41, 6.00)
    chip = lib.families["chip-1206"]
    assert isinstance(chip, ChipFamily)
    assert (chip.body.length_mm, chip.body.width_mm, chip.body.height_mm) == (3.20, 1.60, 0.55)
    assert chip.terminals.length_mm == 0.50
    cap = lib.families["alcap-6.3"]
    assert isinstance(cap, CanFamily)
    assert (cap.base.size_mm, cap.can.diameter_mm, cap.can.top_mm) == (6.6, 6.3, 5.4)
    assert (cap.terminals.width_mm, cap.terminals.protrusion_mm) == (0.65, 1.0)


def test_a_family_is_data_soic14_from_the_library_and_a_scene(tmp_path: Path) -> None:
    soic14 = default_library().families["soic-14"]
    geom = build_part("soic-14", soic14)
    assert lead_count(soic14) == 14 and len(geom.leads) == 14
    # A new family declared in a scene file, no code.
    text = BASE.replace(
        "parts:",
        """families:
  sop-4:
    kind: gull-wing-dual
    body: {length_mm: 2.6, width_mm: 4.4, height_mm: 2.0}
    leads: {per_side: 2, pitch_mm: 1.27, width_mm: 0.4, span_mm: 7.0,
            shoulder_height_mm: 1.0, shoulder_mm: 0.3, bend_mm: 0.4}
parts:
  - {family: sop-4, x_mm: 0.0, y_mm: -4.0}""",
    )
    scene, _ = load_scene(write(tmp_path, text))
    assert scene.library().families["sop-4"].kind == "gull-wing-dual"


def test_envelope_holds_the_leads() -> None:
    soic = default_library().families["soic-8"]
    assert envelope_half_extents(soic) == (2.45, 3.0)
    cap = default_library().families["alcap-6.3"]
    assert envelope_half_extents(cap) == (4.3, 3.3)


def test_unknown_family_names_file_line_and_field(tmp_path: Path) -> None:
    msg = error_of(tmp_path, BASE.replace("family: chip-1206", "family: chip-0805"))
    assert msg.startswith("scene.yaml:9:5: parts[1].family: unknown family 'chip-0805'")
    assert "soic-8" in msg


def test_overlapping_parts(tmp_path: Path) -> None:
    msg = error_of(tmp_path, BASE.replace("x_mm: 4.0", "x_mm: -2.0"))
    assert msg == "scene.yaml:10:5: parts[1].x_mm: part 1 (chip-1206) overlaps part 0 (soic-8)"


def test_part_outside_the_field_of_view(tmp_path: Path) -> None:
    msg = error_of(tmp_path, BASE.replace("x_mm: 4.0", "x_mm: 9.5"))
    assert msg.startswith("scene.yaml:10:5: parts[1].x_mm: part 1 (chip-1206) reaches outside")


def test_impossible_optics(tmp_path: Path) -> None:
    text = BASE.replace("  pixel_size_mm: 0.1\n", "  pixel_size_mm: 0.1\n  aperture_mm: 200\n")
    msg = error_of(tmp_path, text)
    assert msg.startswith("scene.yaml:5:3: camera.aperture_mm: must be smaller than")
    text = BASE.replace(
        "parts:",
        "illumination:\n  layers:\n    - {radius_mm: 20, height_mm: 1.0}\nparts:",
    )
    msg = error_of(tmp_path, text)
    assert msg.startswith("scene.yaml:7:23: illumination.layers[0].height_mm: the ring must be")


def test_validation_error_points_at_the_value(tmp_path: Path) -> None:
    msg = error_of(tmp_path, BASE.replace("pixel_size_mm: 0.1", "pixel_size_mm: -0.1"))
    assert msg.startswith("scene.yaml:4:3: camera.pixel_size_mm: Input should be greater than 0")
    msg = error_of(tmp_path, BASE.replace("    y_mm: 1.0", "    y_mm: 1.0\n    colour: red"))
    assert msg.startswith("scene.yaml:12:5: parts[1].colour: unknown key")


def test_defect_on_a_lead_the_part_lacks(tmp_path: Path) -> None:
    text = BASE.replace(
        "    y_mm: 0.0\n", "    y_mm: 0.0\n    defects: [{kind: missing_lead, lead: 9}]\n"
    )
    msg = error_of(tmp_path, text)
    assert "parts[0].defects[0].lead: soic-8 has 8 leads (got lead 9)" in msg


def test_schema_describes_the_scene() -> None:
    schema = scene_json_schema()
    assert schema["$id"] == "flexinspect-scene/1"
    assert {"camera", "sensor", "stage", "illumination", "parts"} <= set(schema["properties"])
