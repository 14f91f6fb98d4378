"""Benchmark of the simulator at 1280 x 960 (``fixtures/scenes/paper-fig11.yaml``).

Prints frames per second of

- a cached grab (basis images cached for the z: weighted sum, noise, quantisation);
- a grab at a new z (the lit sources defocused for that z, then the grab);
- a full basis render (scene geometry, every source shaded, defocused at one z);

and the ratio of a cached grab to decoding a PNG of the same frame with OpenCV, the
baseline measured in the same run: a grab should cost no more than reading a recorded
frame (ratio <= 1).

Usage: ``python bench/simulate.py [SCENE] [--repeat N]``
"""

from __future__ import annotations

import argparse
import os
import platform
import time
from collections.abc import Callable
from pathlib import Path

import cv2
import numpy as np

from flexinspect.lightstate import LightState
from flexinspect.sim.render import SceneRenderer
from flexinspect.sim.scene import load_scene
from flexinspect.station.simulated import SimulatedCamera, SimulatedStation

ROOT = Path(__file__).resolve().parent.parent


def best_of(fn: Callable[[], object], repeat: int) -> float:
    """The fastest of ``repeat`` runs of ``fn``, in seconds."""
    times = []
    for _ in range(repeat):
        t = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t)
    return min(times)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("scene", nargs="?", default=str(ROOT / "fixtures/scenes/paper-fig11.yaml"))
    parser.add_argument("--repeat", type=int, default=20)
    args = parser.parse_args()
    scene, _ = load_scene(args.scene)
    w, h = scene.camera.image_size
    n = len(scene.illumination.layers)
    all_on = LightState.all_leds(n)

    def full_render() -> None:
        r = SceneRenderer(scene)
        for s in r.sources:
            r.basis(s, 0.0)

    t_full = best_of(full_render, max(2, args.repeat // 10))

    station = SimulatedStation.from_scene(scene)
    camera = station.camera
    assert isinstance(camera, SimulatedCamera)
    station.lights.apply(all_on)
    frame = camera.grab()  # fills the cache for this z
    t_grab = best_of(camera.grab, args.repeat)

    zs = iter(np.linspace(0.01, 5.0, 1000))  # z = 0 is cached already

    def grab_new_z() -> None:
        station.stage.move_z(float(next(zs)))
        camera.grab()

    t_new_z = best_of(grab_new_z, max(3, args.repeat // 4))

    ok, png = cv2.imencode(".png", frame)
    assert ok
    t_png = best_of(lambda: cv2.imdecode(png, cv2.IMREAD_UNCHANGED), args.repeat)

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


if __name__ == "__main__":
    main()
