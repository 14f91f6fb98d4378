"""A run's overall deadline, enforced in the station layer.

Every station a run opens (simulated, replay or Modbus) gets a :class:`Deadline`
(``run_deadline_s`` of the station file; :data:`~flexinspect.station.config.
DEFAULT_RUN_DEADLINE_S` elsewhere). :func:`with_deadline` puts a thin guard in front of
the station's lights, stage and camera: once the deadline has passed, every light
change, move and grab raises :class:`~flexinspect.errors.HardwareError` (exit 3), so a
run stops as on a fault wherever it is, and the procedure needs no change. Switching
every light off is always allowed, so a run past its deadline still leaves the lights
off.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Any

import numpy as np

from flexinspect.errors import HardwareError
from flexinspect.lightstate import LightState
from flexinspect.station.base import Station
from flexinspect.station.config import DEFAULT_RUN_DEADLINE_S


class Deadline:
    """``seconds`` from now (by ``clock``); :meth:`check` raises once they have passed."""

    def __init__(
        self,
        seconds: float = DEFAULT_RUN_DEADLINE_S,
        *,
        name: str = "station",
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        if not seconds > 0:
            raise ValueError(f"a deadline needs seconds > 0 (got {seconds})")
        self.seconds = float(seconds)
        self.name = name
        self.clock = clock
        self.start = clock()

    @property
    def remaining_s(self) -> float:
        return self.seconds - (self.clock() - self.start)

    @property
    def expired(self) -> bool:
        return self.remaining_s <= 0

    def check(self, doing: str) -> None:
        """Raise :class:`HardwareError` when the deadline has passed."""
        if self.expired:
            raise HardwareError(
                f"{self.name}: run deadline of {self.seconds:g} s (run_deadline_s) exceeded "
                f"before {doing}; the run stops as on a fault"
            )


class _Guard:
    """Delegates every attribute to the guarded part (counters, ``read_state``,
    ``close``, ...)."""

    def __init__(self, inner: Any, deadline: Deadline) -> None:
        self.inner = inner
        self.deadline = deadline

    def __getattr__(self, name: str) -> Any:
        return getattr(self.inner, name)


class DeadlineLights(_Guard):
    @property
    def n_layers(self) -> int:
        return int(self.inner.n_layers)

    @property
    def state(self) -> LightState:
        state: LightState = self.inner.state
        return state

    def apply(self, state: LightState) -> None:
        if state != LightState():  # switching everything off is always allowed
            describe = state.describe() if isinstance(state, LightState) else repr(state)
            self.deadline.check(f"the light change to {describe}")
        self.inner.apply(state)


class DeadlineStage(_Guard):
    @property
    def z_mm(self) -> float:
        return float(self.inner.z_mm)

    @property
    def travel_mm(self) -> tuple[float, float]:
        travel: tuple[float, float] = self.inner.travel_mm
        return travel

    def move_z(self, z_mm: float) -> float:
        self.deadline.check(f"the move to z = {z_mm:g} mm")
        return float(self.inner.move_z(z_mm))


class DeadlineCamera(_Guard):
    def grab(self) -> np.ndarray:
        self.deadline.check("a grab")
        image: np.ndarray = self.inner.grab()
        return image


def with_deadline(
    station: Station,
    seconds: float = DEFAULT_RUN_DEADLINE_S,
    *,
    clock: Callable[[], float] = time.monotonic,
) -> Station:
    """Guard ``station``'s lights, stage and camera with a deadline ``seconds`` from now
    (in place; returns the station). ``station.meta["deadline"]`` is the
    :class:`Deadline`."""
    deadline = Deadline(seconds, name=station.name, clock=clock)
    station.lights = DeadlineLights(station.lights, deadline)
    station.stage = DeadlineStage(station.stage, deadline)
    station.camera = DeadlineCamera(station.camera, deadline)
    station.meta["deadline"] = deadline
    return station
