"""The station's cost model: LED and diffuser changes, the distance moved, the seconds.

The counters of :class:`~flexinspect.station.instrumented.InstrumentedStation` are
checked against what the wrapped memory devices count themselves (``changes``,
``travelled_mm``) and against the registers a station writes for a light state (one
level per source, an unlit layer's diffuser clear, as the Modbus station writes them).
"""

from __future__ import annotations

import dataclasses
import itertools
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from flexinspect.errors import TravelError
from flexinspect.lightstate import LightState
from flexinspect.station.base import MemoryLights, MemoryStage, Station
from flexinspect.station.instrumented import (
    COST_MODEL,
    CostModel,
    InstrumentedStation,
    Tally,
    changed_sources,
    station_cost_s,
)

N_LAYERS = 3


class _Camera:
    def grab(self) -> np.ndarray:
        return np.zeros((4, 4), np.uint8)


def _station(travel: tuple[float, float] = (0.0, 10.0), start: float = 0.0,
             resolution: float = 0.0) -> Station:  # fmt: skip
    return Station(
        lights=MemoryLights(N_LAYERS),
        stage=MemoryStage(travel, start, resolution_mm=resolution),
        camera=_Camera(),
        pixel_size_mm=0.05,
    )


LEVELS = st.sampled_from([0.0, 30.0, 100.0])
DIFFUSERS = st.sampled_from([0.0, 40.0, 100.0])


@st.composite
def light_states(draw: st.DrawFn) -> LightState:
    """Light states of up to three layers over a few levels, so that sequences repeat
    states, switch single sources, and leave diffusers of unlit layers set."""
    n = draw(st.integers(0, N_LAYERS))
    return LightState(
        backlight=draw(st.sampled_from([0.0, 100.0])),
        leds=tuple(draw(LEVELS) for _ in range(n)),
        diffusers=tuple(draw(DIFFUSERS) for _ in range(draw(st.integers(0, N_LAYERS)))),
        projector=draw(st.sampled_from([0.0, 100.0])),
    )


def registers(state: LightState) -> tuple[tuple[float, ...], tuple[float, ...]]:
    """What a station is set to for ``state``: the intensities (backlight, each layer,
    projector) and each layer's diffuser, cleared where the layer is unlit."""
    layers = range(1, N_LAYERS + 1)
    levels = (state.backlight, *(state.led(k) for k in layers), state.projector)
    diffusers = tuple(state.diffuser(k) if state.led(k) > 0 else 0.0 for k in layers)
    return levels, diffusers


@settings(max_examples=200, deadline=None)
@given(st.lists(light_states(), max_size=12))
def test_light_changes_split_into_what_the_station_sets(states: list[LightState]) -> None:
    station = _station()
    io = InstrumentedStation(station)
    for state in states:
        io.lights.apply(state)
    tally = io.tally()
    seen = [registers(LightState()), *(registers(s) for s in states)]
    assert tally.led_changes == sum(a[0] != b[0] for a, b in itertools.pairwise(seen))
    assert tally.diffuser_changes == sum(a[1] != b[1] for a, b in itertools.pairwise(seen))
    assert isinstance(station.lights, MemoryLights)
    assert tally.light_changes == station.lights.changes  # what the lights count
    # every change changes an intensity or a diffuser, and neither more often than states
    assert max(tally.led_changes, tally.diffuser_changes) <= tally.light_changes
    assert tally.light_changes <= tally.led_changes + tally.diffuser_changes


@given(light_states(), light_states())
def test_changed_sources_is_symmetric_and_nothing_for_equal_states(
    a: LightState, b: LightState
) -> None:
    assert changed_sources(a, b) == changed_sources(b, a)
    assert changed_sources(a, a) == (False, False)
    assert (a != b) == any(changed_sources(a, b))


@pytest.mark.parametrize(
    ("before", "after", "expected"),
    [
        # dimming a layer: intensities only
        ({"leds": [100, 100]}, {"leds": [100, 30]}, (True, False)),
        # diffusing a lit layer: the diffuser only
        ({"leds": [100, 100]}, {"leds": [100, 100], "diffusers": [0, 100]}, (False, True)),
        # switching a diffused layer off clears its diffuser: both
        ({"leds": [100, 100], "diffusers": [0, 100]}, {"leds": [100]}, (True, True)),
        # a diffuser set on an unlit layer is no change at all
        ({"leds": [100]}, {"leds": [100, 0], "diffusers": [0, 100]}, (False, False)),
        # the backlight and the projector are intensities
        ({"backlight": 100}, {"projector": 100}, (True, False)),
    ],
)
def test_changed_sources_examples(
    before: dict[str, list[float]], after: dict[str, list[float]], expected: tuple[bool, bool]
) -> None:
    assert changed_sources(LightState.parse(before), LightState.parse(after)) == expected


