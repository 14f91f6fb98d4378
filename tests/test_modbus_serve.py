"""``flexinspect station serve`` as a subprocess: it serves, answers, and stops cleanly
on SIGTERM and Ctrl-C (SIGINT)."""

from __future__ import annotations

import signal
import subprocess
import sys

import pytest

from flexinspect.station.commands import station_group, station_json_schema

from .conftest import FIXTURES, ROOT
from .modbus_alt import raw_client

SERVE = (
    "import sys; from flexinspect.station.commands import station_group; "
    "station_group(sys.argv[1:], prog_name='flexinspect station')"
)


@pytest.mark.timeout(30)
@pytest.mark.parametrize("stop", [signal.SIGTERM, signal.SIGINT])
def test_serve_answers_and_stops_on_a_signal(stop: signal.Signals) -> None:
    proc = subprocess.Popen(
        [
            sys.executable,
            "-c",
            SERVE,
            "serve",
            str(FIXTURES / "stations" / "sim-fig11.yaml"),
            "--port",
            "0",
        ],
        cwd=ROOT,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        assert proc.stdout is not None
        line = proc.stdout.readline()
        assert line.startswith("serving ") and "on 127.0.0.1:" in line, line
        port = int(line.split("on 127.0.0.1:")[1].split()[0])
        client = raw_client(port)
        assert client.read_input_registers(22, 1) == [0b1010]  # homed, in position
        assert client.write_multiple_registers(0, [1000])
        assert client.read_holding_registers(0, 1) == [1000]
        client.close()
        proc.send_signal(stop)
        out, err = proc.communicate(timeout=10)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
    assert proc.returncode == 0, err
    assert "stopped after" in out
    assert err == ""


def test_serve_refuses_a_bad_station_file(tmp_path: object) -> None:
    from click.testing import CliRunner

    from flexinspect.errors import InputError

    result = CliRunner().invoke(station_group, ["serve", "nope.yaml"])
    assert isinstance(result.exception, InputError)
    assert str(result.exception) == "nope.yaml: no such station file"


def test_schema_station_is_json() -> None:
    import json

    assert "modbus" in json.loads(json.dumps(station_json_schema()))["properties"]


@pytest.mark.parametrize(
    ("flag", "message"),
    [
        (["--speed", "nan"], "--speed: expected a finite number (got nan)"),
        (["--speed", "0"], "--speed: must be > 0 (got 0)"),
        (["--backlash", "inf"], "--backlash: expected a finite number (got inf)"),
        (["--restart-at", "0"], "--restart-at: must be a request number >= 1 (got 0)"),
        (["--restart-at", "1.5"], "--restart-at: expected a whole number (got '1.5')"),
    ],
)
def test_serve_refuses_bad_flags(flag: list[str], message: str) -> None:
    from click.testing import CliRunner

    from flexinspect.errors import InputError

    station = str(FIXTURES / "stations" / "sim-fig11.yaml")
    result = CliRunner().invoke(station_group, ["serve", station, *flag])
    assert isinstance(result.exception, InputError)
    assert str(result.exception) == message
