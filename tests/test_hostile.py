"""The hostile-input benchmark's harness (bench/hostile.py), not the product's answers:
the table's shape, that every case writes only into its own directory, and that the
harness measures what a command does (exit status, stderr lines, time, memory, signals,
hangs, inputs changed). Whether each case meets the goal is the product's business and
is what the benchmark prints."""

from __future__ import annotations

import hashlib
import importlib.util
import json
import os
import signal
import socket
import struct
import sys
from collections.abc import Iterator
from pathlib import Path
from types import ModuleType
from typing import Any

import pytest

ROOT = Path(__file__).resolve().parent.parent


def _load() -> ModuleType:
    spec = importlib.util.spec_from_file_location("hostile", ROOT / "bench" / "hostile.py")
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    sys.modules["hostile"] = module  # dataclasses look their module up
    spec.loader.exec_module(module)
    return module


hostile = _load()
CASES: tuple[Any, ...] = hostile.CASES
BY_NAME = {c.name: c for c in CASES}
#: Absolute paths a case may name on its command line (never the repository).
SPECIAL = {"/dev/zero", "/dev/stdout", "/dev/null", "/proc/r.json"}


def _tree_digest(*dirs: Path) -> str:
    h = hashlib.sha256()
    for d in dirs:
        for p in sorted(d.rglob("*")):
            h.update(str(p.relative_to(ROOT)).encode())
            if p.is_file():
                h.update(p.read_bytes())
    return h.hexdigest()


def test_the_table_has_unique_names_and_every_category() -> None:
    names = [c.name for c in CASES]
    assert len(names) == len(set(names))
    assert len(CASES) >= 60
    assert {c.category for c in CASES} == set(hostile.CATEGORIES)
    default = [c for c in CASES if c.name not in hostile.EXTENDED]
    assert len(default) >= 60
    assert {c.category for c in default} == set(hostile.CATEGORIES)
    for c in CASES:
        assert (
            c.expect in (2, 3)
            or (c.category == "signals" and c.expect > 128)
            or c.name in ("out-dash-stdout-json", "out-no-such-dir", "image-colour-frame-converted")
        ), c.name
        assert c.argv, c.name
        if c.signal is not None:
            assert c.expect == 128 + c.signal, c.name


def test_every_case_writes_only_into_its_own_directory(tmp_path: Path) -> None:
    repo = _tree_digest(ROOT / "recipes", ROOT / "fixtures")
    for c in CASES:
        base = tmp_path / c.name
        d = base / "case"
        d.mkdir(parents=True)
        c.setup(hostile.Ctx(d, 1))
        assert [p.name for p in base.iterdir()] == ["case"], c.name
        for p in d.rglob("*"):
            if p.is_symlink():  # a link may point anywhere inside the case, never out
                assert p.resolve().is_relative_to(d.resolve()), (c.name, p)
        for arg in c.argv:
            if arg.startswith("/"):
                assert arg in SPECIAL, (c.name, arg)
            assert ".." not in Path(arg).parts, (c.name, arg)
    assert _tree_digest(ROOT / "recipes", ROOT / "fixtures") == repo


def test_png_bomb_declares_its_size_in_a_few_bytes() -> None:
    data = hostile.png_bomb(100_000, 100_000)
    assert len(data) < 100
    assert data[:8] == b"\x89PNG\r\n\x1a\n"
    assert struct.unpack(">II", data[16:24]) == (100_000, 100_000)


@pytest.mark.timeout(60)
@pytest.mark.parametrize("name", ["recipe-missing", "flag-bogus-option", "flag-run-no-out"])
def test_cheap_cases_are_measured_end_to_end(name: str) -> None:
    result = hostile.run_case(BY_NAME[name], timeout=30.0)
    assert result.setup_error is None
    assert result.killed == ""
    assert isinstance(result.code, int)
    assert result.time_s > 0
    assert result.total_s >= result.time_s
    assert result.peak_mb > 10  # a Python process
    assert result.lines == len(result.stderr) >= 1
    assert result.right_code == (result.code == 2)


@pytest.fixture
def fake_cli(monkeypatch: pytest.MonkeyPatch) -> Iterator[list[str]]:
    """The harness starts ``python -c SCRIPT`` instead of flexinspect."""
    script: list[str] = ["pass"]
    monkeypatch.setattr(hostile, "cli", lambda: [sys.executable, "-c", script[0]])
    yield script


def _case(**kw: Any) -> Any:
    fields: dict[str, Any] = {
        "name": "fake",
        "category": "flags",
        "setup": hostile.write("in.txt", "input\n"),
        "argv": (),
        "expect": 2,
    }
    return hostile.Case(**(fields | kw))


