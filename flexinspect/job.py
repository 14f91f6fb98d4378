"""One inspection job: recipes + station -> procedure -> report on disk.

Before anything runs, the outputs are checked (:mod:`flexinspect.fsio`): the report, the
``--images`` directory and a recorded stack may not name an input (a recipe, the scene,
the station file, a stack or a file in it) nor each other, an existing target must be a
regular file, and each place must take a file (one is created and removed there).

The report is written atomically when the job ends, however it ends: after the last chip,
on a fault of the station (exit 3), on bad input met mid-run (exit 2), on an unexpected
exception (a bug, exit 4), on Ctrl-C, SIGTERM or SIGHUP (exit 128 + the signal), and when
the station cannot even be opened. A job that did not finish is marked
``interrupted: true`` with the ``error`` and keeps every chip it inspected. The lights
are switched off (best effort) on every exit.
"""

from __future__ import annotations

import contextlib
import datetime as dt
import signal
import threading
import time
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from types import FrameType
from typing import TYPE_CHECKING

from flexinspect import __version__
from flexinspect.errors import EXIT_FAIL, EXIT_OK, FlexinspectError, InputError, Interrupted
from flexinspect.fsio import (
    InputPath,
    OutputPath,
    check_output_dir,
    check_output_file,
    check_outputs,
)
from flexinspect.lightstate import LightState
from flexinspect.procedure import (
    ChipArtifacts,
    ChipDone,
    ChipResult,
    Focused,
    Plan,
    Procedure,
    Segmented,
)
from flexinspect.recipe import LoadedRecipe, load_recipes
from flexinspect.record import CropMode, check_read, start_recording, tell_windows
from flexinspect.report import (
    STDOUT,
    ChipReport,
    RecipeRef,
    Report,
    SegmentationReport,
    Source,
    Summary,
    SweepReport,
    Tool,
    write_report,
)
from flexinspect.stack import STACK_FILE, StackWriter
from flexinspect.station.base import Station

if TYPE_CHECKING:
    from flexinspect.overlay import ChipImageWriter

Progress = Callable[[str], None]
ChipSink = Callable[[ChipArtifacts], None]

#: The signals a job handles like Ctrl-C (``timeout``, systemd and CI send SIGTERM).
STOP_SIGNALS = (signal.SIGTERM, signal.SIGHUP)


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


def new_report(recipes: list[LoadedRecipe], source: Source) -> Report:
    return Report(
        tool=Tool(version=__version__),
        recipes=[RecipeRef(family=r.family, path=str(r.path), sha256=r.sha256) for r in recipes],
        source=source,
        started_at=dt.datetime.now(dt.UTC).isoformat(timespec="seconds"),
    )


def job_inputs(recipes: Sequence[LoadedRecipe], source: Source) -> list[InputPath]:
    """Everything the job reads: the recipes and what the source names."""
    from flexinspect.station.open import input_paths

    found = [InputPath("recipe", Path(r.path)) for r in recipes]
    found += [InputPath(w, p, d) for w, p, d in input_paths(source.kind, source.path)]
    return found


def check_job_outputs(
    out: Path,
    inputs: Sequence[InputPath],
    *,
    images: Path | None = None,
    record: Path | None = None,
    overwrite: bool = False,
) -> None:
    """Refuse, before anything runs, outputs that cannot be written where they go or that
    would replace an input or each other (see :func:`flexinspect.fsio.check_outputs`)."""
    report_option = "--report" if record is not None else "--out"
    outputs: list[OutputPath] = []
    if record is not None:
        outputs.append(OutputPath("--out", record, "stack"))
    if str(out) != STDOUT:
        outputs.append(OutputPath(report_option, out, "file"))
    if images is not None:
        outputs.append(OutputPath("--images", images, "pictures"))
    check_outputs(outputs, inputs)
    if record is not None and (record / STACK_FILE).exists() and not overwrite:
        raise InputError(
            f"--out: {record}: a stack is already there; choose another --out, remove it "
            "first or give --overwrite"
        )
    for item in outputs:
        if item.kind == "file":
            check_output_file(item.path, item.option)
        else:
            check_output_dir(item.path, item.option)


def describe_stop(exc: BaseException) -> str:
    """The report's ``error`` for the exception that stopped a run."""
    if isinstance(exc, Interrupted):
        return f"interrupted by {exc.name}"
    if isinstance(exc, KeyboardInterrupt):
        return "interrupted by the operator (Ctrl-C)"
    if isinstance(exc, FlexinspectError):
        return str(exc)
    if isinstance(exc, Exception):
        return f"internal error: {type(exc).__name__}: {exc}"
    return f"stopped: {type(exc).__name__}"


