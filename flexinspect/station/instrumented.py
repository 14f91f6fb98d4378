"""A station wrapped to count and time what the pipeline asks of it.

The steps of the procedure ask the station for light states, moves and grabs and nothing
else; the books (how many grabs, light changes and moves, how long the station took,
how many requests went to its controller, how a replay answered) are kept here, around
the station, not inside the steps. Nothing here knows which backend it wraps: it reads
the station's typed counters (``round_trips``, ``replay_counts``).

The counters are those of a cost model (:data:`COST_MODEL`, :func:`station_cost_s`):
what a plan of grabs, light states and moves would cost on a real station, whatever
the backend it ran on (the simulator answers in milliseconds what a camera answers in
tens of them, and moves no stage at all). A light change is split into what changed on
the station: LED (and backlight, projector) intensities, which switch fast, and
diffusers, which move or settle (ten times as long on the model); a move's cost grows
with its distance.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from flexinspect.lightstate import LightState
from flexinspect.station.base import ReplayCounts, Station


@dataclass(frozen=True)
class Tally:
    """What the station was asked so far; differences of two tallies are what a step
    or a chip cost (``after - before``)."""

    grabs: int = 0
    #: applies that changed the light state (an equal state costs nothing)
    light_changes: int = 0
    moves: int = 0
    seconds: dict[str, float] = field(default_factory=dict)
    round_trips: int | None = None
    replay: ReplayCounts | None = None
    #: light changes that changed an LED layer's, the backlight's or the projector's level
    led_changes: int = 0
    #: light changes that changed a layer's diffuser (an unlit layer's counts as clear)
    diffuser_changes: int = 0
    #: the distance the stage moved: the sum of ``|dz|`` over the moves, in mm
    move_mm: float = 0.0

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
            led_changes=self.led_changes - other.led_changes,
            diffuser_changes=self.diffuser_changes - other.diffuser_changes,
            move_mm=self.move_mm - other.move_mm,
        )

    @property
    def station_s(self) -> float:
        """Seconds spent waiting for the station (grabs, moves, light changes)."""
        return sum(self.seconds.values())


@dataclass(frozen=True)
class CostModel:
    """What each thing a station is asked costs, in seconds.

    ``grab_s`` per frame (exposure and transfer), ``led_change_s`` per light change
    that changes an intensity, ``diffuser_change_s`` per light change that changes a
    diffuser, ``move_s`` per move plus ``move_per_mm_s`` per mm travelled (settling,
    then the distance). The costs add: a change of LEDs and diffusers pays both, which
    is the upper bound of a station that could switch the LEDs while a diffuser settles.
    """

    grab_s: float = 0.040
    led_change_s: float = 0.005
    diffuser_change_s: float = 0.050
    move_s: float = 0.020
    move_per_mm_s: float = 0.010


#: The issue's model of a real station: a grab 40 ms, an LED change 5 ms, a diffuser
#: change 50 ms, a move 20 ms plus 10 ms per mm. The simulated and the replayed station
#: answer in far less (and move nothing), so plans are compared on this model, whatever
#: the backend they ran on.
COST_MODEL = CostModel()


def station_cost_s(tally: Tally, model: CostModel = COST_MODEL) -> float:
    """Seconds a real station would take for what ``tally`` counts, on ``model``.

    Examples
    --------
    >>> cost = station_cost_s(Tally(grabs=10, led_changes=2, diffuser_changes=1, moves=3,
    ...                             move_mm=4.0))
    >>> round(cost, 6)  # 0.400 + 0.010 + 0.050 + 0.060 + 0.040
    0.56
    """
    return (
        tally.grabs * model.grab_s
        + tally.led_changes * model.led_change_s
        + tally.diffuser_changes * model.diffuser_change_s
        + tally.moves * model.move_s
        + tally.move_mm * model.move_per_mm_s
    )


def changed_sources(before: LightState, after: LightState) -> tuple[bool, bool]:
    """Whether going from ``before`` to ``after`` changes an intensity (an LED layer,
    the backlight, the projector) and whether it changes a diffuser.

    A diffuser is compared as a station sets it: an unlit layer's diffuser is clear
    (the Modbus station writes 0 there), so switching a diffused layer off moves its
    diffuser, and a layer that stays off never does. Two equal light states change
    nothing; two different ones change at least one of the two.
    """
    n = max(len(before.leds), len(after.leds), len(before.diffusers), len(after.diffusers))
    layers = range(1, n + 1)
    leds = (
        before.backlight != after.backlight
        or before.projector != after.projector
        or any(before.led(k) != after.led(k) for k in layers)
    )
    diffusers = any(_set_diffuser(before, k) != _set_diffuser(after, k) for k in layers)
    return leds, diffusers


def _set_diffuser(state: LightState, layer: int) -> float:
    return state.diffuser(layer) if state.led(layer) > 0 else 0.0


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
        before = self._lights.state
        if state == before:
            return
        with self._owner.timed("lights"):
            self._lights.apply(state)
        leds, diffusers = changed_sources(before, state)
        self._owner.light_changes += 1
        self._owner.led_changes += leds
        self._owner.diffuser_changes += diffusers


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
        """Move, counting the distance from where the stage was to where it landed."""
        before = self._stage.z_mm
        with self._owner.timed("move"):
            z = self._stage.move_z(z_mm)
        self._owner.moves += 1
        self._owner.move_mm += abs(float(z) - float(before))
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
        self._t0 = self._owner.clock()

    def __exit__(self, *exc: object) -> None:
        seconds = self._owner.seconds
        seconds[self._what] = seconds.get(self._what, 0.0) + self._owner.clock() - self._t0


class InstrumentedStation:
    """``station`` with its lights, stage and camera counted and timed.

    ``lights``, ``stage`` and ``camera`` have the protocols of
    :mod:`flexinspect.station.base`; :meth:`tally` is what was asked so far.

    ``clock`` times the station's calls into ``seconds``: ``time.perf_counter`` (the
    time waited for the station, by default), or ``time.process_time`` to measure the
    CPU that a backend running in this process spends (the simulator's rendering), so
    that a benchmark can tell it from the CPU of the procedure.
    """

    def __init__(self, station: Station, *, clock: Callable[[], float] = time.perf_counter) -> None:
        self.station = station
        self.clock = clock
        self.grabs = 0
        self.light_changes = 0
        self.led_changes = 0
        self.diffuser_changes = 0
        self.moves = 0
        self.move_mm = 0.0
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
            led_changes=self.led_changes,
            diffuser_changes=self.diffuser_changes,
            move_mm=self.move_mm,
        )


__all__ = [
    "COST_MODEL",
    "CostModel",
    "InstrumentedStation",
    "Tally",
    "changed_sources",
    "station_cost_s",
]
