from __future__ import annotations

from pathlib import Path

import pytest
from pydantic import BaseModel, ConfigDict, Field

from flexinspect.errors import InputError
from flexinspect.yamlio import DocumentError, format_loc, load_model, load_yaml


class Inner(BaseModel):
    model_config = ConfigDict(extra="forbid")
    coarse_step_mm: float = Field(gt=0)


class Outer(BaseModel):
    model_config = ConfigDict(extra="forbid")
    name: str
    autofocus: Inner
    items: list[int] = []


def write(tmp_path: Path, text: str) -> Path:
    p = tmp_path / "r.yaml"
    p.write_text(text)
    return p


def test_errors_point_at_file_line_column(tmp_path: Path) -> None:
    p = write(tmp_path, "name: x\nautofocus:\n  coarse_step_mm: -0.5\nitems: [1, two]\n")
    with pytest.raises(DocumentError) as info:
        load_model(p, Outer)
    assert info.value.messages == [
        f"{p}:3:3: autofocus.coarse_step_mm: Input should be greater than 0 (got -0.5)",
        f"{p}:4:12: items[1]: Input should be a valid integer, unable to parse string as an "
        "integer (got 'two')",
    ]
    assert str(info.value).endswith("(and 1 more)")


def test_unknown_and_missing_keys(tmp_path: Path) -> None:
    p = write(tmp_path, "autofocus:\n  coarse_step: 1\n")
    with pytest.raises(DocumentError) as info:
        load_model(p, Outer)
    assert f"{p}:1:1: name: required key is missing" in info.value.messages
    assert (
        f"{p}:2:3: autofocus.coarse_step: unknown key (did you mean 'coarse_step_mm'?)"
        in info.value.messages
    )


def test_broken_yaml_names_the_place(tmp_path: Path) -> None:
    p = write(tmp_path, "name: [unclosed\n")
    with pytest.raises(InputError, match=rf"^{p}:2:1: the file is not valid YAML"):
        load_yaml(p)


def test_missing_file_and_top_level(tmp_path: Path) -> None:
    with pytest.raises(InputError, match="no such recipe"):
        load_yaml(tmp_path / "nope.yaml", what="recipe")
    p = write(tmp_path, "- 1\n- 2\n")
    with pytest.raises(DocumentError, match="expected a mapping at the top level"):
        load_model(p, Outer)


def test_format_loc() -> None:
    assert format_loc(("frames", 3, "z_mm")) == "frames[3].z_mm"
    assert format_loc(()) == ""
