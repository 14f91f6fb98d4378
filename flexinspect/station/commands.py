"""The ``flexinspect station`` click group (registered by ``flexinspect.cli``) and the
station file's JSON Schema (``flexinspect schema station``).

``flexinspect station serve STATION.yaml [--scene SCENE] [--port P] [--host H]`` runs
the simulated Modbus station (:mod:`flexinspect.station.modbus_server`): a Modbus TCP
server bound to 127.0.0.1 unless told otherwise, implementing the station's register map
with a simulated z stage, until Ctrl-C or SIGTERM. Bad input raises
:class:`~flexinspect.errors.InputError` (exit 2), a port that cannot be bound
:class:`~flexinspect.errors.HardwareError` (exit 3).
"""

from __future__ import annotations

import sys
from pathlib import Path
from typing import Any

import click

from flexinspect.params import FINITE, WHOLE
from flexinspect.station.config import station_json_schema

__all__ = ["station_group", "station_json_schema"]


@click.group("station")
def station_group() -> None:
    """Serve a simulated Modbus station."""


@station_group.command("serve")
@click.argument("station", metavar="STATION", type=click.Path(path_type=str))
@click.option(
    "--scene",
    default=None,
    metavar="SCENE",
    type=click.Path(path_type=str),
    help="The scene whose stage (travel, start z) the device simulates (default: the "
    "station's simulated camera scene).",
)
@click.option(
    "--port",
    type=WHOLE,
    default=None,
    metavar="PORT",
    help="The TCP port to listen on (default: the station's).",
)
@click.option(
    "--host", default="127.0.0.1", show_default=True, metavar="HOST", help="The address to bind."
)
@click.option(
    "--speed",
    "speed_mm_s",
    type=FINITE,
    default=50.0,
    show_default=True,
    metavar="MM_S",
    help="The stage speed in mm/s.",
)
@click.option(
    "--backlash",
    "backlash_mm",
    type=FINITE,
    default=0.0,
    show_default=True,
    metavar="MM",
    help="The stage backlash in mm.",
)
@click.option(
    "--stall-after",
    type=WHOLE,
    default=None,
    metavar="N",
    help="Inject a fault: the move after N moves stalls.",
)
@click.option(
    "--fault-on-move",
    type=WHOLE,
    default=None,
    metavar="N",
    help="Inject a fault: the fault bit rises on move N.",
)
@click.option(
    "--exception-register",
    "exception_registers",
    type=WHOLE,
    multiple=True,
    metavar="ADDR",
    help="Inject a fault: register ADDR answers exception code 2 (repeatable).",
)
@click.option(
    "--restart-at",
    type=WHOLE,
    default=None,
    metavar="N",
    help="Inject a fault: the device restarts at request N (registers and stage back to "
    "their power-on state) and drops every connection.",
)
@click.option(
    "--restart-keeps-connection",
    is_flag=True,
    help="With --restart-at: keep the connections open and answer from the power-on state.",
)
@click.option("--unhomed", is_flag=True, help="Start with the homed bit clear.")
def serve_command(
    station: str,
    scene: str | None,
    port: int | None,
    host: str,
    speed_mm_s: float,
    backlash_mm: float,
    stall_after: int | None,
    fault_on_move: int | None,
    exception_registers: tuple[int, ...],
    restart_at: int | None,
    restart_keeps_connection: bool,
    unhomed: bool,
) -> None:
    """Serve a STATION file's registers as a simulated Modbus device.

    A Modbus TCP server with a simulated z stage, until Ctrl-C or SIGTERM.
    """
    from flexinspect.errors import InputError
    from flexinspect.station.config import load_station
    from flexinspect.station.modbus_server import Faults, RunningServer, make_state, serve

    config, _ = load_station(station)
    if port is not None and not 0 <= port <= 65535:
        raise InputError(f"--port: {port} is not a TCP port (0-65535)")
    if speed_mm_s <= 0:
        raise InputError(f"--speed: must be > 0 (got {speed_mm_s:g})")
    if backlash_mm < 0:
        raise InputError(f"--backlash: must be >= 0 (got {backlash_mm:g})")
    if restart_at is not None and restart_at < 1:
        raise InputError(f"--restart-at: must be a request number >= 1 (got {restart_at})")
    faults = Faults(
        stall_after_moves=stall_after,
        fault_on_move=fault_on_move,
        exception_registers=frozenset(exception_registers),
        restart_at_request=restart_at,
        restart_drops_connections=not restart_keeps_connection,
    )
    state = make_state(
        config,
        Path(station).parent,
        scene,
        speed_mm_s=speed_mm_s,
        backlash_mm=backlash_mm,
        faults=faults,
        homed=not unhomed,
    )
    lo, hi = state.stage.travel_mm

    def started(server: RunningServer) -> None:
        click.echo(
            f"serving {station} on {server.host}:{server.port} (device id "
            f"{config.modbus.device_id}, travel {lo:g} .. {hi:g} mm); Ctrl-C stops",
            err=False,
        )
        sys.stdout.flush()

    serve(
        state,
        device_id=config.modbus.device_id,
        host=host,
        port=config.modbus.port if port is None else port,
        started=started,
    )
    click.echo(f"stopped after {state.requests} requests")


def json_schema() -> dict[str, Any]:
    """Alias of :func:`station_json_schema`."""
    return station_json_schema()