@pytest.mark.timeout(30)
def test_exit_status_lines_and_checks(fake_cli: list[str]) -> None:
    fake_cli[0] = (
        "import sys; sys.stderr.write('flexinspect: error: bad\\n'); print('{}'); sys.exit(2)"
    )
    r = hostile.run_case(_case(checks=(hostile.stdout_json,)))
    assert (r.code, r.lines, r.stderr, r.failed_checks) == (2, 1, ["flexinspect: error: bad"], [])
    assert r.ok or r.time_s >= hostile.GOAL_S  # the machine may be slow, the harness not wrong


@pytest.mark.timeout(30)
def test_a_changed_input_and_extra_lines_fail(fake_cli: list[str]) -> None:
    fake_cli[0] = (
        "import sys; open('in.txt', 'a').write('x'); "
        "sys.stderr.write('Traceback\\n  boom\\n'); sys.exit(4)"
    )
    r = hostile.run_case(_case())
    assert (r.code, r.lines, r.ok, r.right_code) == (4, 2, False, False)
    assert r.failed_checks == ["inputs changed: in.txt"]


@pytest.mark.timeout(30)
def test_a_hang_is_killed_at_the_timeout(fake_cli: list[str]) -> None:
    fake_cli[0] = "import time; time.sleep(60)"
    r = hostile.run_case(_case(), timeout=0.5)
    assert (r.killed, r.code, r.ok) == ("hang", None, False)
    assert r.time_s >= 0.5


@pytest.mark.timeout(30)
def test_a_case_using_too_much_memory_is_killed(
    fake_cli: list[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setattr(hostile, "KILL_MB", 100.0)
    fake_cli[0] = "import time; b = bytearray(400 * 2**20); time.sleep(30)"
    r = hostile.run_case(_case(), timeout=20.0)
    assert r.killed == ">100MB"
    assert r.code is None


@pytest.mark.timeout(30)
def test_the_signal_is_sent_once_the_run_has_started(fake_cli: list[str]) -> None:
    fake_cli[0] = (
        "import signal, sys, time\n"
        "signal.signal(signal.SIGTERM, lambda *a: (print('flexinspect: interrupted by SIGTERM',"
        " file=sys.stderr), sys.exit(143)))\n"
        "print('segmented 3 object(s)', file=sys.stderr, flush=True)\n"
        "time.sleep(20)\n"
    )
    r = hostile.run_case(
        _case(category="signals", expect=143, signal=signal.SIGTERM, progress=True)
    )
    assert (r.code, r.lines, r.progress_lines) == (143, 1, 1)
    assert r.stderr == ["flexinspect: interrupted by SIGTERM"]
    assert 0 < r.time_s < r.total_s  # the time from the signal to the exit


@pytest.mark.timeout(30)
@pytest.mark.parametrize("kind", ["exception", "wrong-tid"])
def test_mini_device_answers_with_an_exception(kind: str) -> None:
    dev = hostile.MiniDevice(kind)
    try:
        with socket.create_connection(("127.0.0.1", dev.port), timeout=5) as s:
            # read holding registers 0..7 of unit 1, transaction 0x1234
            s.sendall(struct.pack(">HHHBBHH", 0x1234, 0, 6, 1, 3, 0, 8))
            reply = s.recv(64)
    finally:
        dev.close()
    tid, proto, length, unit, fc, code = struct.unpack(">HHHBBB", reply)
    assert (proto, length, unit, fc, code) == (0, 3, 1, 0x83, 2)
    assert (tid == 0x1234) == (kind == "exception")


@pytest.mark.timeout(30)
def test_free_port_is_closed() -> None:
    port = hostile.free_port()
    with pytest.raises(OSError), socket.create_connection(("127.0.0.1", port), timeout=2):
        pass


def test_snapshot_never_opens_a_fifo(tmp_path: Path) -> None:
    os.mkfifo(tmp_path / "f")
    (tmp_path / "a").write_text("x")
    os.symlink("a", tmp_path / "l")
    snap = hostile.snapshot(tmp_path)
    assert snap["l"] == ("link", "a")
    assert snap["a"][0] == "file"
    assert len(snap["f"]) == 1


@pytest.mark.timeout(60)
def test_only_json_and_check(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], fake_cli: list[str]
) -> None:
    fake_cli[0] = "import sys; sys.stderr.write('flexinspect: error: no such option\\n'); exit(2)"
    out = tmp_path / "o.json"
    code = hostile.main(["--only", "flag-bogus-option", "--json", str(out), "--check"])
    data = json.loads(out.read_text(encoding="utf-8"))
    assert [r["name"] for r in data["results"]] == ["flag-bogus-option"]
    assert data["summary"]["cases"] == 1
    assert code == (0 if data["results"][0]["ok"] else 1)
    printed = capsys.readouterr().out
    assert "flag-bogus-option" in printed and "1 cases:" in printed
    assert hostile.main(["--only", "flag-bogus-option", "--list"]) == 0
