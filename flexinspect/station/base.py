"""The three interfaces the procedure runs over, and the station bundle.

One small protocol per capability, as bluesky does (``Readable``, ``Movable``): the
procedure and the autofocus take these as arguments and never build them, so nothing in
them knows whether it runs on the simulator, a recorded stack or Modbus hardware.
"""

from __future__ import annotations

import contextlib
from dataclasses import dataclass, field
from typing import Protocol, runtime_checkable

import numpy as np

from flexinspect.errors import InputError
from flexinspect.station.lightstate import LightState


@runtime_checkable
class Lights(Protocol):
    """The station's light sources."""

    @property
    def n_layers(self) -> int:
        """How many LED ring layers (each with its diffuser) the station has."""
        ...

    @property
    def state(self) -> LightState:
        """The light state last applied."""
        ...

    def apply(self, state: LightState) -> None:
        """Set every source to ``state``."""
        ...


@runtime_checkable
class Stage(Protocol):
    """The z stage that carries the camera."""

    @property
    def z_mm(self) -> float:
        """Where the camera is now."""
        ...

    @property
    def travel_mm(self) -> tuple[float, float]:
        """The lowest and highest z the stage may move to."""
        ...

    def move_z(self, z_mm: float) -> float:
        """Move to ``z_mm`` and return where the stage actually is.

        A target beyond ``travel_mm`` raises :class:`flexinspect.errors.TravelError`
        before anything moves.
        """
        ...


@runtime_checkable
class Camera(Protocol):
    """The camera: one grayscale frame per call."""

    def grab(self) -> np.ndarray:
        """One grayscale frame, uint8 or uint16, shape (rows, columns)."""
        ...


class MemoryLights:
    """Lights whose state lives in memory (the simulated and replay backends).

    ``apply`` refuses a state that lights a layer the station lacks (an input error) and
    counts how often the state changed.
    """

    def __init__(self, n_layers: int, kind: str = "station") -> None:
        if n_layers < 1:
            raise ValueError("a station needs at least one LED layer")
        self._n_layers = n_layers
        self._kind = kind
        self._state = LightState()
        self.applied = 0
        self.changes = 0

    @property
    def n_layers(self) -> int:
        return self._n_layers

    @property
    def state(self) -> LightState:
        return self._state

    def apply(self, state: LightState) -> None:
        if not isinstance(state, LightState):
            raise TypeError(f"expected a LightState (got {type(state).__name__})")
        if state.n_layers_used > self._n_layers:
            raise InputError(
                f"light state {state.describe()}: lights layer {state.n_layers_used}, but "
                f"the {self._kind} has {self._n_layers} LED layers"
            )
        self.applied += 1
        if state != self._state:
            self.changes += 1
        self._state = state


@dataclass
class Station:
    """Lights, stage and camera of one station, plus what is known of its optics."""

    lights: Lights
    stage: Stage
    camera: Camera
    pixel_size_mm: float
    name: str = "station"
    saturation: float = 255.0
    meta: dict[str, object] = field(default_factory=dict)

    def close(self) -> None:
        """Release the backends (best effort: never raises)."""
        for part in (self.camera, self.stage, self.lights):
            closer = getattr(part, "close", None)
            if callable(closer):
                with contextlib.suppress(Exception):  # closing is best effort
                    closer()
