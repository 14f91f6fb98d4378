from __future__ import annotations

import math
from pathlib import Path
from typing import Annotated, Literal

import pytest
import yaml
from hypothesis import given, settings
from hypothesis import strategies as st
from pydantic import BaseModel, ConfigDict, Field

from flexinspect import yamlio
from flexinspect.errors import InputError
from flexinspect.yamlio import DocumentError, format_loc, load_model, load_yaml, parse_yaml
from tests.conftest import ROOT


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


# -- the parsers: libyaml's events when PyYAML has them, PyYAML's own otherwise ----------


@pytest.fixture(params=["default", "python"])
def parser(request: pytest.FixtureRequest, monkeypatch: pytest.MonkeyPatch) -> str:
    """Run a test with the default event source and with PyYAML's pure-Python parser."""
    if request.param == "python":
        monkeypatch.setattr(yamlio, "_event_source", yaml.SafeLoader)
    return str(request.param)


def messages_of(text: str, tmp_path: Path, model: type[BaseModel] | None = None) -> list[str]:
    p = write(tmp_path, text)
    with pytest.raises(DocumentError) as info:
        if model is None:
            load_yaml(p)
        else:
            load_model(p, model)
    return [m.removeprefix(f"{p}:") for m in info.value.messages]


# -- duplicate keys ---------------------------------------------------------------------


def test_a_key_given_twice_names_both_lines(tmp_path: Path, parser: str) -> None:
    text = "name: x\nautofocus:\n  coarse_step_mm: 1\n  other: 2\n  coarse_step_mm: 3\n"
    assert messages_of(text, tmp_path) == [
        "5:3: autofocus.coarse_step_mm: key given twice (first at line 3)"
    ]


def test_duplicates_on_one_line_and_at_the_top(tmp_path: Path, parser: str) -> None:
    text = "a: {b: 1, c: 2, b: 3}\nname: x\nname: y\n"
    assert messages_of(text, tmp_path) == [
        "1:17: a.b: key given twice (first at line 1, column 5)",
        "3:1: name: key given twice (first at line 2)",
    ]


def test_keys_equal_as_values_are_duplicates(tmp_path: Path) -> None:
    # 1 and 0x1 are the same integer key; "1" (a text) is another key.
    assert messages_of("items: {1: a, '1': b, 0x1: c}\n", tmp_path) == [
        "1:23: items.0x1: key given twice (first at line 1, column 9)"
    ]


def test_merge_keys_may_be_overridden(tmp_path: Path, parser: str) -> None:
    text = "base: &b {x: 1, y: 2}\nitem:\n  <<: *b\n  y: 3\n"
    doc = load_yaml(write(tmp_path, text))
    assert doc.data == yaml.safe_load(text) == {"base": {"x": 1, "y": 2}, "item": {"x": 1, "y": 3}}
    assert doc.where(("item", "x")) == f"{doc.path}:1:11"  # where the merged key is written
    assert doc.where(("item", "y")) == f"{doc.path}:4:3"


# -- every number finite ----------------------------------------------------------------


@pytest.mark.parametrize(
    "spelling", [".nan", ".NaN", ".NAN", ".inf", ".Inf", "+.INF", "-.inf", "-.Inf", "1.0e+999",
                 "-2.5e+400", "!!float nan", "!!float -inf"]
)  # fmt: skip
def test_non_finite_yaml_floats_are_refused_anywhere(
    spelling: str, tmp_path: Path, parser: str
) -> None:
    text = f"name: x\nautofocus:\n  coarse_step_mm: {spelling}\n"
    assert messages_of(text, tmp_path) == [
        f"3:19: autofocus.coarse_step_mm: expected a finite number (got {spelling.split()[-1]})"
    ]
    text = f"a:\n  - [1, {spelling}]\n"
    assert messages_of(text, tmp_path) == [
        f"2:9: a[0][1]: expected a finite number (got {spelling.split()[-1]})"
    ]


def test_every_non_finite_number_is_listed_once(tmp_path: Path) -> None:
    text = "a: &x [.nan]\nb: *x\nc: {.inf: 1}\n"
    assert messages_of(text, tmp_path) == [
        "1:8: a[0]: expected a finite number (got .nan)",
        "3:5: c..inf: expected a finite number (got .inf)",
    ]