@contextlib.contextmanager
def stop_signals_raise() -> Iterator[Callable[[], None]]:
    """SIGTERM and SIGHUP raise :class:`Interrupted` in the main thread while the block
    runs, once (elsewhere nothing changes: only the main thread may set handlers).

    Yields ``hold()``: from then on the signals are ignored, so that the cleanup (lights
    off, the report) is not cut short by a second one. The previous handlers are
    restored on the way out.
    """
    if threading.current_thread() is not threading.main_thread():
        yield lambda: None
        return
    armed = [True]

    def handler(signum: int, _frame: FrameType | None) -> None:
        if armed[0]:
            armed[0] = False
            raise Interrupted(signum)

    def hold() -> None:
        armed[0] = False

    previous = {s: signal.signal(s, handler) for s in STOP_SIGNALS}
    try:
        yield hold
    finally:
        for s, old in previous.items():
            signal.signal(s, old)


def _stop(report: Report, exc: BaseException) -> None:
    report.interrupted = True
    report.error = describe_stop(exc)


def _note(exc: BaseException | None, text: str) -> None:
    if exc is not None:
        exc.add_note(text)


def inspect_into(
    report: Report,
    procedure: Procedure,
    *,
    progress: Progress | None = None,
    chip_sink: ChipSink | None = None,
) -> Report:
    """Run ``procedure`` and fill ``report`` as it goes: the segmentation, then each chip
    as soon as it is done (a stop right after a chip's progress line keeps the chip),
    the progress lines and the pictures (``chip_sink``).

    Exceptions propagate; the chips done so far are already in ``report.chips`` (see
    :func:`keep_unfinished` for the rest).
    """
    say = progress or (lambda _line: None)
    ps = procedure.station.pixel_size_mm
    durations = report.durations_s
    report.plan = procedure.plan
    n = 0
    try:
        for event in procedure.run():
            if isinstance(event, Segmented):
                # record --crop windows: the recorder (or a replay) learns the windows read
                tell_windows(
                    procedure.station.camera, [b.window_px for b in event.segmentation.blobs]
                )
                n = event.parts
                report.segmentation = segmentation_report(event, procedure.io.stage.z_mm, ps)
                if event.message:
                    report.message = event.message
                say(_segmented_line(event))
            elif isinstance(event, Focused):
                if len(event.chips) > 1:
                    say(_focused_line(event))
            elif isinstance(event, ChipDone):
                check_read(procedure.station.camera, event.result)  # record --crop windows
                chip = ChipReport.of_result(event.result, ps)
                report.chips.append(chip)
                report.summary = Summary.of(report.chips)
                # Announced only once it is in the report.
                say(progress_line(chip.id, n, chip))
                if chip_sink is not None:
                    t_io = time.perf_counter()
                    chip_sink(_artifacts(chip, event.result))
                    durations["images"] = durations.get("images", 0.0) + time.perf_counter() - t_io
    finally:
        for step, seconds in procedure.durations_s.items():
            durations[step] = durations.get(step, 0.0) + seconds
        report.profile_s = procedure.profile()
        tally = procedure.tally()
        report.grabs = tally.grabs
        report.round_trips = tally.round_trips
        report.chips.sort(key=lambda c: c.id)
        report.summary = Summary.of(report.chips)
    return report


def keep_unfinished(report: Report, procedure: Procedure) -> None:
    """Add the chips matched but not finished when the run stopped (their focus, if it
    was measured), judged ``error``."""
    ps = procedure.station.pixel_size_mm
    have = {c.id for c in report.chips}
    for r in procedure.unfinished():
        if r.index not in have:
            report.chips.append(ChipReport.of_result(r, ps))
    report.chips.sort(key=lambda c: c.id)
    report.summary = Summary.of(report.chips)


def segmentation_report(event: Segmented, z_mm: float, pixel_size_mm: float) -> SegmentationReport:
    """The report of step 1: the frame of the field picture and the sweep."""
    report = SegmentationReport.of(
        event.segmentation, event.lights.to_dict(), event.z_mm, pixel_size_mm
    )
    report.blobs = event.parts
    report.sweep = SweepReport(
        z_mm=list(event.sweep_z_mm), step_mm=event.sweep_step_mm, stopped=event.sweep_stopped
    )
    return report


def _artifacts(chip: ChipReport, r: ChipResult) -> ChipArtifacts:
    return ChipArtifacts(
        chip=chip,
        best_image=r.best_image,
        measurement=r.measurement,
        focus_curve=list(chip.focus.curve) if chip.focus is not None else [],
    )


def _segmented_line(event: Segmented) -> str:
    line = f"segmented {event.parts} object(s) (threshold {event.segmentation.threshold:.1f}"
    if len(event.sweep_z_mm) > 1:
        lo, hi = min(event.sweep_z_mm), max(event.sweep_z_mm)
        line += f"; backlight sweep of {len(event.sweep_z_mm)} frames, z {lo:.2f} .. {hi:.2f} mm"
    return line + ")"


