"""The per-part defocus: the same image as blurring every layer over the whole field.

The reference (``full_field_defocus``) is the model in its plainest form, written here
independently of :mod:`flexinspect.sim.defocus`: cut the height map into layers, blur
each sigma's share of the image over the whole field (reflected at the image border)
and add. ``_defocus_union`` (the former implementation, every sigma over the union box
of its layers) and ``defocus`` (each part's pieces over their own padded boxes) must
both give it.
"""

from __future__ import annotations

import cv2
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from flexinspect.sim.defocus import (
    SIGMA_STEP_PX,
    _clusters_per_piece,
    _defocus_union,
    _margin,
    defocus,
    height_layers,
    layer_light,
)
from flexinspect.sim.render import SceneRenderer
from flexinspect.sim.scene import parse_scene

STEP = 0.1


def full_field_defocus(
    image: np.ndarray,
    height: np.ndarray,
    sigma_of_bin: dict[int, float],
    edges: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None,
    edge_samples: np.ndarray | None = None,
) -> np.ndarray:
    """Each layer's light blurred over the whole field, layers of one sigma together."""
    bins = np.rint(height / STEP).astype(np.int32)
    is_edge = np.zeros(bins.shape, bool)
    if edges is not None:
        rr, cc, sub_h = edges
        sub_bins = np.rint(sub_h / STEP).astype(np.int32)
        is_edge[rr, cc] = True
    groups: dict[int, list[int]] = {}
    for b, s in sorted(sigma_of_bin.items()):
        groups.setdefault(round(s / SIGMA_STEP_PX), []).append(b)
    out = np.zeros(image.shape, np.float64)
    for key, members in groups.items():
        share = np.zeros(image.shape, np.float32)
        for b in members:
            share += image * ((bins == b) & ~is_edge)
            if edges is not None:
                w = (sub_bins == b).astype(np.float32) / sub_bins.shape[1]
                if edge_samples is not None:
                    share[rr, cc] += (edge_samples * w).sum(axis=1)
                else:
                    share[rr, cc] += image[rr, cc] * w.sum(axis=1)
        sigma = key * SIGMA_STEP_PX
        if sigma >= 0.15:
            share = cv2.GaussianBlur(share, (0, 0), sigma, borderType=cv2.BORDER_REFLECT)
        out += share
    return out


def sigmas_for(layers: list, sigma_of_bin: dict[int, float]) -> list[float]:
    return [sigma_of_bin[round(layer.height_mm / STEP)] for layer in layers]


def assert_same(a: np.ndarray, b: np.ndarray, rel: float = 1e-6) -> None:
    scale = float(np.abs(b).max()) or 1.0
    err = float(np.abs(a.astype(np.float64) - b).max()) / scale
    assert err <= rel, f"max difference {err:.2e} of the largest value"


# -- synthetic height maps: rectangles of random heights, owners, edges ---------------

boxes = st.lists(
    st.tuples(
        st.integers(0, 55),  # row
        st.integers(0, 75),  # column
        st.integers(2, 25),  # rows
        st.integers(2, 25),  # columns
        st.integers(1, 12),  # height in layers
    ),
    min_size=1,
    max_size=6,
)


