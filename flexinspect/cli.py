"""The command line: parse, call, print, exit status. Nothing else lives here.

Exit status: 0 all chips pass (or the command did what it was asked); 1 some chip failed
inspection; 2 bad input (recipe, stack, scene, station, flags); 3 hardware or
communication fault. An error is one line on stderr; ``--debug`` shows the traceback.
"""

from __future__ import annotations

import json
import re
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import click

from flexinspect import __version__
from flexinspect.errors import FlexinspectError
from flexinspect.params import FINITE, WHOLE, NamedChoice
from flexinspect.vision.autofocus import DEFAULT_SEARCH, SEARCHES
from flexinspect.vision.focus import DEFAULT_MEASURE, MEASURES

EXIT_OK, EXIT_FAIL, EXIT_INPUT, EXIT_HARDWARE = 0, 1, 2, 3


class FlexGroup(click.Group):
    """A group that turns flexinspect errors into one line and an exit status."""

    def invoke(self, ctx: click.Context) -> Any:
        try:
            return super().invoke(ctx)
        except FlexinspectError as exc:
            if ctx.meta.get("flexinspect.debug"):
                raise
            click.echo(f"flexinspect: error: {exc}", err=True)
            ctx.exit(exc.exit_code)
        except KeyboardInterrupt:
            if ctx.meta.get("flexinspect.debug"):
                raise
            click.echo("flexinspect: interrupted", err=True)
            ctx.exit(130)


def _load_stack(path: str) -> Any:
    from flexinspect.stack import open_stack

    return open_stack(path)


def _lights(text: str | None) -> Any:
    from flexinspect.errors import InputError
    from flexinspect.station.lightstate import LightState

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
    ctx.meta["flexinspect.debug"] = debug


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
    "--max-acquisitions", type=WHOLE, metavar="N", help="The largest number of frames to grab."
)
@click.option("--lights", "lights_json", metavar="JSON", help=_LIGHTS_HELP)
@click.option("--json", "as_json", is_flag=True, help="Print the whole result as JSON.")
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
) -> None:
    """Autofocus on a recorded STACK and print the result.

    STACK is a directory with a stack.yaml (or the stack.yaml itself).
    """
    from flexinspect import sweep

    st = _load_stack(stack)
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
def curve(
    stack: str,
    roi: str | None,
    measures: Sequence[str],
    lights_json: str | None,
    as_json: bool,
    plot: Path | None,
) -> None:
    """Print the focus curve of a recorded STACK at every recorded z.

    Each measure at every z recorded under the light state (or composed by
    superposition), raw and normalised to its maximum, and the best z.
    """
    from flexinspect import sweep

    st = _load_stack(stack)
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
    type=click.Path(dir_okay=False, path_type=Path),
    help="Where to write the JSON report.",
)
@click.option(
    "--images",
    metavar="DIR",
    type=click.Path(file_okay=False, path_type=Path),
    help="Write per chip the focused window, an overlay and the focus curve into DIR.",
)
@click.option("--quiet", is_flag=True, help="Print no progress lines on stderr.")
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
) -> None:
    """Inspect every part with the RECIPE files and write a report.

    The paper's Fig. 10: segment, autofocus, choose the light state, inspect the leads,
    on the simulated station of a SCENE, a recorded STACK or the Modbus station of a
    STATION file (exactly one of them).
    """
    from flexinspect.job import run_job

    source, opener = _source(scene=scene, stack=stack, station=station)
    progress = None if quiet else (lambda line: click.echo(line, err=True))
    result = run_job(list(recipes), opener, source, out, images=images, progress=progress)
    summary = result.report.summary
    if not quiet:
        click.echo(
            f"{summary.total} chip(s): {summary.passed} pass, {summary.failed} fail, "
            f"{summary.error} error; report written to {result.path}",
            err=True,
        )
        if result.report.message:
            click.echo(result.report.message, err=True)
    ctx.exit(result.exit_code)


def _source(
    *, scene: str | None, stack: str | None = None, station: str | None = None
) -> tuple[Any, Any]:
    """The report's source and a function that opens the station, from the options."""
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
    openers = {
        "simulate": stations.open_simulated,
        "replay": stations.open_replay,
        "station": stations.open_station_file,
    }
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
    type=click.Path(dir_okay=False, path_type=Path),
    help="Where to write the run's report (default: STACK/report.json).",
)
@click.option("--overwrite", is_flag=True, help="Replace a stack already at --out.")
@click.option("--quiet", is_flag=True, help="Print no progress lines on stderr.")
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
    )
    if not quiet:
        click.echo(f"recorded {out}; report written to {result.path}", err=True)
    ctx.exit(result.exit_code)


@main.group()
def recipe() -> None:
    """Check recipes, one YAML file per chip family."""


@recipe.command("check")
@click.argument(
    "recipes", metavar="RECIPE...", nargs=-1, required=True, type=click.Path(path_type=str)
)
@click.option(
    "--layers",
    type=WHOLE,
    default=3,
    show_default=True,
    metavar="N",
    help="The number of LED layers of the station.",
)
@click.pass_context
def recipe_check(ctx: click.Context, recipes: Sequence[str], layers: int) -> None:
    """Validate RECIPE files and print every error with its place.

    One line per error: file:line:col: field: message.
    """
    from flexinspect.recipe import check_layers, load_recipe
    from flexinspect.yamlio import DocumentError

    bad = 0
    families: dict[str, str] = {}
    for path in recipes:
        try:
            item = load_recipe(path)
            check_layers(item, layers)
        except DocumentError as exc:
            bad += 1
            for line in exc.messages:
                click.echo(line, err=True)
            continue
        except FlexinspectError as exc:
            bad += 1
            click.echo(str(exc), err=True)
            continue
        if item.family in families:
            bad += 1
            click.echo(
                f"{item.where('family')}: family: {item.family!r} is also the family of "
                f"{families[item.family]}",
                err=True,
            )
            continue
        families[item.family] = path
        click.echo(f"{path}: ok ({item.family}, sha256 {item.sha256[:12]})")
    if bad:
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


def _register() -> None:
    from flexinspect.sim.commands import simulate_command
    from flexinspect.station.commands import station_group

    main.add_command(simulate_command)
    main.add_command(station_group)


_register()


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
