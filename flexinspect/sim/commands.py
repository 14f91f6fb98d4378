"""The simulator's click command (registered by ``flexinspect.cli``) and its schema.

Thin: parse the options, call :func:`flexinspect.sim.simulate.simulate_stack`, print
where the stack went. Bad input raises :class:`~flexinspect.errors.InputError`, which the
CLI group prints as one line with exit status 2.
"""

from __future__ import annotations

import sys
from typing import Any

import click

from flexinspect.sim.scene import scene_json_schema

__all__ = ["scene_json_schema", "simulate_command"]


@click.command("simulate")
@click.argument("scene", metavar="SCENE", type=click.Path(path_type=str))
@click.option(
    "--out",
    "out",
    required=True,
    metavar="STACK",
    type=click.Path(path_type=str),
    help="The stack directory to write.",
)
@click.option(
    "--z",
    "z_range",
    default=None,
    metavar="FROM:TO:STEP|Z",
    help="The camera positions in mm, from FROM to TO (included) by STEP, or one Z "
    "(default: the stage's start).",
)
@click.option(
    "--states",
    "states",
    multiple=True,
    metavar="basis|on-off|JSON",
    help="The light states: 'basis' (one per source, the default), 'on-off' (every on/off "
    "combination) or a JSON light state; repeat to combine.",
)
@click.option("--no-noise", is_flag=True, help="Render without sensor noise.")
@click.option("--overwrite", is_flag=True, help="Replace a stack already at --out.")
def simulate_command(
    scene: str,
    out: str,
    z_range: str | None,
    states: tuple[str, ...],
    no_noise: bool,
    overwrite: bool,
) -> None:
    """Render a SCENE file into a stack of simulated frames.

    The stack (flexinspect-stack/1) carries the scene's ground truth per part.
    """
    from flexinspect.sim.scene import load_scene
    from flexinspect.sim.simulate import (
        check_z_values,
        parse_states,
        parse_z_range,
        simulate_stack,
    )

    model, _ = load_scene(scene)
    zs = parse_z_range(z_range) if z_range is not None else [model.stage.start_z_mm]
    check_z_values(model, zs)
    todo = parse_states(states, len(model.illumination.layers))
    total = len(zs) * len(todo)
    bar: Any
    with click.progressbar(length=total, label="simulate", file=sys.stderr) as bar:
        path = simulate_stack(
            model,
            out,
            z_values=zs,
            states=todo,
            noise=not no_noise,
            overwrite=overwrite,
            progress=bar.update,
        )
    click.echo(f"wrote {total} frames to {path}")
