"""The command line: parse, call, print, exit status. Nothing else lives here.

Exit status: 0 all chips pass (or the command did what it was asked); 1 some chip failed
inspection (or none was found); 2 bad input (recipe, stack, scene, station, flags, and
click's usage errors); 3 hardware or communication fault; 4 internal error (a bug: any
other exception); 128 + the signal number when a run is stopped by one (130 Ctrl-C, 143
SIGTERM, 129 SIGHUP). Every error is one line on stderr (``flexinspect: error: ...``,
``flexinspect: internal error: ...``); ``--debug`` adds the traceback above it.
"""

from __future__ import annotations

import json
import math
import re
import sys
import traceback
from collections import Counter
from collections.abc import Sequence
from pathlib import Path
from typing import Any, NoReturn

import click

from flexinspect import __version__
from flexinspect.errors import (
    EXIT_HARDWARE,
    EXIT_INPUT,
    EXIT_INTERNAL,
    FlexinspectError,
    exit_code_of_interrupt,
)
from flexinspect.params import FINITE, WHOLE, NamedChoice, WholeNumber
from flexinspect.vision.autofocus import DEFAULT_SEARCH, SEARCHES
from flexinspect.vision.focus import DEFAULT_MEASURE, MEASURES

__all__ = ["EXIT_HARDWARE", "EXIT_INPUT", "EXIT_INTERNAL", "main"]


def one_line(text: str) -> str:
    """``text`` on one line (an error line never spans two)."""
    return " ".join(str(text).split())


def _with_notes(exc: BaseException) -> str:
    notes = [one_line(n) for n in getattr(exc, "__notes__", ())]
    return "; ".join([one_line(str(exc)), *notes]) if notes else one_line(str(exc))


DEBUG = "flexinspect.debug"  # the key of --debug in the context's meta


class OneLineUsageError(click.UsageError):
    """A click usage error shown as one line naming the command and the option, not the
    usage block (exit status 2)."""

    def __init__(self, exc: click.UsageError) -> None:
        super().__init__(exc.message, exc.ctx)
        self.original = exc

    def format_message(self) -> str:
        return self.original.format_message()

    def show(self, file: Any = None) -> None:
        ctx = self.ctx
        where = ""
        hint = ""
        if ctx is not None:
            parts = ctx.command_path.split(" ")[1:]
            where = f"{' '.join(parts)}: " if parts else ""
            hint = f" (see '{ctx.command_path} --help')"
        message = one_line(self.format_message()).rstrip(".")
        click.echo(f"flexinspect: error: {where}{message}{hint}", err=True)


def _one_line_usage(exc: click.UsageError) -> click.UsageError:
    no_args_is_help = getattr(click.exceptions, "NoArgsIsHelpError", ())
    if isinstance(exc, OneLineUsageError | no_args_is_help):
        return exc  # the bare command prints its help, as click does
    return OneLineUsageError(exc)


class OnceCommand(click.Command):
    """A command whose options each take one value, given once: click keeps the last of
    ``--replay A --replay B`` silently, this refuses it (exit status 2, one line)."""

    def parse_args(self, ctx: click.Context, args: list[str]) -> list[str]:
        from flexinspect.errors import InputError

        try:  # click's parser lists an option once per appearance
            _, _, order = self.make_parser(ctx).parse_args(args=list(args))
        except click.UsageError:
            order = []  # reported by the parse below, as click words it
        seen = Counter(
            p
            for p in order
            if isinstance(p, click.Option) and not (p.multiple or p.count or p.is_flag)
        )
        for param, times in seen.items():
            if times > 1:
                name = max(param.opts, key=len)
                given = "twice" if times == 2 else f"{times} times"
                raise InputError(
                    f"{name}: given {given}; expected it once (a second {name} would "
                    "silently replace the first)"
                )
        return super().parse_args(ctx, args)


