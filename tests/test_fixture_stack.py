"""The committed synthetic stack is what tools/make_fixture_stack.py makes."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import numpy as np

from flexinspect.stack import open_stack
from tests.conftest import ROOT, TWO_HEIGHTS


def test_fixture_stack_is_reproducible(tmp_path: Path) -> None:
    spec = importlib.util.spec_from_file_location(
        "make_fixture_stack", ROOT / "tools" / "make_fixture_stack.py"
    )
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    fresh = open_stack(module.make(tmp_path / "fresh"))
    committed = open_stack(TWO_HEIGHTS)
    assert fresh.spec == committed.spec
    for i in range(len(committed.frames)):
        np.testing.assert_array_equal(fresh.image(i), committed.image(i))


def test_fixture_stack_is_small() -> None:
    size = sum(p.stat().st_size for p in TWO_HEIGHTS.rglob("*") if p.is_file())
    assert size < 400 * 1024
