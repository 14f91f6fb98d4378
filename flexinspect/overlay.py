"""Pictures for people: per chip the focused window, an overlay and the focus curve.

The overlay shows the window of the best light state with the part's outline, each lead
boxed and numbered, the measured pitch and the verdict, framed green (pass) or red (fail
or error).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import cv2
import numpy as np

from flexinspect.errors import InputError
from flexinspect.procedure import ChipArtifacts
from flexinspect.stack import write_image

GREEN = (60, 200, 60)
RED = (40, 40, 230)
YELLOW = (40, 220, 240)
CYAN = (230, 200, 40)


def _to_bgr8(image: np.ndarray) -> np.ndarray:
    img = image.astype(np.float32)
    top = float(img.max()) or 1.0
    scale = 255.0 / (65535.0 if image.dtype == np.uint16 and top > 255 else 255.0)
    if image.dtype == np.uint16 and top <= 4095 and top > 255:
        scale = 255.0 / 4095.0
    return cv2.cvtColor(np.clip(img * scale, 0, 255).astype(np.uint8), cv2.COLOR_GRAY2BGR)


def draw_overlay(image: np.ndarray, chip: Any, measurement: Any, *, scale: int = 2) -> np.ndarray:
    """The chip's window from ``image`` (full frame) with its findings drawn on it.

    Each lead is boxed (its measured centre, width and length, turned with the part) and
    numbered by side and pin; missing leads are marked at their nominal place when the
    measurement gives one. Below the picture a panel lists the verdict, the lead count,
    the pitch, the focus and the failures; the frame is green for pass, red otherwise.
    """
    x, y, w, h = chip.window_px
    bgr = _to_bgr8(image[y : y + h, x : x + w])
    bgr = cv2.resize(bgr, (w * scale, h * scale), interpolation=cv2.INTER_NEAREST)
    colour = GREEN if chip.verdict == "pass" else RED

    def px(p: tuple[float, float]) -> tuple[float, float]:
        return ((p[0] - x + 0.5) * scale, (p[1] - y + 0.5) * scale)

    if measurement is not None:
        angle = float(measurement.angle_deg)  # of the part's u axis, as minAreaRect gives
        for lead in measurement.leads:
            along_u = str(lead.side).endswith("u")
            length, width = float(lead.length_px) * scale, float(lead.width_px) * scale
            size = (length, width) if along_u else (width, length)
            box = cv2.boxPoints((px(lead.center_px), size, angle))
            cv2.polylines(bgr, [np.round(box).astype(np.int32)], True, CYAN, 1, cv2.LINE_AA)
            cx, cy = px(lead.center_px)
            label = f"{lead.side}{lead.index}" if lead.index else f"{lead.side}?"
            cv2.putText(bgr, label, (round(cx) + 4, round(cy) - 4), cv2.FONT_HERSHEY_SIMPLEX,
                        0.4, YELLOW, 1, cv2.LINE_AA)  # fmt: skip
    cv2.rectangle(bgr, (0, 0), (bgr.shape[1] - 1, bgr.shape[0] - 1), colour, 3)
    lines = [f"#{chip.id} {chip.family or 'no recipe'}: {chip.verdict.upper()}"]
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
    panel = np.zeros((18 * len(lines) + 10, max(bgr.shape[1], 560), 3), np.uint8)
    for i, text in enumerate(lines):
        cv2.putText(panel, text, (6, 18 + 18 * i), cv2.FONT_HERSHEY_SIMPLEX, 0.45,
                    colour if i == 0 else (230, 230, 230), 1, cv2.LINE_AA)  # fmt: skip
    canvas = np.zeros((bgr.shape[0] + panel.shape[0], panel.shape[1], 3), np.uint8)
    canvas[: bgr.shape[0], : bgr.shape[1]] = bgr
    canvas[bgr.shape[0] :] = panel
    return canvas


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


class ChipImageWriter:
    """Writes ``chip-<id>-window.png``, ``chip-<id>-overlay.png`` and
    ``chip-<id>-focus.png`` into a directory, and records them in the chip's report."""

    def __init__(self, directory: Path, *, pixel_size_mm: float) -> None:
        self.directory = directory
        self.pixel_size_mm = pixel_size_mm
        try:
            directory.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise InputError(
                f"--images: cannot create {directory} ({exc.strerror or exc})"
            ) from None

    def __call__(self, art: ChipArtifacts) -> None:
        chip = art.chip
        stem = f"chip-{chip.id}"
        if art.best_image is not None:
            x, y, w, h = chip.window_px
            window = np.ascontiguousarray(art.best_image[y : y + h, x : x + w])
            path = self.directory / f"{stem}-window.png"
            write_image(path, window)
            chip.images["window"] = str(path)
            overlay = draw_overlay(art.best_image, chip, art.measurement)
            path = self.directory / f"{stem}-overlay.png"
            cv2.imwrite(str(path), overlay)
            chip.images["overlay"] = str(path)
        if chip.focus is not None:
            path = self.directory / f"{stem}-focus.png"
            plot_focus_curve(
                chip.focus.curve, chip.focus.z_mm, path, f"chip {chip.id} {chip.family}"
            )
            chip.images["focus_curve"] = str(path)
