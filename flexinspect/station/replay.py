"""The replay backend: a recorded stack answers the camera.

Lights and stage keep their state in memory. The stage's travel is the stack's
``travel_mm`` when it gives one, else its recorded z range (a move beyond it is a
:class:`~flexinspect.errors.TravelError`, never a clamp);
it starts at ``start_z_mm`` when the stack gives one, else at the first frame's z. The
camera answers ``grab()`` from the stack for the current light state and z (see
:mod:`flexinspect.stack`) and counts how each grab was answered (exact, nearest,
superposed: :class:`~flexinspect.station.base.ReplayCounts`, read through
``Station.replay_counts``). A stack with frames at one z only replays on a stage whose
travel is ``[z, z]``: it cannot move, and there is no focus to search.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from flexinspect.errors import InputError, ReplayError
from flexinspect.stack import Stack, Window, covered, open_stack
from flexinspect.station.base import (
    MemoryLights,
    MemoryStage,
    ReplayCounts,
    Station,
    where_station_is,
)

DEFAULT_LAYERS = 3


class ReplayLights(MemoryLights):
    """Lights whose state lives in memory; ``n_layers`` ring layers."""

    def __init__(self, n_layers: int = DEFAULT_LAYERS) -> None:
        super().__init__(n_layers, kind="replay station")


class ReplayStage(MemoryStage):
    """A z stage in memory with the stack's travel; counts moves and travel."""

    def __init__(self, travel_mm: tuple[float, float], start_mm: float) -> None:
        super().__init__(travel_mm, start_mm, kind="replay stage")


class ReplayCamera:
    """A camera answering from a stack for the lights' state and the stage's z.

    With ``read_back``, the state and z are read back from the devices
    (``lights.read_state()``, ``stage.read_z()``: a Modbus station's registers), so the
    frame is the one for where the station really is.

    A grab answered from crops (a recording with ``--crop windows``) must hold every
    window the procedure reads (:meth:`use_windows`, told once the parts are
    segmented); otherwise it is a :class:`~flexinspect.errors.ReplayError` naming the
    frame and the window, never a frame of zeros where the procedure looks.
    """

    def __init__(self, stack: Stack, lights: Any, stage: Any, *, read_back: bool = False) -> None:
        self.stack = stack
        self.lights = lights
        self.stage = stage
        self.read_back = read_back
        self.grabs = 0
        self._answers = {"exact": 0, "nearest": 0, "superposed": 0}
        self.windows: list[Window] | None = None

    def use_windows(self, windows: Sequence[Window]) -> None:
        """The windows the procedure reads from now on (see the class docstring)."""
        self.windows = list(windows)

    def check_read(self, what: str, windows: Sequence[Window]) -> None:
        """Refuse a window a chip (``what``) was read in that the stack's crops do not
        hold (a stack without crops holds every window)."""
        rois = self.stack.crop_windows()
        for window in windows if rois else ():
            if not covered(window, rois):
                raise ReplayError(
                    f"{self.stack.path}: {what} was read in the window {list(window)}, "
                    "outside the crops the stack holds (roi_px: "
                    f"{', '.join(str(list(r)) for r in rois)}); expected a recording "
                    "that kept it"
                )

    def grab(self) -> np.ndarray:
        state, z = where_station_is(self.lights, self.stage, read_back=self.read_back)
        image, answer = self.stack.answer(state, z, windows=self.windows, check_windows=True)
        self.grabs += 1
        self._answers[answer.kind] += 1
        return image

    def counts(self) -> ReplayCounts:
        """How the grabs so far were answered."""
        return ReplayCounts(**self._answers)


def replay_station(stack: Stack | str | Path, *, strict: bool | None = None) -> Station:
    """A :class:`Station` that replays ``stack`` (a :class:`Stack` or its path).

    ``strict`` (when given) sets the stack's strictness (:func:`open_stack`).
    """
    if not isinstance(stack, Stack):
        stack = open_stack(stack, strict=bool(strict))
    elif strict is not None:
        stack.strict = strict
    stack.check_headers()  # a bad frame is refused before the run starts, not in it
    lights = ReplayLights(max(DEFAULT_LAYERS, stack.n_layers))
    lo, hi = stack.travel_mm
    if not lo <= stack.start_z_mm <= hi:
        what = "travel" if stack.spec.travel_mm is not None else "recorded z range"
        raise InputError(
            f"{stack.doc.where(('start_z_mm',))}: start_z_mm: {stack.start_z_mm:g} mm is "
            f"outside the {what} {lo:g} .. {hi:g} mm"
        )
    stage = ReplayStage((lo, hi), stack.start_z_mm)
    camera = ReplayCamera(stack, lights, stage)
    return Station(
        lights=lights,
        stage=stage,
        camera=camera,
        pixel_size_mm=stack.pixel_size_mm,
        name=f"replay:{stack.directory}",
        saturation=stack.saturation,
        meta={"backend": "replay", "stack": str(stack.directory)},
        replay_counts=camera.counts,
        black_level=float(stack.black_level),
        truth=stack.truth,
        z_values=stack.z_values,
    )
