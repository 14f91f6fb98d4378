"""The simulated device answers as a strict PLC does, to two independent clients
(pymodbus and pyModbusTCP): exception code 2 for any address no signal uses (read or
write, a request straddling one, beyond the map, a value it only reports), exception
code 3 for a value out of its register's range (the whole request refused, nothing
written), exception code 11 for another unit id."""

from __future__ import annotations

import shutil
import subprocess
from collections.abc import Iterator
from typing import Any

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from pymodbus.client import ModbusTcpClient
from pyModbusTCP.client import ModbusClient

from flexinspect.station.config import ModbusConfig
from flexinspect.station.modbus_server import RunningServer, running_server

pytestmark = pytest.mark.timeout(60)

CONFIG = ModbusConfig.model_validate({"map": "default", "travel_mm": [-2.0, 8.0]})
MAPPED_HR = {0, 1, 2, 3, 4, 5, 6, 7, 10, 11, 12}
MAPPED_IR = {20, 21, 22}


@pytest.fixture(scope="module")
def server() -> Iterator[RunningServer]:
    with running_server(CONFIG) as srv:
        yield srv


@pytest.fixture(scope="module")
def alt(server: RunningServer) -> Iterator[ModbusClient]:
    client = ModbusClient(host="127.0.0.1", port=server.port, unit_id=1, timeout=2.0)
    client.open()
    yield client
    client.close()


@pytest.fixture(scope="module")
def pm(server: RunningServer) -> Iterator[ModbusTcpClient]:
    client = ModbusTcpClient("127.0.0.1", port=server.port, timeout=2.0, retries=0)
    assert client.connect()
    yield client
    client.close()


@pytest.fixture(autouse=True)
def _lights_off(server: RunningServer) -> None:
    server.state.image["holding_register"][0:8] = [0] * 8


def _code(answer: Any) -> int:
    """The exception code of a pymodbus answer, 0 when it is not an exception."""
    return int(getattr(answer, "exception_code", 0)) if answer.isError() else 0


def test_a_light_beyond_1000_is_exception_3_and_nothing_is_written(
    alt: ModbusClient, pm: ModbusTcpClient
) -> None:
    assert alt.write_multiple_registers(0, [5000]) is False
    assert alt.last_except == 3
    assert alt.write_single_register(1, 1001) is False
    assert alt.last_except == 3
    # one value out of range refuses the whole request
    assert alt.write_multiple_registers(0, [100, 200, 300, 400, 500, 600, 700, 1001]) is False
    assert alt.last_except == 3
    assert alt.read_holding_registers(0, 8) == [0] * 8
    assert _code(pm.write_registers(0, [5000], device_id=1)) == 3
    assert _code(pm.write_register(7, 0xFFFF, device_id=1)) == 3
    assert pm.read_holding_registers(0, count=8, device_id=1).registers == [0] * 8
    # the top of the range is fine
    assert alt.write_multiple_registers(0, [1000] * 8) is True
    assert pm.read_holding_registers(0, count=8, device_id=1).registers == [1000] * 8


def test_z_target_beyond_the_travel_and_unknown_commands_are_exception_3(
    server: RunningServer, alt: ModbusClient, pm: ModbusTcpClient
) -> None:
    assert alt.write_multiple_registers(10, [0, 9000]) is False  # 9 mm, travel to 8
    assert alt.last_except == 3
    assert _code(pm.write_registers(10, [0xFFFF, 0x10000 - 2001], device_id=1)) == 3  # -2.001
    assert alt.read_holding_registers(10, 2) == [0, 0]
    # a single word that would make the int32 out of range
    assert _code(pm.write_register(10, 1, device_id=1)) == 3  # 65.536 mm
    assert _code(pm.write_register(12, 7, device_id=1)) == 3
    assert alt.write_single_register(12, 3) is False and alt.last_except == 3
    assert server.stage.commands == []  # nothing reached the stage
    assert alt.write_multiple_registers(10, [0, 8000]) is True  # the end of the travel


@pytest.mark.parametrize(
    ("function", "address", "count"),
    [
        ("read_holding_registers", 8, 1),  # the gap between the lights and the z target
        ("read_holding_registers", 7, 2),  # straddles the gap
        ("read_holding_registers", 0, 13),  # the whole range, gap included
        ("read_holding_registers", 12, 2),  # straddles the end of the map
        ("read_holding_registers", 13, 1),
        ("read_holding_registers", 1000, 1),
        ("read_input_registers", 19, 2),
        ("read_input_registers", 20, 4),
        ("read_input_registers", 0, 1),
        ("read_coils", 0, 1),  # the default map has no coils
        ("read_discrete_inputs", 0, 1),
    ],
)
def test_unmapped_reads_are_exception_2(
    alt: ModbusClient, pm: ModbusTcpClient, function: str, address: int, count: int
) -> None:
    assert getattr(alt, function)(address, count) is None
    assert alt.last_except == 2
    assert _code(getattr(pm, function)(address, count=count, device_id=1)) == 2