@settings(max_examples=100, deadline=None)
@given(
    start=st.floats(0.0, 10.0),
    targets=st.lists(st.floats(0.0, 10.0), max_size=15),
    resolution=st.sampled_from([0.0, 0.01, 0.25]),
)
def test_move_mm_is_the_distance_between_where_the_stage_was_and_landed(
    start: float, targets: list[float], resolution: float
) -> None:
    station = _station(start=start, resolution=resolution)
    io = InstrumentedStation(station)
    z0 = io.stage.z_mm
    landed = [io.stage.move_z(z) for z in targets]
    tally = io.tally()
    assert tally.moves == len(targets)
    path = [z0, *landed]
    expected = sum(abs(b - a) for a, b in itertools.pairwise(path))
    assert tally.move_mm == pytest.approx(expected, abs=1e-9)
    assert isinstance(station.stage, MemoryStage)
    assert tally.move_mm == pytest.approx(station.stage.travelled_mm, abs=1e-9)


def test_a_refused_move_costs_nothing() -> None:
    io = InstrumentedStation(_station())
    io.stage.move_z(4.0)
    before = io.tally()
    with pytest.raises(TravelError):
        io.stage.move_z(12.0)
    cost = io.tally() - before
    assert (cost.moves, cost.move_mm) == (0, 0.0)
    assert io.stage.z_mm == 4.0


def test_differences_of_tallies_carry_the_new_counters() -> None:
    io = InstrumentedStation(_station())
    io.lights.apply(LightState.all_leds(3))
    io.stage.move_z(3.0)
    before = io.tally()
    io.lights.apply(LightState(leds=(100.0, 100.0, 100.0), diffusers=(100.0,)))
    io.lights.apply(LightState.backlight_only())
    io.stage.move_z(1.0)
    io.stage.move_z(1.5)
    io.camera.grab()
    cost = io.tally() - before
    assert (cost.light_changes, cost.led_changes, cost.diffuser_changes) == (2, 1, 2)
    assert (cost.moves, cost.move_mm, cost.grabs) == (2, pytest.approx(2.5), 1)
    assert Tally() - Tally() == Tally()


def test_the_issues_cost_model() -> None:
    m = COST_MODEL
    assert (m.grab_s, m.led_change_s, m.diffuser_change_s, m.move_s, m.move_per_mm_s) == (
        0.040, 0.005, 0.050, 0.020, 0.010
    )  # fmt: skip
    with pytest.raises(dataclasses.FrozenInstanceError):
        m.grab_s = 0.0  # type: ignore[misc]
    assert station_cost_s(Tally()) == 0.0
    assert station_cost_s(Tally(grabs=3)) == pytest.approx(0.120)
    assert station_cost_s(Tally(moves=2, move_mm=5.0)) == pytest.approx(0.040 + 0.050)
    assert station_cost_s(Tally(led_changes=1, diffuser_changes=1)) == pytest.approx(0.055)
    other = CostModel(grab_s=1.0, led_change_s=0.0, diffuser_change_s=0.0, move_s=0.0,
                      move_per_mm_s=0.0)  # fmt: skip
    assert station_cost_s(Tally(grabs=3, moves=9, move_mm=4.0), other) == 3.0


tallies = st.builds(
    Tally,
    grabs=st.integers(0, 1000),
    light_changes=st.integers(0, 1000),
    moves=st.integers(0, 1000),
    led_changes=st.integers(0, 1000),
    diffuser_changes=st.integers(0, 1000),
    move_mm=st.floats(0.0, 1000.0),
)


@given(tallies, tallies)
def test_the_cost_of_a_difference_is_the_difference_of_the_costs(a: Tally, b: Tally) -> None:
    """A chip's share (``after - before``) costs what the run cost after it, less before."""
    assert math.isclose(
        station_cost_s(a - b), station_cost_s(a) - station_cost_s(b), rel_tol=1e-9, abs_tol=1e-9
    )


def test_the_clock_times_the_station_calls() -> None:
    """With another clock (a benchmark's process time), the seconds are that clock's."""
    ticks = iter(range(0, 1000, 2))
    io = InstrumentedStation(_station(), clock=lambda: float(next(ticks)))
    io.camera.grab()
    io.camera.grab()
    io.stage.move_z(1.0)
    assert io.tally().seconds == {"grab": 4.0, "move": 2.0}
