"""Benchmark of lead measurement (``flexinspect.vision.leads``) on simulated SOIC-8 parts.

Each part lies alone in a 420 x 420 scene at 0.02 mm per pixel, at a random sub-pixel
position and a random rotation (most within +-10 degrees, some within 3 degrees of 90,
180 and 270), with sensor noise, lit by LED layers 1 (clear) and 2 (diffused), focused on
its lead plane (the simulator's anti-aliasing on, ``camera.supersample``). The part's
window and pose hint come from segmenting the backlight image.

Printed: bias and standard deviation of the measured lead pitch and lead width against
the simulator's truth (1.27 and 0.41 mm), in pixels and mm, with the goals (std <= 0.1
px, |bias| <= 0.05 px) met or not; the time per part; and the same figures for a
baseline measured in the same run, the binarize-and-blob approach (ISODATA threshold,
connected components, minimum-area rectangle of each lead's pixels). Never asserts;
exit status 0.

Usage: ``python bench/leads.py [--parts N] [--quick] [--seed S] [--supersample K]``
"""

from __future__ import annotations

import argparse
import itertools
import math
import os
import platform
import time
from dataclasses import dataclass, field
from typing import Any

import cv2
import numpy as np
from skimage.filters import threshold_isodata

from flexinspect.lightstate import LightState
from flexinspect.sim.scene import parse_scene
from flexinspect.station.simulated import SimulatedCamera, SimulatedStation
from flexinspect.vision.leads import LeadGeometry, measure_leads
from flexinspect.vision.segment import segment

PIXEL = 0.02
SIZE = 420
PITCH, WIDTH = 1.27, 0.41
SOIC8 = LeadGeometry("dual", 4, PITCH, WIDTH, 1.05, 4.90, 3.90)
LIT = LightState(leds=(100, 100, 0), diffusers=(0, 100, 0))
STD_GOAL_PX, BIAS_GOAL_PX = 0.1, 0.05


@dataclass
class Errors:
    pitch_px: list[float] = field(default_factory=list)
    width_px: list[float] = field(default_factory=list)
    seconds: list[float] = field(default_factory=list)
    failures: int = 0


def random_pose(rng: np.random.Generator) -> tuple[float, float, float]:
    dx, dy = (float(v) for v in rng.uniform(-0.5, 0.5, 2) * PIXEL * 10)
    if rng.random() < 0.75:
        rot = float(rng.uniform(-10, 10))
    else:
        rot = float(rng.choice([90.0, 180.0, 270.0]) + rng.uniform(-3, 3))
    return dx, dy, rot


def render(
    dx: float, dy: float, rot: float, seed: int, supersample: int
) -> tuple[np.ndarray, np.ndarray, dict[str, Any]]:
    scene, _ = parse_scene(
        f"""
camera: {{image_size: [{SIZE}, {SIZE}], pixel_size_mm: {PIXEL}, supersample: {supersample}}}
sensor: {{seed: {seed}}}
parts: [{{family: soic-8, x_mm: {dx:.6f}, y_mm: {dy:.6f}, rotation_deg: {rot:.6f}}}]
"""
    )
    station = SimulatedStation.from_scene(scene, noise=True, cache_bytes=64 * 2**20)
    truth: dict[str, Any] = station.truth["parts"][0]  # type: ignore[index]
    camera = station.camera
    assert isinstance(camera, SimulatedCamera)
    z = float(truth["lead_plane_z_mm"])
    return camera.render(LightState.backlight_only(), z), camera.render(LIT, z), truth


def ours(lit: np.ndarray, backlight: np.ndarray, errors: Errors) -> None:
    blob = segment(backlight, margin_px=10).blobs[0]
    t = time.perf_counter()
    m = measure_leads(lit, SOIC8, blob.centroid_px, blob.angle_deg, PIXEL, window=blob.window_px)
    errors.seconds.append(time.perf_counter() - t)
    if m.count != 8 or len(m.pitch_mm) != 6:
        errors.failures += 1
        return
    errors.pitch_px += [(p - PITCH) / PIXEL for p in m.pitch_mm]
    errors.width_px += [(ld.width_mm - WIDTH) / PIXEL for ld in m.leads]


