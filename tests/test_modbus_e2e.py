"""The whole hardware path on loopback: a station file, a simulated Modbus device
(in-process pymodbus server), lights and stage over TCP, a camera that follows the
registers read back from the device.
"""

from __future__ import annotations

import importlib.util
from pathlib import Path
from typing import Any

import pytest

from flexinspect.errors import HardwareError
from flexinspect.lightstate import LightState
from flexinspect.station.config import load_station
from flexinspect.station.modbus_server import Faults, running_server
from flexinspect.station.open import open_station_file
from flexinspect.station.replay import replay_station
from flexinspect.station.simulated import SimulatedStation
from flexinspect.vision.autofocus import autofocus

from .conftest import FIXTURES, ROOT, TWO_HEIGHTS
from .modbus_alt import raw_client

pytestmark = pytest.mark.timeout(60)

SCENE = FIXTURES / "scenes" / "small-three-parts.yaml"
FAST = (
    "timeout_s: 1.0, retries: 1, retry_delay_s: 0.05, settle_move_s: 0, "
    "settle_lights_s: 0, poll_interval_s: 0.002, move_timeout_s: 5"
)


def _station_file(tmp_path: Path, port: int, camera: str) -> Path:
    path = tmp_path / "station.yaml"
    path.write_text(
        f"name: loopback\nmodbus: {{host: 127.0.0.1, port: {port}, device_id: 1, "
        f"map: default, {FAST}}}\ncamera: {camera}\n"
    )
    return path


def _sim_station(tmp_path: Path, port: int) -> Path:
    return _station_file(tmp_path, port, f"{{simulated: {SCENE}}}")


def test_autofocus_and_lights_over_tcp_with_a_simulated_camera(tmp_path: Path) -> None:
    template = _sim_station(tmp_path, 1502)
    config, _ = load_station(template)
    with running_server(config, config_dir=tmp_path, speed_mm_s=200.0) as server:
        station = open_station_file(_sim_station(tmp_path, server.port))
        try:
            trips = station.round_trips
            assert callable(trips)
            truth = station.truth["parts"]  # type: ignore[index]
            chip = next(p for p in truth if p["id"] == "chip")
            station.lights.apply(LightState.all_leds(3))
            assert server.state.lights() == LightState.all_leds(3)
            before = trips()
            params: dict[str, Any] = {
                "window": tuple(chip["bbox_px"]),
                "start_mm": 2.0,
                "coarse_step_mm": 0.5,
                "fine_step_mm": 0.1,
                "travel_mm": (-2.0, 8.0),
            }
            result = autofocus(station.stage, station.camera, **params)
            assert result.focused
            local = SimulatedStation.from_scene(SCENE)
            local.lights.apply(LightState.all_leds(3))
            expected = autofocus(local.stage, local.camera, **params)
            # the same search on the same scene; z over Modbus is whole micrometres
            assert result.z_mm == pytest.approx(expected.z_mm, abs=0.02)
            # the device really went there
            assert server.stage.status().z_mm == pytest.approx(station.stage.z_mm)
            assert trips() - before >= 3 * result.acquisitions  # move + 2 read-backs each
            station.lights.apply(LightState.backlight_only())
            frame = station.camera.grab()
            assert frame.shape == (240, 320)
        finally:
            station.close()
        # close switched the lights off on the device
        assert raw_client(server.port).read_holding_registers(0, 8) == [0] * 8


def test_replay_camera_follows_the_device(tmp_path: Path) -> None:
    camera = f"{{replay: {TWO_HEIGHTS}}}"
    config, _ = load_station(_station_file(tmp_path, 1502, camera))
    with running_server(config, config_dir=tmp_path) as server:
        station = open_station_file(_station_file(tmp_path, server.port, camera))
        local = replay_station(TWO_HEIGHTS)
        try:
            assert station.stage.travel_mm == local.stage.travel_mm
            for st in (station, local):
                st.lights.apply(LightState.all_leds(3))
            params: dict[str, Any] = {
                "window": (64, 0, 64, 96),
                "coarse_step_mm": 0.5,
                "fine_step_mm": 0.25,
                "start_mm": 0.0,
            }
            over_tcp = autofocus(station.stage, station.camera, **params)
            in_memory = autofocus(local.stage, local.camera, **params)
            # z over Modbus is whole micrometres (the default map's int32 um)
            assert over_tcp.z_mm == pytest.approx(in_memory.z_mm, abs=1e-3)
            assert [v for _, v in over_tcp.curve] == pytest.approx([v for _, v in in_memory.curve])
        finally:
            station.close()


def test_a_fault_mid_focus_is_a_hardware_error_and_lights_go_off(tmp_path: Path) -> None:
    config, _ = load_station(_sim_station(tmp_path, 1502))
    with running_server(config, config_dir=tmp_path, faults=Faults(fault_on_move=3)) as server:
        station = open_station_file(_sim_station(tmp_path, server.port))
        try:
            station.lights.apply(LightState.all_leds(3))
            with pytest.raises(HardwareError, match=r"\(fault\): the stage reports a fault"):
                autofocus(station.stage, station.camera, start_mm=1.0, travel_mm=(-2.0, 8.0))
        finally:
            station.close()
        assert raw_client(server.port).read_holding_registers(0, 8) == [0] * 8


def test_open_refuses_a_device_that_is_not_there(tmp_path: Path) -> None:
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    with pytest.raises(HardwareError, match=rf"modbus 127.0.0.1:{port}: cannot connect"):
        open_station_file(_sim_station(tmp_path, port))


