"""Exceptions that map to the CLI's exit statuses (DESIGN.md, "CLI").

Every message is one sentence that names the file, the place in it and what was
expected, so that the CLI can print it as the only line on stderr.
"""

from __future__ import annotations


class FlexinspectError(Exception):
    """Base class of errors the CLI reports without a traceback."""

    exit_code = 2


class InputError(FlexinspectError):
    """Bad input: a recipe, stack, scene, station file, flag or image (exit status 2)."""

    exit_code = 2


class ReplayError(InputError):
    """A recorded stack cannot answer what was asked of it (exit status 2)."""


class TravelError(InputError):
    """A move beyond the stage's travel, refused before anything moved (exit status 2)."""


class HardwareError(FlexinspectError):
    """A hardware or communication fault (exit status 3)."""

    exit_code = 3
