"""Recording a run: every grabbed frame, with its light state and z, into a stack.

A :class:`RecordingCamera` stands in front of the station's camera and writes each frame
it passes on into a ``flexinspect-stack/1`` stack (:class:`~flexinspect.stack.StackWriter`)
with the light state of the lights and the z the stage reports (on a Modbus station the
position read back from the controller). A second grab at a light state and z already
recorded returns the recorded frame, so what the run saw is exactly what a replay of the
stack answers, and ``flexinspect run --replay`` reproduces the report.

With ``basis``, after each window's autofocus one frame per single source (backlight,
each layer clear and diffused, projector) is recorded at the focused z, so that a replay
can also answer light states the run did not try, by superposition.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import numpy as np

from flexinspect.stack import StackWriter
from flexinspect.station.base import Camera, Lights, Stage, Station
from flexinspect.station.lightstate import LightState

_Z_DECIMALS = 6


def basis_states(n_layers: int) -> list[LightState]:
    """One light state per single source, each at 100 %."""
    states = [LightState(backlight=100)]
    for k in range(1, n_layers + 1):
        leds = tuple(100.0 if i == k else 0.0 for i in range(1, k + 1))
        states.append(LightState(leds=leds))
        states.append(LightState(leds=leds, diffusers=leds))
    states.append(LightState(projector=100))
    return states


class RecordingCamera:
    """A camera that records what it grabs (see the module docstring)."""

    def __init__(self, camera: Camera, lights: Lights, stage: Stage, writer: StackWriter) -> None:
        self.camera = camera
        self.lights = lights
        self.stage = stage
        self.writer = writer
        self._frames: dict[tuple[LightState, float], np.ndarray] = {}

    def grab(self) -> np.ndarray:
        state = self.lights.state
        z = self.stage.z_mm
        key = (state, round(z, _Z_DECIMALS))
        known = self._frames.get(key)
        if known is not None:
            return known
        image = self.camera.grab()
        self.writer.add(image, z, state)
        self._frames[key] = image
        return image

    def record_basis(self, _z_mm: float) -> None:
        """Grab (and so record) every single-source state where the stage is now."""
        before = self.lights.state
        for state in basis_states(self.lights.n_layers):
            self.lights.apply(state)
            self.grab()
        self.lights.apply(before)

    @property
    def frames(self) -> int:
        return len(self._frames)

    def close(self) -> None:
        closer = getattr(self.camera, "close", None)
        if callable(closer):
            closer()


def start_recording(
    station: Station, out: str | Path, *, overwrite: bool = False
) -> tuple[RecordingCamera, StackWriter]:
    """Put a recorder in front of ``station``'s camera; returns it and its writer.

    The stack keeps the station's pixel size, black level, saturation, start z and
    travel, so that its replay station moves like the recorded one.
    """
    writer = StackWriter(
        out,
        pixel_size_mm=station.pixel_size_mm,
        black_level=float(station.meta.get("black_level", 0.0)),  # type: ignore[arg-type]
        saturation=station.saturation,
        start_z_mm=station.stage.z_mm,
        travel_mm=station.stage.travel_mm,
        overwrite=overwrite,
    )
    recorder = RecordingCamera(station.camera, station.lights, station.stage, writer)
    station.camera = recorder
    return recorder, writer


BasisHook = Callable[[float], None]
