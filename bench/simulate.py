"""Benchmark of the simulator: one scene at its own size, then trays of 4, 16 and 36 parts.

Part 1, a scene (default ``fixtures/scenes/paper-fig11.yaml``, 1280 x 960): frames per
second of

- a cached grab (basis images cached for the z: weighted sum, noise, quantisation);
- a grab at a new z (the lit sources defocused for that z, then the grab);
- a full basis render (scene geometry, every source shaded, defocused at one z);

and the ratio of a cached grab to decoding a PNG of the same frame with OpenCV, the
baseline measured in the same run: a grab should cost no more than reading a recorded
frame (ratio <= 1).

Part 2, trays (:func:`tray_scene`: N parts on a grid over a 2448 x 2048 field, the
families of the shipped recipes in turn, several seat heights, small rotations): the
cost of a render at a new z (all three layers on, clear: three basis sources
defocused), with the per-part defocus (``defocus``) and with the former one that blurs
each sigma over the union box of its layers (``_defocus_union``), interleaved in the
same run, median of ``--tray-repeat``. A simulated run grabs every chip at several new
z (the autofocus), so the cost of a run per chip is proportional to the cost of one
render: the goal is that render cost nearly flat in N. ``--run`` also times a whole
simulated run (the shipped recipes) per tray, once per defocus: minutes.

Usage: ``python bench/simulate.py [SCENE] [--repeat N] [--trays 4,16,36]
[--tray-repeat 3] [--run]``. Prints, never asserts.
"""

from __future__ import annotations

import argparse
import math
import os
import platform
import statistics
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

import cv2
import numpy as np

from flexinspect.lightstate import LightState
from flexinspect.sim.defocus import _defocus_union
from flexinspect.sim.render import SceneRenderer
from flexinspect.sim.scene import Scene, load_scene
from flexinspect.station.simulated import SimulatedCamera, SimulatedStation

ROOT = Path(__file__).resolve().parent.parent

# The families of the shipped recipes, in turn, and seat heights (mm) in turn.
TRAY_FAMILIES = ("soic-8", "chip-1206", "alcap-6.3")
TRAY_SEATS = (0.0, 0.25, 0.5, 0.15)
TRAY_FIELD = (2448, 2048)
TRAY_PIXEL_MM = 0.025  # 61.2 x 51.2 mm: a 6 x 6 grid has 10.2 x 8.5 mm cells


def tray_scene(n: int, *, size: tuple[int, int] = TRAY_FIELD, pixel_mm: float = TRAY_PIXEL_MM) -> Scene:
    """A tray of ``n`` parts (a square number) on a grid filling the field.

    Part k is of family ``TRAY_FAMILIES[k % 3]``, seated at ``TRAY_SEATS[k % 4]`` mm,
    rotated by 180 degrees on every other row and by a few degrees more or less; the
    grid spans the field edge to edge, so the outer parts lie close to the border.
    """
    side = math.isqrt(n)
    if side * side != n:
        raise ValueError(f"a tray is a square grid: {n} is not a square")
    w, h = size
    width_mm, height_mm = w * pixel_mm, h * pixel_mm
    cell_x, cell_y = width_mm / side, height_mm / side
    parts = []
    for k in range(n):
        i, j = divmod(k, side)
        parts.append(
            {
                "id": f"p{k + 1}",
                "family": TRAY_FAMILIES[k % len(TRAY_FAMILIES)],
                "x_mm": -width_mm / 2 + (j + 0.5) * cell_x,
                "y_mm": height_mm / 2 - (i + 0.5) * cell_y,
                "rotation_deg": 180.0 * (i % 2) + (3.0 * ((k * 7) % 5) - 6.0),
                "z_offset_mm": TRAY_SEATS[k % len(TRAY_SEATS)],
            }
        )
    from flexinspect.sim.scene import check_scene

    scene = Scene.model_validate(
        {
            "name": f"tray-{n}",
            "camera": {"image_size": [w, h], "pixel_size_mm": pixel_mm},
            "stage": {"travel_mm": [-2.0, 8.0]},
            "parts": parts,
        }
    )
    check_scene(scene)
    return scene


class UnionRenderer(SceneRenderer):
    """The renderer with the former defocus: each sigma over the union box of its layers."""

    _defocus = staticmethod(_defocus_union)


def best_of(fn: Callable[[], object], repeat: int) -> float:
    """The fastest of ``repeat`` runs of ``fn``, in seconds."""
    times = []
    for _ in range(repeat):
        t = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t)
    return min(times)