class FlexGroup(click.Group):
    """A group that turns every error into one line and an exit status: flexinspect's
    errors their own (2, 3), click's usage errors 2, a signal 128 + its number, any other
    exception 4 (internal error). ``--debug`` prints the traceback first."""

    def make_context(
        self,
        info_name: str | None,
        args: list[str],
        parent: click.Context | None = None,
        **extra: Any,
    ) -> click.Context:
        try:
            return super().make_context(info_name, args, parent=parent, **extra)
        except click.UsageError as exc:
            raise _one_line_usage(exc) from None

    command_class = OnceCommand

    def invoke(self, ctx: click.Context) -> Any:
        try:
            return super().invoke(ctx)
        except click.UsageError as exc:
            raise _one_line_usage(exc) from None
        except (click.ClickException, click.exceptions.Exit, click.exceptions.Abort):
            raise
        except FlexinspectError as exc:
            _fail(ctx, f"flexinspect: error: {_with_notes(exc)}", exc.exit_code)
        except KeyboardInterrupt as exc:  # Ctrl-C, or a signal (errors.Interrupted)
            text = one_line(str(exc)) or "interrupted"
            if not text.startswith("interrupted"):
                text = f"interrupted: {text}"
            _fail(ctx, f"flexinspect: {text}", exit_code_of_interrupt(exc))
        except BrokenPipeError:
            raise  # the reader went away (`| head`): click quiets it
        except Exception as exc:
            _fail(
                ctx,
                f"flexinspect: internal error: {type(exc).__name__}: {_with_notes(exc)}; "
                + (
                    "see the traceback above"
                    if ctx.meta.get(DEBUG)
                    else "run with --debug for the traceback"
                ),
                EXIT_INTERNAL,
            )


def _fail(ctx: click.Context, line: str, code: int) -> NoReturn:
    """Print the one error line (after the traceback with ``--debug``) and exit."""
    if ctx.meta.get(DEBUG):
        traceback.print_exc(file=sys.stderr)
    click.echo(line, err=True)
    ctx.exit(code)


def _load_stack(path: str, *, strict: bool = False) -> Any:
    from flexinspect.stack import open_stack

    return open_stack(path, strict=strict)


def _lights(text: str | None) -> Any:
    from flexinspect.errors import InputError
    from flexinspect.lightstate import LightState

    if text is None:
        return None
    try:
        return LightState.parse(text)
    except ValueError as exc:
        raise InputError(f"--lights: {exc}") from None


_SCALAR_LIST = re.compile(r"\[\s*([-+0-9.eE]+(?:,\s*[-+0-9.eE]+)*)\s*\]")


def _echo_json(data: Any) -> None:
    """Indented JSON with lists of numbers (curve points, boxes) kept on one line."""
    text = json.dumps(data, indent=2)
    click.echo(_SCALAR_LIST.sub(lambda m: "[" + re.sub(r"\s+", " ", m.group(1)) + "]", text))


@click.group(cls=FlexGroup, context_settings={"help_option_names": ["-h", "--help"]})
@click.version_option(__version__, prog_name="flexinspect")
@click.option("--debug", is_flag=True, help="Show tracebacks instead of one-line errors.")
@click.pass_context
def main(ctx: click.Context, debug: bool) -> None:
    """Inspect SMD parts with recipes, as the vision station of Roh et al. 2002 does."""
    ctx.meta[DEBUG] = debug


_ROI_HELP = "The window in pixels: column, row, width, height (default: the whole frame)."
_LIGHTS_HELP = (
    "The light state as JSON, e.g. '{\"leds\": [100, 100, 100]}' (default: the stack's "
    "only light state, else every LED layer on)."
)