def _focused_line(event: Focused) -> str:
    zs = event.z_mm
    span = f"z {min(zs):.3f} .. {max(zs):.3f} mm" if zs else "no z"
    return f"focused {len(event.chips)} windows with one search ({span}, {event.grabs} frames)"


def progress_line(k: int, n: int, chip: ChipReport) -> str:
    """The line a chip is announced with."""
    head = f"chip {k}/{n} {chip.family or '(no recipe)'}: {chip.verdict}"
    parts = []
    if chip.focus is not None:
        parts.append(f"z {chip.focus.z_mm:.3f} mm")
    if chip.leads is not None:
        parts.append(f"{chip.leads.count}/{chip.leads.expected} leads")
        if chip.leads.pitch_mm.mean is not None:
            what = "spacing" if "-u" in chip.leads.per_side else "pitch"
            parts.append(f"{what} {chip.leads.pitch_mm.mean:.3f} mm")
    parts.append(f"{chip.acquisitions} frames")
    if chip.round_trips is not None:
        parts.append(f"{chip.round_trips} Modbus round trips")
    tail = f" ({', '.join(parts)})" if parts else ""
    reason = f": {chip.failures[0]}" if chip.failures else ""
    more = f" (+{len(chip.failures) - 1} more)" if len(chip.failures) > 1 else ""
    return head + tail + reason + more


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
    plan: Plan = "tray",
    crop: CropMode = "none",
) -> JobResult:
    """Run the procedure and write the report to ``out`` (``-``: standard output).

    With ``record``, every frame grabbed is written into a stack there (see
    :mod:`flexinspect.record`); with ``basis`` also one frame per single source at each
    focused z. The stack is closed (written) however the run ends. ``warnings`` go into
    the report's ``warnings``; ``plan`` is the procedure's (:data:`flexinspect.procedure.
    PLANS`); ``crop`` the recording's (:data:`flexinspect.record.CropMode`).

    Raises the error that stopped the run (after the report is written); otherwise
    returns the report and the exit status it calls for.
    """
    t0 = time.perf_counter()
    out = Path(out)
    images = Path(images) if images is not None else None
    record = Path(record) if record is not None else None
    recipes = load_recipes(list(recipe_paths))
    check_job_outputs(
        out, job_inputs(recipes, source), images=images, record=record, overwrite=overwrite
    )
    report = new_report(recipes, source)
    report.warnings.extend(warnings)

    def finish(error: BaseException | None) -> None:
        report.durations_s["total"] = time.perf_counter() - t0
        try:
            write_report(report, out)
        except Exception as exc:
            if error is None:
                raise
            _note(error, f"the report was not written: {exc}")

    with stop_signals_raise() as hold:
        try:
            station = open_station()
        except BaseException as exc:
            hold()
            _stop(report, exc)
            finish(exc)
            raise
        report.source.name = report.source.name or station.name
        error: BaseException | None = None
        writer: StackWriter | None = None
        procedure: Procedure | None = None
        try:
            on_focused = None
            if record is not None:
                recorder, writer = start_recording(station, record, overwrite=overwrite, crop=crop)
                if basis:
                    on_focused = recorder.record_basis
            sink: ChipImageWriter | None = None
            if images is not None:
                from flexinspect.overlay import ChipImageWriter

                sink = ChipImageWriter(
                    Path(images), pixel_size_mm=station.pixel_size_mm, recipes=recipes
                )
            from flexinspect.recipe import check_station

            for item in recipes:
                check_station(
                    item,
                    n_layers=station.lights.n_layers,
                    travel_mm=station.stage.travel_mm,
                    pixel_size_mm=station.pixel_size_mm,
                    saturation=station.saturation,
                )
            procedure = Procedure(station, recipes, plan=plan, on_focused=on_focused)
            inspect_into(report, procedure, progress=progress, chip_sink=sink)
            if sink is not None:
                sink.write_field(procedure.segmentation_image, report)
            hold()
        except BaseException as exc:
            hold()
            error = exc
            if procedure is not None:
                keep_unfinished(report, procedure)
            _stop(report, exc)
        cleanup: Exception | None = None
        try:
            station.lights.apply(LightState())
        except Exception as exc:  # best effort: the run's own error matters more
            note = f"the lights could not be switched off: {exc}"
            report.message = f"{report.message}; {note}" if report.message else note
        station.close()
        if writer is not None and writer.frames:
            try:
                writer.set_truth(station.truth)
                writer.close()
            except Exception as exc:
                cleanup = exc
                if not report.interrupted:
                    report.interrupted = True
                    report.error = f"the recording was not written: {describe_stop(exc)}"
                _note(error, f"the recording was not written: {exc}")
        finish(error or cleanup)
        if error is not None:
            raise error
        if cleanup is not None:
            raise cleanup
    return JobResult(report=report, path=out, exit_code=exit_code_of(report))
