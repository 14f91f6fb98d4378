"""The committed JSON Schemas are the ones the models generate (``make schemas``)."""

from __future__ import annotations

import importlib.util
import json

import pytest
from click.testing import CliRunner

from flexinspect.cli import SCHEMAS, main
from tests.conftest import ROOT

spec = importlib.util.spec_from_file_location("write_schemas", ROOT / "tools" / "write_schemas.py")
assert spec is not None and spec.loader is not None
write_schemas = importlib.util.module_from_spec(spec)
spec.loader.exec_module(write_schemas)


@pytest.mark.parametrize("name", SCHEMAS)
def test_committed_schema_matches_the_models(name: str) -> None:
    committed = (ROOT / "schemas" / f"{name}.json").read_text()
    assert committed == write_schemas.render(name), f"run `make schemas`: {name}.json drifted"


@pytest.mark.parametrize("name", SCHEMAS)
def test_schema_command_prints_it(name: str) -> None:
    result = CliRunner().invoke(main, ["schema", name])
    assert result.exit_code == 0
    assert json.loads(result.stdout) == json.loads((ROOT / "schemas" / f"{name}.json").read_text())
