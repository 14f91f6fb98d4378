"""The replay backend: a recorded stack answers the camera.

Lights and stage keep their state in memory. The stage's travel is the stack's
``travel_mm`` when it gives one, else its recorded z range (a move beyond it is a
:class:`~flexinspect.errors.TravelError`, never a clamp);
it starts at ``start_z_mm`` when the stack gives one, else at the first frame's z. The
camera answers ``grab()`` from the stack for the current light state and z (see
:mod:`flexinspect.stack`).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from flexinspect.errors import InputError, TravelError
from flexinspect.stack import Stack, open_stack
from flexinspect.station.base import MemoryLights, Station

DEFAULT_LAYERS = 3
_EPS = 1e-9


class ReplayLights(MemoryLights):
    """Lights whose state lives in memory; ``n_layers`` ring layers."""

    def __init__(self, n_layers: int = DEFAULT_LAYERS) -> None:
        super().__init__(n_layers, kind="replay station")


class ReplayStage:
    """A z stage in memory with travel limits; counts moves and travel."""

    def __init__(self, travel_mm: tuple[float, float], start_mm: float) -> None:
        lo, hi = travel_mm
        if not lo <= start_mm <= hi:
            raise InputError(f"start z {start_mm:g} mm is outside the travel {lo:g} .. {hi:g} mm")
        self._travel = (float(lo), float(hi))
        self._z = float(start_mm)
        self.moves = 0
        self.travelled_mm = 0.0

    @property
    def z_mm(self) -> float:
        return self._z

    @property
    def travel_mm(self) -> tuple[float, float]:
        return self._travel

    def move_z(self, z_mm: float) -> float:
        lo, hi = self._travel
        if not (lo - _EPS <= z_mm <= hi + _EPS):
            raise TravelError(
                f"move to z = {z_mm:g} mm refused: the stage travel is {lo:g} .. {hi:g} mm"
            )
        self.moves += 1
        self.travelled_mm += abs(z_mm - self._z)
        self._z = float(z_mm)
        return self._z


class ReplayCamera:
    """A camera answering from a stack for the lights' state and the stage's z."""

    def __init__(self, stack: Stack, lights: ReplayLights, stage: ReplayStage) -> None:
        self.stack = stack
        self.lights = lights
        self.stage = stage
        self.grabs = 0

    def grab(self) -> np.ndarray:
        image = self.stack.render(self.lights.state, self.stage.z_mm)
        self.grabs += 1
        return image


def replay_station(stack: Stack | str | Path) -> Station:
    """A :class:`Station` that replays ``stack`` (a :class:`Stack` or its path)."""
    if not isinstance(stack, Stack):
        stack = open_stack(stack)
    lights = ReplayLights(max(DEFAULT_LAYERS, stack.n_layers))
    lo, hi = stack.travel_mm
    if not lo <= stack.start_z_mm <= hi:
        what = "travel" if stack.spec.travel_mm is not None else "recorded z range"
        raise InputError(
            f"{stack.doc.where(('start_z_mm',))}: start_z_mm: {stack.start_z_mm:g} mm is "
            f"outside the {what} {lo:g} .. {hi:g} mm"
        )
    stage = ReplayStage((lo, hi), stack.start_z_mm)
    camera = ReplayCamera(stack, lights, stage)
    return Station(
        lights=lights,
        stage=stage,
        camera=camera,
        pixel_size_mm=stack.pixel_size_mm,
        name=f"replay:{stack.directory}",
        saturation=stack.saturation,
        meta={"stack": str(stack.directory)},
    )
