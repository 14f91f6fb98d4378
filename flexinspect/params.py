"""click parameter types of the command line: finite numbers and named choices.

A bad value raises :class:`~flexinspect.errors.InputError` naming the option, which the
CLI group prints as one line with exit status 2, e.g. ``flexinspect: error: --start:
expected a finite number (got nan)``.
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from typing import Any

import click

from flexinspect.errors import InputError
from flexinspect.yamlio import did_you_mean


def option_name(param: click.Parameter | None) -> str:
    """``--start`` for an option, ``STACK`` for an argument."""
    if param is None:
        return "value"
    if isinstance(param, click.Option) and param.opts:
        return max(param.opts, key=len)
    return param.human_readable_name


class FiniteFloat(click.ParamType):
    """A float that is finite: ``nan``, ``inf``, ``-infinity``, ``1e999`` are refused."""

    name = "number"

    def convert(
        self, value: Any, param: click.Parameter | None, ctx: click.Context | None
    ) -> float:
        if isinstance(value, float | int) and not isinstance(value, bool):
            number = float(value)
        else:
            try:
                number = float(str(value).strip())
            except ValueError:
                raise InputError(
                    f"{option_name(param)}: expected a number (got {value!r})"
                ) from None
        if not math.isfinite(number):
            raise InputError(f"{option_name(param)}: expected a finite number (got {value})")
        return number


#: The type of every option that takes a number (mm, mm/s, ...).
FINITE = FiniteFloat()


class NamedChoice(click.Choice):
    """A choice among names (focus measures, searches), listed in ``--help``.

    An unknown name is an error naming the option, what it is and the choices, with a
    "did you mean" when one is close.
    """

    def __init__(self, choices: Iterable[str], what: str) -> None:
        super().__init__(list(choices))
        self.what = what

    def convert(self, value: Any, param: click.Parameter | None, ctx: click.Context | None) -> Any:
        names = [str(c) for c in self.choices]
        if value in names:
            return value
        hint = did_you_mean(str(value), names)
        raise InputError(
            f"{option_name(param)}: unknown {self.what} {value!r}{hint}; expected one of: "
            + ", ".join(names)
        )


class WholeNumber(click.ParamType):
    """An integer (counts, ports, register addresses); ``1.5`` or ``x`` is refused."""

    name = "integer"

    def __init__(self, minimum: int | None = None) -> None:
        self.minimum = minimum

    def convert(self, value: Any, param: click.Parameter | None, ctx: click.Context | None) -> int:
        if isinstance(value, int) and not isinstance(value, bool):
            number = value
        else:
            try:
                number = int(str(value).strip())
            except ValueError:
                raise InputError(
                    f"{option_name(param)}: expected a whole number (got {value!r})"
                ) from None
        if self.minimum is not None and number < self.minimum:
            raise InputError(
                f"{option_name(param)}: expected a whole number >= {self.minimum} (got {number})"
            )
        return number


#: The type of every option that takes a count, a port or an address.
WHOLE = WholeNumber()
