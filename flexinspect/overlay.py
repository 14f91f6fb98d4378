"""Pictures for people: per chip the focused window, an overlay and the focus curve, and
for the run the whole field with every chip numbered and coloured by verdict.

The overlay (``chip-N-overlay.png``) shows the window under the chosen light state: each
measured lead boxed green when nothing is wrong with it, red when a failure names it,
yellow when only a note does; each lead the measurement missed as a red dashed box at
its nominal place; every lead named by side and pin on a dark label beside its tip. The
frame is coloured by verdict, and a panel below lists the verdict, the lead count, the
pitch, the width, the focused z and the failures.

The field (``field.png``) is the segmentation (backlight) frame with the silhouette
rectangle of every chip, its number (the report's ``id``) and its family, coloured by
verdict: green pass, red fail, orange error, grey not inspected (no recipe fits, or the
part touches the image border); blobs rejected by their area are thin grey boxes.
"""

from __future__ import annotations

import math
import re
from collections.abc import Iterable, Sequence
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from flexinspect.errors import InputError
from flexinspect.procedure import ChipArtifacts, lead_geometry
from flexinspect.recipe import LoadedRecipe
from flexinspect.report import ChipReport, Report
from flexinspect.stack import write_image
from flexinspect.vision.leads import LeadGeometry, nominal_lead_boxes

BGR = tuple[int, int, int]
GREEN: BGR = (60, 200, 60)
RED: BGR = (40, 40, 230)
ORANGE: BGR = (0, 140, 255)
YELLOW: BGR = (40, 220, 240)
GREY: BGR = (200, 200, 200)
WHITE: BGR = (235, 235, 235)
LABEL_BG: BGR = (20, 20, 20)

#: Largest side of the picture part of an overlay (px): small enough for a README.
OVERLAY_SIDE = 480
#: Largest side of ``field.png`` (px).
FIELD_SIDE = 960
FONT = cv2.FONT_HERSHEY_SIMPLEX

_LEAD_NAME = re.compile(r"\bleads? ([+-][uv])(\d+)(?: and ([+-][uv])(\d+))?")


def _to_bgr8(image: np.ndarray) -> np.ndarray:
    img = image.astype(np.float32)
    top = float(img.max()) or 1.0
    scale = 255.0 / (65535.0 if image.dtype == np.uint16 and top > 255 else 255.0)
    if image.dtype == np.uint16 and top <= 4095 and top > 255:
        scale = 255.0 / 4095.0
    return cv2.cvtColor(np.clip(img * scale, 0, 255).astype(np.uint8), cv2.COLOR_GRAY2BGR)


def verdict_colour(chip: ChipReport) -> BGR:
    """Green pass, red fail, orange error, grey not inspected (no recipe, border)."""
    if chip.family is None or chip.touches_border:
        return GREY
    return {"pass": GREEN, "fail": RED}.get(chip.verdict, ORANGE)


def verdict_word(chip: ChipReport) -> str:
    if chip.family is None or chip.touches_border:
        return "not inspected"
    return chip.verdict


def lead_marks(chip: ChipReport) -> dict[tuple[str, int], str]:
    """What the chip's findings say about each lead: ``"failure"`` or ``"note"``.

    From ``chip.findings`` (each finding's ``lead``) when the chip has findings; a chip
    without them (a report made before findings existed) is read from its missing leads
    and from the lead names in its failure and note sentences. A lead with both a
    failure and a note is a failure.
    """
    marks: dict[tuple[str, int], str] = {}

    def mark(key: tuple[str, int], severity: str) -> None:
        if marks.get(key) != "failure":
            marks[key] = severity

    if chip.findings:
        for finding in chip.findings:
            if finding.lead is not None:
                severity = "note" if finding.severity == "note" else "failure"
                mark((finding.lead.side, finding.lead.index), severity)
        return marks
    for severity, sentences in (("note", chip.notes), ("failure", chip.failures)):
        for sentence in sentences:
            for match in _LEAD_NAME.finditer(sentence):
                mark((match[1], int(match[2])), severity)
                if match[3]:
                    mark((match[3], int(match[4])), severity)
    if chip.leads is not None:
        for miss in chip.leads.missing:
            key = (str(miss["side"]), int(miss["position"]))
            marks.setdefault(key, "failure")
    return marks


