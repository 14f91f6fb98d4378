"""Reproduce Fig. 4-5 of Roh et al. 2002: a 2 cm hemisphere under each LED layer.

Writes ``out/fig4_5/fig4_layer{1,2,3}.png`` (deviation 15 degrees), ``fig5_layer*.png``
(30 degrees), all on one grey scale (the brightest of the six at 255), plus
``fig4_5.png`` (the two rows side by side), and prints peak and spread per image.

Usage: ``python bench/fig4_5.py [OUT_DIR]``
"""

from __future__ import annotations

import sys
from pathlib import Path

import cv2
import numpy as np

from flexinspect.sim.hemisphere import figures


def main(argv: list[str]) -> int:
    out = Path(argv[1]) if len(argv) > 1 else Path("out/fig4_5")
    out.mkdir(parents=True, exist_ok=True)
    images = figures(size_px=241)
    top = max(im.peak for im in images)
    tiles = []
    print(f"{'figure':<8} {'layer':>5} {'sigma':>6} {'peak':>9} {'spread50':>9} {'spread25':>9}")
    for im in images:
        fig = 4 if im.deviation_deg == 15.0 else 5
        tile = np.clip(im.radiance / top * 255.0, 0, 255).astype(np.uint8)
        cv2.imwrite(str(out / f"fig{fig}_layer{im.layer}.png"), tile)
        tiles.append(tile)
        print(
            f"fig{fig:<5} {im.layer:>5} {im.deviation_deg:>6.0f} {im.peak:>9.1f} "
            f"{im.spread(0.5):>9.3f} {im.spread(0.25):>9.3f}"
        )
    sheet = np.vstack([np.hstack(tiles[:3]), np.hstack(tiles[3:])])
    cv2.imwrite(str(out / "fig4_5.png"), sheet)
    print(f"wrote {out / 'fig4_5.png'}")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv))