@pytest.mark.parametrize("spelling", ["nan", "NaN", "'inf'", '"-Infinity"', "'1e999'"])
def test_texts_read_as_non_finite_numbers_are_refused(spelling: str, tmp_path: Path) -> None:
    text = f"name: x\nautofocus:\n  coarse_step_mm: {spelling}\n"
    shown = repr(yaml.safe_load(spelling))
    assert messages_of(text, tmp_path, Outer) == [
        f"3:19: autofocus.coarse_step_mm: expected a finite number (got {shown})"
    ]


def test_a_text_field_may_read_nan(tmp_path: Path) -> None:
    p = write(tmp_path, "name: nan\nautofocus: {coarse_step_mm: 1}\n")
    assert load_model(p, Outer)[0].name == "nan"


# -- limits -----------------------------------------------------------------------------


def test_a_file_over_the_size_limit_is_refused_before_it_is_read(tmp_path: Path) -> None:
    p = tmp_path / "big.yaml"
    p.write_bytes(b"a: " + b"x" * (1 << 20) + b"\n")
    with pytest.raises(InputError) as info:
        load_yaml(p, what="recipe")
    assert str(info.value) == f"{p}: the recipe is larger than 1 MiB, the limit of a recipe (1 MiB)"
    with pytest.raises(
        InputError, match=r"larger than 100 bytes, the limit of a file \(130 bytes\)"
    ):
        load_yaml(write(tmp_path, "a: " + "x" * 126 + "\n"), limits=yamlio.Limits(max_bytes=100))


def test_stack_files_may_be_larger() -> None:
    assert yamlio.Limits.for_kind("stack file").max_bytes == 64 * yamlio.MiB
    assert yamlio.Limits.for_kind("recipe").max_bytes == 1 * yamlio.MiB


@pytest.mark.skipif(not Path("/dev/zero").exists(), reason="needs /dev/zero")
def test_an_endless_device_is_refused_unread() -> None:
    with pytest.raises(InputError, match=r"^/dev/zero: is a device, not a regular file"):
        load_yaml("/dev/zero", what="scene")


@pytest.mark.timeout(10)
def test_a_fifo_is_refused_without_blocking(tmp_path: Path) -> None:
    import os

    fifo = tmp_path / "r.yaml"
    os.mkfifo(fifo)  # no writer: opening it to read would block forever
    with pytest.raises(
        InputError, match=r"r\.yaml: is a FIFO, not a regular file; expected a recipe"
    ):
        load_yaml(fifo, what="recipe")


def billion_laughs(levels: int, fan_out: int) -> str:
    lines = [f"a0: &a0 [{', '.join(['lol'] * fan_out)}]"]
    for i in range(1, levels):
        lines.append(f"a{i}: &a{i} [{', '.join([f'*a{i - 1}'] * fan_out)}]")
    return "\n".join(lines) + "\n"


def test_billion_laughs_is_refused_at_the_alias(tmp_path: Path, parser: str) -> None:
    p = write(tmp_path, billion_laughs(9, 10))
    with pytest.raises(InputError) as info:
        load_yaml(p, what="recipe")
    # a3 reaches 1111 nodes, so the 91st alias *a3 (line 5) crosses 100 000.
    assert str(info.value).startswith(f"{p}:5:")
    assert ": the recipe is refused: alias *a3 " in str(info.value)
    assert str(info.value).endswith("more than 100000 nodes")


def test_a_recursive_alias_is_refused(tmp_path: Path, parser: str) -> None:
    p = write(tmp_path, "a: &a [1, *a]\n")
    with pytest.raises(InputError) as info:
        load_yaml(p)
    assert str(info.value) == (
        f"{p}:1:11: the file is refused: alias *a refers to a node that contains it"
    )


def test_deep_nesting_is_refused(tmp_path: Path, parser: str) -> None:
    deep = "a: " + "[" * 150 + "]" * 150 + "\n"
    with pytest.raises(InputError, match=r"nest"):
        load_yaml(write(tmp_path, deep))
    # Aliases count: 60 levels under an alias of 60 levels is 120.
    nested = "[" * 60 + "]" * 60
    with pytest.raises(InputError, match=r"r.yaml:2:\d+: .* alias \*x nests the document deeper "):
        load_yaml(write(tmp_path, f"x: &x {nested}\ny: {'[' * 60}*x{']' * 60}\n"))


