"""Faults while opening a Modbus station: one line, exit 3, saying what is probably
wrong (the unit id, the register map), with nothing left locked."""

from __future__ import annotations

import socket
from pathlib import Path

import pytest
from click.testing import CliRunner

from flexinspect.cli import main
from flexinspect.errors import HardwareError
from flexinspect.station.config import ModbusConfig
from flexinspect.station.lock import StationLock
from flexinspect.station.modbus_server import running_server
from flexinspect.station.open import open_station_file

from .conftest import FIXTURES, ROOT

pytestmark = pytest.mark.timeout(60)

SCENE = FIXTURES / "scenes" / "small-three-parts.yaml"
DEVICE = ModbusConfig.model_validate({"map": "default", "travel_mm": [-2.0, 8.0]})


@pytest.fixture(autouse=True)
def _locks(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("FLEXINSPECT_LOCK_DIR", str(tmp_path / "locks"))


def _station_file(tmp_path: Path, port: int, extra: str = "") -> Path:
    path = tmp_path / "station.yaml"
    path.write_text(
        f"modbus: {{port: {port}, timeout_s: 0.5, retries: 0{extra}}}\n"
        f"camera: {{simulated: {SCENE}}}\n"
    )
    return path


def _run(station_file: Path, tmp_path: Path) -> tuple[int, list[str]]:
    recipes = [str(p) for p in sorted((ROOT / "recipes").glob("*.yaml"))]
    result = CliRunner().invoke(
        main, ["run", *recipes, "--station", str(station_file), "--out", str(tmp_path / "r.json")]
    )
    return result.exit_code, result.stderr.strip().splitlines()


def test_a_wrong_unit_id_is_named(tmp_path: Path) -> None:
    with running_server(DEVICE) as server:
        path = _station_file(tmp_path, server.port, ", device_id: 7, map: default")
        code, lines = _run(path, tmp_path)
        assert server.state.requests == 0  # the device never saw a request for unit 1
    assert code == 3
    assert lines == [
        f"flexinspect: error: modbus 127.0.0.1:{server.port}: holding registers 0-7 "
        "(backlight, led 1, led 2, led 3, diffuser 1, diffuser 2, diffuser 3, projector): "
        "exception code 11 (gateway target did not respond) while opening the station "
        "(is modbus.device_id 7 the device's unit id?)"
    ]
    StationLock.acquire("127.0.0.1", server.port, 7).release()  # not left locked


def test_a_map_the_device_does_not_have_is_named(tmp_path: Path) -> None:
    with running_server(DEVICE) as server:
        path = _station_file(
            tmp_path, server.port, ", map: {base: default, projector: {address: 8}}"
        )
        with pytest.raises(HardwareError) as info:
            open_station_file(path)
    assert str(info.value) == (
        f"modbus 127.0.0.1:{server.port}: holding register 8 (projector): exception code 2 "
        "(illegal data address) while opening the station (does the station's register map "
        "match the device?)"
    )


def test_nothing_listening_is_one_line_and_exit_3(tmp_path: Path) -> None:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    code, lines = _run(_station_file(tmp_path, port, ", map: default"), tmp_path)
    assert code == 3
    assert lines == [
        f"flexinspect: error: modbus 127.0.0.1:{port}: cannot connect (connection refused) "
        "after 1 attempt"
    ]
    StationLock.acquire("127.0.0.1", port, 1).release()  # the failed open let it go