@main.command()
@click.argument("stack", metavar="STACK", type=click.Path(path_type=str))
@click.option("--roi", metavar="X,Y,W,H", help=_ROI_HELP)
@click.option(
    "--measure",
    type=NamedChoice(MEASURES, "focus measure"),
    default=DEFAULT_MEASURE,
    show_default=True,
    help="The focus measure.",
)
@click.option(
    "--search",
    type=NamedChoice(SEARCHES, "search"),
    default=DEFAULT_SEARCH,
    show_default=True,
    help="The autofocus search (hill_climb is the paper's).",
)
@click.option(
    "--start",
    "start_mm",
    type=FINITE,
    metavar="Z",
    help="Where the stage starts, in mm (default: the stack's start_z_mm, else its first frame).",
)
@click.option(
    "--coarse-step",
    "coarse_mm",
    type=FINITE,
    metavar="DZ",
    help="The coarse hopping distance in mm (default: from the recorded z spacing).",
)
@click.option(
    "--fine-step",
    "fine_mm",
    type=FINITE,
    metavar="DZ",
    help="The fine hopping distance in mm (default: the recorded z spacing).",
)
@click.option(
    "--max-acquisitions",
    type=WholeNumber(minimum=3),
    metavar="N",
    help="The largest number of frames to grab (at least 3).",
)
@click.option("--lights", "lights_json", metavar="JSON", help=_LIGHTS_HELP)
@click.option("--json", "as_json", is_flag=True, help="Print the whole result as JSON.")
@click.option(
    "--strict",
    is_flag=True,
    help="Answer a grab only within the stack's z_tolerance_mm (0.001 mm when it gives "
    "none) of a recorded frame of its light state or of the single sources composing it.",
)
def focus(
    stack: str,
    roi: str | None,
    measure: str,
    search: str,
    start_mm: float | None,
    coarse_mm: float | None,
    fine_mm: float | None,
    max_acquisitions: int | None,
    lights_json: str | None,
    as_json: bool,
    strict: bool,
) -> None:
    """Autofocus on a recorded STACK and print the result.

    STACK is a directory with a stack.yaml (or the stack.yaml itself).
    """
    from flexinspect import sweep

    st = _load_stack(stack, strict=strict)
    result = sweep.focus_stack(
        st,
        window=sweep.parse_roi(roi, st.shape),
        measure=measure,
        search=search,
        lights=_lights(lights_json),
        start_mm=start_mm,
        coarse_step_mm=coarse_mm,
        fine_step_mm=fine_mm,
        max_acquisitions=max_acquisitions,
    )
    data = result.to_dict()
    if as_json:
        _echo_json(data)
        return
    state = "focused" if data["focused"] else f"NOT focused ({data.get('reason') or 'no peak'})"
    click.echo(
        f"z = {data['z_mm']:.4f} mm  {state}\n"
        f"search {data['search']}, measure {data['measure']}: {data['acquisitions']} "
        f"acquisitions, travel {data['travel_mm']:.3f} mm, {data['reversals']} reversals, "
        f"confidence {data['confidence']:.2f}"
    )


@main.command()
@click.argument("stack", metavar="STACK", type=click.Path(path_type=str))
@click.option("--roi", metavar="X,Y,W,H", help=_ROI_HELP)
@click.option(
    "--measure",
    "measures",
    multiple=True,
    type=NamedChoice([*MEASURES, "all"], "focus measure"),
    help=f"A focus measure, or all of them; repeat for several (default: {DEFAULT_MEASURE}).",
)
@click.option("--lights", "lights_json", metavar="JSON", help=_LIGHTS_HELP)
@click.option("--json", "as_json", is_flag=True, help="Print the curves as JSON.")
@click.option(
    "--plot",
    metavar="PNG",
    type=click.Path(dir_okay=False, path_type=Path),
    help="Draw the normalised curves into this PNG file.",
)
@click.option(
    "--strict",
    is_flag=True,
    help="Answer a grab only within the stack's z_tolerance_mm (0.001 mm when it gives "
    "none) of a recorded frame of its light state or of the single sources composing it.",
)
def curve(
    stack: str,
    roi: str | None,
    measures: Sequence[str],
    lights_json: str | None,
    as_json: bool,
    plot: Path | None,
    strict: bool,
) -> None:
    """Print the focus curve of a recorded STACK at every recorded z.

    Each measure at every z recorded under the light state (or composed by
    superposition), raw and normalised to its maximum, and the best z.
    """
    from flexinspect import sweep

    st = _load_stack(stack, strict=strict)
    names = list(measures) or [DEFAULT_MEASURE]
    if "all" in names:
        names = list(MEASURES)
    result = sweep.focus_curve(
        st, names, window=sweep.parse_roi(roi, st.shape), lights=_lights(lights_json)
    )
    data = result.to_dict()
    data["stack"] = str(st.directory)
    if plot is not None:
        sweep.plot_curve(result, plot, title=f"{st.directory.name} {roi or ''}")
        data["plot"] = str(plot)
    if as_json:
        _echo_json(data)
        return
    widths = [max(len(n), 22) + 2 for n in names]
    click.echo("z_mm".rjust(9) + "".join(n.rjust(w) for n, w in zip(names, widths, strict=True)))
    norm = {m: result.normalized(m) for m in names}
    for i, z in enumerate(result.z_mm):
        cells = (f"{result.raw[m][i]:.6g} ({norm[m][i]:4.2f})" for m in names)
        click.echo(f"{z:9.3f}" + "".join(c.rjust(w) for c, w in zip(cells, widths, strict=True)))
    best = (f"{result.best_z(m):.3f}" for m in names)
    click.echo("best z:".ljust(9) + "".join(b.rjust(w) for b, w in zip(best, widths, strict=True)))
    if plot is not None:
        click.echo(f"plot written to {plot}")


