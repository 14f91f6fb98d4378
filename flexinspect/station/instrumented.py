"""A station wrapped to count and time what the pipeline asks of it.

The steps of the procedure ask the station for light states, moves and grabs and nothing
else; the books (how many grabs, light changes and moves, how long the station took,
how many requests went to its controller, how a replay answered) are kept here, around
the station, not inside the steps. Nothing here knows which backend it wraps: it reads
the station's typed counters (``round_trips``, ``replay_counts``).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from flexinspect.lightstate import LightState
from flexinspect.station.base import ReplayCounts, Station


@dataclass(frozen=True)
class Tally:
    """What the station was asked so far; differences of two tallies are what a step
    or a chip cost (``after - before``)."""

    grabs: int = 0
    light_changes: int = 0
    moves: int = 0
    seconds: dict[str, float] = field(default_factory=dict)
    round_trips: int | None = None
    replay: ReplayCounts | None = None

    def __sub__(self, other: Tally) -> Tally:
        keys = set(self.seconds) | set(other.seconds)
        return Tally(
            grabs=self.grabs - other.grabs,
            light_changes=self.light_changes - other.light_changes,
            moves=self.moves - other.moves,
            seconds={k: self.seconds.get(k, 0.0) - other.seconds.get(k, 0.0) for k in keys},
            round_trips=(
                None
                if self.round_trips is None or other.round_trips is None
                else self.round_trips - other.round_trips
            ),
            replay=(
                None if self.replay is None or other.replay is None else self.replay - other.replay
            ),
        )

    @property
    def station_s(self) -> float:
        """Seconds spent waiting for the station (grabs, moves, light changes)."""
        return sum(self.seconds.values())


class _Lights:
    def __init__(self, owner: InstrumentedStation) -> None:
        self._owner = owner
        self._lights = owner.station.lights

    @property
    def n_layers(self) -> int:
        return self._lights.n_layers

    @property
    def state(self) -> LightState:
        return self._lights.state

    def apply(self, state: LightState) -> None:
        """Set the lights; a state equal to the current one costs nothing."""
        if state == self._lights.state:
            return
        with self._owner.timed("lights"):
            self._lights.apply(state)
        self._owner.light_changes += 1


class _Stage:
    def __init__(self, owner: InstrumentedStation) -> None:
        self._owner = owner
        self._stage = owner.station.stage

    @property
    def z_mm(self) -> float:
        return self._stage.z_mm

    @property
    def travel_mm(self) -> tuple[float, float]:
        return self._stage.travel_mm

    def move_z(self, z_mm: float) -> float:
        with self._owner.timed("move"):
            z = self._stage.move_z(z_mm)
        self._owner.moves += 1
        return z


class _Camera:
    def __init__(self, owner: InstrumentedStation) -> None:
        self._owner = owner
        self._camera = owner.station.camera

    def grab(self) -> np.ndarray:
        with self._owner.timed("grab"):
            image = self._camera.grab()
        self._owner.grabs += 1
        return image


class _Timer:
    def __init__(self, owner: InstrumentedStation, what: str) -> None:
        self._owner, self._what = owner, what

    def __enter__(self) -> None:
        self._t0 = time.perf_counter()

    def __exit__(self, *exc: object) -> None:
        seconds = self._owner.seconds
        seconds[self._what] = seconds.get(self._what, 0.0) + time.perf_counter() - self._t0


class InstrumentedStation:
    """``station`` with its lights, stage and camera counted and timed.

    ``lights``, ``stage`` and ``camera`` have the protocols of
    :mod:`flexinspect.station.base`; :meth:`tally` is what was asked so far.
    """

    def __init__(self, station: Station) -> None:
        self.station = station
        self.grabs = 0
        self.light_changes = 0
        self.moves = 0
        self.seconds: dict[str, float] = {}
        self.lights = _Lights(self)
        self.stage = _Stage(self)
        self.camera = _Camera(self)

    @property
    def pixel_size_mm(self) -> float:
        return self.station.pixel_size_mm

    @property
    def saturation(self) -> float:
        return self.station.saturation

    def timed(self, what: str) -> _Timer:
        """A context that adds its duration to ``seconds[what]``."""
        return _Timer(self, what)

    def tally(self) -> Tally:
        rt = self.station.round_trips
        rc = self.station.replay_counts
        return Tally(
            grabs=self.grabs,
            light_changes=self.light_changes,
            moves=self.moves,
            seconds=dict(self.seconds),
            round_trips=int(rt()) if rt is not None else None,
            replay=rc() if rc is not None else None,
        )


__all__ = ["InstrumentedStation", "Tally"]
