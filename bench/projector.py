"""Benchmark of the projector fallback (flexinspect.focusing) on a textureless top.

On ``fixtures/scenes/textureless.yaml`` (two 2512 resistors with a plain overglaze top,
one raised 0.6 mm, and an SOIC-8), focuses each resistor's plain top
(``autofocus.region: top``, :func:`flexinspect.focusing.plain_top_window`) from starts
spread over the travel, with the fallback off (the baseline: the ring light alone), with
the projector alone (the shipped fallback) and with the projector plus the focus lights
(the alternative), and prints per setting: the share focused, the median and largest
|error| of the focused ones in fine steps (against the simulator's truth), the median
snr, and the grabs per window as a ratio of the baseline's in the same run. Then the
SOIC's lead row (texture) from the same starts: how often the fallback ran (goal never)
and its grabs against the same search without a fallback.

Usage: ``python bench/projector.py [--starts N]``. Prints, never asserts.
"""

from __future__ import annotations

import argparse
import os
import platform
import statistics
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from flexinspect import focusing
from flexinspect.lightstate import LightState
from flexinspect.recipe import load_recipe
from flexinspect.station.simulated import SimulatedStation
from flexinspect.vision import leads as vl

ROOT = Path(__file__).resolve().parent.parent
SCENE = ROOT / "fixtures" / "scenes" / "textureless.yaml"
TOP = ROOT / "fixtures" / "recipes" / "chip-2512-top.yaml"
SOIC = ROOT / "recipes" / "soic-8.yaml"


def soic_window(shape: tuple[int, int], geometry: vl.LeadGeometry, part: dict[str, Any]) -> Any:
    """One row of lead feet, as the procedure's ``region: leads`` focuses."""
    ps = 0.03
    margin = max(3.0, 0.25 * min(geometry.lead_width_mm, geometry.lead_length_mm) / ps)
    mask = vl.lead_mask(
        shape,
        geometry,
        tuple(part["centroid_px"]),
        -part["rotation_deg"],
        ps,
        margin_px=margin,
        axis="u",
        sides=[geometry.sides[0]],
        outer_fraction=0.5,
    )
    x, y, w, h = cv2.boundingRect(mask.astype(np.uint8))
    return (int(x), int(y), int(w), int(h))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--starts", type=int, default=6)
    args = ap.parse_args()
    station = SimulatedStation.from_scene(SCENE)
    truth: list[dict[str, Any]] = station.truth["parts"]  # type: ignore[index]
    rows, cols = station.camera.grab().shape
    top = load_recipe(TOP).recipe
    soic = load_recipe(SOIC).recipe
    lo, hi = station.stage.travel_mm
    starts = np.linspace(lo, hi, args.starts)
    cfg = top.autofocus
    fine = cfg.fine_step_mm
    search: dict[str, Any] = {
        "coarse_step_mm": cfg.coarse_step_mm,
        "fine_step_mm": fine,
        "max_acquisitions": cfg.max_acquisitions,
        "measure": cfg.measure,
        "search": cfg.search,
    }
    settings: dict[str, tuple[focusing.Fallback, LightState]] = {
        "ring light only (fallback: none)": ("none", focusing.PROJECTOR_FOCUS),
        "projector alone (shipped)": ("projector", focusing.PROJECTOR_FOCUS),
        "projector + focus lights": (
            "projector",
            cfg.lights.model_copy(update={"projector": 100.0}),
        ),
    }
    geometry = top.lead_geometry()
    print(f"machine: {platform.machine()}, {os.cpu_count()} cores; scene {SCENE.name}")
    print(f"{len(starts)} starts over [{lo:g}, {hi:g}] mm, fine step {fine:g} mm\n")
    base_grabs: float | None = None
    header = f"{'setting':34s} {'focused':>8s} {'med err':>8s} {'max err':>8s} {'snr':>7s}"
    print(header + f" {'grabs':>6s} {'/ base':>7s}")
    for name, (fallback, state) in settings.items():
        errs: list[float] = []
        snrs: list[float] = []
        grabs: list[int] = []
        n = focused = 0
        for part in (p for p in truth if p["family"] == "chip-2512"):
            window = focusing.plain_top_window(
                (rows, cols), geometry, tuple(part["centroid_px"]), -part["rotation_deg"], 0.03
            )
            for z0 in starts:
                station.stage.move_z(float(z0))
                out = focusing.focus_window(
                    station.stage,
                    station.camera,
                    station.lights.apply,
                    lights=cfg.lights,
                    fallback=fallback,
                    projector=state,
                    window=window,
                    **search,
                )
                n += 1
                grabs.append(out.grabs)
                if out.result.snr is not None:
                    snrs.append(out.result.snr)
                if out.result.focused:
                    focused += 1
                    errs.append(abs(out.result.z_mm - part["focus_z_mm"]) / fine)
        mean_grabs = statistics.mean(grabs)
        if base_grabs is None:
            base_grabs = mean_grabs
        med = f"{statistics.median(errs):8.2f}" if errs else f"{'-':>8s}"
        worst = f"{max(errs):8.2f}" if errs else f"{'-':>8s}"
        print(
            f"{name:34s} {focused / n:8.0%} {med} {worst} {statistics.median(snrs):7.1f} "
            f"{mean_grabs:6.1f} {mean_grabs / base_grabs:7.2f}"
        )
    # texture: the SOIC's lead row never falls back
    sg = soic.lead_geometry()
    part = next(p for p in truth if p["family"] == "soic-8")
    window = soic_window((rows, cols), sg, part)
    sc = soic.autofocus
    params: dict[str, Any] = {
        "coarse_step_mm": sc.coarse_step_mm,
        "fine_step_mm": sc.fine_step_mm,
        "max_acquisitions": sc.max_acquisitions,
        "window": window,
    }
    fell_back = 0
    with_fb: list[int] = []
    without: list[int] = []
    runs: tuple[tuple[focusing.Fallback, list[int]], ...] = (
        ("projector", with_fb),
        ("none", without),
    )
    for z0 in starts:
        for fb, sink in runs:
            station.stage.move_z(float(z0))
            out = focusing.focus_window(
                station.stage,
                station.camera,
                station.lights.apply,
                lights=sc.lights,
                fallback=fb,
                **params,
            )
            sink.append(out.grabs)
            fell_back += out.fallback is not None
    ratio = statistics.mean(with_fb) / statistics.mean(without)
    print(
        f"\nSOIC-8 lead row (texture), {len(starts)} starts: fallback used {fell_back} times; "
        f"grabs with the fallback on / off: {ratio:.2f}"
    )


if __name__ == "__main__":
    main()
