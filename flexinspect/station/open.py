"""Open a station from the CLI's choice of backend: a simulated scene, a recorded stack,
or a station file (lights and stage over Modbus TCP, :mod:`flexinspect.station.modbus`).
"""

from __future__ import annotations

from pathlib import Path

from flexinspect.station.base import Station


def open_simulated(scene: str | Path) -> Station:
    """The simulated station of a scene file (physically based renderer)."""
    from flexinspect.station.simulated import SimulatedStation

    return SimulatedStation.from_scene(scene)


def open_replay(stack: str | Path, *, strict: bool = False) -> Station:
    """A station that replays a recorded stack (``strict``: see ``open_stack``)."""
    from flexinspect.station.replay import replay_station

    return replay_station(stack, strict=strict)


def open_station_file(path: str | Path) -> Station:
    """The Modbus station of a station file (``--station``): lights and stage over
    Modbus TCP, the camera the file names. Paths in it are relative to its directory.
    """
    from flexinspect.station.config import load_station
    from flexinspect.station.modbus import modbus_station

    config, _ = load_station(path)
    return modbus_station(config, Path(path).parent)
