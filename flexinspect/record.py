"""Recording a run: every grabbed frame (or its windows), with its state and z, in a stack.

A :class:`RecordingCamera` stands in front of the station's camera and writes each frame
it passes on into a ``flexinspect-stack/1`` stack (:class:`~flexinspect.stack.StackWriter`)
with the light state of the lights and the z the stage reports (on a Modbus station the
position read back from the controller). A second grab at a light state and z already
recorded returns the recorded frame, so what the run saw is exactly what a replay of the
stack answers, and ``flexinspect run --replay`` reproduces the report.

With ``basis``, after each window's autofocus one frame per single source (backlight,
each layer clear and diffused, projector) is recorded at the focused z, so that a replay
can also answer light states the run did not try, by superposition.

The recorder keeps no frame in memory, only where each (light state, z) went; a second
grab there reads the frame back from the stack (memory flat in the number of frames).

With ``crop="windows"`` (``record --crop windows``) the frames grabbed before the parts
are segmented (the backlight sweep) are kept whole and, once :func:`tell_windows` gives
the parts' windows (``job.inspect_into`` on the procedure's ``Segmented``), every later
grab is written as one crop per window, padded a little, with its ``roi_px``; the
procedure gets what a replay will answer (the crops pasted into zeros), and
:func:`check_read` refuses a chip read in a window outside them. Images are then
written as small as PNG allows (:data:`flexinspect.images.SMALLEST_PNG`).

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
from typing import Literal, Protocol

import numpy as np

from flexinspect.errors import ReplayError
from flexinspect.lightstate import LightState
from flexinspect.stack import EXACT_Z_MM, StackWriter, Window, covered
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


#: ``record --crop``: ``none`` keeps every frame whole; ``windows`` keeps the frames
#: grabbed before the parts are segmented (the backlight sweep) whole and, of every
#: later grab, only the parts' windows.
CropMode = Literal["none", "windows"]
CROP_MODES: tuple[CropMode, ...] = ("none", "windows")
#: How far beyond a part's window a crop reaches, as a fraction of the window's larger
#: side (at least :data:`CROP_PAD_MIN_PX`): a focus window on a row of leads reaches a
#: few pixels past the window of a small part. Every window a chip was read in is
#: checked against the crops when it is done (:func:`check_read`): a window outside
#: them is an error, never a chip measured on zeros.
CROP_PAD_FRACTION = 0.05
CROP_PAD_MIN_PX = 4


class RecordingCamera:
    """A camera that records what it grabs (see the module docstring).

    It keeps no frame in memory: only where each (light state, z) was written, and
    a second grab there reads it back from the stack, so memory stays flat however
    many frames a run grabs. With ``crop="windows"``, once :meth:`use_windows` is
    told the parts' windows, each new grab is written as one crop per window
    (padded by :data:`CROP_PAD_FRACTION`, with its ``roi_px``) and the procedure gets
    what a replay will answer: the crops pasted into a frame of zeros.
    """

    def __init__(
        self,
        camera: Camera,
        lights: Lights,
        stage: Stage,
        writer: StackWriter,
        *,
        crop: CropMode = "none",
    ) -> None:
        self.camera = camera
        self.lights = lights
        self.stage = stage
        self.writer = writer
        self.crop = crop
        self._frames: dict[tuple[LightState, float], list[int]] = {}
        self._rois: list[Window] | None = None

    def use_windows(self, windows: Sequence[Window]) -> None:
        """The windows the procedure reads from now on (its parts'); with
        ``crop="windows"`` the grabs from now on are kept as crops of them."""
        if self.crop != "windows" or not windows:
            return
        shape = self.writer.shape
        if shape is None:
            return  # no full frame yet: crops would have no size to be pasted into
        self._rois = _merge_inside([_padded(w, shape) for w in windows])

    def check_read(self, what: str, windows: Sequence[Window]) -> None:
        """Refuse (:class:`~flexinspect.errors.ReplayError`) a window the procedure
        read (``what``: whose) that the crops kept since segmentation do not hold: the
        procedure saw zeros there, and so would a replay."""
        if self._rois is None:
            return
        for window in windows:
            if not covered(window, self._rois):
                raise ReplayError(
                    f"{self.writer.directory}: record --crop windows: {what} was read in "
                    f"the window {list(window)}, outside the crops kept "
                    f"({', '.join(str(list(r)) for r in self._rois)}); record without "
                    "--crop for this scene"
                )

    def grab(self) -> np.ndarray:
        state = self.lights.state
        z = self.stage.z_mm
        key = (state, round(z, _Z_DECIMALS))
        known = self._frames.get(key)
        if known is not None:
            return self.writer.read_back(known)
        image = self.camera.grab()
        first = len(self.writer.frames)
        if self._rois is None:
            self.writer.add(image, z, state)
        else:
            out = np.zeros_like(image)
            for x, y, w, h in self._rois:
                crop = image[y : y + h, x : x + w]
                self.writer.add(crop, z, state, roi_px=(x, y, w, h))
                out[y : y + h, x : x + w] = crop
            image = out
        self._frames[key] = list(range(first, len(self.writer.frames)))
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
    station: Station, out: str | Path, *, overwrite: bool = False, crop: CropMode = "none"
) -> tuple[RecordingCamera, StackWriter]:
    """Put a recorder in front of ``station``'s camera; returns it and its writer.

    The stack keeps the station's pixel size, black level, saturation, start z and
    travel, so that its replay station moves like the recorded one. With
    ``crop="windows"`` the images are written as small as PNG allows (a recording
    meant to be kept) and the grabs after segmentation as crops (:class:`RecordingCamera`).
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
        smallest=crop == "windows",
    )
    recorder = RecordingCamera(station.camera, station.lights, station.stage, writer, crop=crop)
    station.camera = recorder
    return recorder, writer