def scene_bench(path: str, repeat: int) -> None:
    scene, _ = load_scene(path)
    w, h = scene.camera.image_size
    n = len(scene.illumination.layers)
    all_on = LightState.all_leds(n)

    def full_render() -> None:
        r = SceneRenderer(scene)
        for s in r.sources:
            r.basis(s, 0.0)

    t_full = best_of(full_render, max(2, repeat // 10))

    station = SimulatedStation.from_scene(scene)
    camera = station.camera
    assert isinstance(camera, SimulatedCamera)
    station.lights.apply(all_on)
    frame = camera.grab()  # fills the cache for this z
    t_grab = best_of(camera.grab, repeat)

    zs = iter(np.linspace(0.01, 5.0, 1000))  # z = 0 is cached already

    def grab_new_z() -> None:
        station.stage.move_z(float(next(zs)))
        camera.grab()

    t_new_z = best_of(grab_new_z, max(3, repeat // 4))

    ok, png = cv2.imencode(".png", frame)
    assert ok
    t_png = best_of(lambda: cv2.imdecode(png, cv2.IMREAD_UNCHANGED), repeat)

    print(f"simulator benchmark: {scene.name}, {w} x {h}, {n} layers, {len(scene.parts)} parts")
    print(f"machine: {platform.processor() or platform.machine()}, {os.cpu_count()} cpus")
    print(f"{'operation':<44} {'ms':>9} {'fps':>9}")
    rows = [
        ("grab, basis cached (all layers on)", t_grab),
        ("grab at a new z (3 sources defocused)", t_new_z),
        (f"full basis render ({len(camera.renderer.sources)} sources)", t_full),
        ("baseline: decode a PNG of the same frame", t_png),
    ]
    for name, t in rows:
        print(f"{name:<44} {t * 1e3:>9.2f} {1 / t:>9.1f}")
    print(f"ratio cached grab / PNG decode: {t_grab / t_png:.2f} (<= 1: a grab is no dearer)")


def tray_bench(sizes: list[int], repeat: int) -> None:
    state = LightState.all_leds(3)
    print(f"\ntrays on a {TRAY_FIELD[0]} x {TRAY_FIELD[1]} field ({TRAY_PIXEL_MM} mm/px):")
    print("render at a new z (all layers on, clear: 3 sources defocused), median of "
          f"{repeat}, per-part defocus vs the former union-box defocus")  # fmt: skip
    print(f"{'parts':>5} {'pieces':>7} {'per-part ms':>12} {'union ms':>10} {'ratio':>7} "
          f"{'max rel diff':>13}")  # fmt: skip
    base: float | None = None
    for n in sizes:
        scene = tray_scene(n)
        new, old = SceneRenderer(scene), UnionRenderer(scene)
        for r in (new, old):  # shading is not what is measured
            for s in state.source_weights():
                r.radiance(s)
        zs = np.linspace(0.05, 4.0, 2 * repeat + 1)
        t_new, t_old = [], []
        diff = 0.0
        for k in range(repeat):
            for r, times, z in ((new, t_new, zs[2 * k]), (old, t_old, zs[2 * k + 1])):
                t = time.perf_counter()
                r.compose(state, float(z))
                times.append(time.perf_counter() - t)
        z = float(zs[-1])
        a, b = new.compose(state, z), old.compose(state, z)
        diff = float(np.abs(a - b).max() / np.abs(b).max())
        mn, mo = statistics.median(t_new), statistics.median(t_old)
        base = base or mn
        pieces = sum(len(layer.pieces) for layer in new.layers)
        print(f"{n:>5} {pieces:>7} {mn * 1e3:>12.0f} {mo * 1e3:>10.0f} {mn / mo:>7.2f} "
              f"{diff:>13.1e}")  # fmt: skip
    print("(a run grabs each chip at several new z: its cost per chip follows the render's)")


def run_bench(sizes: list[int]) -> None:
    from flexinspect.job import run_job
    from flexinspect.report import Source
    from flexinspect.station.open import open_simulated

    recipes: list[str | Path] = sorted((ROOT / "recipes").glob("*.yaml"))
    print("\nwhole simulated runs (shipped recipes), s per chip, once per defocus:")
    print(f"{'parts':>5} {'per-part':>9} {'union':>9} {'ratio':>7}")
    import yaml

    with tempfile.TemporaryDirectory() as tmp:
        for n in sizes:
            scene = tray_scene(n)
            path = Path(tmp) / f"tray-{n}.yaml"
            path.write_text(yaml.safe_dump(scene.model_dump(mode="json")))
            per_chip = []
            for cls in (SceneRenderer, UnionRenderer):
                saved = SceneRenderer._defocus
                SceneRenderer._defocus = cls._defocus  # the station builds a SceneRenderer
                try:
                    t = time.perf_counter()
                    result = run_job(recipes, lambda: open_simulated(path),
                                     Source(kind="simulate", path=str(path)), Path(tmp) / "out")  # fmt: skip
                    per_chip.append((time.perf_counter() - t) / max(len(result.report.chips), 1))
                finally:
                    SceneRenderer._defocus = saved
            print(f"{n:>5} {per_chip[0]:>9.2f} {per_chip[1]:>9.2f} {per_chip[0] / per_chip[1]:>7.2f}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("scene", nargs="?", default=str(ROOT / "fixtures/scenes/paper-fig11.yaml"))
    parser.add_argument("--repeat", type=int, default=20)
    parser.add_argument("--trays", default="4,16,36", help="tray sizes (square numbers), or ''")
    parser.add_argument("--tray-repeat", type=int, default=3)
    parser.add_argument("--run", action="store_true", help="also time whole simulated runs")
    args = parser.parse_args()
    scene_bench(args.scene, args.repeat)
    sizes = [int(s) for s in args.trays.split(",") if s.strip()]
    if sizes:
        tray_bench(sizes, args.tray_repeat)
        if args.run:
            run_bench(sizes)


if __name__ == "__main__":
    main()
