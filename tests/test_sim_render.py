"""The renderer: silhouettes, superposition, height-dependent defocus, Fig. 2 facts."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest

from flexinspect.lightstate import LightState
from flexinspect.sim.defocus import defocus, height_layers
from flexinspect.sim.render import SceneRenderer
from flexinspect.sim.scene import load_scene, parse_scene
from flexinspect.sim.sensor import Sensor
from flexinspect.sim.truth import scene_truth

ROOT = Path(__file__).resolve().parent.parent
SMALL = ROOT / "fixtures" / "scenes" / "small-three-parts.yaml"
ALL_CLEAR = LightState.all_leds(3)
ALL_DIFFUSED = LightState(leds=[100, 100, 100], diffusers=[100, 100, 100])


@pytest.fixture(scope="module")
def renderer() -> SceneRenderer:
    scene, _ = load_scene(SMALL)
    return SceneRenderer(scene)


def tenengrad_variance(image: np.ndarray) -> float:
    gx = cv2.Sobel(image, cv2.CV_32F, 1, 0)
    gy = cv2.Sobel(image, cv2.CV_32F, 0, 1)
    return float((gx * gx + gy * gy).var())


def test_backlight_gives_one_opaque_silhouette_per_part(renderer: SceneRenderer) -> None:
    img = renderer.compose(LightState.backlight_only(), 0.0)
    truth = scene_truth(renderer)["parts"]
    stage = cv2.erode((renderer.rasters.label == 0).astype(np.uint8), np.ones((3, 3), np.uint8))
    assert float(img[stage > 0].min()) > 150  # (pixels next to a part are partly covered)
    inside = cv2.erode((renderer.rasters.label > 0).astype(np.uint8), np.ones((5, 5), np.uint8))
    assert float(img[inside > 0].max()) < 1  # opaque: only the blurred edges see light
    n, _, stats, _ = cv2.connectedComponentsWithStats((img < 100).astype(np.uint8))
    boxes = sorted(tuple(int(v) for v in s[:4]) for s in stats[1:])
    assert n - 1 == len(truth)
    for box, part in zip(boxes, sorted(truth, key=lambda p: p["bbox_px"]), strict=True):
        assert np.allclose(box, part["bbox_px"], atol=2)


def test_superposition_of_basis_images(renderer: SceneRenderer) -> None:
    z = 0.7
    both = renderer.compose(LightState(leds=[100, 40], diffusers=[0, 25], backlight=50), z)
    parts = (
        renderer.basis("led1.clear", z)
        + 0.4 * 0.75 * renderer.basis("led2.clear", z)
        + 0.4 * 0.25 * renderer.basis("led2.diffused", z)
        + 0.5 * renderer.basis("backlight", z)
    )
    np.testing.assert_allclose(both, parts, rtol=1e-5, atol=1e-3)


def test_defocus_is_linear_in_the_image() -> None:
    rng = np.random.default_rng(1)
    height = np.zeros((60, 80), np.float32)
    height[10:30, 20:50] = 1.0
    height[35:50, 5:25] = 3.0
    layers = height_layers(height, 0.1)
    sigmas = [0.5, 2.0, 4.0]
    a = rng.random((60, 80), dtype=np.float32)
    b = rng.random((60, 80), dtype=np.float32)
    left = defocus(2.0 * a + 0.5 * b, layers, sigmas)
    right = 2.0 * defocus(a, layers, sigmas) + 0.5 * defocus(b, layers, sigmas)
    np.testing.assert_allclose(left, right, rtol=1e-5, atol=1e-5)
    # Energy is kept away from the borders: blurring moves light, it does not make any.
    assert abs(defocus(a, layers, sigmas)[8:52, 8:72].sum() - a[8:52, 8:72].sum()) < 0.02 * a.sum()


def test_each_part_is_sharpest_at_its_own_height(renderer: SceneRenderer) -> None:
    truth = scene_truth(renderer)["parts"]
    zs = np.arange(-1.0, 7.01, 0.25)
    best = {}
    for part in truth:
        x, y, w, h = part["bbox_px"]
        curve = [
            tenengrad_variance(renderer.compose(ALL_CLEAR, float(z))[y : y + h, x : x + w])
            for z in zs
        ]
        best[part["id"]] = float(zs[int(np.argmax(curve))])
        assert abs(best[part["id"]] - part["focus_z_mm"]) <= 0.5, (part["id"], best)
    assert best["capacitor"] > best["chip"] >= best["soic"]


def test_all_layers_clear_saturate_the_leads_and_diffused_do_not(
    renderer: SceneRenderer,
) -> None:
    sensor = Sensor(renderer.scene.sensor, noise=False)
    r = renderer.rasters
    soic = renderer.scene.parts.index(next(p for p in renderer.scene.parts if p.id == "soic"))
    leads = (r.label == soic + 1) & (r.material == r.materials.index("tin"))
    flat = leads & (np.abs(r.normal[2]) > 0.999)
    clear = sensor.expose(renderer.compose(ALL_CLEAR, 0.2)).astype(np.float32)
    diffused = sensor.expose(renderer.compose(ALL_DIFFUSED, 0.2)).astype(np.float32)
    assert (clear[flat] >= 255).mean() > 0.5  # Fig. 2c: saturated highlights
    assert (diffused[leads] >= 255).mean() == 0.0  # Fig. 2d: none
    assert diffused[leads].mean() < 0.7 * clear[leads].mean()  # dimmer
    # ... and more even: the radiance of the bends comes closer to that of the flats.
    rad_c, rad_d = renderer.compose(ALL_CLEAR, 0.2), renderer.compose(ALL_DIFFUSED, 0.2)
    bend = leads & (np.abs(r.normal[2]) < 0.95)
    ratio_c = np.median(rad_c[bend]) / np.median(rad_c[flat])
    ratio_d = np.median(rad_d[bend]) / np.median(rad_d[flat])
    assert ratio_d > ratio_c


def test_top_layer_alone_highlights_the_flat_lead_parts(renderer: SceneRenderer) -> None:
    r = renderer.rasters
    img = renderer.compose(LightState(leds=[100]), 0.2)
    tin = r.material == r.materials.index("tin")
    flat = tin & (r.normal[2] > 0.999)
    bend = tin & (r.normal[2] < 0.9)
    assert np.median(img[flat]) > 5 * np.median(img[bend])  # Fig. 2b: coaxial-like


def test_defects_change_the_leads() -> None:
    base = """