BasisHook = Callable[[float], None]


def tell_windows(camera: object, windows: Sequence[Window]) -> None:
    """Tell the station's camera the windows the procedure reads from now on (its
    parts', once segmented): a :class:`RecordingCamera` with ``crop="windows"`` keeps
    only them, a replay camera refuses crops that do not hold them. Other cameras do
    not listen (called by :func:`flexinspect.job.inspect_into` on ``Segmented``)."""
    listen = getattr(camera, "use_windows", None)
    if callable(listen):
        listen(list(windows))


class _HasWindow(Protocol):
    @property
    def window_px(self) -> Window: ...


class ChipLike(Protocol):
    """What :func:`check_read` reads of a chip's result (a ``ChipResult``)."""

    @property
    def index(self) -> int: ...

    @property
    def blob(self) -> _HasWindow: ...

    @property
    def focus_window(self) -> Window | None: ...


def check_read(camera: object, chip: ChipLike) -> None:
    """Tell the station's camera the windows a chip was read in (its window and its
    focus window), once it is done: a recorder or a replay camera answering from crops
    refuses one outside them (called by :func:`flexinspect.job.inspect_into` on
    ``ChipDone``)."""
    check = getattr(camera, "check_read", None)
    if callable(check):
        windows = [chip.blob.window_px]
        if chip.focus_window is not None:
            windows.append(chip.focus_window)
        check(f"chip {chip.index}", windows)


def _padded(window: Window, shape: tuple[int, int]) -> Window:
    """``window`` grown on each side by :data:`CROP_PAD_FRACTION` of its larger side
    (at least :data:`CROP_PAD_MIN_PX`), inside the frame of ``shape`` (rows, columns)."""
    x, y, w, h = window
    pad = max(CROP_PAD_MIN_PX, int(np.ceil(CROP_PAD_FRACTION * max(w, h))))
    x0, y0 = max(x - pad, 0), max(y - pad, 0)
    x1, y1 = min(x + w + pad, shape[1]), min(y + h + pad, shape[0])
    return (x0, y0, max(x1 - x0, 1), max(y1 - y0, 1))


def _merge_inside(windows: list[Window]) -> list[Window]:
    """The windows without those inside another (stored once), in their order."""
    out: list[Window] = []
    for k, (x, y, w, h) in enumerate(windows):
        inside = any(
            j != k
            and ox <= x
            and oy <= y
            and x + w <= ox + ow
            and y + h <= oy + oh
            and ((ox, oy, ow, oh) != (x, y, w, h) or j < k)
            for j, (ox, oy, ow, oh) in enumerate(windows)
        )
        if not inside:
            out.append((x, y, w, h))
    return out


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
