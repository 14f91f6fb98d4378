"""One error model: exit statuses, one line on stderr, and a report however a run ends."""

from __future__ import annotations

import json
import os
import selectors
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from click.testing import CliRunner

from flexinspect.cli import main
from flexinspect.errors import HardwareError, InputError, Interrupted, exit_code_of_interrupt
from flexinspect.job import describe_stop, run_job, stop_signals_raise
from flexinspect.lightstate import LightState
from flexinspect.procedure import Procedure
from flexinspect.report import Source
from flexinspect.station import open as stations
from flexinspect.station.base import Station
from tests.conftest import FIXTURES, ROOT

RECIPES = [str(p) for p in sorted((ROOT / "recipes").glob("*.yaml"))]
SMALL = FIXTURES / "scenes" / "small-three-parts.yaml"


def cli(*args: str | Path) -> tuple[int, str, str]:
    result = CliRunner().invoke(main, [str(a) for a in args])
    return result.exit_code, result.stdout, result.stderr


def one_line(err: str) -> str:
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    return lines[0]


@pytest.mark.parametrize(
    ("signum", "code", "name"),
    [
        (signal.SIGTERM, 143, "SIGTERM"),
        (signal.SIGHUP, 129, "SIGHUP"),
        (signal.SIGINT, 130, "SIGINT"),
    ],
)
def test_interrupted_is_a_keyboard_interrupt_with_128_plus_the_signal(
    signum: int, code: int, name: str
) -> None:
    exc = Interrupted(signum)
    assert isinstance(exc, KeyboardInterrupt) and not isinstance(exc, Exception)
    assert (exc.exit_code, exc.name, str(exc)) == (code, name, f"interrupted by {name}")
    assert exit_code_of_interrupt(exc) == code
    assert exit_code_of_interrupt(KeyboardInterrupt()) == 130


@pytest.mark.parametrize(
    ("exc", "text"),
    [
        (Interrupted(signal.SIGTERM), "interrupted by SIGTERM"),
        (KeyboardInterrupt(), "interrupted by the operator (Ctrl-C)"),
        (HardwareError("modbus: gone"), "modbus: gone"),
        (InputError("x.yaml:1:1: bad"), "x.yaml:1:1: bad"),
        (RuntimeError("boom"), "internal error: RuntimeError: boom"),
    ],
)
def test_the_report_error_names_what_stopped_the_run(exc: BaseException, text: str) -> None:
    assert describe_stop(exc) == text


@pytest.mark.parametrize(
    ("args", "line"),
    [
        (["run"],
         "flexinspect: error: run: Missing argument 'RECIPE...' (see 'main run --help')"),
        (["run", "r.yaml"],
         "flexinspect: error: run: Missing option '--out' (see 'main run --help')"),
        (["run", "r.yaml", "--out"], "flexinspect: error: Option '--out' requires an argument"),
        (["--bogus"], "flexinspect: error: No such option '--bogus' (see 'main --help')"),
        (["nosuch"], "flexinspect: error: No such command 'nosuch' (see 'main --help')"),
        (["run", "r.yaml", "--out", "r.json"],
         "flexinspect: error: run: give exactly one of --simulate SCENE, --replay STACK or "
         "--station STATION (see 'main run --help')"),
        (["focus", "s", "--max-acquisitions", "x"],
         "flexinspect: error: --max-acquisitions: expected a whole number (got 'x')"),
        (["recipe", "check"],
         "flexinspect: error: recipe check: Missing argument 'RECIPE...' "
         "(see 'main recipe check --help')"),
    ],
)  # fmt: skip
def test_usage_errors_are_one_line_and_exit_2(args: list[str], line: str) -> None:
    code, out, err = cli(*args)
    assert code == 2
    assert one_line(err) == line
    assert out == ""


def test_help_still_prints_the_usage() -> None:
    code, out, _ = cli("run", "--help")
    assert code == 0 and out.startswith("Usage: main run [OPTIONS] RECIPE...")
    code, out, err = cli()  # a bare command prints its help, as click does
    assert code == 2 and "Commands:" in out + err
    code, out, _ = cli("--version")
    assert code == 0 and out.startswith("flexinspect, version ")


