"""Pictures for people (flexinspect.overlay): the per-chip overlay and field.png.

The parts are drawn by the tests: a row of four bright leads above and below a dark gap
(the example of :func:`flexinspect.vision.leads.measure_leads`), with a lead left out
where a test wants one missing; the chips' reports are built by hand.
"""

from __future__ import annotations

from pathlib import Path
from types import SimpleNamespace
from typing import Any

import cv2
import numpy as np
import pytest

from flexinspect.errors import InputError
from flexinspect.job import run_job
from flexinspect.lightstate import LightState
from flexinspect.overlay import (
    GREEN,
    GREY,
    ORANGE,
    OVERLAY_SIDE,
    RED,
    YELLOW,
    ChipImageWriter,
    _missing_boxes,
    draw_field,
    draw_label,
    draw_overlay,
    lead_marks,
    overlay_scale,
)
from flexinspect.procedure import ChipArtifacts
from flexinspect.report import (
    ChipReport,
    Finding,
    FocusReport,
    LeadRef,
    LeadsReport,
    Report,
    SegmentationReport,
    Source,
    Stats,
    Tool,
)
from flexinspect.stack import StackWriter
from flexinspect.station.open import open_replay
from flexinspect.vision.leads import (
    LeadGeometry,
    LeadMeasurement,
    lead_mask,
    measure_leads,
    nominal_lead_boxes,
)
from tests.conftest import ROOT

RECIPES = [str(p) for p in sorted((ROOT / "recipes").glob("*.yaml"))]
GEOMETRY = LeadGeometry("dual", 4, 0.3, 0.1, 0.25, 1.2, 0.3)
PIXEL = 0.01
WINDOW = (0, 0, 200, 120)
SCALE = 2  # the whole factor that keeps the window's long side within 480 px


def lead_columns(k: int) -> tuple[int, int]:
    """First and last column of lead k (0..3) of a row."""
    return 45 + 30 * k, 54 + 30 * k


def part_image(leave_out: tuple[int, int] | None = None) -> np.ndarray:
    """Two rows of four 10 x 25 px leads; ``leave_out`` = (row 0 top / 1 bottom, k)."""
    img = np.full((120, 200), 12, np.uint8)
    for k in range(4):
        c0, c1 = lead_columns(k)
        for row, (r0, r1) in enumerate(((20, 45), (75, 100))):
            if (row, k) != leave_out:
                img[r0:r1, c0 : c1 + 1] = 200
    return img


def measured(img: np.ndarray) -> LeadMeasurement:
    return measure_leads(img, GEOMETRY, (94.5, 59.5), 90.0, PIXEL)


def chip_of(
    m: LeadMeasurement,
    verdict: str = "pass",
    failures: list[str] | None = None,
    notes: list[str] | None = None,
    findings: list[Finding] | None = None,
    **kw: Any,
) -> ChipReport:
    leads = LeadsReport(
        count=m.count,
        expected=8,
        per_side=m.per_side,
        pitch_mm=Stats.of(m.pitch_mm),
        width_mm=Stats.of([lead.width_mm for lead in m.leads]),
        length_mm=Stats.of([lead.length_mm for lead in m.leads]),
        leads=[],
        missing=[{"side": s, "position": i} for s, i in m.missing],
    )
    base: dict[str, Any] = {
        "id": 1,
        "family": "tiny-dual",
        "bbox_px": (40, 18, 120, 84),
        "window_px": WINDOW,
        "centroid_px": (94.5, 59.5),
        "centroid_mm": (0.945, 0.595),
        "area_mm2": 1.0,
        "silhouette_mm": (1.2, 0.8),
        "angle_deg": 90.0,
        "leads": leads,
        "verdict": verdict,
        "failures": failures or [],
        "notes": notes or [],
        "findings": findings or [],
    }
    base.update(kw)
    return ChipReport(**base)


def o(v: float) -> int:
    """A full-frame pixel coordinate (centres at integers) in the overlay."""
    return round((v + 0.5) * SCALE)


