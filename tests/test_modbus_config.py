"""Station files: validation messages (exact text), the default map, the schema."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from flexinspect.errors import InputError
from flexinspect.station.config import (
    DEFAULT_MAP,
    RegisterMap,
    StationConfig,
    load_station,
    station_json_schema,
)

from .conftest import FIXTURES

STATIONS = FIXTURES / "stations"


def _load(tmp_path: Path, text: str) -> StationConfig:
    path = tmp_path / "station.yaml"
    path.write_text(text)
    return load_station(path)[0]


def _error(tmp_path: Path, text: str) -> str:
    with pytest.raises(InputError) as info:
        _load(tmp_path, text)
    return str(info.value).replace(str(tmp_path) + "/", "")


def test_smallest_station_file_gets_every_default(tmp_path: Path) -> None:
    config = _load(
        tmp_path,
        "{modbus: {host: 127.0.0.1, port: 1502, device_id: 1, map: default}, "
        "camera: {replay: path/to/stack}}",
    )
    mb = config.modbus
    assert (mb.host, mb.port, mb.device_id, mb.n_layers) == ("127.0.0.1", 1502, 1, 3)
    assert mb.map == RegisterMap.model_validate(DEFAULT_MAP)
    assert mb.travel_mm is None and config.pixel_size_mm is None
    assert config.camera.kind == "replay"


def test_default_map_addresses() -> None:
    m = RegisterMap.model_validate(DEFAULT_MAP)
    lights = [s.address for _, s in m.light_signals()]
    assert lights == list(range(8))
    assert all(s.scale == 10 and s.table == "holding_register" for _, s in m.light_signals())
    assert (m.z_target.address, m.z_target.data_type, m.z_target.word_order) == (10, "int32", "big")
    assert m.z_target.scale == 1000 and m.command.address == 12
    assert (m.z_actual.table, m.z_actual.address, m.z_actual.scale) == ("input_register", 20, 1000)
    bits = [
        (getattr(m, n).address, getattr(m, n).bit)
        for n in ("moving", "homed", "fault", "in_position")
    ]
    assert bits == [(22, 0), (22, 1), (22, 2), (22, 3)]
    assert (m.commands.move, m.commands.home, m.commands.stop) == (1, 2, 0)


def test_fixture_writes_out_the_default_map() -> None:
    written, _ = load_station(STATIONS / "default.yaml")
    assert written.modbus.map == RegisterMap.model_validate(DEFAULT_MAP)


@pytest.mark.parametrize("name", ["default.yaml", "sim-fig11.yaml"])
def test_fixture_stations_load(name: str) -> None:
    config, _ = load_station(STATIONS / name)
    assert config.modbus.port == 1502


def test_map_base_with_overrides_merges_fields(tmp_path: Path) -> None:
    config = _load(
        tmp_path,
        "modbus:\n  map:\n    base: default\n    z_actual: {word_order: little}\n"
        "camera: {replay: s}\n",
    )
    z = config.modbus.map.z_actual
    assert (z.table, z.address, z.data_type, z.word_order) == (
        "input_register",
        20,
        "int32",
        "little",
    )


@pytest.mark.parametrize(
    ("text", "message"),
    [
        (
            "modbus: {host: 127.0.0.1, hots: x, map: default}\ncamera: {replay: s}\n",
            "station.yaml:1:27: modbus.hots: unknown key",
        ),
        ("modbus: {map: default}\n", "station.yaml:1:1: camera: required key is missing"),
        (
            "modbus: {map: default}\ncamera:\n  replay: s\n  simulated: t\n",
            "station.yaml:2:1: camera: give exactly one of replay, simulated or opencv "
            "(got replay and simulated)",
        ),
        (
            "modbus: {map: default}\ncamera: {}\n",
            "station.yaml:2:1: camera: give exactly one of replay, simulated or opencv (got none)",
        ),
        (
            "modbus:\n  map:\n    base: default\n"
            "    command: {table: holding_register, address: 11}\ncamera: {replay: s}\n",
            "station.yaml:2:3: modbus.map: holding register 11 is used by both z target and "
            "command",
        ),
        (
            "modbus:\n  map:\n    base: default\n    fault: {bit: null}\ncamera: {replay: s}\n",
            "station.yaml:2:3: modbus.map: fault: a status in a register needs its bit (0-15), "
            "e.g. bit: 0",
        ),
        (
            "modbus: {map: fancy}\ncamera: {replay: s}\n",
            "station.yaml:1:10: modbus.map: unknown register map; expected 'default' or a "
            "mapping of signals (got 'fancy')",
        ),
        (
            "modbus: {map: default}\ncamera: {opencv: {device: 0}}\n",
            "station.yaml:1:1: (top level): an opencv camera needs pixel_size_mm and "
            "modbus.travel_mm (nothing to take them from)",
        ),
        (
            "modbus: {map: default, n_layers: 4}\ncamera: {replay: s}\n",
            "station.yaml:1:1: modbus: n_layers is 4 but the register map has 3 LED layers",
        ),
        (
            "modbus:\n  map:\n    base: default\n    z_target: {table: input_register}\n"
            "camera: {replay: s}\n",
            "station.yaml:2:3: modbus.map: z_target: must be a holding register (not a bit)",
        ),
        (
            "modbus: {map: default, travel_mm: [0, 3000000]}\ncamera: {replay: s}\n",
            "station.yaml:1:1: modbus: travel_mm 0 .. 3e+06 mm does not fit z_target "
            "(int32 at 1000 counts per mm)",
        ),
    ],
)
def test_station_errors_name_the_place(tmp_path: Path, text: str, message: str) -> None:
    assert _error(tmp_path, text) == message


def test_station_file_missing(tmp_path: Path) -> None:
    with pytest.raises(InputError, match=r"no such station file"):
        load_station(tmp_path / "nope.yaml")


def test_schema_documents_the_map_choices() -> None:
    schema = station_json_schema()
    json.dumps(schema)
    choices = schema["$defs"]["ModbusConfig"]["properties"]["map"]["anyOf"]
    assert {"enum": ["default"]} in choices
    assert set(schema["properties"]) == {
        "modbus",
        "camera",
        "run_deadline_s",
        "pixel_size_mm",
        "saturation",
        "name",
        "limits",
    }