class Observed:
    """Opens the simulated station as the CLI would, and keeps it to look at after."""

    def __init__(self, monkeypatch: pytest.MonkeyPatch) -> None:
        self.station: Station | None = None
        real = stations.open_simulated

        def opener(scene: str | Path) -> Station:
            self.station = real(scene)
            return self.station

        monkeypatch.setattr(stations, "open_simulated", opener)


def _boom_after_lights(self: Procedure) -> None:
    self.station.lights.apply(LightState.all_leds(3))
    raise RuntimeError("boom\nwith a second line")


def test_an_unexpected_exception_is_exit_4_with_one_line_and_a_report(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    seen = Observed(monkeypatch)
    monkeypatch.setattr(Procedure, "run", _boom_after_lights)
    out = tmp_path / "r.json"
    code, _, err = cli("run", *RECIPES, "--simulate", SMALL, "--out", out)
    assert code == 4
    assert one_line(err) == (
        "flexinspect: internal error: RuntimeError: boom with a second line; "
        "run with --debug for the traceback"
    )
    data = json.loads(out.read_text())
    assert data["interrupted"] is True
    assert data["error"] == "internal error: RuntimeError: boom\nwith a second line"
    assert seen.station is not None and seen.station.lights.state.is_off()


def test_debug_shows_the_traceback_and_keeps_exit_4(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setattr(Procedure, "run", _boom_after_lights)
    result = CliRunner().invoke(
        main, ["--debug", "run", *RECIPES, "--simulate", str(SMALL), "--out", str(tmp_path / "r")]
    )
    assert result.exit_code == 4
    assert "Traceback (most recent call last)" in result.stderr
    assert result.stderr.strip().splitlines()[-1] == (
        "flexinspect: internal error: RuntimeError: boom with a second line; "
        "see the traceback above"
    )


def test_a_station_that_does_not_open_still_leaves_a_report(tmp_path: Path) -> None:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]  # closed again: nothing listens there
    station = tmp_path / "station.yaml"
    station.write_text(
        f"modbus: {{host: 127.0.0.1, port: {port}, device_id: 1, map: default, timeout_s: 1.0, "
        f"retries: 0}}\ncamera: {{simulated: {SMALL}}}\n"
    )
    out = tmp_path / "r.json"
    code, _, err = cli("run", *RECIPES, "--station", station, "--out", out)
    assert code == 3
    line = one_line(err)
    assert line.startswith(f"flexinspect: error: modbus 127.0.0.1:{port}: cannot connect")
    data = json.loads(out.read_text())
    assert data["interrupted"] is True and data["chips"] == []
    assert data["error"] == line.removeprefix("flexinspect: error: ")


def test_a_fault_in_the_opener_is_reported_and_raised(tmp_path: Path) -> None:
    def opener() -> Station:
        raise RuntimeError("the opener has a bug")

    out = tmp_path / "r.json"
    with pytest.raises(RuntimeError, match="the opener has a bug"):
        run_job(RECIPES, opener, Source(kind="simulate", path="x"), out)
    data = json.loads(out.read_text())
    assert data["interrupted"] is True
    assert data["error"] == "internal error: RuntimeError: the opener has a bug"


class SignallingCamera:
    """The simulated camera, which sends the process ``signum`` at grab ``at``."""

    def __init__(self, camera: Any, at: int, signum: int) -> None:
        self.camera, self.at, self.signum, self.grabs = camera, at, signum, 0

    def grab(self) -> np.ndarray:
        self.grabs += 1
        if self.grabs == self.at:
            os.kill(os.getpid(), self.signum)
        return self.camera.grab()


def test_sighup_mid_run_is_handled_like_ctrl_c(tmp_path: Path) -> None:
    station = stations.open_simulated(SMALL)
    # in chip 2 with the chip plan: a backlight sweep of 3 frames, chip 1's 15 or so
    station.camera = SignallingCamera(station.camera, at=25, signum=signal.SIGHUP)
    before = signal.getsignal(signal.SIGHUP)
    out = tmp_path / "r.json"
    with pytest.raises(Interrupted) as caught:
        run_job(
            RECIPES, lambda: station, Source(kind="simulate", path=str(SMALL)), out, plan="chip"
        )
    assert caught.value.signum == signal.SIGHUP
    assert signal.getsignal(signal.SIGHUP) is before  # handlers restored
    data = json.loads(out.read_text())
    assert data["interrupted"] is True and data["error"] == "interrupted by SIGHUP"
    interrupted = ["interrupted" in [f["check"] for f in c["findings"]] for c in data["chips"]]
    assert interrupted == [False, True, True]  # chip 1 was done, the others are kept
    assert station.lights.state.is_off()


def test_the_cli_exits_128_plus_the_signal(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    def term(self: Procedure) -> None:
        os.kill(os.getpid(), signal.SIGTERM)
        time.sleep(5)  # the handler raises before this ends

    monkeypatch.setattr(Procedure, "run", term)
    out = tmp_path / "r.json"
    code, _, err = cli("run", *RECIPES, "--simulate", SMALL, "--out", out)
    assert code == 143
    assert one_line(err) == "flexinspect: interrupted by SIGTERM"
    assert json.loads(out.read_text())["error"] == "interrupted by SIGTERM"


def test_outside_the_main_thread_the_handlers_are_left_alone() -> None:
    import threading

    box: dict[str, Any] = {}

    def worker() -> None:
        with stop_signals_raise() as hold:
            box["handler"] = signal.getsignal(signal.SIGTERM)
            hold()

    before = signal.getsignal(signal.SIGTERM)
    t = threading.Thread(target=worker)
    t.start()
    t.join(10)
    assert box["handler"] is before


def _read_until(proc: subprocess.Popen[str], marker: str, timeout_s: float) -> list[str]:
    assert proc.stderr is not None
    lines: list[str] = []
    sel = selectors.DefaultSelector()
    sel.register(proc.stderr, selectors.EVENT_READ)
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if not sel.select(timeout=max(0.0, deadline - time.monotonic())):
            break
        line = proc.stderr.readline()
        if not line:
            break
        lines.append(line)
        if line.startswith(marker):
            return lines
    raise AssertionError(f"no line starting {marker!r} in time: {lines}")


@pytest.mark.timeout(120)
def test_sigterm_over_modbus_turns_the_lights_off_and_writes_the_report(tmp_path: Path) -> None:
    """`timeout`, systemd and CI send SIGTERM: the run stops like on Ctrl-C, exit 143,
    the report keeps the chips done, the device's lights are off."""
    from flexinspect.station.config import load_station
    from flexinspect.station.modbus_server import running_server

    fast = (
        "timeout_s: 1.0, retries: 1, retry_delay_s: 0.05, settle_move_s: 0, "
        "settle_lights_s: 0, poll_interval_s: 0.002, move_timeout_s: 5"
    )

    def station_file(port: int) -> Path:
        path = tmp_path / "station.yaml"
        path.write_text(
            f"modbus: {{host: 127.0.0.1, port: {port}, device_id: 1, map: default, {fast}}}\n"
            f"camera: {{simulated: {SMALL}}}\n"
        )
        return path

    config, _ = load_station(station_file(1502))
    out = tmp_path / "r.json"
    with running_server(config, config_dir=tmp_path, speed_mm_s=500.0) as server:
        cmd = [sys.executable, "-m", "flexinspect", "run", *RECIPES, "--plan", "chip",
               "--station", str(station_file(server.port)), "--out", str(out)]  # fmt: skip
        proc = subprocess.Popen(cmd, stderr=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
        try:
            # chip 1 is in the report once chip 2 is announced (job.py prints a chip's
            # line just after it appends the chip)
            _read_until(proc, "chip 2/3", timeout_s=90)
            proc.send_signal(signal.SIGTERM)
            _, rest = proc.communicate(timeout=30)
        finally:
            if proc.poll() is None:
                proc.kill()
                proc.communicate()
        lights = server.state.lights()
    assert proc.returncode == 143, rest
    assert rest.strip().splitlines()[-1] == "flexinspect: interrupted by SIGTERM"
    assert "Traceback" not in rest
    data = json.loads(out.read_text())
    assert data["interrupted"] is True and data["error"] == "interrupted by SIGTERM"
    done = [c for c in data["chips"] if "interrupted" not in [f["check"] for f in c["findings"]]]
    assert 1 <= len(done) < 3
    assert lights.is_off()
