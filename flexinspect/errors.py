"""Exceptions that map to the CLI's exit statuses (DESIGN.md, "CLI").

Exit status: 0 success; 1 some chip did not pass; 2 bad input (:class:`InputError`);
3 hardware or communication fault (:class:`HardwareError`); 4 internal error (any other
exception: a bug, reported as one line, the traceback with ``--debug``); 128 + the
signal's number when the run was stopped by a signal (:class:`Interrupted`: 130 Ctrl-C,
143 SIGTERM, 129 SIGHUP).

Every message is one sentence that names the file, the place in it and what was
expected, so that the CLI can print it as the only line on stderr.
"""

from __future__ import annotations

import signal

EXIT_OK, EXIT_FAIL, EXIT_INPUT, EXIT_HARDWARE, EXIT_INTERNAL = 0, 1, 2, 3, 4


class FlexinspectError(Exception):
    """Base class of errors the CLI reports without a traceback."""

    exit_code = EXIT_INPUT


class InputError(FlexinspectError):
    """Bad input: a recipe, stack, scene, station file, flag or image (exit status 2)."""

    exit_code = EXIT_INPUT


class ReplayError(InputError):
    """A recorded stack cannot answer what was asked of it (exit status 2)."""


class TravelError(InputError):
    """A move beyond the stage's travel, refused before anything moved (exit status 2)."""


class HardwareError(FlexinspectError):
    """A hardware or communication fault (exit status 3)."""

    exit_code = EXIT_HARDWARE


class Interrupted(KeyboardInterrupt):
    """A run stopped by a signal (SIGTERM, SIGHUP), handled like Ctrl-C: the lights off,
    the report written with ``interrupted: true``; exit status 128 + the signal number.

    A :class:`KeyboardInterrupt`, so that whatever cleans up after Ctrl-C cleans up
    after it, and no ``except Exception`` swallows it.
    """

    def __init__(self, signum: int) -> None:
        self.signum = int(signum)
        super().__init__(f"interrupted by {self.name}")

    @property
    def name(self) -> str:
        try:
            return signal.Signals(self.signum).name
        except ValueError:
            return f"signal {self.signum}"

    @property
    def exit_code(self) -> int:
        return 128 + self.signum


def exit_code_of_interrupt(exc: KeyboardInterrupt) -> int:
    """128 + the signal number: 130 for Ctrl-C (SIGINT)."""
    return exc.exit_code if isinstance(exc, Interrupted) else 128 + int(signal.SIGINT)