def share_of(img: np.ndarray, pts: list[tuple[int, int]], colour: tuple[int, int, int]) -> float:
    """The share of ``pts`` (x, y) with a pixel of ``colour`` within 2 px."""
    hits = 0
    for x, y in pts:
        patch = img[max(y - 2, 0) : y + 3, max(x - 2, 0) : x + 3].astype(int)
        hits += bool((np.abs(patch - np.array(colour)).max(axis=2) <= 40).any())
    return hits / len(pts)


def left_edge(k: int, row: int) -> list[tuple[int, int]]:
    """Points of the overlay along the left edge of lead k of a row (0 top, 1 bottom)."""
    c0, _ = lead_columns(k)
    r0, r1 = ((20, 44), (75, 99))[row]
    return [(o(c0 - 0.5), o(r)) for r in range(r0 + 3, r1 - 2)]


def test_leads_are_green_when_fine_red_when_a_failure_names_them_yellow_for_a_note() -> None:
    m = measured(part_image())
    assert m.count == 8 and m.missing == []
    by_place = {(lead.side, lead.index) for lead in m.leads}
    # the bottom row is the -v side (+v points up on the screen): pins 1..4 left to right
    assert by_place == {("-v", 1), ("-v", 2), ("-v", 3), ("-v", 4), ("+v", 5), ("+v", 6),
                        ("+v", 7), ("+v", 8)}  # fmt: skip
    chip = chip_of(
        m,
        "fail",
        findings=[
            Finding(
                check="width",
                severity="failure",
                lead=LeadRef(side="-v", index=2),
                message="lead -v2 width 0.600 mm outside 0.31 .. 0.51 mm",
            ),
            Finding(
                check="length",
                severity="note",
                lead=LeadRef(side="+v", index=8),
                message="lead +v8 length 0.3 mm outside 0.2 .. 0.26 mm",
            ),
            Finding(check="focus", severity="failure", message="not in focus"),
        ],
    )
    img = draw_overlay(part_image(), chip, m, geometry=GEOMETRY)
    assert share_of(img, left_edge(1, 1), RED) > 0.9  # -v2
    assert share_of(img, left_edge(1, 1), GREEN) < 0.1
    assert share_of(img, left_edge(0, 0), YELLOW) > 0.9  # +v8: the top row's left
    for k in (0, 2, 3):
        assert share_of(img, left_edge(k, 1), GREEN) > 0.9, k
    # the frame: red for fail
    assert tuple(img[1, img.shape[1] // 2]) == RED


def test_a_missing_lead_is_a_red_dashed_box_at_its_nominal_place() -> None:
    img = part_image(leave_out=(1, 2))  # -v3
    m = measured(img)
    assert m.missing == [("-v", 3)]
    chip = chip_of(m, "fail", failures=["lead -v3 missing"])
    pic = draw_overlay(img, chip, m, geometry=GEOMETRY)
    edge = left_edge(2, 1)
    red = share_of(pic, edge, RED)
    assert 0.35 < red < 0.95  # dashed: red along the edge, with gaps
    assert share_of(pic, edge, GREEN) == 0.0
    # where the lead would be, the picture is the dark stage, not a drawn box
    c0, c1 = lead_columns(2)
    inside = pic[o(80) : o(95), o(c0 + 2) : o(c1 - 2)]
    assert inside.max() < 60
    # the measurement's geometry is needed to place it: without it, nothing is drawn
    plain = draw_overlay(img, chip, m)
    assert share_of(plain, edge, RED) == 0.0


def test_without_findings_the_marks_come_from_the_sentences_and_the_missing_leads() -> None:
    m = measured(part_image(leave_out=(1, 2)))
    chip = chip_of(
        m,
        "fail",
        failures=[
            "lead -v3 missing",
            "pitch 1.144 mm between leads +v5 and +v6 outside 1.22 .. 1.32 mm",
        ],
        notes=["lead -v1 length 0.3 mm outside 0.2 .. 0.26 mm", "lead +v5 width 1 mm"],
    )
    assert lead_marks(chip) == {
        ("-v", 3): "failure",
        ("+v", 5): "failure",  # a failure outranks a note
        ("+v", 6): "failure",
        ("-v", 1): "note",
    }
    with_findings = chip_of(
        m,
        "fail",
        failures=["lead -v3 missing"],
        findings=[Finding(check="missing_lead", severity="failure",
                          lead=LeadRef(side="-v", index=3), message="lead -v3 missing")],
    )  # fmt: skip
    assert lead_marks(with_findings) == {("-v", 3): "failure"}


def test_a_label_is_readable_on_a_bright_lead() -> None:
    white = np.full((60, 120, 3), 255, np.uint8)
    draw_label(white, "+v8", (60.0, 30.0), GREEN)
    rows = np.flatnonzero((white != 255).any(axis=(1, 2)))
    cols = np.flatnonzero((white != 255).any(axis=(0, 2)))
    assert rows.min() < 30 < rows.max() and cols.min() < 60 < cols.max()
    assert len(rows) >= 10 and len(cols) >= 20
    box = white[rows.min() : rows.max() + 1, cols.min() : cols.max() + 1]
    dark = (box.max(axis=2) < 90).mean()
    assert dark > 0.6  # a dark box behind the text
    text = np.abs(box.astype(int) - np.array(GREEN)).max(axis=2) <= 40
    assert text.sum() >= 15  # and the text in its colour on it
    # a label pushed beyond a point in a direction lies wholly on that side of it
    img = np.full((80, 120, 3), 255, np.uint8)
    draw_label(img, "-v1", (60.0, 30.0), GREEN, away=np.array([0.0, 1.0]))
    changed = np.flatnonzero((img != 255).any(axis=(1, 2)))
    assert changed.min() > 30


def test_the_overlay_enlarges_by_whole_factors() -> None:
    assert [overlay_scale(w, 100) for w in (30, 100, 150, 200, 240, 241, 480)] == [
        4.0, 4.0, 3.0, 2.0, 2.0, 1.0, 1.0,
    ]  # fmt: skip
    assert overlay_scale(960, 100) == 0.5


@pytest.mark.parametrize(("w", "h"), [(1000, 800), (30, 20), (200, 120)])
def test_the_overlay_stays_small(w: int, h: int) -> None:
    img = np.full((h + 10, w + 10), 40, np.uint8)
    chip = ChipReport(
        id=3, family=None, bbox_px=(5, 5, w - 10, h - 10), window_px=(5, 5, w, h),
        centroid_px=(w / 2, h / 2), centroid_mm=(0.0, 0.0), area_mm2=1.0,
        silhouette_mm=(1.0, 1.0), angle_deg=0.0, verdict="error",
        failures=["a very long reason " * 20],
    )  # fmt: skip
    pic = draw_overlay(img, chip, None)
    picture_h = round(h * overlay_scale(w, h))
    assert max(pic.shape[1], picture_h) <= max(OVERLAY_SIDE, 360)
    assert pic.shape[1] >= 360  # wide enough for the panel's text
    panel = pic[picture_h:]
    assert panel.shape[0] > 16 * 3  # the long reason is wrapped onto several lines
    assert panel[:, -5:].max() == 0  # and nothing runs off the right edge


def field_report() -> tuple[np.ndarray, Report, dict[str, tuple[float, float]]]:
    """A backlight frame with five dark parts and a speck, and a report of them."""
    img = np.full((300, 400), 230, np.uint8)
    centres = {"pass": (60, 60), "fail": (200, 60), "error": (340, 60),
               "no recipe": (60, 200), "border": (385, 200)}  # fmt: skip
    chips = []
    for k, (what, (cx, cy)) in enumerate(centres.items(), start=1):
        img[cy - 20 : cy + 21, cx - 30 : cx + 31] = 20
        focus = FocusReport(window_px=(0, 0, 1, 1), z_mm=0.0, measure="m", search="s",
                            acquisitions=1, curve=[], travel_mm=0.0, reversals=0,
                            confidence=1.0, focused=what != "error")  # fmt: skip
        chips.append(
            ChipReport(
                id=k, family=None if what == "no recipe" else "fam",
                bbox_px=(cx - 30, cy - 20, 61, 41), window_px=(cx - 35, cy - 25, 71, 51),
                centroid_px=(float(cx), float(cy)), centroid_mm=(cx * 0.1, cy * 0.1),
                area_mm2=25.0, silhouette_mm=(6.1, 4.1), angle_deg=0.0,
                touches_border=what == "border", focus=focus,
                verdict={"pass": "pass", "fail": "fail"}.get(what, "error"),
            )
        )  # fmt: skip
    img[250:253, 250:253] = 20
    report = Report(
        tool=Tool(version="0"), recipes=[], source=Source(kind="replay", path="x"),
        started_at="now", chips=chips,
        segmentation=SegmentationReport(threshold=120.0, lights={}, z_mm=0.0, blobs=5,
            rejected=[{"bbox_px": [250, 250, 3, 3], "area_mm2": 0.09, "reason": "small"}]),
    )  # fmt: skip
    return img, report, {k: (float(x), float(y)) for k, (x, y) in centres.items()}


def test_the_field_numbers_every_chip_and_colours_it_by_verdict() -> None:
    img, report, centres = field_report()
    pic = draw_field(img, report, 0.1)
    scale = 960 / 400
    assert pic.shape[1] == 960 and pic.shape[0] == round(300 * scale) + 26  # + the legend

    def edge(cx: float, cy: float) -> list[tuple[int, int]]:  # the left side of the box
        return [(round((cx - 30.5 + 0.5) * scale), round((cy + d + 0.5) * scale))
                for d in range(-15, 16, 3)]  # fmt: skip

    colours = {"pass": GREEN, "fail": RED, "error": ORANGE, "no recipe": GREY, "border": GREY}
    for what, colour in colours.items():
        assert share_of(pic, edge(*centres[what]), colour) > 0.9, what
        others = [c for c in (GREEN, RED, ORANGE, GREY) if c != colour]
        assert all(share_of(pic, edge(*centres[what]), c) < 0.1 for c in others), what
    # the number sits on a dark label at the centre, in the chip's colour
    cx, cy = centres["fail"]
    label = pic[round((cy - 20) * scale) : round((cy + 2) * scale),
                round((cx - 10) * scale) : round((cx + 10) * scale)]  # fmt: skip
    assert (np.abs(label.astype(int) - np.array(RED)).max(axis=2) <= 40).sum() > 10
    # the rejected speck: a thin grey box
    assert share_of(pic, [(round(250 * scale), round(251 * scale))], GREY) == 1.0
    # the legend: one swatch per verdict
    legend = pic[-26:]
    for colour in (GREEN, RED, ORANGE, GREY):
        assert (np.abs(legend.astype(int) - np.array(colour)).max(axis=2) == 0).sum() >= 100


def test_the_writer_writes_the_overlay_and_the_field(tmp_path: Path) -> None:
    img = part_image(leave_out=(1, 2))
    m = measured(img)
    chip = chip_of(m, "fail", failures=["lead -v3 missing"])
    writer = ChipImageWriter(tmp_path / "img", pixel_size_mm=PIXEL)
    writer(ChipArtifacts(chip=chip, best_image=img, measurement=m))
    overlay = cv2.imread(chip.images["overlay"])
    assert overlay is not None and overlay.shape[1] == 400
    assert chip.images["window"].endswith("chip-1-window.png")
    field, report, _ = field_report()
    path = writer.write_field(field, report)
    assert path == tmp_path / "img" / "field.png"
    assert cv2.imread(str(path)) is not None
    assert writer.write_field(None, report) is None


def test_a_run_with_images_writes_field_png_and_numbers_in_reading_order(tmp_path: Path) -> None:
    # a recorded backlight frame: three parts no recipe fits, the right one of the top
    # row turned so that its corner rises above the left one, and one on the border
    big = np.full((300 * 4, 400 * 4), 220, np.uint8)
    for (cx, cy), angle in (((80, 80), 0.0), ((260, 84), 30.0), ((150, 220), 0.0)):
        box = cv2.boxPoints(((cx * 4 + 1.5, cy * 4 + 1.5), (60 * 4, 30 * 4), angle))
        cv2.fillPoly(big, [np.round(box).astype(np.int32)], 10)
    frame = cv2.resize(big, (400, 300), interpolation=cv2.INTER_AREA)
    frame[100:160, 370:400] = 10  # touches the border
    stack = tmp_path / "stack"
    with StackWriter(stack, pixel_size_mm=0.1) as w:
        w.add(frame, 0.0, LightState(backlight=100))
    result = run_job(
        RECIPES,
        lambda: open_replay(stack),
        Source(kind="replay", path=str(stack)),
        tmp_path / "r.json",
        images=tmp_path / "img",
    )
    chips = result.report.chips
    xs = [c.centroid_px[0] for c in chips]
    assert xs == pytest.approx([80, 260, 384.5, 150], abs=0.6)
    assert [c.id for c in chips] == [1, 2, 3, 4]
    for c in chips:
        assert c.centroid_mm == pytest.approx((c.centroid_px[0] * 0.1, c.centroid_px[1] * 0.1))
    assert chips[2].touches_border
    field = cv2.imread(str(tmp_path / "img" / "field.png"))
    assert field is not None and field.shape[1] == 960


def test_nominal_boxes_carry_the_names_the_measurement_uses() -> None:
    m = measured(part_image())
    boxes = nominal_lead_boxes(GEOMETRY, m.center_px, m.angle_deg, PIXEL)
    assert [(b.side, b.index) for b in boxes] == [(s, i) for s, i, _ in GEOMETRY.nominal_leads()]
    centres = {(b.side, b.index): np.array(b.center_px) for b in boxes}
    for lead in m.leads:
        assert np.hypot(*(np.array(lead.center_px) - centres[(lead.side, lead.index)])) < 0.5
    # each box is the lead's nominal rectangle: 10 px wide, 25 px long
    for b in boxes:
        c = np.array(b.corners_px)
        sides = sorted(float(np.hypot(*(c[i] - c[i - 1]))) for i in range(4))
        assert sides == pytest.approx([10, 10, 25, 25])
    # and lies where lead_mask marks the leads
    mask = lead_mask((120, 200), GEOMETRY, m.center_px, m.angle_deg, PIXEL, margin_px=0, axis="u")
    for b in boxes:
        x, y = np.round(b.center_px).astype(int)
        assert mask[y, x]


@pytest.mark.parametrize(("found_at", "expected_x"), [(1.35, 100 - 135), (1.85, 100 - 185)])
def test_a_missing_terminal_is_drawn_opposite_the_one_found(
    found_at: float, expected_x: float
) -> None:
    """A two-terminal part without a pitch: a terminal may end within the body (a chip)
    or beyond it (a capacitor); the missing one mirrors the one that was found."""
    geometry = LeadGeometry("two-terminal", 1, None, 1.6, 0.5, 3.2, 1.6)
    found = SimpleNamespace(side="+u", index=2, center_mm=(found_at, 0.0))
    m = SimpleNamespace(center_px=(100.0, 100.0), angle_deg=0.0, pixel_size_mm=0.01,
                        leads=[found], missing=[("-u", 1)])  # fmt: skip
    ((side, index, corners),) = _missing_boxes(m, geometry, [("-u", 1)])
    assert (side, index) == ("-u", 1)
    assert corners.mean(axis=0) == pytest.approx((expected_x, 100.0))


def test_a_picture_that_cannot_be_written_is_one_clear_error(tmp_path: Path) -> None:
    img = part_image()
    m = measured(img)
    directory = tmp_path / "img"
    writer = ChipImageWriter(directory, pixel_size_mm=PIXEL)
    directory.rmdir()  # gone in the middle of the run
    with pytest.raises(InputError) as info:
        writer(ChipArtifacts(chip=chip_of(m), best_image=img, measurement=m))
    assert str(info.value) == (
        f"--images: cannot write {directory / 'chip-1-window.png'} (No such file or directory)"
    )
    field, report, _ = field_report()
    with pytest.raises(InputError, match=r"^--images: cannot write .*field\.png$"):
        writer.write_field(field, report)