def test_too_many_nodes_is_refused(tmp_path: Path, parser: str) -> None:
    p = write(tmp_path, "a: [" + ", ".join(["0"] * 200) + "]\n")
    with pytest.raises(InputError, match=r"r.yaml:1:\d+: the file is refused: it has more than "):
        load_yaml(p, limits=yamlio.Limits(max_nodes=100))


# Documents with a chain of anchors, each a list of ``fan`` aliases of the one before.
chains = st.lists(st.integers(1, 6), min_size=1, max_size=6)


def chain_document(fans: list[int]) -> tuple[str, int, int]:
    """The text, the nodes aliases reach, and the nodes of the expanded document."""
    lines = [f"c0: &c0 [{', '.join(['x'] * fans[0])}]"]
    sizes = [1 + fans[0]]
    reached = 0
    for i, fan in enumerate(fans[1:], start=1):
        lines.append(f"c{i}: &c{i} [{', '.join([f'*c{i - 1}'] * fan)}]")
        sizes.append(1 + fan * sizes[-1])
        reached += fan * sizes[-2]
    composed = 1 + sum(2 + (fans[0] if i == 0 else 0) for i in range(len(fans)))
    return "\n".join(lines) + "\n", reached, composed + reached


@settings(max_examples=60, deadline=None)
@given(fans=chains, limit=st.integers(1, 3000))
def test_property_alias_limit(fans: list[int], limit: int) -> None:
    text, reached, _ = chain_document(fans)
    limits = yamlio.Limits(max_alias_nodes=limit, max_nodes=10**9)
    if reached <= limit:
        assert parse_yaml(text, "c.yaml", limits=limits).data == yaml.safe_load(text)
    else:
        with pytest.raises(InputError, match=r"^c.yaml:\d+:\d+: the file is refused: alias \*c"):
            parse_yaml(text, "c.yaml", limits=limits)


@settings(max_examples=60, deadline=None)
@given(fans=chains, limit=st.integers(1, 3000))
def test_property_node_limit(fans: list[int], limit: int) -> None:
    text, _, nodes = chain_document(fans)
    limits = yamlio.Limits(max_nodes=limit, max_alias_nodes=10**9)
    if nodes <= limit:
        assert parse_yaml(text, "c.yaml", limits=limits).data == yaml.safe_load(text)
    else:
        with pytest.raises(InputError, match=r"^c.yaml:\d+:\d+: the file is refused: "):
            parse_yaml(text, "c.yaml", limits=limits)


@settings(max_examples=40, deadline=None)
@given(size=st.integers(1, 400), limit=st.integers(1, 400))
def test_property_size_limit(
    size: int, limit: int, tmp_path_factory: pytest.TempPathFactory
) -> None:
    text = "a: " + "x" * max(size - 4, 1) + "\n"
    p = tmp_path_factory.mktemp("size") / "s.yaml"
    p.write_text(text)
    limits = yamlio.Limits(max_bytes=limit)
    if len(text) <= limit:
        assert load_yaml(p, limits=limits).data == yaml.safe_load(text)
    else:
        with pytest.raises(InputError, match=rf"^{p}: the file is larger than "):
            load_yaml(p, limits=limits)


scalars = (
    st.none()
    | st.booleans()
    | st.integers(-(10**20), 10**20)
    | st.floats(allow_nan=False, allow_infinity=False)
    | st.text(max_size=12)
)
documents = st.recursive(
    scalars,
    lambda inner: (
        st.lists(inner, max_size=5)
        | st.dictionaries(st.text(max_size=8) | st.integers(-5, 5), inner, max_size=5)
    ),
    max_leaves=30,
)


@settings(max_examples=80, deadline=None)
@given(data=documents, flow=st.booleans())
def test_property_documents_load_as_safe_load_does(data: object, flow: bool) -> None:
    text = yaml.safe_dump(data, default_flow_style=flow, allow_unicode=True)
    assert parse_yaml(text, "d.yaml").data == yaml.safe_load(text)


