"""Station faults over Modbus TCP, against both server implementations.

Each fault ends as one HardwareError sentence naming the endpoint, the place and what
happened; the lights are switched off on close.
"""

from __future__ import annotations

import socket
import time
from collections.abc import Iterator

import pytest

from flexinspect.errors import HardwareError
from flexinspect.lightstate import LightState
from flexinspect.station.config import ModbusConfig
from flexinspect.station.modbus import ModbusLights, ModbusLink, ModbusStage

from .modbus_alt import KINDS, Served, raw_client, serve

pytestmark = pytest.mark.timeout(30)


def _config(port: int, **extra: object) -> ModbusConfig:
    base: dict[str, object] = {
        "port": port,
        "map": "default",
        "travel_mm": [-2.0, 8.0],
        "timeout_s": 0.5,
        "retries": 1,
        "retry_delay_s": 0.05,
        "settle_move_s": 0.0,
        "settle_lights_s": 0.0,
        "poll_interval_s": 0.005,
        "move_timeout_s": 0.3,
    }
    base.update(extra)
    return ModbusConfig.model_validate(base)


@pytest.fixture(params=KINDS)
def server(request: pytest.FixtureRequest) -> Iterator[Served]:
    with serve(request.param, speed_mm_s=50.0) as served:
        yield served


@pytest.fixture
def parts(server: Served) -> Iterator[tuple[ModbusLink, ModbusLights, ModbusStage]]:
    link = ModbusLink(_config(server.port))
    link.connect()
    cfg = link.config
    stage = ModbusStage(
        link, cfg.map, (-2.0, 8.0), poll_interval_s=0.005, move_timeout_s=cfg.move_timeout_s
    )
    yield link, ModbusLights(link, cfg.map, 3), stage
    link.close()


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def test_connection_refused() -> None:
    port = _free_port()
    link = ModbusLink(_config(port))
    with pytest.raises(HardwareError) as info:
        link.connect()
    assert str(info.value) == (
        f"modbus 127.0.0.1:{port}: cannot connect (connection refused) after 2 attempts"
    )


def test_exception_code_2_names_the_register(server: Served, parts: tuple) -> None:
    _, lights, stage = parts
    stage.move_z(1.0)
    server.exception_at(10)
    with pytest.raises(HardwareError) as info:
        stage.move_z(2.0)
    assert str(info.value) == (
        f"modbus 127.0.0.1:{server.port}: holding registers 10-11 (z target): "
        "exception code 2 (illegal data address)"
    )
    lights.apply(LightState(backlight=100))  # other registers still answer


def test_a_stalled_move_never_arrives(server: Served, parts: tuple) -> None:
    _, _, stage = parts
    stage.move_z(1.0)
    server.stall_after(1)
    t0 = time.monotonic()
    with pytest.raises(HardwareError) as info:
        stage.move_z(3.0)
    assert time.monotonic() - t0 >= 0.3
    text = str(info.value)
    assert text.startswith(
        f"modbus 127.0.0.1:{server.port}: input register 22 bit 3 (in position): "
        "move to z = 3 mm never arrived within 0.3 s ("
    )
    assert "z actual 2 mm" in text


def test_the_fault_bit_stops_the_move(server: Served, parts: tuple) -> None:
    _, _, stage = parts
    server.fault_on_move(2)
    stage.move_z(1.0)
    with pytest.raises(HardwareError) as info:
        stage.move_z(2.0)
    assert str(info.value) == (
        f"modbus 127.0.0.1:{server.port}: input register 22 bit 2 (fault): the stage "
        "reports a fault during the move to z = 2 mm"
    )


def test_server_killed_mid_run(server: Served, parts: tuple) -> None:
    _, lights, stage = parts
    stage.move_z(1.0)
    lights.apply(LightState(leds=(100, 100, 100)))
    server.stop()
    time.sleep(1.2 if server.kind == "pyModbusTCP" else 0.05)  # its handlers poll at 1 s
    with pytest.raises(HardwareError) as info:
        for z in (1.5, 2.0, 2.5):
            stage.move_z(z)
    assert str(info.value).startswith(f"modbus 127.0.0.1:{server.port}: ")
    assert "connection lost" in str(info.value) or "cannot reconnect" in str(info.value)
    lights.close()  # best effort: must not raise


def test_a_read_survives_a_restart_of_the_device() -> None:
    """Reads are safe to repeat: the link reconnects (bounded) and asks again."""
    with serve("pymodbus") as first:
        port = first.port
        link = ModbusLink(_config(port, retries=3, retry_delay_s=0.1))
        link.connect()
        stage = ModbusStage(link, link.config.map, (-2.0, 8.0))
        assert stage.z_mm == 0.0
    from flexinspect.station.modbus_server import running_server

    with running_server(_config(port), port=port):
        assert stage.z_mm == 0.0
        assert link.reconnects == 1
    link.close()


def test_close_switches_the_lights_off(server: Served, parts: tuple) -> None:
    _, lights, _ = parts
    lights.apply(LightState(backlight=100, leds=(100, 50, 0), projector=30))
    lights.close()
    assert raw_client(server.port).read_holding_registers(0, 8) == [0] * 8
