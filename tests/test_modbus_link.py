"""The Modbus client backend against two server implementations (pymodbus, pyModbusTCP).

Addressing and word order are checked with a raw pyModbusTCP client that knows nothing
of flexinspect's codec: a light state is 0..1000 in holding registers 0-7, a z target of
12.345 mm is 12345 um in holding registers 10-11, high word first.
"""

from __future__ import annotations

from collections.abc import Iterator
from typing import Any

import pytest
from hypothesis import given
from hypothesis import strategies as st

from flexinspect.errors import TravelError
from flexinspect.lightstate import LightState
from flexinspect.station.config import ModbusConfig, Signal
from flexinspect.station.modbus import (
    ModbusLights,
    ModbusLink,
    ModbusStage,
    decode,
    encode,
    plan_blocks,
)

from .modbus_alt import KINDS, Served, raw_client, serve

pytestmark = pytest.mark.timeout(30)


def _config(port: int, **extra: object) -> ModbusConfig:
    return ModbusConfig.model_validate(
        {
            "port": port,
            "map": "default",
            "travel_mm": [-2.0, 8.0],
            "timeout_s": 1.0,
            "retries": 1,
            "retry_delay_s": 0.05,
            "settle_move_s": 0.0,
            "settle_lights_s": 0.0,
            "poll_interval_s": 0.005,
            "move_timeout_s": 3.0,
            **extra,
        }
    )


@pytest.fixture(params=KINDS)
def server(request: pytest.FixtureRequest) -> Iterator[Served]:
    with serve(request.param) as served:
        yield served


@pytest.fixture
def link(server: Served) -> Iterator[ModbusLink]:
    link = ModbusLink(_config(server.port))
    link.connect()
    yield link
    link.close()


def _stage(link: ModbusLink) -> ModbusStage:
    return ModbusStage(
        link, link.config.map, (-2.0, 8.0), poll_interval_s=0.005, move_timeout_s=3.0
    )


def test_a_light_change_is_one_write_of_counts(server: Served, link: ModbusLink) -> None:
    lights = ModbusLights(link, link.config.map, 3)
    state = LightState(backlight=50, leds=(100, 0, 33.3), diffusers=(0, 0, 100), projector=12.5)
    before = link.round_trips
    lights.apply(state)
    assert link.round_trips - before == 1
    assert raw_client(server.port).read_holding_registers(0, 8) == [
        500,
        1000,
        0,
        333,
        0,
        0,
        1000,
        125,
    ]
    assert lights.read_state() == state
    assert lights.state == state


def test_diffuser_of_an_unlit_layer_is_written_clear(server: Served, link: ModbusLink) -> None:
    lights = ModbusLights(link, link.config.map, 3)
    lights.apply(LightState(leds=(100, 0, 0), diffusers=(0, 100, 100)))
    assert raw_client(server.port).read_holding_registers(0, 8) == [0, 1000, 0, 0, 0, 0, 0, 0]


@pytest.mark.parametrize("kind", KINDS)
@pytest.mark.parametrize(
    ("z_mm", "words"),
    [(12.345, [0, 12345]), (-1.234, [0xFFFF, 0x10000 - 1234]), (70.0, [1, 70000 - 65536])],
)
def test_z_target_is_micrometres_high_word_first(kind: str, z_mm: float, words: list[int]) -> None:
    # A travel up to 80 mm, so that the words of a target above 65.535 mm can be checked.
    with serve(kind, travel_mm=(-2.0, 80.0), speed_mm_s=2000.0) as server:
        link = ModbusLink(_config(server.port, travel_mm=[-2.0, 80.0]))
        link.connect()
        try:
            stage = ModbusStage(
                link, link.config.map, (-2.0, 80.0), poll_interval_s=0.005, move_timeout_s=1.0
            )
            assert stage.move_z(z_mm) == pytest.approx(z_mm)
            assert raw_client(server.port).read_holding_registers(10, 2) == words
        finally:
            link.close()


def test_move_reads_the_actual_position_back(server: Served, link: ModbusLink) -> None:
    stage = _stage(link)
    assert stage.move_z(1.5) == pytest.approx(1.5)
    assert stage.z_mm == pytest.approx(1.5)
    assert stage.move_z(-0.25) == pytest.approx(-0.25)
    high, low, status = raw_client(server.port).read_input_registers(20, 3)
    assert (high, low) == (0xFFFF, 0x10000 - 250)
    assert status & 0b1001 == 0b1000  # in position, not moving
    assert raw_client(server.port).read_holding_registers(12, 1) == [1]


def test_a_move_costs_target_command_and_polls(link: ModbusLink) -> None:
    stage = _stage(link)
    before = link.round_trips
    stage.move_z(0.5)
    # target, command, then one request per poll (z actual read with the status)
    assert link.round_trips - before == 2 + stage.polls