@settings(max_examples=60, deadline=None)
@given(data=documents, bad=st.sampled_from([math.nan, math.inf, -math.inf]))
def test_property_a_non_finite_number_anywhere_is_refused(data: object, bad: float) -> None:
    doc = {"x": [data, {"y": bad}]}
    text = yaml.safe_dump(doc)
    with pytest.raises(DocumentError) as info:
        parse_yaml(text, "d.yaml")
    assert any(": x[1].y: expected a finite number (got " in m for m in info.value.messages)


# -- files of the wrong kind ------------------------------------------------------------


def test_files_that_are_not_yaml_text(tmp_path: Path) -> None:
    p = tmp_path / "r.yaml"
    p.write_bytes(b"name: x\nother: caf\xe9\n")
    with pytest.raises(InputError) as info:
        load_yaml(p, what="recipe")
    assert str(info.value) == f"{p}:2:11: the recipe is not UTF-8 text (byte 0xe9); expected YAML"
    p.write_bytes(b"\x89PNG\r\n\x1a\n\x00\x00")
    with pytest.raises(InputError, match=rf"^{p}:1:1: the recipe is not UTF-8 text \(byte 0x89\)"):
        load_yaml(p, what="recipe")
    p.write_bytes(b"name: x\x00y\n")
    with pytest.raises(InputError) as info:
        load_yaml(p, what="recipe")
    assert str(info.value) == f"{p}:1:8: the recipe is not text (character U+0000); expected YAML"
    with pytest.raises(InputError) as info:
        load_yaml(tmp_path, what="scene")
    assert str(info.value) == f"{tmp_path}: is a directory, expected a scene (YAML)"


def test_a_bom_and_windows_line_ends_are_fine(tmp_path: Path) -> None:
    p = tmp_path / "r.yaml"
    p.write_bytes(b"\xef\xbb\xbfname: x\r\nitems: [1]\r\n")
    assert load_yaml(p).data == {"name": "x", "items": [1]}


def test_yaml_errors_are_one_line(tmp_path: Path, parser: str) -> None:
    for text in ("a: [1,\n", "a: b: c\n", "a: *nope\n", "a: &x 1\nb: &x 2\n", "a: 1\n---\nb: 2\n"):
        with pytest.raises(InputError) as info:
            load_yaml(write(tmp_path, text))
        assert "\n" not in str(info.value)
        assert str(info.value).startswith(f"{tmp_path}/r.yaml:")


# -- unknown keys and unions ------------------------------------------------------------


class OnOff(BaseModel):
    model_config = ConfigDict(extra="forbid")
    on_off: Literal["all"]


class State(BaseModel):
    model_config = ConfigDict(extra="forbid")
    leds: tuple[float, ...] = ()
    diffusers: tuple[float, ...] = ()


class Step(BaseModel):
    model_config = ConfigDict(extra="forbid")
    coarse_step_mm: float = 1.0
    fine_step_mm: float = 0.1


class Holder(BaseModel):
    model_config = ConfigDict(extra="forbid")
    candidates: OnOff | list[State] = OnOff(on_off="all")
    optional: Step | None = None
    named: dict[str, Step] = {}
    many: list[Step] = []
    threshold: Literal["isodata", "otsu"] | Annotated[float, Field(ge=0)] = "isodata"


@pytest.mark.parametrize(
    ("text", "expected"),
    [
        ("candidates: [{leds: [1], difusers: [1]}]\n",
         "1:26: candidates[0].difusers: unknown key (did you mean 'diffusers'?)"),
        ("candidates: {on_off: some}\n",
         "1:14: candidates.on_off: Input should be 'all' (got 'some')"),
        ("candidates: all\n",
         "1:1: candidates: expected {on_off: all} or a list of states (got 'all')"),
        ("candidates: [{leds: [1]}, 5]\n", "1:27: candidates[1]: expected a mapping (got 5)"),
        ("optional: {coarse_stepmm: 1}\n",
         "1:12: optional.coarse_stepmm: unknown key (did you mean 'coarse_step_mm'?)"),
        ("named: {a: {coarse_step_mn: 1}}\n",
         "1:13: named.a.coarse_step_mn: unknown key (did you mean 'coarse_step_mm'?)"),
        ("many: [{coarse_step_mm: 1}, {fine: 1}]\n",
         "1:30: many[1].fine: unknown key (did you mean 'fine_step_mm'?)"),
        ("many: [{coarse_step_mm: 1, coarse_step_mmm: 2}]\n",
         "1:28: many[0].coarse_step_mmm: unknown key"),
        ("candidat: {on_off: all}\n", "1:1: candidat: unknown key (did you mean 'candidates'?)"),
        ("threshold: -1\n", "1:1: threshold: Input should be greater than or equal to 0 (got -1)"),
        ("threshold: foo\n", "1:1: threshold: expected 'isodata', 'otsu' or a number (got 'foo')"),
        ("threshold: null\n", "1:1: threshold: expected 'isodata', 'otsu' or a number (got null)"),
    ],
)  # fmt: skip
def test_errors_read_as_the_format(text: str, expected: str, tmp_path: Path) -> None:
    assert messages_of(text, tmp_path, Holder) == [expected]