@main.command()
@click.argument(
    "recipes", metavar="RECIPE...", nargs=-1, required=True, type=click.Path(path_type=str)
)
@click.option(
    "--simulate",
    "scene",
    metavar="SCENE",
    type=click.Path(path_type=str),
    help="Run on the simulated station of a SCENE file.",
)
@click.option(
    "--replay",
    "stack",
    metavar="STACK",
    type=click.Path(path_type=str),
    help="Run on a recorded STACK.",
)
@click.option(
    "--station",
    "station",
    metavar="STATION",
    type=click.Path(path_type=str),
    help="Run on the Modbus station of a STATION file.",
)
@click.option(
    "--out",
    required=True,
    metavar="REPORT",
    type=click.Path(dir_okay=False, allow_dash=True, path_type=Path),
    help="Where to write the JSON report ('-': standard output).",
)
@click.option(
    "--images",
    metavar="DIR",
    type=click.Path(file_okay=False, path_type=Path),
    help="Write per chip the focused window, an overlay and the focus curve into DIR.",
)
@click.option("--quiet", is_flag=True, help="Print no progress lines on stderr.")
@click.option(
    "--strict",
    is_flag=True,
    help="With --replay: answer a grab only within the stack's z_tolerance_mm (0.001 mm "
    "when it gives none) of a recorded frame of its light state or of the single sources "
    "composing it.",
)
@click.option(
    "--plan",
    type=click.Choice(["tray", "chip"]),
    default="tray",
    show_default=True,
    help="How to plan the run: tray shares each grab among the windows in focus there "
    "(parts grouped by height); chip focuses and lights each chip alone, the paper's loop.",
)
@click.pass_context
def run(
    ctx: click.Context,
    recipes: Sequence[str],
    scene: str | None,
    stack: str | None,
    station: str | None,
    out: Path,
    images: Path | None,
    quiet: bool,
    strict: bool,
    plan: str,
) -> None:
    """Inspect every part with the RECIPE files and write a report.

    The paper's Fig. 10: segment, autofocus, choose the light state, inspect the leads,
    on the simulated station of a SCENE, a recorded STACK or the Modbus station of a
    STATION file (exactly one of them).
    """
    from flexinspect.job import run_job

    source, opener = _source(scene=scene, stack=stack, station=station, strict=strict)
    warnings = _replay_warnings(stack, recipes) if stack is not None else []
    for line in warnings:
        click.echo(f"flexinspect: warning: {line}", err=True)
    progress = None if quiet else (lambda line: click.echo(line, err=True))
    result = run_job(
        list(recipes),
        opener,
        source,
        out,
        images=images,
        progress=progress,
        warnings=warnings,
        plan="chip" if plan == "chip" else "tray",
    )
    summary = result.report.summary
    if not quiet:
        click.echo(
            f"{summary.total} chip(s): {summary.passed} pass, {summary.failed} fail, "
            f"{summary.error} error; report written to {_where(result.path)}",
            err=True,
        )
        if result.report.message:
            click.echo(result.report.message, err=True)
    ctx.exit(result.exit_code)


def _where(path: Path) -> str:
    return "stdout" if str(path) == "-" else str(path)


def _replay_warnings(stack: str, recipes: Sequence[str]) -> list[str]:
    """One line per recipe that differs from the one the stack was recorded with."""
    from flexinspect.recipe import load_recipes
    from flexinspect.record import recipe_drift

    return recipe_drift(stack, load_recipes(list(recipes)))