@settings(max_examples=40, deadline=None)
@given(
    boxes=boxes,
    seed=st.integers(0, 2**31 - 1),
    sigma_scale=st.sampled_from([0.0, 0.3, 1.0, 2.5]),
    with_edges=st.booleans(),
)
def test_per_part_defocus_equals_the_full_field_blur(
    boxes: list[tuple[int, int, int, int, int]], seed: int, sigma_scale: float, with_edges: bool
) -> None:
    """Rectangles (owners) touching, overlapping, at the border; kernels reaching across."""
    rows, cols = 60, 80
    rng = np.random.default_rng(seed)
    height = np.zeros((rows, cols), np.float32)
    owner = np.zeros((rows, cols), np.int32)
    for k, (r, c, h, w, level) in enumerate(boxes):
        height[r : r + h, c : c + w] = level * STEP + rng.uniform(-0.04, 0.04)
        owner[r : r + h, c : c + w] = k + 1
        # a second, lower step inside: two layers on one owner
        height[r : r + h // 2, c : c + w // 2] = max(level - 3, 0) * STEP
    image = rng.random((rows, cols), dtype=np.float32) * 100
    image[owner == 1] = 0.0  # a part in the dark (the backlight's image of any part)
    edges = samples = None
    if with_edges:
        n = int(rng.integers(1, 40))
        flat = rng.choice(rows * cols, size=n, replace=False)
        rr, cc = np.divmod(flat, cols)
        sub_h = rng.integers(0, 13, size=(n, 4)).astype(np.float32) * STEP
        edges = (rr, cc, sub_h)
        samples = rng.random((n, 4), dtype=np.float32) * 100
        # an edge pixel's owner: a part its sub-samples reach (any owner is exact)
        owner[rr, cc] = rng.integers(0, len(boxes) + 1, size=n)
    layers = height_layers(height, STEP, edges, owner=owner)
    all_bins = {round(layer.height_mm / STEP) for layer in layers}
    expected = set(np.unique(np.rint(height / STEP).astype(int)))
    if edges is not None:
        expected |= set(np.unique(np.rint(edges[2] / STEP).astype(int)))
    assert all_bins == expected  # one layer per height bin, no more
    sigma_of_bin = {b: sigma_scale * abs(b - 4) + 0.5 * (b % 3) for b in all_bins}
    sigmas = sigmas_for(layers, sigma_of_bin)
    reference = full_field_defocus(image, height, sigma_of_bin, edges, samples)
    assert_same(defocus(image, layers, sigmas, samples), reference)
    light = layer_light(image, layers, samples)  # what the renderer keeps per source
    assert_same(defocus(image, layers, sigmas, samples, light=light), reference)
    assert_same(_defocus_union(image, layers, sigmas, samples), reference)
    # Without the sub-samples' radiance, an edge pixel's value is shared by coverage;
    # and a multi-channel image blurs channel by channel.
    assert_same(
        defocus(image, layers, sigmas), full_field_defocus(image, height, sigma_of_bin, edges)
    )
    stack = np.dstack([image, 2 * image + 1])
    both = defocus(stack, layers, sigmas)
    assert both.shape == stack.shape
    assert_same(both[..., 1], full_field_defocus(stack[..., 1], height, sigma_of_bin, edges))


def test_pieces_partition_each_layer_by_owner() -> None:
    height = np.zeros((40, 50), np.float32)
    owner = np.zeros((40, 50), np.int32)
    height[5:15, 5:20], owner[5:15, 5:20] = 0.5, 1
    height[20:35, 30:48], owner[20:35, 30:48] = 0.5, 2
    height[22:30, 32:40] = 1.2
    layers = height_layers(height, STEP, owner=owner)
    assert [round(layer.height_mm, 6) for layer in layers] == [0.0, 0.5, 1.2]
    stage, mid, top = layers
    assert [(p.owner, p.box) for p in stage.pieces] == [(0, (0, 40, 0, 50))]
    assert [(p.owner, p.box) for p in mid.pieces] == [(1, (5, 15, 5, 20)), (2, (20, 35, 30, 48))]
    assert [(p.owner, p.box) for p in top.pieces] == [(2, (22, 30, 32, 40))]
    assert mid.box == (5, 35, 5, 48)  # the union: what the former blur padded
    # the pieces' masks add up to the layer, each pixel once
    total = np.zeros(height.shape, np.float32)
    for layer in layers:
        for p in layer.pieces:
            r0, r1, c0, c1 = p.box
            total[r0:r1, c0:c1] += p.mask
    assert np.array_equal(total, np.ones(height.shape, np.float32))


def test_pieces_of_one_owner_blur_together_and_the_stage_takes_all() -> None:
    height = np.zeros((100, 100), np.float32)
    owner = np.zeros((100, 100), np.int32)
    height[10:30, 10:30], owner[10:30, 10:30] = 0.3, 1
    height[14:26, 14:26] = 0.6  # inside part 1
    height[60:90, 60:90], owner[60:90, 60:90] = 0.3, 2
    layers = height_layers(height, STEP, owner=owner)
    _, l3, l6 = layers
    pieces = [*l3.pieces, *l6.pieces]
    assert _margin(2.0) == 9  # OpenCV's kernel for sigma 2 reaches 8 pixels
    clusters = _clusters_per_piece(pieces, _margin(2.0), 100, 100)
    # part 1's two layers in one buffer, part 2 apart: not the union of both parts
    assert sorted((box, sorted(pieces[k].owner for k in ks)) for box, ks in clusters) == [
        ((1, 39, 1, 39), [1, 1]),
        ((51, 99, 51, 99), [2]),
    ]
    everything = _clusters_per_piece([p for layer in layers for p in layer.pieces], 10, 100, 100)
    assert [(box, len(ps)) for box, ps in everything] == [((0, 100, 0, 100), 4)]


# -- the renderer: a packed tray with parts at several heights, near the border ---------

TRAY = """
camera: {image_size: [400, 300], pixel_size_mm: 0.06, blur_per_mm: 0.3, supersample: 4}
stage: {travel_mm: [-2.0, 8.0]}
parts:
  # kernels overlap: gaps of 0.1-0.5 mm (2-8 px) between envelopes; the capacitors and
  # soic2 come within 0.15-0.6 mm of the image border
  - {id: cap, family: alcap-6.3, x_mm: -7.54, y_mm: 4.55, rotation_deg: 0}
  - {id: soic, family: soic-8, x_mm: 0.0, y_mm: 5.8, rotation_deg: 90, z_offset_mm: 0.25}
  - {id: chip, family: chip-1206, x_mm: 4.9, y_mm: 6.0, rotation_deg: 3, z_offset_mm: 0.5}
  - {id: soic2, family: soic-8, x_mm: 9.3, y_mm: 4.2, rotation_deg: 178}
  - {id: cap2, family: alcap-6.3, x_mm: -6.6, y_mm: -4.6, rotation_deg: 7, z_offset_mm: 0.15}
  - {id: chip2, family: chip-1206, x_mm: 0.2, y_mm: -2.0, rotation_deg: -5}
  - {id: chip3, family: chip-1206, x_mm: 0.2, y_mm: 0.0, rotation_deg: 2, z_offset_mm: 0.3}
  - {id: soic3, family: soic-8, x_mm: 5.8, y_mm: -4.2, rotation_deg: 45, z_offset_mm: 0.4}
"""


class UnionRenderer(SceneRenderer):
    _defocus = staticmethod(_defocus_union)


@pytest.fixture(scope="module")
def tray() -> tuple[SceneRenderer, SceneRenderer]:
    scene, _ = parse_scene(TRAY, "tray.yaml")
    return SceneRenderer(scene), UnionRenderer(scene)


@pytest.mark.parametrize("z", [-1.0, 0.2, 0.75, 2.6, 5.55])
def test_renderer_per_part_blur_equals_the_union_box_blur(
    tray: tuple[SceneRenderer, SceneRenderer], z: float
) -> None:
    new, old = tray
    for source in new.sources:
        assert_same(new.basis(source, z), old.basis(source, z))


def test_renderer_layers_are_split_per_part(tray: tuple[SceneRenderer, SceneRenderer]) -> None:
    new, _ = tray
    r = new.rasters
    owners = {p.owner for layer in new.layers for p in layer.pieces}
    assert owners == set(range(len(new.scene.parts) + 1))
    for layer in new.layers:
        for p in layer.pieces:
            r0, r1, c0, c1 = p.box
            assert set(np.unique(r.label[r0:r1, c0:c1][p.mask > 0])) <= {p.owner}
    # Rings and rows of lead tips list their pixels; under the backlight every layer
    # above the stage is dark (the parts are opaque), so it is not blurred at all.
    assert any(p.pixels is not None for layer in new.layers for p in layer.pieces)
    backlight, leds = new._light_of("backlight"), new._light_of("led1.clear")
    for i, layer in enumerate(new.layers):
        assert all(backlight.dark[i]) == (layer.height_mm > STEP / 2)
    assert not any(any(d) for d in leds.dark[1:])
    # At a z where each part's layers blur apart, the blurred area is far less than one
    # field per sigma (what the union boxes cost), yet at least the stage's field.
    rows, cols = new.shape
    sigmas = new.sigmas(2.6)
    groups: dict[int, list[int]] = {}
    for i, s in enumerate(sigmas):
        groups.setdefault(round(s / SIGMA_STEP_PX), []).append(i)
    per_part = union = 0
    for key, members in groups.items():
        pieces = [p for i in members for p in new.layers[i].pieces]
        m = _margin(key * SIGMA_STEP_PX)
        per_part += sum(
            (b[1] - b[0]) * (b[3] - b[2]) for b, _ in _clusters_per_piece(pieces, m, rows, cols)
        )
        r0 = max(min(p.box[0] for p in pieces) - m, 0)
        r1 = min(max(p.box[1] for p in pieces) + m, rows)
        c0 = max(min(p.box[2] for p in pieces) - m, 0)
        c1 = min(max(p.box[3] for p in pieces) + m, cols)
        union += (r1 - r0) * (c1 - c0)
    assert rows * cols <= per_part < 0.7 * union


def test_owner_map_must_match_and_be_non_negative() -> None:
    height = np.zeros((10, 12), np.float32)
    for owner in (np.full((10, 12), -1, np.int32), np.zeros((12, 10), np.int32)):
        with pytest.raises(ValueError, match="owner must be a map of non-negative integers"):
            height_layers(height, STEP, owner=owner)