def test_recipe_candidates_read_as_the_format(tmp_path: Path) -> None:
    from flexinspect.recipe import Recipe

    shipped = (Path(__file__).parent.parent / "recipes" / "soic-8.yaml").read_text()
    assert "  candidates: {on_off: all}\n" in shipped
    for candidates, expected in [
        ("[{leds: [100, 100, 100], difusers: [0, 100, 0]}]",
         "illumination.candidates[0].difusers: unknown key (did you mean 'diffusers'?)"),
        ("{on_off: some}", "illumination.candidates.on_off: Input should be 'all' (got 'some')"),
        ("some", "illumination.candidates: expected {on_off: all} or a list of light states "
                 "(got 'some')"),
    ]:  # fmt: skip
        text = shipped.replace("{on_off: all}", candidates)
        messages = messages_of(text, tmp_path, Recipe)
        assert [m.split(": ", 1)[1] for m in messages] == [expected]


def test_discriminated_unions_name_the_tag(tmp_path: Path) -> None:
    from flexinspect.sim.scene import PartPlacement

    text = "family: soic-8\ndefects:\n  - {kind: offset, dx_mm: 1}\n  - {kind: ofset, dx_mm: 1}\n"
    assert messages_of(text, tmp_path, PartPlacement) == [
        "4:6: defects[1].kind: expected one of missing_lead, bent_lead, lead_width, rotation, "
        "offset (got 'ofset') (did you mean 'offset'?)"
    ]
    text = "family: soic-8\ndefects:\n  - {kind: offset, dy: 1}\n"
    assert messages_of(text, tmp_path, PartPlacement) == [
        "3:20: defects[0].dy: unknown key (did you mean 'dy_mm'?)"
    ]


@pytest.mark.parametrize(
    ("text", "expected"),
    [
        ("a: !!float foo\n", "1:4: a: expected a valid !!float (got 'foo')"),
        ("a: !!int 1.5\n", "1:4: a: expected a valid !!int (got '1.5')"),
        ("a: !!bool maybe\n", "1:4: a: expected a valid !!bool (got 'maybe')"),
        ("a: !!timestamp soon\n", "1:4: a: expected a valid !!timestamp (got 'soon')"),
        ("!!int x: 1\n", "1:1: x: expected a valid !!int (got 'x')"),
    ],
)
def test_tagged_scalars_that_are_not_their_type(text: str, expected: str, tmp_path: Path) -> None:
    assert messages_of(text, tmp_path) == [expected]


def test_unsafe_and_unknown_tags_are_refused(tmp_path: Path) -> None:
    for text in ("a: !!python/object/apply:os.system [ls]\n", "a: !thing 1\n"):
        with pytest.raises(InputError, match=r"r.yaml:1:4: the file is not valid YAML \(could not"):
            load_yaml(write(tmp_path, text))


def test_a_yaml_boolean_where_a_number_is_expected_is_refused_where_it_is_written(
    tmp_path: Path,
) -> None:
    from flexinspect.recipe import load_recipe
    from flexinspect.yamlio import DocumentError

    text = (ROOT / "recipes" / "soic-8.yaml").read_text().replace("    count: 8", "    count: yes")
    path = tmp_path / "r.yaml"
    path.write_text(text)
    line = next(i for i, s in enumerate(text.splitlines(), 1) if "count: yes" in s)
    with pytest.raises(DocumentError) as err:
        load_recipe(path)
    assert err.value.messages == [
        f"{path}:{line}:12: inspection.leads.count: expected a number (got true, a YAML boolean)"
    ]
