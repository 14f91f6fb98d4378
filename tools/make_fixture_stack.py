"""Make the small synthetic focus stack in ``fixtures/stacks/two-heights``.

How it is made: a textured 8-bit scene of 128 x 96 px (seeded random grains, pads and
traces, like a bare PCB) whose left part lies at one height and whose right part (a
"chip top") lies 1.25 mm higher. The camera z sweeps 0 .. 4 mm in 0.25 mm steps with all
three LED layers on; each region is blurred by a Gaussian whose sigma grows linearly
with its distance from the focal plane (thin-lens defocus, 1.6 px per mm plus a 0.3 px
floor), then 1 % read noise is added and the image is quantised. At z = 2 mm the stack
also holds one frame per single source (backlight, each layer clear, layer 2 diffused),
so that replay can answer other light states there by superposition.

The left region is in focus at z = 1.5 mm, the right one at z = 2.75 mm; both are in
``truth``. Run ``make fixtures`` (or this script) to rebuild; the test suite checks that
the committed frames are what this script makes.
"""

from __future__ import annotations

import argparse
import shutil
from pathlib import Path

import cv2
import numpy as np

from flexinspect.lightstate import LightState
from flexinspect.stack import StackWriter

ROOT = Path(__file__).resolve().parent.parent

WIDTH, HEIGHT = 128, 96
SPLIT = 64  # first column of the high region
FOCUS_LOW_MM, FOCUS_HIGH_MM = 1.5, 2.75
BLUR_PX_PER_MM, BLUR_FLOOR_PX = 1.6, 0.3
Z_FROM, Z_TO, Z_STEP = 0.0, 4.0, 0.25
NOISE = 0.01
PIXEL_SIZE_MM = 0.05
SEED = 20021


def texture(rng: np.random.Generator) -> np.ndarray:
    """A PCB-like texture in [0, 1]: grains, bright pads and thin traces."""
    img = 0.35 + 0.08 * cv2.GaussianBlur(rng.standard_normal((HEIGHT, WIDTH)), (0, 0), 0.8)
    for _ in range(14):
        x, y = int(rng.integers(2, WIDTH - 12)), int(rng.integers(2, HEIGHT - 10))
        w, h = int(rng.integers(4, 10)), int(rng.integers(3, 8))
        img[y : y + h, x : x + w] = 0.8 + 0.05 * rng.standard_normal()
    for _ in range(6):
        y = int(rng.integers(0, HEIGHT))
        img[y : y + 1, :] = 0.6
    return np.clip(img, 0, 1)


def defocus(img: np.ndarray, sigma: float) -> np.ndarray:
    return cv2.GaussianBlur(img, (0, 0), sigma, borderType=cv2.BORDER_REFLECT)


def frame(scene: np.ndarray, z_mm: float, gain: float, rng: np.random.Generator) -> np.ndarray:
    low = defocus(scene, BLUR_FLOOR_PX + BLUR_PX_PER_MM * abs(z_mm - FOCUS_LOW_MM))
    high = defocus(scene, BLUR_FLOOR_PX + BLUR_PX_PER_MM * abs(z_mm - FOCUS_HIGH_MM))
    img = np.concatenate([low[:, :SPLIT], high[:, SPLIT:]], axis=1) * gain
    img = img + NOISE * rng.standard_normal(img.shape)
    return np.clip(np.rint(img * 255), 0, 255).astype(np.uint8)


def make(out: Path) -> Path:
    rng = np.random.default_rng(SEED)
    scene = texture(rng)
    if out.exists():
        shutil.rmtree(out)
    all_on = LightState.all_leds(3)
    n = round((Z_TO - Z_FROM) / Z_STEP) + 1
    with StackWriter(out, pixel_size_mm=PIXEL_SIZE_MM, start_z_mm=Z_FROM) as writer:
        for i in range(n):
            z = Z_FROM + i * Z_STEP
            writer.add(frame(scene, z, 1.0, rng), z, all_on)
        singles = [
            (LightState(backlight=100), 0.9),
            (LightState(leds=(100,)), 0.45),
            (LightState(leds=(0, 100)), 0.3),
            (LightState(leds=(0, 0, 100)), 0.25),
            (LightState(leds=(0, 100), diffusers=(0, 100)), 0.2),
        ]
        for state, gain in singles:
            writer.add(frame(scene, 2.0, gain, rng), 2.0, state)
        writer.set_truth(
            {
                "parts": [
                    {
                        "family": "board",
                        "bbox_px": [0, 0, SPLIT, HEIGHT],
                        "focus_z_mm": FOCUS_LOW_MM,
                        "leads": {"count": 0, "pitch_mm": None},
                    },
                    {
                        "family": "chip-top",
                        "bbox_px": [SPLIT, 0, WIDTH - SPLIT, HEIGHT],
                        "focus_z_mm": FOCUS_HIGH_MM,
                        "leads": {"count": 0, "pitch_mm": None},
                    },
                ]
            }
        )
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=ROOT / "fixtures" / "stacks" / "two-heights")
    args = parser.parse_args()
    path = make(args.out)
    size = sum(p.stat().st_size for p in path.rglob("*") if p.is_file())
    print(f"wrote {path} ({size / 1024:.0f} KiB)")


if __name__ == "__main__":
    main()
