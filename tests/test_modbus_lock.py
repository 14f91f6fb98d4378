"""One run per station: a second run against a station in use is refused (exit 3,
naming the holder) before it sends anything; the lock goes with ``close()`` and with
the holder's death."""

from __future__ import annotations

import os
import re
import signal
import subprocess
import sys
from pathlib import Path

import pytest
from click.testing import CliRunner

from flexinspect.cli import main
from flexinspect.errors import HardwareError
from flexinspect.station import lock as station_lock
from flexinspect.station.config import ModbusConfig, load_station
from flexinspect.station.lock import StationLock, station_key
from flexinspect.station.modbus import ModbusLink
from flexinspect.station.modbus_server import running_server
from flexinspect.station.open import open_station_file

from .conftest import FIXTURES, ROOT

pytestmark = pytest.mark.timeout(60)

SCENE = FIXTURES / "scenes" / "small-three-parts.yaml"
HOLDER = re.compile(
    r"station 127\.0\.0\.1:(\d+) is in use by pid (\d+) \((.*), since \d\d:\d\d:\d\d\); "
    r"one run per station"
)


@pytest.fixture(autouse=True)
def lock_dir(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    path = tmp_path / "locks"
    monkeypatch.setenv("FLEXINSPECT_LOCK_DIR", str(path))
    return path


def _station(tmp_path: Path, port: int, extra: str = "") -> Path:
    path = tmp_path / "station.yaml"
    path.write_text(
        f"modbus: {{port: {port}, map: default, timeout_s: 1, retries: 0, "
        f"settle_move_s: 0, settle_lights_s: 0, poll_interval_s: 0.002{extra}}}\n"
        f"camera: {{simulated: {SCENE}}}\n"
    )
    return path


def test_a_second_lock_is_refused_naming_the_holder(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(sys, "argv", ["flexinspect", "run", "recipes/soic-8.yaml"])
    first = StationLock.acquire("127.0.0.1", 5020, 1)
    try:
        with pytest.raises(HardwareError) as info:
            StationLock.acquire("localhost", 5020, 1, label="127.0.0.1:5020")
        match = HOLDER.fullmatch(str(info.value))
        assert match is not None, str(info.value)
        assert match.group(1) == "5020" and int(match.group(2)) == os.getpid()
        assert match.group(3) == "flexinspect run recipes/soic-8.yaml"
        # another unit id or port is another station
        StationLock.acquire("127.0.0.1", 5020, 2).release()
        StationLock.acquire("127.0.0.1", 5021, 1).release()
    finally:
        first.release()
    StationLock.acquire("127.0.0.1", 5020, 1).release()  # released: free again


def test_a_long_command_is_cut(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(sys, "argv", ["/usr/bin/flexinspect", "run", *["recipes/x.yaml"] * 20])
    with StationLockHeld("127.0.0.1", 1) as _, pytest.raises(HardwareError) as info:
        StationLock.acquire("127.0.0.1", 1, 1)
    text = str(info.value)
    assert "(flexinspect run recipes/x.yaml recipes/x.yaml" in text
    assert " ..., since " in text


class StationLockHeld:
    def __init__(self, host: str, port: int) -> None:
        self.lock = StationLock.acquire(host, port, 1)

    def __enter__(self) -> StationLock:
        return self.lock

    def __exit__(self, *exc: object) -> None:
        self.lock.release()


def test_the_death_of_the_holder_releases_the_lock(lock_dir: Path) -> None:
    code = (
        "import sys, time; from flexinspect.station.lock import StationLock; "
        "StationLock.acquire('127.0.0.1', 5030, 1); print('locked', flush=True); time.sleep(60)"
    )
    proc = subprocess.Popen(
        [sys.executable, "-c", code],
        cwd=ROOT,
        stdout=subprocess.PIPE,
        text=True,
        env={**os.environ, "FLEXINSPECT_LOCK_DIR": str(lock_dir)},
    )
    try:
        assert proc.stdout is not None
        assert proc.stdout.readline().strip() == "locked"
        with pytest.raises(HardwareError, match=rf"in use by pid {proc.pid} \(flexinspect"):
            StationLock.acquire("127.0.0.1", 5030, 1)
        proc.send_signal(signal.SIGKILL)
        proc.wait(10)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        if proc.stdout is not None:
            proc.stdout.close()
    StationLock.acquire("127.0.0.1", 5030, 1).release()


def test_a_garbled_lock_file_still_refuses(lock_dir: Path) -> None:
    held = StationLock.acquire("127.0.0.1", 5040, 1)
    try:
        held.path.write_text("not json")
        with pytest.raises(HardwareError) as info:
            StationLock.acquire("127.0.0.1", 5040, 1)
        assert str(info.value) == (
            "station 127.0.0.1:5040 is in use by another run (it has not said which yet); "
            "one run per station"
        )
    finally:
        held.release()


def test_unsafe_lock_directories_are_refused(tmp_path: Path, monkeypatch) -> None:
    open_dir = tmp_path / "open"
    open_dir.mkdir()
    open_dir.chmod(0o777)
    monkeypatch.setenv("FLEXINSPECT_LOCK_DIR", str(open_dir))
    with pytest.raises(HardwareError) as info:
        StationLock.acquire("127.0.0.1", 5050, 1)
    assert str(info.value) == (
        f"station lock directory {open_dir}: is writable by everyone without the sticky bit"
    )
    link = tmp_path / "link"
    link.symlink_to(tmp_path / "elsewhere")
    (tmp_path / "elsewhere").mkdir()
    monkeypatch.setenv("FLEXINSPECT_LOCK_DIR", str(link))
    with pytest.raises(HardwareError, match="is not a directory"):
        StationLock.acquire("127.0.0.1", 5050, 1)


def test_a_symlinked_lock_file_is_refused(lock_dir: Path, tmp_path: Path) -> None:
    lock_dir.mkdir()
    target = tmp_path / "victim"
    target.write_text("keep")
    name = station_lock._file_name(station_key("127.0.0.1", 5060, 1))
    (lock_dir / name).symlink_to(target)
    with pytest.raises(HardwareError, match=r"cannot open it \(a symbolic link\)"):
        StationLock.acquire("127.0.0.1", 5060, 1)
    assert target.read_text() == "keep"


def test_the_opener_refuses_a_station_in_use_before_sending_anything(tmp_path: Path) -> None:
    config = ModbusConfig.model_validate({"map": "default", "travel_mm": [-2.0, 8.0]})
    with running_server(config) as server:
        first = ModbusLink(config.model_copy(update={"port": server.port}))
        first.connect()
        try:
            before = server.state.requests
            with pytest.raises(HardwareError) as info:
                open_station_file(_station(tmp_path, server.port))
            assert HOLDER.fullmatch(str(info.value)), str(info.value)
            assert server.state.requests == before  # nothing was sent
        finally:
            first.close()
        station = open_station_file(_station(tmp_path, server.port))  # free again
        station.close()
        assert first.lock is None


def test_a_second_run_exits_3_with_one_line(tmp_path: Path) -> None:
    recipes = [str(p) for p in sorted((ROOT / "recipes").glob("*.yaml"))]
    config, _ = load_station(_station(tmp_path, 1502))
    with running_server(config, config_dir=tmp_path) as server:
        station_file = _station(tmp_path, server.port)
        holder = open_station_file(station_file)
        try:
            result = CliRunner().invoke(
                main,
                [
                    "run",
                    *recipes,
                    "--station",
                    str(station_file),
                    "--out",
                    str(tmp_path / "r.json"),
                ],
            )
        finally:
            holder.close()
    assert result.exit_code == 3, result.stderr
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1, result.stderr
    assert lines[0].startswith(f"flexinspect: error: station 127.0.0.1:{server.port} is in use by")
    assert HOLDER.fullmatch(lines[0].removeprefix("flexinspect: error: "))