camera: {image_size: [160, 160], pixel_size_mm: 0.05}
parts:
  - family: soic-8
    defects: DEFECTS
"""

    def lead_blobs(defects: str) -> tuple[int, dict[str, object], list[tuple[int, ...]]]:
        scene, _ = parse_scene(base.replace("DEFECTS", defects))
        rend = SceneRenderer(scene)
        r = rend.rasters
        tin = (r.material == r.materials.index("tin")).astype(np.uint8)
        n, _, stats, _ = cv2.connectedComponentsWithStats(tin)
        return n - 1, scene_truth(rend)["parts"][0], [tuple(s) for s in stats[1:]]

    n, truth, _ = lead_blobs("[]")
    assert n == 8 and truth["leads"]["count"] == 8
    n, truth, _ = lead_blobs("[{kind: missing_lead, lead: 3}]")
    assert n == 7 and truth["leads"]["count"] == 7 and truth["leads"]["expected"] == 8
    _, _, nominal = lead_blobs("[]")
    _, _, wide = lead_blobs("[{kind: lead_width, lead: 1, width_mm: 0.6}]")
    widths = sorted(s[2] for s in wide)
    assert widths[-1] - sorted(s[2] for s in nominal)[-1] >= 3  # 0.19 mm = 3.8 px wider
    _, _, bent = lead_blobs("[{kind: bent_lead, lead: 2, offset_mm: 0.3}]")
    assert max(s[2] for s in bent) >= max(s[2] for s in nominal) + 5


def test_rotation_and_offset_move_the_silhouette() -> None:
    text = """
camera: {image_size: [200, 200], pixel_size_mm: 0.05}
parts: [{family: chip-1206, defects: DEFECTS}]
"""

    def bbox(defects: str) -> list[int]:
        scene, _ = parse_scene(text.replace("DEFECTS", defects))
        return list(scene_truth(SceneRenderer(scene))["parts"][0]["bbox_px"])

    x, y, w, h = bbox("[]")
    assert abs(w - 64) <= 1 and abs(h - 32) <= 1
    _, _, w90, h90 = bbox("[{kind: rotation, deg: 90}]")
    assert abs(w90 - h) <= 1 and abs(h90 - w) <= 1
    x2, y2, _, _ = bbox("[{kind: offset, dx_mm: 1.0, dy_mm: 0.5}]")
    assert (x2 - x, y2 - y) == (20, -10)  # rows grow with -y


def test_edges_are_anti_aliased_by_area_coverage() -> None:
    """With camera.supersample the silhouette's dark area is the part's area at any
    sub-pixel position; sampled at pixel centres only, it jumps by whole pixels."""

    def dark_area(supersample: int, dx: float) -> float:
        scene, _ = parse_scene(
            f"""
camera: {{image_size: [240, 160], pixel_size_mm: 0.02, supersample: {supersample}}}
illumination: {{backlight: {{falloff: 0}}}}
parts: [{{family: chip-1206, x_mm: {dx}, rotation_deg: 7}}]
"""
        )
        rend = SceneRenderer(scene)
        img = rend.compose(LightState.backlight_only(), 0.57)
        return float((1 - img / 230.0)[5:-5, 5:-5].sum()) * 0.02**2

    offsets = np.linspace(0.0, 0.02, 5)
    smooth = [dark_area(4, dx) for dx in offsets]
    assert max(abs(a - 3.2 * 1.6) for a in smooth) < 0.0005  # 0.01 % of 5.12 mm^2
    stepped = [dark_area(1, dx) for dx in offsets]
    assert max(stepped) - min(stepped) > 2 * (max(smooth) - min(smooth))


def test_edge_samples_follow_the_multi_jittered_pattern() -> None:
    from flexinspect.sim.geometry import multi_jitter_offsets

    ox, oy = multi_jitter_offsets(4)
    assert len(ox) == 16
    # one sample per cell, one per sub-column and one per sub-row
    assert len(set(np.floor((ox + 0.5) * 4).astype(int) * 4 + np.floor((oy + 0.5) * 4))) == 16
    assert len(set(np.floor((ox + 0.5) * 16).astype(int))) == 16
    assert len(set(np.floor((oy + 0.5) * 16).astype(int))) == 16