def baseline(lit: np.ndarray, backlight: np.ndarray, truth: dict[str, Any], errors: Errors) -> None:
    """Binarize and blob: each lead's pixels above the ISODATA threshold of the window."""
    blob = segment(backlight, margin_px=10).blobs[0]
    t = time.perf_counter()
    x0, y0, w, h = blob.window_px
    win = lit[y0 : y0 + h, x0 : x0 + w]
    binary = (win > threshold_isodata(win)).astype(np.uint8)
    n, labels, _, centroids = cv2.connectedComponentsWithStats(binary, connectivity=8)
    theta = math.radians(-float(truth["rotation_deg"]))
    ux, uy = math.cos(theta), math.sin(theta)
    leads = truth["leads"]["list"]
    found: dict[int, tuple[float, float]] = {}
    for lead in leads:
        cx, cy = lead["center_px"][0] - x0, lead["center_px"][1] - y0
        near = [k for k in range(1, n) if math.dist(centroids[k], (cx, cy)) < 0.7 / PIXEL]
        if not near:
            continue
        rr, cc = np.nonzero(np.isin(labels, near))
        pts = np.stack([cc, rr], axis=1).astype(np.float32)
        (rx, ry), (rw, rh), ang = cv2.minAreaRect(pts)
        # The side of the rectangle along the row is the lead's width.
        along_w = abs(math.cos(math.radians(ang)) * ux + math.sin(math.radians(ang)) * uy)
        width = rw if along_w > 0.7 else rh
        found[lead["index"]] = (rx * ux + ry * uy, width)
    errors.seconds.append(time.perf_counter() - t)
    if len(found) != 8:
        errors.failures += 1
        return
    for row in ((1, 2, 3, 4), (8, 7, 6, 5)):
        for a, b in itertools.pairwise(row):
            errors.pitch_px.append(abs(found[b][0] - found[a][0]) - PITCH / PIXEL)
    errors.width_px += [wd - WIDTH / PIXEL for _, wd in found.values()]


def summary(name: str, errors: Errors, goals: bool) -> tuple[float, float]:
    print(f"\n{name}: {len(errors.seconds)} parts, {errors.failures} without 8 leads found")
    worst_std = 0.0
    for what, values in (("pitch", errors.pitch_px), ("width", errors.width_px)):
        if not values:
            print(f"  {what}: no measurements")
            continue
        v = np.array(values)
        bias, std = float(v.mean()), float(v.std(ddof=1)) if len(v) > 1 else 0.0
        worst_std = max(worst_std, std)
        line = (
            f"  {what:5s} n={len(v):4d}  bias {bias:+.4f} px ({bias * PIXEL * 1000:+.2f} um)  "
            f"std {std:.4f} px ({std * PIXEL * 1000:.2f} um)  max|err| {np.abs(v).max():.3f} px"
        )
        if goals:
            line += (
                f"  std<={STD_GOAL_PX}: {'met' if std <= STD_GOAL_PX else 'NOT met'}"
                f"  |bias|<={BIAS_GOAL_PX}: {'met' if abs(bias) <= BIAS_GOAL_PX else 'NOT met'}"
            )
        print(line)
    ms = 1000 * float(np.mean(errors.seconds)) if errors.seconds else math.nan
    print(f"  time per part (measurement only): {ms:.1f} ms")
    return worst_std, ms


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--parts", type=int, default=120)
    parser.add_argument("--quick", action="store_true", help="20 parts")
    parser.add_argument("--seed", type=int, default=2002)
    parser.add_argument("--supersample", type=int, default=4, help="the scenes' camera.supersample")
    args = parser.parse_args()
    n = 20 if args.quick else args.parts
    print("lead measurement benchmark: soic-8, 420 x 420 px at 0.02 mm, noise on, leds 1+2d")
    print(f"machine: {platform.machine()}, {os.cpu_count()} cpus, {platform.platform()}")
    print(f"python {platform.python_version()}, numpy {np.__version__}, opencv {cv2.__version__}")
    print(f"parts: {n}, seed {args.seed}, camera.supersample {args.supersample}")
    rng = np.random.default_rng(args.seed)
    mine, base = Errors(), Errors()
    t0 = time.perf_counter()
    render_s = 0.0
    for k in range(n):
        dx, dy, rot = random_pose(rng)
        t = time.perf_counter()
        backlight, lit, truth = render(dx, dy, rot, args.seed + k, args.supersample)
        render_s += time.perf_counter() - t
        ours(lit, backlight, mine)
        baseline(lit, backlight, truth, base)
    std_ours, ms_ours = summary("sub-pixel edges (flexinspect.vision.leads)", mine, goals=True)
    std_base, ms_base = summary("baseline: binarize and blob", base, goals=False)
    if std_ours > 0:
        print(f"\nratio of the worst std, baseline / ours: {std_base / std_ours:.1f}")
    if ms_base > 0:
        print(f"ratio of the time per part, ours / baseline: {ms_ours / ms_base:.1f}")
    print(
        f"rendering: {1000 * render_s / n:.0f} ms per part; total {time.perf_counter() - t0:.1f} s"
    )


if __name__ == "__main__":
    main()
