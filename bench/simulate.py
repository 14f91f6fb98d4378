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
[--tray-repeat 5] [--trays-only] [--run]``. Prints, never asserts.
"""

from __future__ import annotations

import argparse
import functools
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
from flexinspect.sim.scene import Scene, check_scene, load_scene
from flexinspect.station.simulated import SimulatedCamera, SimulatedStation

ROOT = Path(__file__).resolve().parent.parent

# The families of the shipped recipes, in turn, and seat heights (mm) in turn.
TRAY_FAMILIES = ("soic-8", "chip-1206", "alcap-6.3")
TRAY_SEATS = (0.0, 0.25, 0.5, 0.15)
TRAY_FIELD = (2448, 2048)
TRAY_PIXEL_MM = 0.025  # 61.2 x 51.2 mm: a 6 x 6 grid has 10.2 x 8.5 mm cells


def tray_scene(
    n: int, *, size: tuple[int, int] = TRAY_FIELD, pixel_mm: float = TRAY_PIXEL_MM
) -> Scene:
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


def tray_bench(sizes: list[int], repeat: int) -> list[tuple[int, float, float]]:
    """Per tray size: (parts, per-part s, union s) of a render at a new z, medians.

    The renders are interleaved (each round visits every tray and both defoci at the
    same new z), so a change in the machine's load falls on all of them alike.
    """
    state = LightState.all_leds(3)
    print(f"\ntrays on a {TRAY_FIELD[0]} x {TRAY_FIELD[1]} field ({TRAY_PIXEL_MM} mm/px): "
          f"a render at a new z (all layers on, clear: 3 sources defocused), median of "
          f"{repeat} rounds, interleaved")  # fmt: skip
    renderers = {}
    for n in sizes:
        scene = tray_scene(n)
        pair = (SceneRenderer(scene, cache_bytes=2**26), UnionRenderer(scene, cache_bytes=2**26))
        for r in pair:  # shading and the first defocus are not what is measured
            r.compose(state, -1.0)
        renderers[n] = pair
    zs = np.linspace(0.05, 4.0, repeat)
    times: dict[tuple[int, int], list[float]] = {}
    for z in zs:
        for n in sizes:
            for k, r in enumerate(renderers[n]):
                t = time.perf_counter()
                r.compose(state, float(z))
                times.setdefault((n, k), []).append(time.perf_counter() - t)
    print(f"{'parts':>5} {'pieces':>7} {'per-part ms':>12} {'union ms':>9} {'ratio':>6} "
          f"{'per-part/' + str(sizes[0]):>11} {'union/' + str(sizes[0]):>8} "
          f"{'max rel diff':>13}")  # fmt: skip
    results = []
    for n in sizes:
        new, old = renderers[n]
        mn, mo = statistics.median(times[n, 0]), statistics.median(times[n, 1])
        m0, o0 = statistics.median(times[sizes[0], 0]), statistics.median(times[sizes[0], 1])
        a, b = new.compose(state, float(zs[-1])), old.compose(state, float(zs[-1]))  # cached
        diff = float(np.abs(a - b).max() / np.abs(b).max())
        pieces = sum(len(layer.pieces) for layer in new.layers)
        print(f"{n:>5} {pieces:>7} {mn * 1e3:>12.0f} {mo * 1e3:>9.0f} {mn / mo:>6.2f} "
              f"{mn / m0:>11.2f} {mo / o0:>8.2f} {diff:>13.1e}")  # fmt: skip
        results.append((n, mn, mo))
    print("(a run grabs every chip at several new z, so its cost per chip follows a render's)")
    return results


def run_bench(sizes: list[int]) -> None:
    """A whole simulated run per tray (the shipped recipes), once per defocus: s per chip."""
    from unittest import mock

    import yaml

    from flexinspect.job import run_job
    from flexinspect.report import Source
    from flexinspect.station.open import open_simulated

    recipes: list[str | Path] = sorted((ROOT / "recipes").glob("*.yaml"))
    print("\nwhole simulated runs (the shipped recipes), s per chip, one run per defocus:")
    print(f"{'parts':>5} {'per-part':>9} {'union':>9} {'ratio':>7}")
    with tempfile.TemporaryDirectory() as tmp:
        for n in sizes:
            path = Path(tmp) / f"tray-{n}.yaml"
            path.write_text(yaml.safe_dump(tray_scene(n).model_dump(mode="json")))
            per_chip = []
            for fn in (SceneRenderer._defocus, _defocus_union):
                # the station builds its own SceneRenderer: swap the defocus on the class
                with mock.patch.object(SceneRenderer, "_defocus", staticmethod(fn)):
                    t = time.perf_counter()
                    result = run_job(
                        recipes,
                        functools.partial(open_simulated, path),
                        Source(kind="simulate", path=str(path)),
                        Path(tmp) / "out",
                    )
                    wall = time.perf_counter() - t
                per_chip.append(wall / max(len(result.report.chips), 1))
            new, old = per_chip
            print(f"{n:>5} {new:>9.2f} {old:>9.2f} {new / old:>7.2f}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("scene", nargs="?", default=str(ROOT / "fixtures/scenes/paper-fig11.yaml"))
    parser.add_argument("--repeat", type=int, default=20)
    parser.add_argument("--trays", default="4,16,36", help="tray sizes (square numbers), or ''")
    parser.add_argument("--tray-repeat", type=int, default=5)
    parser.add_argument("--run", action="store_true", help="also time whole simulated runs")
    parser.add_argument("--trays-only", action="store_true", help="skip the scene's benchmark")
    args = parser.parse_args()
    if not args.trays_only:
        scene_bench(args.scene, args.repeat)
    sizes = [int(s) for s in args.trays.split(",") if s.strip()]
    if sizes:
        tray_bench(sizes, args.tray_repeat)
        if args.run:
            run_bench(sizes)


if __name__ == "__main__":
    main()