def draw_label(
    img: np.ndarray,
    text: str,
    at: tuple[float, float],
    colour: BGR,
    *,
    scale: float = 0.4,
    away: np.ndarray | None = None,
) -> None:
    """``text`` on a dark box centred on ``at``, or, with the unit vector ``away``, just
    beyond ``at`` in that direction; kept inside the image. Readable on a bright lead
    as on the dark stage."""
    (tw, th), base = cv2.getTextSize(text, FONT, scale, 1)
    pad = 2
    cx, cy = at
    if away is not None:  # the box's half extent along ``away``, plus a gap
        reach = 0.5 * (abs(away[0]) * (tw + 2 * pad) + abs(away[1]) * (th + base + 2 * pad)) + 3
        cx, cy = cx + away[0] * reach, cy + away[1] * reach
    x0, y0 = cx - tw / 2 - pad, cy - (th + base) / 2 - pad
    x0 = max(min(round(x0), img.shape[1] - tw - 2 * pad - 1), 0)
    y0 = max(min(round(y0), img.shape[0] - th - base - 2 * pad - 1), 0)
    x1, y1 = x0 + tw + 2 * pad, y0 + th + base + 2 * pad
    patch = img[y0:y1, x0:x1]
    patch[:] = (0.25 * patch + 0.75 * np.array(LABEL_BG)).astype(np.uint8)
    cv2.putText(img, text, (x0 + pad, y0 + pad + th), FONT, scale, colour, 1, cv2.LINE_AA)


