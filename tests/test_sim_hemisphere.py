"""The paper's Fig. 4-5: the 2 cm hemisphere under each layer at 15 and 30 degrees."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from flexinspect.sim.hemisphere import (
    PAPER_DEVIATIONS_DEG,
    default_layers,
    figures,
    render_hemisphere,
)


def test_figures_written_and_qualitative_facts_hold(tmp_path: Path) -> None:
    images = figures(size_px=81)
    assert len(images) == 6
    top = max(im.peak for im in images)
    for im in images:
        fig = 4 if im.deviation_deg == 15.0 else 5
        path = tmp_path / f"fig{fig}_layer{im.layer}.png"
        assert cv2.imwrite(str(path), np.clip(im.radiance / top * 255, 0, 255).astype(np.uint8))
        assert path.stat().st_size > 0
    narrow = {im.layer: im for im in images if im.deviation_deg == PAPER_DEVIATIONS_DEG[0]}
    wide = {im.layer: im for im in images if im.deviation_deg == PAPER_DEVIATIONS_DEG[1]}
    for layer in (1, 2, 3):
        # The small deviation concentrates the light: a brighter highlight ...
        assert narrow[layer].peak > 2 * wide[layer].peak
        # ... the large one spreads it wider (more of the sphere within a quarter of
        # its own peak) and dimmer.
        assert wide[layer].spread(0.25) > narrow[layer].spread(0.25)
    # The top layer's highlight, at the sphere's crown, grows clearly with the deviation.
    assert wide[1].spread(0.5) > 1.1 * narrow[1].spread(0.5)


def test_top_layer_highlight_is_at_the_crown_and_low_layer_lights_the_rim() -> None:
    top = render_hemisphere(default_layers()[0], 15.0, size_px=81)
    low = render_hemisphere(default_layers()[2], 15.0, size_px=81)
    r, c = np.unravel_index(np.argmax(top.radiance), top.radiance.shape)
    assert abs(r - 40) <= 3 and abs(c - 40) <= 3
    assert low.radiance[40, 40] < 0.2 * low.peak  # dark crown, bright rim
