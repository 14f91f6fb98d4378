"""The station wrapper that keeps the books of the pipeline."""

from __future__ import annotations

import numpy as np

from flexinspect.lightstate import LightState
from flexinspect.station.base import MemoryLights, MemoryStage, ReplayCounts, Station
from flexinspect.station.instrumented import InstrumentedStation, Tally


class _Camera:
    def grab(self) -> np.ndarray:
        return np.zeros((4, 4), np.uint8)


def _station(**kw: object) -> Station:
    return Station(
        lights=MemoryLights(3),
        stage=MemoryStage((0.0, 10.0), 0.0),
        camera=_Camera(),
        pixel_size_mm=0.05,
        **kw,  # type: ignore[arg-type]
    )


def test_counts_grabs_moves_and_only_real_light_changes() -> None:
    io = InstrumentedStation(_station())
    before = io.tally()
    io.lights.apply(LightState.all_leds(3))
    io.lights.apply(LightState.all_leds(3))  # the same state: nothing sent
    io.stage.move_z(2.0)
    io.camera.grab()
    io.camera.grab()
    cost = io.tally() - before
    assert (cost.grabs, cost.light_changes, cost.moves) == (2, 1, 1)
    assert set(cost.seconds) == {"lights", "move", "grab"}
    assert cost.station_s >= 0 and cost.round_trips is None and cost.replay is None
    assert io.stage.z_mm == 2.0 and io.lights.state == LightState.all_leds(3)


def test_reads_the_stations_typed_counters() -> None:
    trips = iter(range(100))
    counts = [ReplayCounts(1, 0, 0), ReplayCounts(4, 1, 2)]
    io = InstrumentedStation(
        _station(round_trips=lambda: next(trips), replay_counts=lambda: counts.pop(0))
    )
    a = io.tally()
    b = io.tally()
    cost = b - a
    assert cost.round_trips == 1
    assert cost.replay == ReplayCounts(3, 1, 2)
    assert Tally() - Tally() == Tally()
