"""A device that restarts mid-run (lights, z target and stage back to their power-on
state) is never inspected on: after a reconnect the lights are read back and restored,
a lost z target, homed bit or position is a fault (a move is never resent); a restart
that keeps the connection is caught by the read-back of every grab and by the homed
bit of every poll."""

from __future__ import annotations

import json
import signal
from pathlib import Path

import pytest
from click.testing import CliRunner

from flexinspect.cli import main
from flexinspect.errors import HardwareError
from flexinspect.lightstate import LightState
from flexinspect.station.base import Station
from flexinspect.station.config import load_station
from flexinspect.station.modbus_server import Faults, RunningServer, running_server
from flexinspect.station.open import open_station_file

from .conftest import FIXTURES, ROOT

pytestmark = pytest.mark.timeout(60)

SCENE = FIXTURES / "scenes" / "small-three-parts.yaml"
STATE = LightState(leds=(100, 50, 0), diffusers=(0, 100, 0))


@pytest.fixture(autouse=True)
def _locks(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("FLEXINSPECT_LOCK_DIR", str(tmp_path / "locks"))


def _station_file(tmp_path: Path, port: int, scene: Path = SCENE) -> Path:
    path = tmp_path / "station.yaml"
    path.write_text(
        f"modbus: {{port: {port}, map: default, timeout_s: 1, retries: 2, "
        "retry_delay_s: 0.02, settle_move_s: 0, settle_lights_s: 0, poll_interval_s: 0.002}\n"
        f"camera: {{simulated: {scene}}}\n"
    )
    return path


def _open(tmp_path: Path, **options: object) -> tuple[RunningServer, Station, object]:
    config, _ = load_station(_station_file(tmp_path, 1502))
    ctx = running_server(config, config_dir=tmp_path, speed_mm_s=500.0, **options)
    server = ctx.__enter__()
    station = open_station_file(_station_file(tmp_path, server.port))
    return server, station, ctx


def test_lights_lost_in_a_restart_are_restored_after_the_reconnect(tmp_path: Path) -> None:
    """Nothing moved yet and the device never homed: only the lights were lost, and
    writing them again (absolute values) makes the station what was commanded."""
    server, station, ctx = _open(tmp_path, homed=False)
    try:
        station.lights.apply(STATE)
        server.restart()  # power cycle: registers cleared, connections dropped
        assert server.state.lights().is_off()
        station.camera.grab()  # reads the lights back: reconnects, checks, restores
        assert server.state.lights() == STATE
        restored = station.meta["lights_restored"]
        assert callable(restored) and restored() == 1
        link = station.meta["link"]
        assert link.reconnects == 1  # type: ignore[attr-defined]
    finally:
        station.close()
        ctx.__exit__(None, None, None)  # type: ignore[attr-defined]
    assert server.state.lights().is_off()


def test_a_lost_z_target_after_a_reconnect_is_a_fault_and_no_move_is_resent(
    tmp_path: Path,
) -> None:
    server, station, ctx = _open(tmp_path)
    try:
        station.lights.apply(STATE)
        station.stage.move_z(2.5)
        server.restart()
        with pytest.raises(HardwareError) as info:
            station.camera.grab()
        assert str(info.value) == (
            f"modbus 127.0.0.1:{server.port}: holding registers 10-11 (z target): reads 0 mm "
            "after a reconnect, but 2.5 mm was commanded: the device restarted; a move is "
            "never resent automatically"
        )
        assert server.stage.commands[-1][0] == "power on"  # nothing moved it since
    finally:
        station.close()
        ctx.__exit__(None, None, None)  # type: ignore[attr-defined]
    assert server.state.lights().is_off()


def test_a_restart_during_a_command_is_named_as_a_restart(tmp_path: Path) -> None:
    """The answer to a move command is lost (never resent); the reconnect check says
    why: the device restarted."""
    server, station, ctx = _open(tmp_path)
    try:
        station.stage.move_z(1.0)
        # the next move: target (request n + 1), then the command (n + 2)
        server.faults.restart_at_request = server.state.requests + 2
        with pytest.raises(HardwareError) as info:
            station.stage.move_z(2.0)
        assert str(info.value) == (
            f"modbus 127.0.0.1:{server.port}: holding registers 10-11 (z target): reads 0 mm "
            "after a reconnect, but 2 mm was commanded: the device restarted; a move is "
            "never resent automatically"
        )
        assert server.stage.commands[-1][0] == "power on"  # the command was not resent
    finally:
        station.close()
        ctx.__exit__(None, None, None)  # type: ignore[attr-defined]


def test_a_restart_that_keeps_the_connection_fails_the_next_grab(tmp_path: Path) -> None:
    server, station, ctx = _open(tmp_path)
    try:
        station.lights.apply(STATE)
        station.camera.grab()
        server.restart(drop_connections=False)
        with pytest.raises(HardwareError) as info:
            station.camera.grab()
        assert str(info.value) == (
            f"modbus 127.0.0.1:{server.port}: holding register 1 (led 1) reads 0 % "
            "(commanded 100 %); holding register 2 (led 2) reads 0 % (commanded 50 %); "
            "holding register 5 (diffuser 2) reads 0 % (commanded 100 %): the device "
            "restarted or another client wrote the lights"
        )
    finally:
        station.close()
        ctx.__exit__(None, None, None)  # type: ignore[attr-defined]


def test_a_restart_that_keeps_the_connection_fails_the_next_move(tmp_path: Path) -> None:
    """The homed bit, set when the station opened, is checked on every status poll."""
    server, station, ctx = _open(tmp_path)
    try:
        station.stage.move_z(1.0)
        server.restart(drop_connections=False)
        with pytest.raises(HardwareError) as info:
            station.stage.move_z(2.0)
        assert str(info.value) == (
            f"modbus 127.0.0.1:{server.port}: input register 22 bit 1 (homed): the homed bit "
            "cleared: the device restarted or lost its position; a move is never resent "
            "automatically"
        )
    finally:
        station.close()
        ctx.__exit__(None, None, None)  # type: ignore[attr-defined]


def test_a_stage_that_is_not_where_it_stopped_is_a_fault(tmp_path: Path) -> None:
    """An unhomed device (no homed bit to lose) that restarts keeping the connection:
    the z actual of the next grab is not where the stage stopped."""
    server, station, ctx = _open(tmp_path, homed=False)
    try:
        station.stage.move_z(2.0)
        server.restart(drop_connections=False)
        with pytest.raises(HardwareError) as info:
            station.stage.z_mm  # noqa: B018 (reading it is the test)
        start = server.stage.start_z_mm
        assert str(info.value) == (
            f"modbus 127.0.0.1:{server.port}: input registers 20-21 (z actual): reads "
            f"{start:g} mm, but the stage stopped at 2 mm: the device restarted or the stage "
            "moved on its own; a move is never resent automatically"
        )
    finally:
        station.close()
        ctx.__exit__(None, None, None)  # type: ignore[attr-defined]


@pytest.mark.parametrize("drops", [True, False])
def test_a_restart_mid_run_exits_3_with_the_report_and_lights_off(
    tmp_path: Path, drops: bool
) -> None:
    recipes = [str(p) for p in sorted((ROOT / "recipes").glob("*.yaml"))]
    scene = FIXTURES / "scenes" / "inspect-defects.yaml"
    config, _ = load_station(_station_file(tmp_path, 1502, scene))
    out = tmp_path / "report.json"
    faults = Faults(restart_at_request=100, restart_drops_connections=drops)  # mid-run
    with running_server(config, config_dir=tmp_path, speed_mm_s=500.0, faults=faults) as srv:
        station_file = _station_file(tmp_path, srv.port, scene)
        result = CliRunner().invoke(
            main, ["run", *recipes, "--station", str(station_file), "--out", str(out), "--quiet"]
        )
        assert srv.state.restarts == 1
        lights_after = srv.state.lights()
    assert result.exit_code == 3, result.stderr
    errors = [line for line in result.stderr.splitlines() if line.startswith("flexinspect:")]
    assert len(errors) == 1 and "the device restarted" in errors[0], result.stderr
    data = json.loads(out.read_text())
    assert data["interrupted"] is True and "the device restarted" in data["error"]
    done = [c for c in data["chips"] if "interrupted" not in [f["check"] for f in c["findings"]]]
    assert len(done) < 4
    assert lights_after.is_off()


def test_an_opencv_station_checks_the_device_before_each_grab(tmp_path: Path) -> None:
    """A camera that does not read the device back (OpenCV) is put behind the same
    check: a restart that kept the connection fails the grab before the frame."""
    import numpy as np

    from flexinspect.station.config import ModbusConfig
    from flexinspect.station.modbus import CheckedCamera, ModbusLights, ModbusLink, ModbusStage

    class Frames:
        grabs = 0

        def grab(self) -> np.ndarray:
            self.grabs += 1
            return np.zeros((4, 4), np.uint8)

    config = ModbusConfig.model_validate(
        {"map": "default", "travel_mm": [-2.0, 8.0], "poll_interval_s": 0.002}
    )
    with running_server(config, speed_mm_s=500.0) as server:
        link = ModbusLink(config.model_copy(update={"port": server.port}))
        link.connect()
        try:
            lights = ModbusLights(link, config.map, 3)
            stage = ModbusStage(link, config.map, (-2.0, 8.0), poll_interval_s=0.002)
            frames = Frames()
            camera = CheckedCamera(frames, lights, stage)
            lights.apply(STATE)
            stage.move_z(1.0)
            camera.grab()
            server.restart(drop_connections=False)
            with pytest.raises(HardwareError, match=r"\(led 1\) reads 0 % \(commanded 100 %\)"):
                camera.grab()
            assert frames.grabs == 1 and camera.grabs == 1  # attributes reach the camera
        finally:
            lights.close()


@pytest.mark.timeout(30)
def test_serve_restart_at_drops_the_connection_and_resets_the_registers() -> None:
    import subprocess
    import sys

    from .modbus_alt import raw_client

    code = (
        "import sys; from flexinspect.station.commands import station_group; "
        "station_group(sys.argv[1:], prog_name='flexinspect station')"
    )
    station = str(FIXTURES / "stations" / "sim-fig11.yaml")
    proc = subprocess.Popen(
        [sys.executable, "-c", code, "serve", station, "--port", "0", "--restart-at", "3"],
        cwd=ROOT,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        assert proc.stdout is not None
        line = proc.stdout.readline()
        port = int(line.split("on 127.0.0.1:")[1].split()[0])
        client = raw_client(port)
        assert client.write_multiple_registers(0, [1000, 500])  # request 1
        assert client.read_input_registers(22, 1) == [0b1010]  # 2: homed, in position
        assert client.read_holding_registers(0, 2) is None  # 3: the restart, no answer
        assert client.read_holding_registers(0, 2) == [0, 0]  # reconnected: lights off
        assert client.read_input_registers(22, 1) == [0b1000]  # not homed any more
        client.close()
        proc.send_signal(signal.SIGTERM)
        out, err = proc.communicate(timeout=10)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
    assert proc.returncode == 0, err
    assert "stopped after 5 requests" in out
    assert "the device restarted" in err