def _source(
    *,
    scene: str | None,
    stack: str | None = None,
    station: str | None = None,
    strict: bool = False,
) -> tuple[Any, Any]:
    """The report's source and a function that opens the station, from the options."""
    from flexinspect.errors import InputError
    from flexinspect.report import Source
    from flexinspect.station import open as stations

    chosen = [
        (kind, path)
        for kind, path in (("simulate", scene), ("replay", stack), ("station", station))
        if path is not None
    ]
    if len(chosen) != 1:
        raise click.UsageError(
            "give exactly one of --simulate SCENE, --replay STACK or --station STATION"
        )
    kind, path = chosen[0]
    if strict and kind != "replay":
        raise InputError(
            f"--strict: applies to --replay STACK only (how a recorded stack answers); "
            f"not to --{kind}"
        )
    if kind == "replay":
        return Source(kind=kind, path=path), lambda: stations.open_replay(path, strict=strict)
    openers = {"simulate": stations.open_simulated, "station": stations.open_station_file}
    return Source(kind=kind, path=path), lambda: openers[kind](path)


@main.command()
@click.argument(
    "recipes", metavar="RECIPE...", nargs=-1, required=True, type=click.Path(path_type=str)
)
@click.option(
    "--station",
    "station",
    metavar="STATION",
    type=click.Path(path_type=str),
    help="Record the Modbus station of a STATION file.",
)
@click.option(
    "--simulate",
    "scene",
    metavar="SCENE",
    type=click.Path(path_type=str),
    help="Record the simulated station of a SCENE file.",
)
@click.option(
    "--out",
    required=True,
    metavar="STACK",
    type=click.Path(file_okay=False, path_type=Path),
    help="The stack directory to write.",
)
@click.option(
    "--basis",
    is_flag=True,
    help="Also record one frame per single light source at each focused z.",
)
@click.option(
    "--report",
    "report_path",
    metavar="REPORT",
    type=click.Path(dir_okay=False, allow_dash=True, path_type=Path),
    help="Where to write the run's report (default: STACK/report.json; '-': stdout).",
)
@click.option("--overwrite", is_flag=True, help="Replace a stack already at --out.")
@click.option("--quiet", is_flag=True, help="Print no progress lines on stderr.")
@click.option(
    "--crop",
    type=click.Choice(["none", "windows"]),
    default="none",
    show_default=True,
    help="With windows, keep the backlight sweep's frames whole and, of every later grab, "
    "only the parts' windows (roi_px), every image compressed as much as PNG allows: a "
    "recording small enough to keep; a replay answers only those windows.",
)
@click.option(
    "--plan",
    type=click.Choice(["tray", "chip"]),
    default="tray",
    show_default=True,
    help="How to plan the run: tray shares each grab among the windows in focus there "
    "(parts grouped by height); chip focuses and lights each chip alone, the paper's loop.",
)
@click.pass_context
def record(
    ctx: click.Context,
    recipes: Sequence[str],
    station: str | None,
    scene: str | None,
    out: Path,
    basis: bool,
    report_path: Path | None,
    overwrite: bool,
    quiet: bool,
    crop: str,
    plan: str,
) -> None:
    """Record every frame of a run into a stack for replay.

    Runs the procedure with the RECIPE files and writes every grabbed frame; the run's
    report goes into the stack too, so that run --replay STACK reproduces it.
    """
    from flexinspect.job import run_job

    if (station is None) == (scene is None):
        raise click.UsageError("give exactly one of --station STATION or --simulate SCENE")
    source, opener = _source(scene=scene, station=station)
    progress = None if quiet else (lambda line: click.echo(line, err=True))
    result = run_job(
        list(recipes),
        opener,
        source,
        report_path or out / "report.json",
        progress=progress,
        record=out,
        basis=basis,
        overwrite=overwrite,
        plan="chip" if plan == "chip" else "tray",
        crop="windows" if crop == "windows" else "none",
    )
    if not quiet:
        click.echo(f"recorded {out}; report written to {_where(result.path)}", err=True)
    ctx.exit(result.exit_code)


@main.group()
def recipe() -> None:
    """Check recipes, one YAML file per chip family."""