@pytest.mark.skipif(
    importlib.util.find_spec("flexinspect.vision.leads") is None,
    reason="flexinspect.vision.leads (lead measurement) is not there yet",
)
def test_procedure_over_tcp_keeps_chips_and_counts_round_trips(tmp_path: Path) -> None:
    from flexinspect.job import inspect_into, new_report
    from flexinspect.procedure import Procedure
    from flexinspect.recipe import load_recipes
    from flexinspect.report import Source

    recipes = load_recipes(sorted((ROOT / "recipes").glob("*.yaml")))
    config, _ = load_station(_sim_station(tmp_path, 1502))
    with running_server(config, config_dir=tmp_path, speed_mm_s=500.0) as server:
        station = open_station_file(_sim_station(tmp_path, server.port))
        try:
            report = new_report(recipes, Source(kind="station", path="station.yaml"))
            inspect_into(report, Procedure(station, recipes))
        finally:
            station.close()
    local = SimulatedStation.from_scene(SCENE)
    expected = new_report(recipes, Source(kind="simulate", path=str(SCENE)))
    inspect_into(expected, Procedure(local, recipes))
    assert [c.family for c in report.chips] == [c.family for c in expected.chips]
    assert [c.verdict for c in report.chips] == [c.verdict for c in expected.chips]


def test_record_over_modbus_then_replay_reproduces_the_report(tmp_path: Path) -> None:
    """`record --station` writes every grab with the state and z read back from the
    device; `run --replay` of the stack gives the same chips, verdicts and focus z."""
    from click.testing import CliRunner

    from flexinspect.cli import main
    from flexinspect.report import Report

    recipes = [str(p) for p in sorted((ROOT / "recipes").glob("*.yaml"))]
    scene = FIXTURES / "scenes" / "inspect-defects.yaml"
    config, _ = load_station(_station_file(tmp_path, 1502, f"{{simulated: {scene}}}"))
    stack = tmp_path / "recording"
    with running_server(config, config_dir=tmp_path, speed_mm_s=500.0) as server:
        station_file = _station_file(tmp_path, server.port, f"{{simulated: {scene}}}")
        rec = CliRunner().invoke(
            main, ["record", *recipes, "--station", str(station_file), "--out", str(stack)]
        )
    assert rec.exit_code == 1, rec.stderr  # one part of the scene is good, three fail
    live = Report.model_validate_json((stack / "report.json").read_text())
    assert all(c.round_trips is not None for c in live.chips)
    # every grab of the run asked the device for the state and z it was taken at
    assert live.round_trips is not None and live.grabs is not None
    assert live.round_trips > 3 * live.grabs
    out = tmp_path / "replay.json"
    rep = CliRunner().invoke(main, ["run", *recipes, "--replay", str(stack), "--out", str(out)])
    assert rep.exit_code == 1, rep.stderr
    replay = Report.model_validate_json(out.read_text())
    assert len(replay.chips) == len(live.chips) == 4
    for a, b in zip(live.chips, replay.chips, strict=True):
        assert (a.family, a.verdict, a.failures) == (b.family, b.verdict, b.failures)
        assert a.focus is not None and b.focus is not None
        # the device speaks whole micrometres: the estimates agree to a few of them
        assert b.focus.z_mm == pytest.approx(a.focus.z_mm, abs=5e-3)


@pytest.mark.parametrize(
    ("faults", "said"),
    [
        (Faults(fault_on_move=12), "fault"),
        (Faults(stall_after_moves=11), "never arrived"),
    ],
)
def test_a_station_fault_mid_run_exits_3_and_keeps_the_chips(
    tmp_path: Path, faults: Faults, said: str
) -> None:
    """A fault in a later chip: exit status 3, one error line naming what happened, the
    report keeps every chip inspected before it (marked interrupted), lights off."""
    import json

    from click.testing import CliRunner

    from flexinspect.cli import main

    recipes = [str(p) for p in sorted((ROOT / "recipes").glob("*.yaml"))]
    scene = FIXTURES / "scenes" / "inspect-defects.yaml"
    config, _ = load_station(_station_file(tmp_path, 1502, f"{{simulated: {scene}}}"))
    out = tmp_path / "report.json"
    with running_server(config, config_dir=tmp_path, speed_mm_s=500.0, faults=faults) as srv:
        station_file = _station_file(tmp_path, srv.port, f"{{simulated: {scene}}}")
        cmd = ["run", *recipes, "--station", str(station_file), "--out", str(out), "--quiet"]
        result = CliRunner().invoke(main, [*cmd, "--plan", "chip"])  # chip by chip
        lights_after = srv.state.lights()
    assert result.exit_code == 3, result.stderr
    errors = [line for line in result.stderr.splitlines() if line.startswith("flexinspect:")]
    assert len(errors) == 1 and said in errors[0], result.stderr
    data = json.loads(out.read_text())
    assert data["interrupted"] is True and said in data["error"]
    done = [c for c in data["chips"] if "interrupted" not in [f["check"] for f in c["findings"]]]
    assert 1 <= len(done) < 4
    assert all(c["verdict"] in ("pass", "fail") and c["round_trips"] > 0 for c in done)
    # the parts not finished are kept, judged error
    assert len(data["chips"]) == data["segmentation"]["blobs"] == 4
    assert lights_after.is_off()
