"""The simulated station backend: lights and stage in memory, a rendering camera.

Like ophyd's simulated devices, these have exactly the interface of the real ones
(:mod:`flexinspect.station.base`), with seeded randomness. The camera renders the current
light state at the current z from the scene (:mod:`flexinspect.sim.render`); the basis
images are cached per z, so a grab costs a weighted sum, the noise and the quantisation.

Examples
--------
>>> from flexinspect.sim.scene import parse_scene
>>> scene, _ = parse_scene('''
... camera: {image_size: [64, 48], pixel_size_mm: 0.1}
... parts: [{family: chip-1206}]
... ''')
>>> station = SimulatedStation.from_scene(scene)
>>> station.lights.apply(LightState.backlight_only())
>>> station.stage.move_z(0.55)
0.55
>>> frame = station.camera.grab()
>>> frame.shape, frame.dtype.name
((48, 64), 'uint8')
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from flexinspect.lightstate import LightState
from flexinspect.sim.render import SceneRenderer
from flexinspect.sim.scene import Scene, StageModel, load_scene
from flexinspect.sim.sensor import Sensor
from flexinspect.sim.truth import scene_truth
from flexinspect.station.base import MemoryLights, MemoryStage, Station, where_station_is


class SimulatedLights(MemoryLights):
    """The light sources: the last state applied, checked against the layers present."""

    def __init__(self, n_layers: int) -> None:
        super().__init__(n_layers, kind="simulated station")


class SimulatedStage(MemoryStage):
    """The z stage: a position in memory, travel-checked before it moves, landing on the
    nearest step of its resolution."""

    def __init__(
        self, travel_mm: tuple[float, float], start_z_mm: float = 0.0, resolution_mm: float = 0.0
    ) -> None:
        super().__init__(travel_mm, start_z_mm, resolution_mm=resolution_mm, kind="simulated stage")

    @classmethod
    def from_model(cls, model: StageModel) -> SimulatedStage:
        return cls(model.travel_mm, model.start_z_mm, model.resolution_mm)


class SimulatedCamera:
    """A camera that renders the scene under the lights' state at the stage's z.

    With ``read_back``, the state and z are read back from the devices
    (``lights.read_state()``, ``stage.read_z()``: a Modbus station's registers), so that
    a test exercises the whole loop from the registers to the image.
    """

    def __init__(
        self,
        renderer: SceneRenderer,
        lights: Any,
        stage: Any,
        *,
        noise: bool = True,
        read_back: bool = False,
    ) -> None:
        self.renderer = renderer
        self.lights = lights
        self.stage = stage
        self.read_back = read_back
        self.sensor = Sensor(renderer.scene.sensor, noise=noise)
        self.grabs = 0

    def grab(self) -> np.ndarray:
        """One frame (uint8 or uint16, rows x columns) of the current state and z."""
        state, z = where_station_is(self.lights, self.stage, read_back=self.read_back)
        signal = self.renderer.compose(state, z)
        self.grabs += 1
        return self.sensor.expose(signal)

    def render(self, state: LightState, z_mm: float) -> np.ndarray:
        """A frame of ``state`` at ``z_mm`` without touching the lights or the stage."""
        return self.sensor.expose(self.renderer.compose(state, z_mm))


class SimulatedStation:
    """Builds a :class:`~flexinspect.station.base.Station` from a scene."""

    @staticmethod
    def from_scene(
        scene: Scene | str | Path,
        *,
        noise: bool = True,
        cache_bytes: int | None = None,
    ) -> Station:
        """A station whose camera renders ``scene`` (a model, or a path to load).

        ``meta`` carries ``backend``, ``scene`` (name or path), ``black_level``,
        ``bit_depth`` and the scene's ``truth`` (the procedure never reads it).
        """
        source: str
        if isinstance(scene, Scene):
            model = scene
            source = scene.name
        else:
            model, _ = load_scene(scene)
            source = str(scene)
        kwargs: dict[str, Any] = {}
        if cache_bytes is not None:
            kwargs["cache_bytes"] = cache_bytes
        renderer = SceneRenderer(model, **kwargs)
        lights = SimulatedLights(len(model.illumination.layers))
        stage = SimulatedStage.from_model(model.stage)
        camera = SimulatedCamera(renderer, lights, stage, noise=noise)
        return Station(
            lights=lights,
            stage=stage,
            camera=camera,
            pixel_size_mm=model.camera.pixel_size_mm,
            name=f"simulated:{model.name}",
            saturation=model.sensor.saturation_value,
            meta={
                "backend": "simulated",
                "scene": source,
                "bit_depth": model.sensor.bit_depth,
            },
            black_level=float(model.sensor.black_level),
            truth=scene_truth(renderer),
        )