def _travel(text: str | None) -> tuple[float, float] | None:
    from flexinspect.errors import InputError

    if text is None:
        return None
    try:
        lo, hi = (float(v) for v in text.split(","))
    except ValueError:
        lo = hi = float("nan")
    if not (math.isfinite(lo) and math.isfinite(hi) and lo < hi):
        raise InputError(f"--travel: expected LO,HI in mm with LO < HI, e.g. 0,10 (got {text!r})")
    from flexinspect.recipe import RANGES

    problem = RANGES["travel"].problem(hi - lo)
    if problem is not None:
        raise InputError(f"--travel: {text}: a span of {problem}")
    return lo, hi


@recipe.command("check")
@click.argument(
    "recipes", metavar="RECIPE...", nargs=-1, required=True, type=click.Path(path_type=str)
)
@click.option(
    "--layers",
    type=WHOLE,
    metavar="N",
    help="The number of LED layers of the station [default: 3, or the station file's].",
)
@click.option("--travel", "travel", metavar="LO,HI", help="The stage's z travel in mm.")
@click.option(
    "--pixel-size",
    "pixel_size",
    type=FINITE,
    metavar="MM",
    help="Object-side size of one pixel in mm.",
)
@click.option(
    "--station",
    "station",
    metavar="STATION",
    type=click.Path(path_type=str),
    help="Take layers, travel, pixel size, saturation and field from a station file "
    "(nothing is connected); the other options override it.",
)
@click.pass_context
def recipe_check(
    ctx: click.Context,
    recipes: Sequence[str],
    layers: int | None,
    travel: str | None,
    pixel_size: float | None,
    station: str | None,
) -> None:
    """Validate RECIPE files as run does before anything moves.

    Prints every error with its place, one line per error: file:line:col: field:
    message. With --travel, --pixel-size or --station, also what the station sets.
    """
    from flexinspect.errors import InputError
    from flexinspect.procedure import check_candidates
    from flexinspect.recipe import check_recipe_files
    from flexinspect.station.limits import StationLimits, station_limits

    limits = station_limits(station) if station is not None else StationLimits()
    if layers is not None:
        if layers < 1:
            raise InputError(f"--layers: expected a number of LED layers >= 1 (got {layers})")
        limits.n_layers = layers
    limits.travel_mm = _travel(travel) or limits.travel_mm
    if pixel_size is not None:
        from flexinspect.recipe import RANGES

        if not (math.isfinite(pixel_size) and pixel_size > 0):
            raise InputError(f"--pixel-size: expected a size in mm > 0 (got {pixel_size:g})")
        problem = RANGES["pixel_size"].problem(pixel_size)
        if problem is not None:
            raise InputError(f"--pixel-size: {problem}")
        limits.pixel_size_mm = pixel_size
    result = check_recipe_files(
        list(recipes), limits, also=[lambda item: check_candidates(item, limits.n_layers)]
    )
    for line in result.errors:
        click.echo(line, err=True)
    for item in result.ok:
        click.echo(f"{item.path}: ok ({item.family}, sha256 {item.sha256[:12]})")
    if result.errors:
        ctx.exit(EXIT_INPUT)


SCHEMAS = ("recipe", "report", "stack", "scene", "station")


@main.command()
@click.argument("what", type=click.Choice(SCHEMAS))
def schema(what: str) -> None:
    """Print the JSON Schema of a file format."""
    _echo_json(json_schema(what))


def json_schema(what: str) -> dict[str, Any]:
    """The JSON Schema named ``what`` (one of SCHEMAS)."""
    if what == "recipe":
        from flexinspect.recipe import recipe_json_schema

        return recipe_json_schema()
    if what == "report":
        from flexinspect.report import report_json_schema

        return report_json_schema()
    if what == "stack":
        from flexinspect.stack import stack_json_schema

        return stack_json_schema()
    if what == "station":
        from flexinspect.station.config import station_json_schema

        return station_json_schema()
    from flexinspect.sim.scene import scene_json_schema

    return scene_json_schema()