@pytest.mark.parametrize(("address", "values"), [(8, [0]), (7, [0, 0]), (12, [0, 0]), (13, [1])])
def test_unmapped_writes_are_exception_2_and_write_nothing(
    alt: ModbusClient, pm: ModbusTcpClient, address: int, values: list[int]
) -> None:
    assert alt.write_multiple_registers(address, values) is False
    assert alt.last_except == 2
    assert _code(pm.write_registers(address, values, device_id=1)) == 2
    assert alt.read_holding_registers(7, 1) == [0]
    assert alt.write_single_coil(0, True) is False and alt.last_except == 2


def test_a_value_the_device_only_reports_is_not_writable() -> None:
    """z actual and the status in holding registers (a custom map) answer exception 2
    to a write, and still read."""
    config = ModbusConfig.model_validate(
        {
            "travel_mm": [-2.0, 8.0],
            "map": {
                "base": "default",
                "z_actual": {"table": "holding_register", "address": 20},
                "moving": {"table": "holding_register", "address": 22},
                "homed": {"table": "holding_register", "address": 22},
                "fault": {"table": "holding_register", "address": 22},
                "in_position": {"table": "holding_register", "address": 22},
            },
        }
    )
    with running_server(config) as srv:
        client = ModbusClient(host="127.0.0.1", port=srv.port, unit_id=1, timeout=2.0)
        try:
            assert client.write_multiple_registers(20, [0, 5]) is False
            assert client.last_except == 2
            assert client.write_single_register(22, 0) is False
            assert client.last_except == 2
            assert client.read_holding_registers(20, 3) == [0, 0, 0b1010]
        finally:
            client.close()


def test_another_unit_id_is_exception_11(server: RunningServer) -> None:
    client = ModbusClient(host="127.0.0.1", port=server.port, unit_id=7, timeout=2.0)
    try:
        assert client.read_holding_registers(0, 1) is None
        assert client.last_except == 11
    finally:
        client.close()


@settings(
    max_examples=60, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture]
)
@given(address=st.integers(0, 40), count=st.integers(1, 16))
def test_a_read_answers_iff_every_address_is_mapped(
    alt: ModbusClient, address: int, count: int
) -> None:
    span = set(range(address, address + count))
    got = alt.read_holding_registers(address, count)
    if span <= MAPPED_HR:
        assert got is not None and len(got) == count
    else:
        assert got is None and alt.last_except == 2
    got = alt.read_input_registers(address, count)
    if span <= MAPPED_IR:
        assert got is not None and len(got) == count
    else:
        assert got is None and alt.last_except == 2


@settings(
    max_examples=60, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture]
)
@given(register=st.integers(0, 7), value=st.integers(0, 0xFFFF))
def test_a_light_write_is_taken_iff_it_is_within_0_to_1000(
    alt: ModbusClient, register: int, value: int
) -> None:
    before = alt.read_holding_registers(register, 1)
    ok = alt.write_single_register(register, value)
    assert ok is (value <= 1000)
    assert alt.read_holding_registers(register, 1) == ([value] if ok else before)


@pytest.mark.skipif(shutil.which("mbpoll") is None, reason="mbpoll (libmodbus) is not installed")
@pytest.mark.parametrize(
    ("args", "values", "said"),
    [
        (["-t", "4", "-r", "0"], ["5000"], "Illegal data value"),
        (["-t", "4", "-r", "12"], ["9"], "Illegal data value"),
        (["-t", "4:int", "-B", "-r", "10"], ["20000"], "Illegal data value"),
        (["-t", "4", "-r", "8"], [], "Illegal data address"),
        (["-t", "4", "-r", "7", "-c", "2"], [], "Illegal data address"),
        (["-t", "3", "-r", "20", "-c", "4"], [], "Illegal data address"),
        (["-a", "5", "-t", "4", "-r", "0"], [], "Target device failed to respond"),
        (["-t", "4", "-r", "0"], ["1000"], "Written 1 references"),
    ],
)
def test_mbpoll_a_libmodbus_client_agrees(
    server: RunningServer, args: list[str], values: list[str], said: str
) -> None:
    """The third client: mbpoll (libmodbus), 0-based references, one poll."""
    command = ["mbpoll", "-m", "tcp", "-p", str(server.port), "-0", "-1", "-o", "1"]
    if "-a" not in args:
        command += ["-a", "1"]
    done = subprocess.run(
        [*command, *args, "127.0.0.1", *values],
        capture_output=True,
        text=True,
        timeout=20,
        check=False,
    )
    assert said in done.stdout + done.stderr
