"""Shared fixtures: paths to the repo's fixtures and to ../shared/data."""

from __future__ import annotations

import os
from collections.abc import Iterator
from pathlib import Path

import pytest
from hypothesis import settings

# CI replays the same examples on every run (a failure there is reproducible from its
# log); locally hypothesis explores new ones each time.
settings.register_profile("ci", derandomize=True, print_blob=True)
if os.environ.get("CI"):
    settings.load_profile("ci")

ROOT = Path(__file__).resolve().parent.parent
FIXTURES = ROOT / "fixtures"
TWO_HEIGHTS = FIXTURES / "stacks" / "two-heights"
SHARED = ROOT.parent / "shared"
PCB_SWEEP = SHARED / "data" / "pcb-focus-sweep"


def pytest_addoption(parser: pytest.Parser) -> None:
    parser.addoption(
        "--hardware",
        action="store_true",
        default=False,
        help="run tests marked 'hardware' against a real station",
    )


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    if config.getoption("--hardware"):
        return
    skip = pytest.mark.skip(reason="hardware test: opt in with --hardware")
    for item in items:
        if "hardware" in item.keywords:
            item.add_marker(skip)


@pytest.fixture
def two_heights() -> Path:
    """The committed synthetic focus stack (tools/make_fixture_stack.py)."""
    return TWO_HEIGHTS


@pytest.fixture(scope="session")
def pcb_sweep() -> Path:
    """The real PCB focus sweep of ../shared/data; skipped when it is absent."""
    if not (PCB_SWEEP / "stack.yaml").is_file():
        pytest.skip(f"real data not present: {PCB_SWEEP} (the shared/ folder beside the repo)")
    return PCB_SWEEP


@pytest.fixture(autouse=True, scope="session")
def _station_lock_dir(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Path]:
    """Station locks (one run per station) of the tests go to a directory of their own,
    not the machine's (subprocesses inherit it)."""
    path = tmp_path_factory.mktemp("station-locks")
    patch = pytest.MonkeyPatch()
    patch.setenv("FLEXINSPECT_LOCK_DIR", str(path))
    yield path
    patch.undo()