@main.command("replay")
@click.argument("stacks", metavar="STACK", nargs=-1, required=True, type=click.Path(path_type=str))
@click.option(
    "--recipes",
    "recipes",
    metavar="RECIPE_OR_DIR",
    multiple=True,
    type=click.Path(path_type=str),
    help="Replay every stack with these recipes (files, or directories of *.yaml; repeat) "
    "instead of the ones each recording lists (found by family, checked by sha256).",
)
@click.option(
    "--jobs",
    type=WholeNumber(minimum=1),
    metavar="N",
    help="Worker processes [default: the number of cores].",
)
@click.option(
    "--expect",
    metavar="GOLDEN_DIR",
    type=click.Path(file_okay=False, path_type=Path),
    help="Compare each report with its golden (the same relative path under GOLDEN_DIR).",
)
@click.option(
    "--update-golden",
    is_flag=True,
    help="With --expect: rewrite the goldens that differ (or are missing).",
)
@click.option(
    "--junit",
    metavar="OUT.xml",
    type=click.Path(dir_okay=False, path_type=Path),
    help="Write JUnit XML: one testsuite per stack, one testcase per chip.",
)
@click.option(
    "--csv",
    "csv_path",
    metavar="OUT.csv",
    type=click.Path(dir_okay=False, path_type=Path),
    help="Write one CSV row per measured characteristic (for SPC tools).",
)
@click.option(
    "--out",
    required=True,
    metavar="DIR",
    type=click.Path(file_okay=False, path_type=Path),
    help="Where the reports (DIR/<stack>/report.json) and summary.json go.",
)
@click.option("--quiet", is_flag=True, help="Print no progress lines on stderr.")
@click.pass_context
def replay(
    ctx: click.Context,
    stacks: Sequence[str],
    recipes: Sequence[str],
    jobs: int | None,
    expect: Path | None,
    update_golden: bool,
    junit: Path | None,
    csv_path: Path | None,
    out: Path,
    quiet: bool,
) -> None:
    """Replay many recorded stacks strictly, as CI does.

    Writes a report per stack and a summary; compares with goldens, writes JUnit and CSV.

    Each STACK (one or more) is a stack or a directory searched recursively for stacks. Exit
    status 0 all as expected, 1 a chip failed (without --expect), a report differs from
    its golden or a stack could not be replayed, 2 bad input, 4 an internal error.
    """
    from flexinspect.batch import run_batch

    bar = _ProgressBar() if not quiet and sys.stderr.isatty() else None
    progress = None if quiet else (bar.line if bar is not None else _say)
    result = run_batch(
        list(stacks),
        out,
        recipes=list(recipes) or None,
        jobs=jobs,
        expect=expect,
        update_golden=update_golden,
        junit=junit,
        csv_path=csv_path,
        progress=progress,
    )
    if bar is not None:
        bar.close()
    for s in result.stacks:
        where = s.ref.rel.as_posix()
        if s.error is not None and quiet:
            click.echo(f"flexinspect: {where}: error: {one_line(s.error)}", err=True)
        for d in s.differences:
            click.echo(f"flexinspect: {where}: {one_line(d.line())}", err=True)
    if result.update_golden:
        click.echo(f"{result.updated} golden report(s) changed in {result.expect}", err=True)
    if not quiet:
        statuses = Counter(s.status for s in result.stacks)
        tally = ", ".join(f"{statuses[k]} {k}" for k in ("pass", "fail", "differs", "error"))
        click.echo(
            f"{len(result.stacks)} stack(s): {tally}; summary written to {result.summary_path}",
            err=True,
        )
    ctx.exit(result.exit_code)


def _say(line: str) -> None:
    click.echo(one_line(line), err=True)


class _ProgressBar:
    """On a terminal: each stack's line, and below it a bar of the stacks done."""

    def __init__(self, width: int = 30) -> None:
        self.width = width

    def line(self, text: str) -> None:
        match = re.match(r"\[(\d+)/(\d+)\]", text)
        click.echo("\r\033[K" + one_line(text), err=True)
        if match:
            done, total = int(match.group(1)), int(match.group(2))
            filled = round(self.width * done / max(total, 1))
            bar = "#" * filled + "." * (self.width - filled)
            click.echo(f"[{bar}] {done}/{total}", err=True, nl=False)

    def close(self) -> None:
        click.echo("\r\033[K", err=True, nl=False)


def _register() -> None:
    from flexinspect.sim.commands import simulate_command
    from flexinspect.station.commands import station_group

    main.add_command(simulate_command)
    main.add_command(station_group)


_register()


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
