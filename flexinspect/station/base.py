"""The three interfaces the procedure runs over, and the station bundle.

One small protocol per capability, as bluesky does (``Readable``, ``Movable``): the
procedure and the autofocus take these as arguments and never build them, so nothing in
them knows whether it runs on the simulator, a recorded stack or Modbus hardware.
"""

from __future__ import annotations

import contextlib
import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, Protocol, runtime_checkable

import numpy as np

from flexinspect.errors import InputError, TravelError
from flexinspect.lightstate import LightState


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


_Z_EPS = 1e-9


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


class MemoryStage:
    """A z stage whose position lives in memory (the simulated and replay backends).

    A move beyond the travel (or to a z that is not a number) raises
    :class:`~flexinspect.errors.TravelError` before anything moves; with a resolution
    the stage lands on the nearest step. Counts moves and the distance travelled.
    """

    def __init__(
        self,
        travel_mm: tuple[float, float],
        start_mm: float,
        *,
        resolution_mm: float = 0.0,
        kind: str = "stage",
    ) -> None:
        lo, hi = float(travel_mm[0]), float(travel_mm[1])
        if not lo <= hi:
            raise ValueError(f"travel_mm must be (lowest, highest), got {travel_mm}")
        if not lo - _Z_EPS <= start_mm <= hi + _Z_EPS:
            raise InputError(f"start z {start_mm:g} mm is outside the travel {lo:g} .. {hi:g} mm")
        self._travel = (lo, hi)
        self.resolution_mm = float(resolution_mm)
        self._kind = kind
        self._z = self._snap(float(start_mm))
        self.moves = 0
        self.travelled_mm = 0.0

    @property
    def z_mm(self) -> float:
        return self._z

    @property
    def travel_mm(self) -> tuple[float, float]:
        return self._travel

    def _snap(self, z: float) -> float:
        if self.resolution_mm > 0:
            z = round(z / self.resolution_mm) * self.resolution_mm
        lo, hi = self._travel
        return min(max(round(z, 9), lo), hi)

    def move_z(self, z_mm: float) -> float:
        lo, hi = self._travel
        z = float(z_mm)
        if not math.isfinite(z) or not lo - _Z_EPS <= z <= hi + _Z_EPS:
            raise TravelError(
                f"{self._kind}: move to z = {z_mm:g} mm refused: the travel is {lo:g} .. {hi:g} mm"
            )
        target = self._snap(z)
        self.moves += 1
        self.travelled_mm += abs(target - self._z)
        self._z = target
        return self._z


def where_station_is(lights: Any, stage: Any, *, read_back: bool) -> tuple[LightState, float]:
    """The light state and z a camera should answer for: what was applied and where the
    stage is, or, with ``read_back``, what the devices report (``lights.read_state()``,
    ``stage.read_z()``: a Modbus station's registers)."""
    if read_back:
        return lights.read_state(), stage.read_z()
    return lights.state, stage.z_mm


def is_fixed_travel(travel_mm: tuple[float, float]) -> bool:
    """Whether a travel ``[z, z]`` allows no move (the replay of a stack with frames at
    one z only): there is no focus to search, and no step has to fit."""
    lo, hi = travel_mm
    return hi - lo <= _Z_EPS


def fixed_z_mm(stage: Stage) -> float | None:
    """The z of a stage that cannot move (:func:`is_fixed_travel`), else None."""
    return float(stage.travel_mm[0]) if is_fixed_travel(stage.travel_mm) else None


@dataclass(frozen=True)
class ReplayCounts:
    """How a replayed stack answered the grabs so far (see ``flexinspect.stack``):
    a frame of the light state at that z, at the nearest z within the tolerance, or
    composed by superposition. Subtract two readings for the grabs in between."""

    exact: int = 0
    nearest: int = 0
    superposed: int = 0

    @property
    def total(self) -> int:
        return self.exact + self.nearest + self.superposed

    def __sub__(self, other: ReplayCounts) -> ReplayCounts:
        return ReplayCounts(
            self.exact - other.exact,
            self.nearest - other.nearest,
            self.superposed - other.superposed,
        )


@dataclass
class Station:
    """Lights, stage and camera of one station, plus what is known of its optics.

    What the pipeline reads of a station is typed: ``saturation`` (the camera's full
    scale) and ``black_level`` (its offset, DN; None where the camera does not say);
    ``replay_counts``, on a station whose camera answers from a recorded stack, reads
    how the stack answered the grabs so far (:class:`ReplayCounts`); ``round_trips``, on
    a station that talks to a controller, reads the requests sent so far; ``truth`` is
    the ground truth of a simulated scene or a stack that carries one (recordings keep
    it; the procedure never reads it); ``z_values``, on a station that can answer a
    light state only at some z (a replay), lists them. ``meta`` holds what a backend
    tells people (its kind, endpoint, link): diagnostics that no step of the pipeline
    reads.
    """

    lights: Lights
    stage: Stage
    camera: Camera
    pixel_size_mm: float
    name: str = "station"
    saturation: float = 255.0
    meta: dict[str, object] = field(default_factory=dict)
    replay_counts: Callable[[], ReplayCounts] | None = None
    round_trips: Callable[[], int] | None = None
    black_level: float | None = 0.0
    truth: dict[str, Any] | None = None
    #: The only z at which the station can answer a light state (a replayed stack: the
    #: z it recorded the state at), or None where any z of the travel will do.
    z_values: Callable[[LightState], list[float]] | None = None

    def close(self) -> None:
        """Release the backends (best effort: never raises)."""
        for part in (self.camera, self.stage, self.lights):
            closer = getattr(part, "close", None)
            if callable(closer):
                with contextlib.suppress(Exception):  # closing is best effort
                    closer()
