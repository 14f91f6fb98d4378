"""Simulate a scene and write a contact sheet of its light states (``make demo``).

Renders the scene (default ``fixtures/scenes/paper-fig11.yaml``) at the stage's start z:
the backlight, each basis image (each layer clear and diffused, the projector), all layers
on clear (the paper's Fig. 2c) and all layers on diffused (Fig. 2d), writes the stack to
``out/<scene name>/`` and the sheet to ``out/contact_sheet.png``, and prints both paths.
The backlight tile carries the ground-truth boxes of the parts, each named (family and
focus z) on a dark label.

Usage: ``python tools/contact_sheet.py [SCENE] [--out DIR]``
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import cv2
import numpy as np

from flexinspect.errors import FlexinspectError
from flexinspect.lightstate import LightState, basis_sources
from flexinspect.overlay import draw_label
from flexinspect.sim.scene import load_scene
from flexinspect.sim.simulate import basis_state, simulate_stack

ROOT = Path(__file__).resolve().parent.parent
TILE_WIDTH = 640


def _tile(image: np.ndarray, label: str, saturation: float) -> np.ndarray:
    img = image.astype(np.float32) * (255.0 / saturation)
    img = np.clip(img, 0, 255).astype(np.uint8)
    h, w = img.shape
    scale = TILE_WIDTH / w
    img = cv2.resize(img, (TILE_WIDTH, round(h * scale)), interpolation=cv2.INTER_AREA)
    rgb = cv2.cvtColor(img, cv2.COLOR_GRAY2BGR)
    cv2.rectangle(rgb, (0, 0), (TILE_WIDTH, 26), (0, 0, 0), -1)
    cv2.putText(rgb, label, (6, 19), cv2.FONT_HERSHEY_SIMPLEX, 0.6, (80, 255, 255), 1, cv2.LINE_AA)
    return rgb


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("scene", nargs="?", default=str(ROOT / "fixtures/scenes/paper-fig11.yaml"))
    parser.add_argument("--out", default="out", help="output directory (default: out)")
    args = parser.parse_args(argv)
    from flexinspect.stack import open_stack

    try:
        scene, _ = load_scene(args.scene)
        n = len(scene.illumination.layers)
        states = [basis_state(s) for s in basis_sources(n)]
        states += [LightState.all_leds(n), LightState(leds=[100] * n, diffusers=[100] * n)]
        out = Path(args.out)
        stack_dir = out / scene.name
        simulate_stack(scene, stack_dir, states=states, overwrite=True)
        stack = open_stack(stack_dir)
    except FlexinspectError as exc:
        print(f"contact_sheet: error: {exc}", file=sys.stderr)
        return exc.exit_code
    labels = [*basis_sources(n), "all layers on (Fig. 2c)", "all layers diffused (Fig. 2d)"]
    tiles = []
    for i, label in enumerate(labels):
        tile = _tile(stack.image(i), label, stack.saturation)
        if i == 0 and stack.truth:
            scale = TILE_WIDTH / stack.shape[1]
            for part in stack.truth.get("parts", []):
                x, y, w, h = (round(v * scale) for v in part["bbox_px"])
                cv2.rectangle(tile, (x, y), (x + w, y + h), (0, 160, 255), 1)
                # on a dark label: the backlight around the parts is bright
                draw_label(
                    tile,
                    f"{part['family']} z={part['focus_z_mm']:g}",
                    (x + w / 2, max(y, 48)),
                    (0, 160, 255),
                    scale=0.45,
                    away=np.array([0.0, -1.0]),
                )
        tiles.append(tile)
    cols = 5
    while len(tiles) % cols:
        tiles.append(np.zeros_like(tiles[0]))
    sheet = np.vstack([np.hstack(tiles[r : r + cols]) for r in range(0, len(tiles), cols)])
    path = out / "contact_sheet.png"
    cv2.imwrite(str(path), sheet)
    print(f"stack: {stack_dir / 'stack.yaml'}")
    print(f"contact sheet: {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
