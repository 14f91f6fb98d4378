"""A run's overall deadline (``run_deadline_s``), one mechanism in the station layer
for every backend; and the bounds of every time-out, interval and retry count of a
station file."""

from __future__ import annotations

import json
import time
from pathlib import Path

import pytest

from flexinspect.errors import HardwareError, InputError
from flexinspect.lightstate import LightState
from flexinspect.station.config import DEFAULT_RUN_DEADLINE_S, load_station
from flexinspect.station.deadline import Deadline, with_deadline
from flexinspect.station.modbus_server import running_server
from flexinspect.station.open import open_replay, open_simulated, open_station_file
from flexinspect.station.replay import replay_station

from .conftest import FIXTURES, ROOT, TWO_HEIGHTS

pytestmark = pytest.mark.timeout(60)

SCENE = FIXTURES / "scenes" / "small-three-parts.yaml"


class Clock:
    def __init__(self) -> None:
        self.now = 100.0

    def __call__(self) -> float:
        return self.now


def test_every_operation_past_the_deadline_is_a_hardware_error() -> None:
    clock = Clock()
    station = with_deadline(replay_station(TWO_HEIGHTS), 5.0, clock=clock)
    name = station.name
    station.lights.apply(LightState.all_leds(3))
    station.stage.move_z(1.0)
    station.camera.grab()
    clock.now += 5.0
    expected = {
        "apply": f"the light change to {LightState.backlight_only().describe()}",
        "move": "the move to z = 2 mm",
        "grab": "a grab",
    }
    calls = {
        "apply": lambda: station.lights.apply(LightState.backlight_only()),
        "move": lambda: station.stage.move_z(2.0),
        "grab": lambda: station.camera.grab(),
    }
    for what, call in calls.items():
        with pytest.raises(HardwareError) as info:
            call()
        assert str(info.value) == (
            f"{name}: run deadline of 5 s (run_deadline_s) exceeded before "
            f"{expected[what]}; the run stops as on a fault"
        )
    station.lights.apply(LightState())  # switching off is always allowed
    assert station.lights.state.is_off()
    # everything else still reads through the guard
    assert station.stage.z_mm == pytest.approx(1.0)
    assert station.lights.n_layers == 3
    assert station.camera.grabs == 1  # type: ignore[attr-defined]


def test_the_deadline_counts_from_the_opening() -> None:
    clock = Clock()
    deadline = Deadline(2.0, clock=clock)
    clock.now += 1.5
    assert deadline.remaining_s == pytest.approx(0.5)
    deadline.check("a grab")
    clock.now += 0.5
    assert deadline.expired
    with pytest.raises(ValueError, match="seconds > 0"):
        Deadline(0.0)


def test_simulated_and_replay_stations_get_the_default_deadline() -> None:
    for station in (open_simulated(SCENE), open_replay(TWO_HEIGHTS)):
        deadline = station.meta["deadline"]
        assert isinstance(deadline, Deadline)
        assert deadline.seconds == DEFAULT_RUN_DEADLINE_S == 3600
        station.close()
    tiny = open_replay(TWO_HEIGHTS, run_deadline_s=0.01)
    time.sleep(0.05)
    with pytest.raises(HardwareError, match=r"run deadline of 0\.01 s \(run_deadline_s\)"):
        tiny.camera.grab()


def _station_file(tmp_path: Path, port: int, extra: str = "") -> Path:
    path = tmp_path / "station.yaml"
    path.write_text(
        f"modbus: {{port: {port}, map: default, timeout_s: 1, retries: 0, "
        "settle_move_s: 0, settle_lights_s: 0, poll_interval_s: 0.002}\n"
        f"camera: {{simulated: {SCENE}}}\n{extra}"
    )
    return path


