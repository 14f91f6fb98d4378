"""What a station offers a recipe (LED layers, z travel, pixel size, saturation, field),
read from a station file without connecting to anything, so that ``recipe check
--station`` checks what ``run --station`` would.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any


@dataclass
class StationLimits:
    """What a station offers a recipe; None where it is not known."""

    n_layers: int = 3
    travel_mm: tuple[float, float] | None = None
    pixel_size_mm: float | None = None
    saturation: float | None = None
    #: (columns, rows) of the camera's frames
    field_px: tuple[int, int] | None = None

    def kwargs(self) -> dict[str, Any]:
        """The keyword arguments of :func:`flexinspect.recipe.check_station`."""
        return {
            "n_layers": self.n_layers,
            "travel_mm": self.travel_mm,
            "pixel_size_mm": self.pixel_size_mm,
            "saturation": self.saturation,
            "field_px": self.field_px,
        }


def station_limits(path: str | Path) -> StationLimits:
    """The limits of the station a station file describes, as ``run --station`` opens
    it (values the file leaves out come from its replay stack or scene), without
    connecting to the controller or opening the camera.

    Raises :class:`~flexinspect.errors.InputError` for a bad station file, stack or
    scene (exit status 2).
    """
    from flexinspect.station.config import load_station

    path = Path(path)
    config, _ = load_station(path)
    mb, cam = config.modbus, config.camera
    limits = StationLimits(
        n_layers=mb.n_layers,
        travel_mm=mb.travel_mm,
        pixel_size_mm=config.pixel_size_mm,
        saturation=config.saturation,
    )

    def resolve(rel: str) -> Path:
        p = Path(rel)
        return p if p.is_absolute() else path.parent / p

    if cam.replay is not None:
        from flexinspect.stack import open_stack

        stack = open_stack(resolve(cam.replay))
        limits.travel_mm = limits.travel_mm or stack.z_range
        limits.pixel_size_mm = limits.pixel_size_mm or stack.pixel_size_mm
        limits.saturation = limits.saturation or stack.saturation
        rows, cols = stack.shape
        limits.field_px = (int(cols), int(rows))
    elif cam.simulated is not None:
        from flexinspect.sim.scene import load_scene

        scene, _ = load_scene(resolve(cam.simulated))
        limits.travel_mm = limits.travel_mm or scene.stage.travel_mm
        limits.pixel_size_mm = limits.pixel_size_mm or scene.camera.pixel_size_mm
        limits.saturation = limits.saturation or scene.sensor.saturation_value
        limits.field_px = scene.camera.image_size
    elif cam.opencv is not None:
        limits.saturation = limits.saturation or float(2**cam.opencv.bit_depth - 1)
        limits.field_px = cam.opencv.resolution
    return limits
