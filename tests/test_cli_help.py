"""The command line's help and parameter types: every command and option, walked.

Rules: metavars name what they take (SCENE, STACK, STATION, RECIPE, ...), choices are
listed, summaries are whole sentences; numbers are finite, counts are whole, names are
among their choices, each refused with one line naming the option.
"""

from __future__ import annotations

from collections.abc import Iterator

import click
import pytest
from click.testing import CliRunner
from hypothesis import given, settings
from hypothesis import strategies as st

from flexinspect.cli import main
from flexinspect.errors import InputError
from flexinspect.params import FINITE, WHOLE, NamedChoice
from flexinspect.vision.autofocus import SEARCHES
from flexinspect.vision.focus import MEASURES
from tests.conftest import TWO_HEIGHTS

STACK = str(TWO_HEIGHTS)

# What click shows when a parameter names no metavar: the type, not what it takes.
GENERIC = {"TEXT", "INTEGER", "FLOAT", "PATH", "FILE", "DIRECTORY", "FILENAME", "BOOLEAN",
           "NUMBER", "INTEGER RANGE", "FLOAT RANGE"}  # fmt: skip
ARGUMENTS = {"SCENE", "STACK", "STATION", "RECIPE..."}


def commands(
    group: click.Command = main, path: tuple[str, ...] = ()
) -> Iterator[tuple[tuple[str, ...], click.Command]]:
    yield path, group
    if isinstance(group, click.Group):
        for name, cmd in sorted(group.commands.items()):
            yield from commands(cmd, (*path, name))


ALL = list(commands())
IDS = [" ".join(p) or "flexinspect" for p, _ in ALL]


def context(path: tuple[str, ...], cmd: click.Command) -> click.Context:
    return click.Context(cmd, info_name=" ".join(("flexinspect", *path)), terminal_width=80)


def is_sentence(text: str) -> bool:
    text = text.strip()
    return bool(text) and text[0].isupper() and text.endswith(".") and not text.endswith("...")


def test_every_command_is_walked() -> None:
    names = {" ".join(p) for p, _ in ALL}
    assert {"", "run", "record", "focus", "curve", "simulate", "schema", "recipe check",
            "station serve"} <= names  # fmt: skip


@pytest.mark.parametrize(("path", "cmd"), ALL, ids=IDS)
def test_help_is_whole_sentences(path: tuple[str, ...], cmd: click.Command) -> None:
    assert cmd.help and is_sentence(cmd.help.split("\n\n")[0]), cmd.help
    if isinstance(cmd, click.Group):
        # The summaries in the list of commands, as wide as click makes them at 80 columns.
        limit = 78 - 6 - max(len(name) for name in cmd.commands)
        for sub in cmd.commands.values():
            short = sub.get_short_help_str(limit=limit)
            assert is_sentence(short), (sub.name, short)
    for param in cmd.params:
        if isinstance(param, click.Option):
            assert param.help and is_sentence(param.help), (param.name, param.help)


@pytest.mark.parametrize(("path", "cmd"), ALL, ids=IDS)
def test_metavars_name_what_they_take(path: tuple[str, ...], cmd: click.Command) -> None:
    ctx = context(path, cmd)
    for param in cmd.params:
        if isinstance(param, click.Option) and (param.is_flag or param.count):
            continue
        metavar = param.make_metavar(ctx)
        assert metavar not in GENERIC, (param.name, metavar)
        if isinstance(param.type, click.Choice):
            assert all(str(c) in metavar for c in param.type.choices), (param.name, metavar)
        elif isinstance(param, click.Argument):
            assert metavar in ARGUMENTS, (param.name, metavar)


@pytest.mark.parametrize("command", ["focus", "curve"])
def test_measure_and_search_list_their_choices(command: str) -> None:
    result = CliRunner().invoke(
        main, [command, "--help"], prog_name="flexinspect", terminal_width=200
    )
    assert result.exit_code == 0
    assert "[" + "|".join(MEASURES) in result.stdout
    if command == "focus":
        assert "[" + "|".join(SEARCHES) + "]" in result.stdout
    assert "--roi X,Y,W,H" in result.stdout


