"""Recording a run: every grabbed frame, with its light state and z, into a stack.

A :class:`RecordingCamera` stands in front of the station's camera and writes each frame
it passes on into a ``flexinspect-stack/1`` stack (:class:`~flexinspect.stack.StackWriter`)
with the light state of the lights and the z the stage reports (on a Modbus station the
position read back from the controller). A second grab at a light state and z already
recorded returns the recorded frame, so what the run saw is exactly what a replay of the
stack answers, and ``flexinspect run --replay`` reproduces the report.

With ``basis``, after each window's autofocus one frame per single source (backlight,
each layer clear and diffused, projector) is recorded at the focused z, so that a replay
can also answer light states the run did not try, by superposition.

The stack's ``z_tolerance_mm`` is the stage's resolution (its ``resolution_mm``; a stage
that lands exactly where it is sent, resolution 0, gets 1 nm): a replay answers a grab
only from a frame recorded where the stage would have landed, never from a neighbouring
z of the sweep. A stage that does not say its resolution leaves the tolerance out (the
replay then answers within half the z spacing).

:func:`recipe_drift` compares the recipes of a replay with the ones the stack's
``report.json`` recorded.
"""

from __future__ import annotations

import json
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Protocol

import numpy as np

from flexinspect.lightstate import LightState
from flexinspect.stack import EXACT_Z_MM, StackWriter
from flexinspect.station.base import Camera, Lights, Stage, Station

_Z_DECIMALS = 6
REPORT_FILE = "report.json"


def basis_states(n_layers: int) -> list[LightState]:
    """One light state per single source, each at 100 %."""
    states = [LightState(backlight=100)]
    for k in range(1, n_layers + 1):
        leds = tuple(100.0 if i == k else 0.0 for i in range(1, k + 1))
        states.append(LightState(leds=leds))
        states.append(LightState(leds=leds, diffusers=leds))
    states.append(LightState(projector=100))
    return states


class RecordingCamera:
    """A camera that records what it grabs (see the module docstring)."""

    def __init__(self, camera: Camera, lights: Lights, stage: Stage, writer: StackWriter) -> None:
        self.camera = camera
        self.lights = lights
        self.stage = stage
        self.writer = writer
        self._frames: dict[tuple[LightState, float], np.ndarray] = {}

    def grab(self) -> np.ndarray:
        state = self.lights.state
        z = self.stage.z_mm
        key = (state, round(z, _Z_DECIMALS))
        known = self._frames.get(key)
        if known is not None:
            return known
        image = self.camera.grab()
        self.writer.add(image, z, state)
        self._frames[key] = image
        return image

    def record_basis(self, _z_mm: float) -> None:
        """Grab (and so record) every single-source state where the stage is now."""
        before = self.lights.state
        for state in basis_states(self.lights.n_layers):
            self.lights.apply(state)
            self.grab()
        self.lights.apply(before)

    @property
    def frames(self) -> int:
        return len(self._frames)

    def close(self) -> None:
        closer = getattr(self.camera, "close", None)
        if callable(closer):
            closer()


def start_recording(
    station: Station, out: str | Path, *, overwrite: bool = False
) -> tuple[RecordingCamera, StackWriter]:
    """Put a recorder in front of ``station``'s camera; returns it and its writer.

    The stack keeps the station's pixel size, black level, saturation, start z and
    travel, so that its replay station moves like the recorded one.
    """
    writer = StackWriter(
        out,
        pixel_size_mm=station.pixel_size_mm,
        black_level=station.black_level or 0.0,
        saturation=station.saturation,
        start_z_mm=station.stage.z_mm,
        travel_mm=station.stage.travel_mm,
        z_tolerance_mm=recorded_tolerance_mm(station.stage),
        overwrite=overwrite,
    )
    recorder = RecordingCamera(station.camera, station.lights, station.stage, writer)
    station.camera = recorder
    return recorder, writer


BasisHook = Callable[[float], None]


def recorded_tolerance_mm(stage: Stage) -> float | None:
    """The ``z_tolerance_mm`` a recording on ``stage`` writes: its ``resolution_mm``
    (1 nm for a stage that lands exactly), or None when the stage does not say."""
    resolution = getattr(stage, "resolution_mm", None)
    if not isinstance(resolution, int | float) or resolution < 0:
        return None
    return float(resolution) if resolution > 0 else EXACT_Z_MM


class RecipeLike(Protocol):
    """What :func:`recipe_drift` reads of a recipe (a ``LoadedRecipe``)."""

    @property
    def family(self) -> str: ...

    @property
    def path(self) -> Path: ...

    @property
    def sha256(self) -> str: ...


def recipe_drift(stack_dir: str | Path, recipes: Sequence[RecipeLike]) -> list[str]:
    """One warning per recipe that differs (sha256) from the one of its family that the
    stack's ``report.json`` recorded, or whose family the recording did not use. No
    ``report.json`` (a simulated stack): no warnings; one that cannot be read: one.
    """
    report_path = Path(stack_dir) / REPORT_FILE
    if not report_path.is_file():
        return []
    try:
        data = json.loads(report_path.read_text(encoding="utf-8"))
        recorded = {
            str(r["family"]): (str(r["sha256"]), str(r.get("path", "?"))) for r in data["recipes"]
        }
    except (OSError, UnicodeDecodeError, ValueError, KeyError, TypeError) as exc:
        why = exc.strerror if isinstance(exc, OSError) else f"{type(exc).__name__}: {exc}"
        return [
            f"{report_path}: cannot read the recipes the stack was recorded with ({why}); "
            "the recipes were not compared"
        ]
    warnings = []
    for item in recipes:
        if item.family not in recorded:
            families = ", ".join(sorted(recorded)) or "none"
            warnings.append(
                f"{item.path}: recipe {item.family} was not used by the recording "
                f"({report_path} lists {families}); the replay may answer what the "
                "recording never grabbed"
            )
            continue
        sha, path = recorded[item.family]
        if sha != item.sha256:
            warnings.append(
                f"{item.path}: recipe {item.family} (sha256 {item.sha256[:12]}) differs "
                f"from the one the stack was recorded with ({path}, sha256 {sha[:12]}, in "
                f"{report_path}); the replay need not reproduce the recording"
            )
    return warnings
