"""One inspection job: recipes + station -> procedure -> report on disk.

The report is written atomically when the job ends, however it ends: after the last chip,
on a fault of the station (exit 3), on bad input met mid-run (exit 2) or on Ctrl-C. A job
that did not finish is marked ``interrupted: true`` and keeps every chip it inspected. The
lights are switched off (best effort) on every exit.
"""

from __future__ import annotations

import contextlib
import datetime as dt
import os
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

from flexinspect import __version__
from flexinspect.errors import FlexinspectError, InputError
from flexinspect.procedure import Procedure, Progress
from flexinspect.recipe import LoadedRecipe, load_recipes
from flexinspect.record import start_recording
from flexinspect.report import RecipeRef, Report, Source, Tool, write_report
from flexinspect.stack import StackWriter
from flexinspect.station.base import Station
from flexinspect.station.lightstate import LightState

if TYPE_CHECKING:
    from flexinspect.overlay import ChipImageWriter

EXIT_OK, EXIT_FAIL = 0, 1


@dataclass
class JobResult:
    report: Report
    path: Path
    exit_code: int


def exit_code_of(report: Report) -> int:
    """0 when every chip passed; 1 when some chip did not pass, or there was none."""
    if not report.chips:
        return EXIT_FAIL
    return EXIT_OK if all(c.verdict == "pass" for c in report.chips) else EXIT_FAIL


def check_writable(out: Path) -> None:
    """Refuse, before anything runs, a report path that cannot be written."""
    where = out.parent if str(out.parent) else Path(".")
    try:
        where.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise InputError(f"--out: cannot create {where} ({exc.strerror or exc})") from None
    if out.is_dir():
        raise InputError(f"--out: {out} is a directory; expected the report's file name")
    if not os.access(where, os.W_OK):
        raise InputError(f"--out: {where} is not writable")


def new_report(recipes: list[LoadedRecipe], source: Source) -> Report:
    return Report(
        tool=Tool(version=__version__),
        recipes=[RecipeRef(family=r.family, path=str(r.path), sha256=r.sha256) for r in recipes],
        source=source,
        started_at=dt.datetime.now(dt.UTC).isoformat(timespec="seconds"),
    )


def run_job(
    recipe_paths: list[str | Path],
    open_station: Callable[[], Station],
    source: Source,
    out: str | Path,
    *,
    images: str | Path | None = None,
    progress: Progress | None = None,
    record: str | Path | None = None,
    basis: bool = False,
    overwrite: bool = False,
    warnings: Sequence[str] = (),
) -> JobResult:
    """Run the procedure and write the report to ``out``.

    With ``record``, every frame grabbed is written into a stack there (see
    :mod:`flexinspect.record`); with ``basis`` also one frame per single source at each
    focused z. The stack is closed (written) however the run ends. ``warnings`` go into
    the report's ``warnings``.

    Raises the error that stopped the run (after the report is written); otherwise
    returns the report and the exit status it calls for.
    """
    t0 = time.perf_counter()
    out = Path(out)
    recipes = load_recipes(list(recipe_paths))
    check_writable(out)
    station = open_station()
    source.name = source.name or station.name
    report = new_report(recipes, source)
    report.warnings.extend(warnings)
    writer: StackWriter | None = None
    on_focused = None
    if record is not None:
        try:
            recorder, writer = start_recording(station, record, overwrite=overwrite)
        except BaseException:
            station.close()
            raise
        if basis:
            on_focused = recorder.record_basis
    sink: ChipImageWriter | None = None
    if images is not None:
        from flexinspect.overlay import ChipImageWriter

        sink = ChipImageWriter(Path(images), pixel_size_mm=station.pixel_size_mm, recipes=recipes)
    try:
        from flexinspect.recipe import check_layers

        for item in recipes:
            check_layers(item, station.lights.n_layers)
        procedure = Procedure(
            station, recipes, progress=progress, chip_sink=sink, on_focused=on_focused
        )
        procedure.run(report)
        if sink is not None:
            sink.write_field(procedure.segmentation_image, report)
    except KeyboardInterrupt:
        report.interrupted = True
        report.error = "interrupted by the operator (Ctrl-C)"
        raise
    except FlexinspectError as exc:
        report.interrupted = True
        report.error = str(exc)
        raise
    finally:
        with contextlib.suppress(Exception):
            station.lights.apply(LightState())
        station.close()
        if writer is not None and writer.frames:
            truth = station.meta.get("truth")
            writer.set_truth(truth if isinstance(truth, dict) else None)
            writer.close()
        report.durations_s["total"] = time.perf_counter() - t0
        write_report(report, out)
    return JobResult(report=report, path=out, exit_code=exit_code_of(report))