def test_a_run_past_the_station_deadline_stops_with_a_report(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """A Modbus station with ``run_deadline_s: 0.05`` whose opening took longer: the
    first light change fails, exit 3, the report says so, the lights are off."""
    from flexinspect.job import run_job
    from flexinspect.report import Source

    monkeypatch.setenv("FLEXINSPECT_LOCK_DIR", str(tmp_path / "locks"))
    recipes = sorted((ROOT / "recipes").glob("*.yaml"))
    config, _ = load_station(_station_file(tmp_path, 1502))
    out = tmp_path / "report.json"
    with running_server(config, config_dir=tmp_path) as server:
        station_file = _station_file(tmp_path, server.port, "run_deadline_s: 0.05\n")

        def slow_open():  # type: ignore[no-untyped-def]
            station = open_station_file(station_file)
            time.sleep(0.1)
            return station

        with pytest.raises(HardwareError) as info:
            run_job(list(recipes), slow_open, Source(kind="station", path="s.yaml"), out)
        lights_after = server.state.lights()
    backlight = LightState.backlight_only().describe()
    assert str(info.value) == (
        f"modbus:127.0.0.1:{server.port}: run deadline of 0.05 s (run_deadline_s) exceeded "
        f"before the light change to {backlight}; the run stops as on a fault"
    )
    assert lights_after.is_off()
    report = json.loads(out.read_text())
    assert report["interrupted"] is True
    assert "run deadline of 0.05 s" in report["error"]


@pytest.mark.parametrize(
    ("setting", "message"),
    [
        ("timeout_s: 0", "modbus.timeout_s: Input should be greater than 0 (got 0)"),
        ("timeout_s: 61", "modbus.timeout_s: Input should be less than or equal to 60 (got 61)"),
        ("timeout_s: .inf", "3:14: modbus.timeout_s: expected a finite number (got .inf)"),
        ("retries: 11", "modbus.retries: Input should be less than or equal to 10 (got 11)"),
        ("retries: -1", "modbus.retries: Input should be greater than or equal to 0 (got -1)"),
        (
            "retry_delay_s: 11",
            "modbus.retry_delay_s: Input should be less than or equal to 10 (got 11)",
        ),
        (
            "poll_interval_s: 0",
            "modbus.poll_interval_s: Input should be greater than or equal to 0.001 (got 0)",
        ),
        (
            "poll_interval_s: 10.5",
            "modbus.poll_interval_s: Input should be less than or equal to 10 (got 10.5)",
        ),
        (
            "move_timeout_s: 601",
            "modbus.move_timeout_s: Input should be less than or equal to 600 (got 601)",
        ),
        (
            "settle_move_s: -0.1",
            "modbus.settle_move_s: Input should be greater than or equal to 0 (got -0.1)",
        ),
        (
            "settle_lights_s: .nan",
            "3:20: modbus.settle_lights_s: expected a finite number (got .nan)",
        ),
    ],
)
def test_every_time_out_interval_and_retry_count_is_bounded(
    tmp_path: Path, setting: str, message: str
) -> None:
    path = tmp_path / "station.yaml"
    path.write_text(f"modbus:\n  map: default\n  {setting}\ncamera: {{replay: x}}\n")
    with pytest.raises(InputError) as info:
        load_station(path)
    where = "" if message[0].isdigit() else "3:3: "  # a value's own place, else its key's
    assert str(info.value) == f"{path}:{where}{message}"


@pytest.mark.parametrize(
    ("value", "message"),
    [
        ("0", "Input should be greater than 0 (got 0)"),
        ("86401", "Input should be less than or equal to 86400 (got 86401)"),
        (
            "forever",
            "Input should be a valid number, unable to parse string as a number (got 'forever')",
        ),
    ],
)
def test_run_deadline_is_bounded(tmp_path: Path, value: str, message: str) -> None:
    path = tmp_path / "station.yaml"
    path.write_text(f"modbus: {{map: default}}\ncamera: {{replay: x}}\nrun_deadline_s: {value}\n")
    with pytest.raises(InputError) as info:
        load_station(path)
    assert str(info.value) == f"{path}:3:1: run_deadline_s: {message}"