def test_moving_again_to_the_same_z_sends_nothing(link: ModbusLink) -> None:
    stage = _stage(link)
    stage.move_z(0.75)
    before = link.round_trips
    assert stage.move_z(0.75) == pytest.approx(0.75)
    assert link.round_trips == before


@pytest.mark.parametrize("z_mm", [8.5, -2.001, float("nan")])
def test_travel_refusal_sends_nothing(server: Served, link: ModbusLink, z_mm: float) -> None:
    stage = _stage(link)
    trips, requests = link.round_trips, server.requests
    with pytest.raises(
        TravelError,
        match=r"holding registers 10-11 \(z target\): move to z = "
        r".* mm refused before sending: the stage travel is -2 \.\. 8 mm",
    ):
        stage.move_z(z_mm)
    assert (link.round_trips, server.requests) == (trips, requests)


def test_home_waits_for_homed(link: ModbusLink) -> None:
    stage = _stage(link)
    stage.move_z(1.0)
    assert stage.home() == pytest.approx(0.0)


# -- the codec and the request plan ------------------------------------------------------

SIGNALS = [
    Signal(table="holding_register", address=0, data_type=t, word_order=w, scale=s)
    for t in ("int32", "uint32", "float32")
    for w in ("big", "little")
    for s in (1.0, 1000.0)
]


@pytest.mark.parametrize("sig", SIGNALS, ids=lambda s: f"{s.data_type}-{s.word_order}-{s.scale:g}")
@given(value=st.floats(min_value=0, max_value=2000, allow_nan=False))
def test_encode_decode_round_trip(sig: Signal, value: float) -> None:
    back = decode(sig, encode(sig, value))
    step = 1 / sig.scale if sig.data_type != "float32" else abs(value) * 1e-6 + 1e-6
    assert abs(back - value) <= step / 2 + 1e-12


def test_word_order_little_swaps_the_words() -> None:
    big = Signal(table="holding_register", address=0, data_type="int32", scale=1000)
    little = big.model_copy(update={"word_order": "little"})
    assert encode(big, 70.0) == [1, 4464]
    assert encode(little, 70.0) == [4464, 1]


def test_int16_holds_negative_counts() -> None:
    sig = Signal(table="holding_register", address=0, data_type="int16")
    assert encode(sig, -2) == [0xFFFE]
    assert decode(sig, [0xFFFE]) == -2
    with pytest.raises(ValueError, match="beyond the int16 range"):
        encode(sig, 40000)


def test_status_bits_and_z_actual_are_one_read() -> None:
    m = _config(1502).map
    blocks = plan_blocks(
        [(n, getattr(m, n)) for n in ("moving", "homed", "fault", "in_position", "z_actual")]
    )
    assert len(blocks) == 1
    assert (
        blocks[0].where() == "input registers 20-22 (z_actual, moving, homed, fault, in_position)"
    )
    lights = plan_blocks(m.light_signals())
    assert [(b.address, b.count) for b in lights] == [(0, 8)]


# -- the legacy pymodbus datastore's off-by-one, against pyModbusTCP ---------------------


def test_legacy_sequential_block_is_one_off(tmp_path: object) -> None:
    """``ModbusSequentialDataBlock(1, values)`` serves values[0] at wire address 0.

    flexinspect's server uses SimData, whose addresses are the wire addresses; this
    documents why (docs/station.md).
    """
    import asyncio
    import threading

    from pymodbus.datastore import (
        ModbusDeviceContext,
        ModbusSequentialDataBlock,
        ModbusServerContext,
    )
    from pymodbus.server import ModbusTcpServer

    context = ModbusServerContext(
        devices=ModbusDeviceContext(hr=ModbusSequentialDataBlock(1, [7, 8, 9])), single=True
    )
    ready = threading.Event()
    box: dict[str, Any] = {}

    async def main() -> None:
        server = ModbusTcpServer(context, address=("127.0.0.1", 0))
        await server.serve_forever(background=True)
        box["port"] = server.transport.sockets[0].getsockname()[1]  # type: ignore[attr-defined]
        box["stop"] = asyncio.Event()
        box["loop"] = asyncio.get_running_loop()
        ready.set()
        await box["stop"].wait()
        await server.shutdown()
        for _ in range(5):
            await asyncio.sleep(0)

    thread = threading.Thread(target=asyncio.run, args=(main(),), daemon=True)
    thread.start()
    assert ready.wait(10)
    try:
        client = raw_client(int(box["port"]))
        assert client.read_holding_registers(0, 3) == [7, 8, 9]
        client.close()
    finally:
        box["loop"].call_soon_threadsafe(box["stop"].set)
        thread.join(10)