@pytest.mark.parametrize(("path", "cmd"), ALL, ids=IDS)
def test_help_renders(path: tuple[str, ...], cmd: click.Command) -> None:
    result = CliRunner().invoke(main, [*path, "--help"], prog_name="flexinspect")
    assert result.exit_code == 0, result.output
    assert "Usage: flexinspect" in result.stdout
    if isinstance(cmd, click.Group):
        listed = result.stdout.split("Commands:")[1].strip().splitlines()
        assert listed and all(line.rstrip().endswith(".") for line in listed), listed


def run(*args: str) -> tuple[int, str, str]:
    result = CliRunner().invoke(main, list(args))
    return result.exit_code, result.stdout, result.stderr


@pytest.mark.parametrize(
    ("args", "line"),
    [
        (["focus", STACK, "--start", "nan"], "--start: expected a finite number (got nan)"),
        (["focus", STACK, "--coarse-step", "inf"],
         "--coarse-step: expected a finite number (got inf)"),
        (["focus", STACK, "--fine-step", "-Infinity"],
         "--fine-step: expected a finite number (got -Infinity)"),
        (["focus", STACK, "--start", "1e999"], "--start: expected a finite number (got 1e999)"),
        (["focus", STACK, "--start", "two"], "--start: expected a number (got 'two')"),
        (["focus", STACK, "--max-acquisitions", "1.5"],
         "--max-acquisitions: expected a whole number (got '1.5')"),
        (["focus", STACK, "--search", "brackett"],
         "--search: unknown search 'brackett' (did you mean 'bracket'?); expected one of: "
         "hill_climb, bracket, scan"),
        (["curve", STACK, "--measure", "brenner", "--measure", "sobel"],
         "--measure: unknown focus measure 'sobel' (did you mean 'sobel_variance'?); expected "
         "one of: " + ", ".join([*MEASURES, "all"])),
        (["focus", STACK, "--lights", '{"leds": [NaN]}'],
         "--lights: light state: leds[0]: expected a finite number (got NaN)"),
        (["curve", STACK, "--lights", '{"backlight": 1e999}'],
         "--lights: light state: backlight: expected a finite number (got 1e999)"),
        (["recipe", "check", "x.yaml", "--layers", "three"],
         "--layers: expected a whole number (got 'three')"),
        (["station", "serve", "s.yaml", "--speed", "nan"],
         "--speed: expected a finite number (got nan)"),
        (["station", "serve", "s.yaml", "--backlash", "-inf"],
         "--backlash: expected a finite number (got -inf)"),
        (["station", "serve", "s.yaml", "--port", "80.5"],
         "--port: expected a whole number (got '80.5')"),
    ],
)  # fmt: skip
def test_bad_flags_are_one_line_and_exit_2(args: list[str], line: str) -> None:
    code, _, err = run(*args)
    assert code == 2
    assert err.splitlines() == [f"flexinspect: error: {line}"]


def test_defaults_of_number_options_are_finite() -> None:
    for path, cmd in ALL:
        for param in cmd.params:
            if param.type is FINITE and isinstance(param.default, float | int):
                assert FINITE.convert(param.default, param, None) == param.default, (path, param)


@settings(max_examples=100, deadline=None)
@given(x=st.floats())
def test_property_finite_accepts_exactly_the_finite_floats(x: float) -> None:
    for text in (repr(x), str(x), f"{x:e}"):
        if x == x and abs(x) != float("inf"):
            assert FINITE.convert(text, None, None) == float(text)
        else:
            with pytest.raises(InputError, match="expected a finite number"):
                FINITE.convert(text, None, None)


@settings(max_examples=50, deadline=None)
@given(n=st.integers(-(10**30), 10**30))
def test_property_whole_numbers(n: int) -> None:
    assert WHOLE.convert(str(n), None, None) == n
    with pytest.raises(InputError, match="expected a whole number"):
        WHOLE.convert(f"{n}.5", None, None)


def test_named_choice_keeps_click_choice_display() -> None:
    choice = NamedChoice(["tall_one", "c"], "thing")
    assert isinstance(choice, click.Choice)
    assert choice.convert("c", None, None) == "c"
    with pytest.raises(InputError) as info:
        choice.convert("tall", None, None)
    assert str(info.value) == (
        "value: unknown thing 'tall' (did you mean 'tall_one'?); expected one of: tall_one, c"
    )
