"""The simulated station backend: the Lights/Stage/Camera protocols, exactly."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from flexinspect.errors import InputError, TravelError
from flexinspect.lightstate import LightState
from flexinspect.sim.scene import parse_scene
from flexinspect.station.base import Camera, Lights, Stage, Station
from flexinspect.station.simulated import (
    SimulatedCamera,
    SimulatedLights,
    SimulatedStage,
    SimulatedStation,
)

ROOT = Path(__file__).resolve().parent.parent
SMALL = ROOT / "fixtures" / "scenes" / "small-three-parts.yaml"

TINY = """
camera: {image_size: [96, 64], pixel_size_mm: 0.06}
sensor: {seed: 5, bit_depth: BITS}
stage: {travel_mm: [-1.0, 3.0], start_z_mm: 0.5}
parts: [{family: chip-1206}]
"""


def tiny(bits: int = 8) -> Station:
    scene, _ = parse_scene(TINY.replace("BITS", str(bits)))
    return SimulatedStation.from_scene(scene)


def test_backends_satisfy_the_protocols() -> None:
    station = SimulatedStation.from_scene(SMALL)
    assert isinstance(station.lights, Lights)
    assert isinstance(station.stage, Stage)
    assert isinstance(station.camera, Camera)
    assert station.pixel_size_mm == 0.06
    assert station.saturation == 255.0
    assert station.meta["backend"] == "simulated"
    assert station.lights.n_layers == 3
    assert station.stage.z_mm == 0.0


def test_lights_reject_a_layer_the_station_lacks() -> None:
    lights = SimulatedLights(3)
    lights.apply(LightState(leds=[100, 0, 100], diffusers=[0, 0, 100]))
    before = lights.state
    with pytest.raises(InputError, match="lights layer 4, but the simulated station has 3"):
        lights.apply(LightState(leds=[0, 0, 0, 100]))
    assert lights.state == before


def test_stage_refuses_moves_beyond_travel_before_moving() -> None:
    stage = SimulatedStage((-1.0, 3.0), start_z_mm=0.5, resolution_mm=0.01)
    assert stage.move_z(1.234) == pytest.approx(1.23)
    with pytest.raises(TravelError):
        stage.move_z(3.5)
    with pytest.raises(TravelError):
        stage.move_z(float("nan"))
    assert stage.z_mm == pytest.approx(1.23)
    assert stage.travel_mm == (-1.0, 3.0)


def test_grab_renders_the_current_state_and_z() -> None:
    station = tiny()
    station.lights.apply(LightState.backlight_only())
    frame = station.camera.grab()
    assert frame.shape == (64, 96) and frame.dtype == np.uint8
    assert frame[0, 0] > 150 and frame[32, 48] < 20  # bright stage, opaque chip
    station.lights.apply(LightState())
    dark = station.camera.grab()
    assert dark.mean() < 6  # black level and noise only


def test_noise_is_seeded_and_fresh_per_grab() -> None:
    a, b = tiny(), tiny()
    for s in (a, b):
        s.lights.apply(LightState.all_leds())
    first_a, first_b = a.camera.grab(), b.camera.grab()
    np.testing.assert_array_equal(first_a, first_b)  # same seed, same frames
    second_a = a.camera.grab()
    assert not np.array_equal(first_a, second_a)  # fresh noise each grab
    diff = first_a.astype(np.float32) - second_a.astype(np.float32)
    assert 0.5 < float(diff.std()) < 5.0


@pytest.mark.parametrize("bits", [12, 16])
def test_deep_sensors_give_uint16(bits: int) -> None:
    station = tiny(bits)
    station.lights.apply(LightState.all_leds())
    frame = station.camera.grab()
    assert frame.dtype == np.uint16
    assert int(frame.max()) <= 2**bits - 1


def test_basis_images_are_cached_per_z() -> None:
    station = tiny()
    camera = station.camera
    assert isinstance(camera, SimulatedCamera)
    station.lights.apply(LightState.all_leds())
    camera.grab()
    cached = dict(camera.renderer._cache)
    camera.grab()
    assert dict(camera.renderer._cache).keys() == cached.keys()
    station.stage.move_z(1.0)
    camera.grab()
    assert len(camera.renderer._cache) == 2 * len(cached)


def test_truth_in_meta() -> None:
    station = SimulatedStation.from_scene(SMALL)
    truth = station.truth
    assert isinstance(truth, dict)
    families = [p["family"] for p in truth["parts"]]
    assert families == ["alcap-6.3", "soic-8", "chip-1206"]
    focus = {p["id"]: p["focus_z_mm"] for p in truth["parts"]}
    assert focus == {"capacitor": 5.4, "soic": 0.2, "chip": 0.57}