def _dashed(img: np.ndarray, pts: np.ndarray, colour: BGR, *, dash: float = 5.0) -> None:
    """A closed dashed polygon through ``pts`` (float (x, y), n x 2)."""
    for a, b in zip(pts, np.roll(pts, -1, axis=0), strict=True):
        length = float(np.hypot(*(b - a)))
        n = max(int(length // dash), 1)
        for k in range(0, n, 2):
            p = a + (b - a) * (k / n)
            q = a + (b - a) * (min(k + 1, n) / n)
            cv2.line(img, tuple(np.round(p).astype(int)), tuple(np.round(q).astype(int)),
                     colour, 1, cv2.LINE_AA)  # fmt: skip


def _outward(side: str, angle_deg: float) -> np.ndarray:
    """Unit vector (image x, y) pointing away from the part on ``side`` (part frame of
    :mod:`flexinspect.vision.leads`: +u along ``angle_deg``, +v a quarter turn
    counter-clockwise on the screen)."""
    t = math.radians(angle_deg)
    u, v = np.array([math.cos(t), math.sin(t)]), np.array([math.sin(t), -math.cos(t)])
    return {"-v": -v, "+v": v, "-u": -u, "+u": u}[side]


def _missing_boxes(
    measurement: Any, geometry: LeadGeometry, missing: Iterable[tuple[str, int]]
) -> list[tuple[str, int, np.ndarray]]:
    """The nominal rectangle (corners, full-frame px) of each missing lead.

    A two-terminal part without a pitch has two candidate places per terminal; the one
    mirroring the terminal that was found is taken (else the one within the body)."""
    boxes = nominal_lead_boxes(
        geometry, measurement.center_px, measurement.angle_deg, measurement.pixel_size_mm
    )
    found = [abs(float(lead.center_mm[0])) for lead in measurement.leads]
    c = np.asarray(measurement.center_px, dtype=float)
    out = []
    for side, index in missing:
        cands = [b for b in boxes if b.side == side and b.index == index]
        if not cands:
            continue
        best = cands[0]
        if len(cands) > 1 and found:
            ps = float(measurement.pixel_size_mm)
            best = min(
                cands,
                key=lambda b: abs(float(np.hypot(*(np.asarray(b.center_px) - c))) * ps - found[0]),
            )
        out.append((side, index, np.asarray(best.corners_px, dtype=float)))
    return out


def overlay_scale(w: int, h: int, max_side: int = OVERLAY_SIDE) -> float:
    """How much an overlay enlarges a w x h window: the largest whole factor (at most 4)
    that keeps its longer side within ``max_side``, so that every pixel is a square;
    a window larger than ``max_side`` is shrunk to it."""
    fit = max_side / max(w, h, 1)
    return float(min(4, int(fit))) if fit >= 1 else fit


def draw_overlay(
    image: np.ndarray,
    chip: ChipReport,
    measurement: Any,
    *,
    geometry: LeadGeometry | None = None,
    max_side: int = OVERLAY_SIDE,
) -> np.ndarray:
    """The chip's window from ``image`` (full frame) with its findings drawn on it.

    Each measured lead is boxed (its measured centre, width and length, turned with the
    part), green when no finding names it, red when a failure does, yellow when only a
    note does; with ``geometry``, each missing lead is a red dashed box at its nominal
    place (from the measured pose). Every lead is named by side and pin on a dark label
    beyond its tip. The window is enlarged by :func:`overlay_scale` (at most
    ``max_side`` pixels on its longer side); below it a panel lists the verdict, the
    lead count, the pitch, the width, the focus and the failures. The frame is green
    for pass, red for fail, orange for error.
    """
    x, y, w, h = chip.window_px
    bgr = _to_bgr8(image[y : y + h, x : x + w])
    scale = overlay_scale(w, h, max_side)
    size = (max(round(w * scale), 1), max(round(h * scale), 1))
    interpolation = cv2.INTER_NEAREST if scale >= 1 else cv2.INTER_AREA
    bgr = cv2.resize(bgr, size, interpolation=interpolation)
    colour = verdict_colour(chip)
    marks = lead_marks(chip)
    tint = {"failure": RED, "note": YELLOW}

    def px(p: Any) -> np.ndarray:
        """Full-frame pixel coordinates (centres at integers) to the scaled window's."""
        q = np.asarray(p, dtype=float)
        return (q - np.array([x, y]) + 0.5) * scale

    labels: list[tuple[str, np.ndarray, np.ndarray, BGR]] = []
    if measurement is not None:
        angle = float(measurement.angle_deg)  # the part's u axis
        for lead in [*measurement.leads, *measurement.extra]:
            along_u = str(lead.side).endswith("u")
            length, width = float(lead.length_px) * scale, float(lead.width_px) * scale
            box_size = (length, width) if along_u else (width, length)
            centre = px(lead.center_px)
            box = cv2.boxPoints(((float(centre[0]), float(centre[1])), box_size, angle))
            if lead.index is None:
                lead_colour, name = RED, f"{lead.side}?"  # an extra lead
            else:
                lead_colour = tint.get(marks.get((lead.side, lead.index), ""), GREEN)
                name = f"{lead.side}{lead.index}"
            cv2.polylines(bgr, [np.round(box).astype(np.int32)], True, lead_colour, 2, cv2.LINE_AA)
            out = _outward(lead.side, angle)
            labels.append((name, centre + out * 0.5 * length, out, lead_colour))
        if geometry is not None:
            missing = [(str(m[0]), int(m[1])) for m in measurement.missing]
            for side, index, corners in _missing_boxes(measurement, geometry, missing):
                pts = px(corners)
                _dashed(bgr, pts, RED)
                centre = pts.mean(axis=0)
                reach = 0.5 * (geometry.lead_length_mm / measurement.pixel_size_mm) * scale
                out = _outward(side, float(measurement.angle_deg))
                labels.append((f"{side}{index}", centre + out * reach, out, RED))
    for text, at, out, lead_colour in labels:
        draw_label(bgr, text, (float(at[0]), float(at[1])), lead_colour, away=out)
    cv2.rectangle(bgr, (0, 0), (bgr.shape[1] - 1, bgr.shape[0] - 1), colour, 3)
    return _with_panel(bgr, _panel_lines(chip), colour)


def _panel_lines(chip: ChipReport) -> list[str]:
    lines = [f"#{chip.id} {chip.family or 'no recipe'}: {verdict_word(chip).upper()}"]
    facts = []
    if chip.leads is not None:
        facts.append(f"leads {chip.leads.count}/{chip.leads.expected}")
        if chip.leads.pitch_mm.mean is not None and chip.leads.pitch_mm.n > 1:
            facts.append(
                f"pitch {chip.leads.pitch_mm.mean:.3f} mm (sd {chip.leads.pitch_mm.std:.3f})"
            )
        if chip.leads.width_mm.mean is not None:
            facts.append(f"width {chip.leads.width_mm.mean:.3f} mm")
    if chip.focus is not None:
        facts.append(f"z {chip.focus.z_mm:.3f} mm")
    if facts:
        lines.append(", ".join(facts))
    lines += chip.failures[:6]
    if len(chip.failures) > 6:
        lines.append(f"(+{len(chip.failures) - 6} more in the report)")
    return lines


def _wrap(text: str, width_px: int, scale: float) -> list[str]:
    """``text`` cut into lines no wider than ``width_px`` in :data:`FONT`: after its
    commas where it can, else at spaces; lines after the first are indented."""
    words: list[str] = []
    for chunk in re.split(r"(?<=,) ", text):
        if cv2.getTextSize(chunk, FONT, scale, 1)[0][0] <= width_px - 16:
            words.append(chunk)
        else:
            words += chunk.split(" ")
    out: list[str] = []
    line = ""
    for word in words:
        trial = f"{line} {word}" if line else word
        if line and cv2.getTextSize(trial, FONT, scale, 1)[0][0] > width_px:
            out.append(line)
            line = "  " + word
        else:
            line = trial
    out.append(line)
    return out


def _with_panel(
    picture: np.ndarray, lines: Sequence[str], colour: BGR, *, min_width: int = 360
) -> np.ndarray:
    """``picture`` above a dark panel of text lines (the first in ``colour``)."""
    scale, step = 0.42, 16
    width = max(picture.shape[1], min_width)
    rows: list[tuple[str, BGR]] = []
    for i, text in enumerate(lines):
        rows += [(part, colour if i == 0 else WHITE) for part in _wrap(text, width - 12, scale)]
    panel = np.zeros((step * len(rows) + 10, width, 3), np.uint8)
    for i, (text, text_colour) in enumerate(rows):
        cv2.putText(panel, text, (6, 16 + step * i), FONT, scale, text_colour, 1, cv2.LINE_AA)
    canvas = np.zeros((picture.shape[0] + panel.shape[0], width, 3), np.uint8)
    left = (width - picture.shape[1]) // 2
    canvas[: picture.shape[0], left : left + picture.shape[1]] = picture
    canvas[picture.shape[0] :] = panel
    return canvas


def draw_field(
    image: np.ndarray, report: Report, pixel_size_mm: float, *, max_side: int = FIELD_SIDE
) -> np.ndarray:
    """The whole field: ``image`` (the segmentation frame, full size) with every chip of
    ``report`` outlined by its silhouette rectangle, numbered by its ``id`` and coloured
    by :func:`verdict_colour`, blobs rejected by area in thin grey, and a legend with
    the counts below."""
    img = np.asarray(image)
    rows, cols = img.shape[:2]
    scale = min(4.0, max_side / max(rows, cols))
    size = (max(round(cols * scale), 1), max(round(rows * scale), 1))
    interpolation = cv2.INTER_AREA if scale < 1 else cv2.INTER_LINEAR
    # dimmed, so that the colours stand out on the glowing stage, and in 64 grey levels,
    # which the eye does not tell from 128 and which halve the PNG
    dimmed = cv2.resize(_to_bgr8(img), size, interpolation=interpolation) // 2
    bgr = np.ascontiguousarray((dimmed // 2) * 2)

    def px(p: Any) -> np.ndarray:
        return (np.asarray(p, dtype=float) + 0.5) * scale

    if report.segmentation is not None:
        for rejected in report.segmentation.rejected:
            bx, by, bw, bh = rejected["bbox_px"]
            p0 = np.round(px((bx - 0.5, by - 0.5))).astype(int)
            p1 = np.round(px((bx + bw - 0.5, by + bh - 0.5))).astype(int)
            cv2.rectangle(bgr, tuple(p0), tuple(p1), GREY, 1)
    for chip in report.chips:
        colour = verdict_colour(chip)
        length, width = (v / pixel_size_mm * scale for v in chip.silhouette_mm)
        centre = px(chip.centroid_px)
        box = cv2.boxPoints(((float(centre[0]), float(centre[1])), (length, width), chip.angle_deg))
        cv2.polylines(bgr, [np.round(box).astype(np.int32)], True, colour, 2, cv2.LINE_AA)
        draw_label(bgr, str(chip.id), (float(centre[0]), float(centre[1]) - 8), colour, scale=0.6)
        draw_label(bgr, chip.family or "no recipe", (float(centre[0]), float(centre[1]) + 12),
               colour, scale=0.4)  # fmt: skip
    return _with_legend(bgr, report)


def _with_legend(picture: np.ndarray, report: Report) -> np.ndarray:
    counts: dict[str, int] = {"pass": 0, "fail": 0, "error": 0, "not inspected": 0}
    for chip in report.chips:
        counts[verdict_word(chip)] += 1
    entries = [(GREEN, "pass"), (RED, "fail"), (ORANGE, "error"), (GREY, "not inspected")]
    legend = np.zeros((26, picture.shape[1], 3), np.uint8)
    x = 8
    for colour, word in entries:
        text = f"{word} {counts[word]}"
        cv2.rectangle(legend, (x, 8), (x + 10, 18), colour, -1)
        cv2.putText(legend, text, (x + 15, 18), FONT, 0.42, WHITE, 1, cv2.LINE_AA)
        x += 15 + cv2.getTextSize(text, FONT, 0.42, 1)[0][0] + 16
    if report.segmentation is not None and report.segmentation.rejected:
        text = f"rejected by area {len(report.segmentation.rejected)}"
        cv2.rectangle(legend, (x, 8), (x + 10, 18), GREY, 1)
        cv2.putText(legend, text, (x + 15, 18), FONT, 0.42, WHITE, 1, cv2.LINE_AA)
    return np.vstack([picture, legend])


def plot_focus_curve(
    curve: list[tuple[float, float]], z_best: float, out: Path, title: str
) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(5.0, 3.2), dpi=100)
    if curve:
        top = max(f for _, f in curve) or 1.0
        ordered = sorted(curve)
        ax.plot([z for z, _ in ordered], [f / top for _, f in ordered], "o-", ms=3, lw=0.8,
                label="measured (numbers: visiting order)")  # fmt: skip
        for i, (z, f) in enumerate(curve):
            ax.annotate(
                str(i + 1), (z, f / top), fontsize=6, xytext=(2, 2), textcoords="offset points"
            )
    ax.axvline(z_best, color="tab:red", lw=1, label=f"best z = {z_best:.3f} mm")
    ax.set_xlabel("camera z (mm)")
    ax.set_ylabel("focus measure / max")
    ax.set_title(title, fontsize=9)
    ax.legend(fontsize=7)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(out)
    plt.close(fig)


def _write_png(path: Path, picture: np.ndarray) -> None:
    if not cv2.imwrite(str(path), picture, [cv2.IMWRITE_PNG_COMPRESSION, 3]):
        raise InputError(f"--images: cannot write {path}")


class ChipImageWriter:
    """Writes ``chip-<id>-window.png``, ``chip-<id>-overlay.png`` and
    ``chip-<id>-focus.png`` into a directory, and records them in the chip's report; at
    the end of the run :meth:`write_field` writes ``field.png``."""

    def __init__(
        self,
        directory: Path,
        *,
        pixel_size_mm: float,
        recipes: Sequence[LoadedRecipe] = (),
    ) -> None:
        self.directory = directory
        self.pixel_size_mm = pixel_size_mm
        self._recipes = {r.family: r.recipe for r in recipes}
        try:
            directory.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise InputError(
                f"--images: cannot create {directory} ({exc.strerror or exc})"
            ) from None

    def __call__(self, art: ChipArtifacts) -> None:
        try:
            self._write_chip(art)
        except OSError as exc:
            where = exc.filename or self.directory
            raise InputError(f"--images: cannot write {where} ({exc.strerror or exc})") from None

    def _write_chip(self, art: ChipArtifacts) -> None:
        chip = art.chip
        stem = f"chip-{chip.id}"
        if art.best_image is not None:
            x, y, w, h = chip.window_px
            window = np.ascontiguousarray(art.best_image[y : y + h, x : x + w])
            path = self.directory / f"{stem}-window.png"
            write_image(path, window)
            chip.images["window"] = str(path)
            recipe = self._recipes.get(chip.family or "")
            geometry = lead_geometry(recipe) if recipe is not None else None
            overlay = draw_overlay(art.best_image, chip, art.measurement, geometry=geometry)
            path = self.directory / f"{stem}-overlay.png"
            _write_png(path, overlay)
            chip.images["overlay"] = str(path)
        if chip.focus is not None:
            path = self.directory / f"{stem}-focus.png"
            plot_focus_curve(
                chip.focus.curve, chip.focus.z_mm, path, f"chip {chip.id} {chip.family}"
            )
            chip.images["focus_curve"] = str(path)

    def write_field(self, image: np.ndarray | None, report: Report) -> Path | None:
        """Write ``field.png`` from the segmentation frame and the report's chips (None
        when there is no frame)."""
        if image is None:
            return None
        path = self.directory / "field.png"
        _write_png(path, draw_field(image, report, self.pixel_size_mm))
        return path
