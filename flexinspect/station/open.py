"""Open a station from the CLI's choice of backend: a simulated scene, a recorded stack,
or a station file (lights and stage over Modbus TCP, :mod:`flexinspect.station.modbus`).

Every opener gives the station the run's overall deadline
(:func:`flexinspect.station.deadline.with_deadline`): the station file's
``run_deadline_s``, or :data:`~flexinspect.station.config.DEFAULT_RUN_DEADLINE_S` for a
simulated or replayed station, so that it is one mechanism whatever the backend.
"""

from __future__ import annotations

from pathlib import Path

from flexinspect.station.base import Station
from flexinspect.station.config import DEFAULT_RUN_DEADLINE_S
from flexinspect.station.deadline import with_deadline


def open_simulated(scene: str | Path, *, run_deadline_s: float | None = None) -> Station:
    """The simulated station of a scene file (physically based renderer)."""
    from flexinspect.station.simulated import SimulatedStation

    station = SimulatedStation.from_scene(scene)
    return with_deadline(station, run_deadline_s or DEFAULT_RUN_DEADLINE_S)


def open_replay(
    stack: str | Path, *, strict: bool = False, run_deadline_s: float | None = None
) -> Station:
    """A station that replays a recorded stack (``strict``: see ``open_stack``)."""
    from flexinspect.station.replay import replay_station

    station = replay_station(stack, strict=strict)
    return with_deadline(station, run_deadline_s or DEFAULT_RUN_DEADLINE_S)


def open_station_file(path: str | Path, *, run_deadline_s: float | None = None) -> Station:
    """The Modbus station of a station file (``--station``): lights and stage over
    Modbus TCP, the camera the file names. Paths in it are relative to its directory.

    The station is locked for this run (one run per station) before anything is sent,
    and its deadline is the file's ``run_deadline_s`` (unless ``run_deadline_s`` is given).
    """
    from flexinspect.station.config import load_station
    from flexinspect.station.modbus import modbus_station

    config, _ = load_station(path)
    station = modbus_station(config, Path(path).parent)
    return with_deadline(station, run_deadline_s or config.run_deadline_s)


def input_paths(kind: str, path: str | Path) -> list[tuple[str, Path, bool]]:
    """What a source reads, as ``(what, path, is a stack directory)``: the scene, the
    stack, or the station file and the stack or scene its camera names (relative to its
    directory), so that no output of a run is written over them.

    A station file that does not load names only itself: opening it reports why.
    """
    path = Path(path)
    if kind == "simulate":
        return [("scene", path, False)]
    if kind == "replay":
        return [("stack", path, True)]
    found = [("station file", path, False)]
    from flexinspect.errors import FlexinspectError
    from flexinspect.station.config import load_station

    try:
        config, _ = load_station(path)
    except (FlexinspectError, OSError):
        return found
    camera = config.camera
    named = (("stack", camera.replay, True), ("scene", camera.simulated, False))
    for what, name, is_stack in named:
        if name is not None:
            ref = Path(name)
            found.append((what, ref if ref.is_absolute() else path.parent / ref, is_stack))
    return found
