"""Image stacks, format ``flexinspect-stack/1`` (DESIGN.md, "Stack format").

A stack is a directory with ``stack.yaml`` and image files below it. It is what
``flexinspect simulate`` and ``flexinspect record`` write and what replay reads.

Replay answers a grab for a light state and a z:

1. a frame with exactly that light state at the recorded z nearest to the asked z,
   within ``z_tolerance_mm`` when ``stack.yaml`` gives it, else within half the z spacing
   around that frame (0.001 mm for a state recorded at one z);
2. else *superposition*: light transport is linear, so the image under several sources is
   ``black + sum_i (a_i / a_i_rec) * (B_i - black)``, clipped to ``saturation``, where
   ``B_i`` is a frame with only source ``i`` lit at the nearest z (same tolerance rule);
   a partial diffuser level blends the clear and the diffused frame of its layer;
3. else :class:`~flexinspect.errors.ReplayError` naming the state, the z and what the
   stack holds.

Rule 2 is also tried when the exact state is recorded but not near the asked z (an
extension of DESIGN.md: a stack recorded with ``--basis`` answers at the focused z by
superposition even for states recorded elsewhere); the error then names both.

Frames are decoded lazily and kept in a cache bounded in bytes, so a stack larger than
memory can be replayed. Before a frame is decoded its header is read
(:mod:`flexinspect.images`): more pixels than the limit (64 megapixels unless a station
file raises it), or a size or bit depth other than the first frame's, is an
:class:`~flexinspect.errors.InputError` naming the file.

A frame may be a crop (``roi_px: [x, y, w, h]``, written by ``record --crop windows``):
the frames of one light state and z that give ``roi_px`` are pieces of one grab, and
the grab is answered as a frame of the full frames' size with every piece pasted in
(zero elsewhere; only the pieces are decoded). A stack with crops needs one full frame
(the backlight sweep's), which gives that size. :meth:`Stack.answer` with
``check_windows`` refuses an answer from crops that do not hold every window the grab
is read in (a :class:`~flexinspect.errors.ReplayError` naming the frame and the window).

``stack.yaml`` is read by libyaml and validated; whatever is off (a validation error,
a key given twice, anchors, a non-finite number) is read again by the positioned
loader (:mod:`flexinspect.yamlio`), which refuses it with a line and column.

Each answer says how it was made (:class:`Answer`: ``exact``, ``nearest`` or
``superposed``). A stack opened ``strict`` answers only within ``z_tolerance_mm`` (0.001
mm when the stack gives none) of a frame of the state or of the single-source frames
that superpose it, never from a neighbouring z of a sweep. A stack whose frames are all
at one z replays on a stage whose travel is ``[z, z]``.
"""

from __future__ import annotations

import bisect
import os
import re
import stat
from collections import OrderedDict
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path
from types import TracebackType
from typing import Any, Literal

import numpy as np
import yaml
from pydantic import (
    BaseModel,
    ConfigDict,
    Field,
    NonNegativeInt,
    PositiveFloat,
    PositiveInt,
    ValidationError,
    model_validator,
)

from flexinspect.errors import InputError, ReplayError
from flexinspect.fsio import write_atomic
from flexinspect.images import (
    DEFAULT_MAX_IMAGE_PIXELS,
    ImageHeader,
    check_header,
    read_header,
    read_image,
    to_gray,
    write_image,
)
from flexinspect.lighting import quantise, superpose
from flexinspect.lightstate import LightState
from flexinspect.yamlio import (  # the rules of yamlio's loader, kept by the fast path
    _NOT_TEXT,
    Limits,
    Loc,
    Position,
    YamlDocument,
    load_yaml,
    validate,
)

__all__ = [  # read_image, to_gray and write_image live in flexinspect.images
    "FORMAT",
    "Answer",
    "FrameSpec",
    "Stack",
    "StackSpec",
    "StackWriter",
    "open_stack",
    "read_image",
    "stack_json_schema",
    "to_gray",
    "write_image",
    "write_stack",
]

FORMAT = "flexinspect-stack/1"
STACK_FILE = "stack.yaml"
IMAGE_SUFFIXES = (".png", ".tif", ".tiff", ".jpg", ".jpeg")
SINGLE_Z_TOLERANCE_MM = 0.001
#: Under ``--strict``, the tolerance of a stack that gives no ``z_tolerance_mm``.
STRICT_TOLERANCE_MM = 0.001
#: A frame at most this far from the asked z answers it exactly.
EXACT_Z_MM = 1e-6
_EPS = 1e-9
#: A window of a frame: x, y (its top-left corner), width and height in pixels.
Window = tuple[int, int, int, int]
DEFAULT_CACHE_BYTES = 512 * 1024 * 1024


# -- the stack.yaml schema ------------------------------------------------------------


class FrameSpec(BaseModel):
    """One recorded frame: its image file, the camera z and the light state."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    image: str = Field(description="Image path relative to the stack directory.")
    z_mm: float = Field(description="Camera position at which the frame was taken.")
    lights: LightState = Field(default_factory=LightState)
    roi_px: tuple[NonNegativeInt, NonNegativeInt, PositiveInt, PositiveInt] | None = Field(
        None,
        description="[x, y, w, h] of the full frame that this image holds (an extension "
        "of flexinspect-stack/1 written by record --crop windows): the image is that "
        "window only. The frames of one light state and z that give roi_px are pieces of "
        "one grab, which a replay pastes into a frame of the full frames' size (zero "
        "elsewhere). Default: the image is the full frame.",
    )


class TruthLeads(BaseModel):
    model_config = ConfigDict(extra="allow")

    count: int = Field(ge=0)
    pitch_mm: float | None = None


class TruthPart(BaseModel):
    model_config = ConfigDict(extra="allow")

    family: str
    bbox_px: tuple[int, int, int, int]
    focus_z_mm: float
    leads: TruthLeads | None = None


class Truth(BaseModel):
    """Ground truth for tests and benchmarks; the pipeline never reads it."""

    model_config = ConfigDict(extra="allow")

    parts: list[TruthPart] = Field(default_factory=list)


class StackSpec(BaseModel):
    """The contents of ``stack.yaml``."""

    model_config = ConfigDict(extra="forbid")

    format: str = Field(description=f"Always '{FORMAT}'.")
    pixel_size_mm: PositiveFloat = Field(description="Object-side size of one pixel.")
    black_level: float = Field(0.0, ge=0, description="Sensor offset in DN.")
    saturation: PositiveFloat = Field(255.0, description="Largest DN the sensor gives.")
    start_z_mm: float | None = Field(None, description="Where the replay stage starts.")
    travel_mm: tuple[float, float] | None = Field(
        None,
        description="The replay stage's travel (an extension of flexinspect-stack/1; "
        "default: the recorded z range). A recording keeps its station's travel here so "
        "that a search replays the moves it made.",
    )
    z_tolerance_mm: PositiveFloat | None = Field(
        None, description="How far from a recorded z a replay may answer."
    )
    frames: list[FrameSpec] = Field(min_length=1)
    truth: Truth | None = None

    @model_validator(mode="after")
    def _check(self) -> StackSpec:
        if self.format != FORMAT:
            raise ValueError(f"unknown stack format {self.format!r}; expected {FORMAT!r}")
        if self.travel_mm is not None and self.travel_mm[0] >= self.travel_mm[1]:
            raise ValueError(
                f"travel_mm: expected [low, high] with low < high (got {self.travel_mm})"
            )
        if self.saturation <= self.black_level:
            raise ValueError(
                f"saturation ({self.saturation}) must be above black_level ({self.black_level})"
            )
        if all(f.roi_px is not None for f in self.frames):
            raise ValueError(
                "every frame gives roi_px; expected at least one full frame (without "
                "roi_px), which gives the size the cropped frames are pasted into"
            )
        return self


def stack_json_schema() -> dict[str, Any]:
    """The JSON Schema of ``stack.yaml``, generated from :class:`StackSpec`."""
    schema = StackSpec.model_json_schema()
    schema["$id"] = "https://flexinspect.invalid/schema/stack-1.json"
    schema["title"] = "flexinspect-stack/1"
    return schema


class _ByteLRU:
    """A least-recently-used cache of arrays bounded by their total size in bytes."""

    def __init__(self, max_bytes: int) -> None:
        self.max_bytes = max_bytes
        self.nbytes = 0
        self._items: OrderedDict[int, np.ndarray] = OrderedDict()

    def get(self, key: int) -> np.ndarray | None:
        item = self._items.get(key)
        if item is not None:
            self._items.move_to_end(key)
        return item

    def put(self, key: int, value: np.ndarray) -> None:
        if value.nbytes > self.max_bytes:
            return
        self._items[key] = value
        self.nbytes += value.nbytes
        while self.nbytes > self.max_bytes:
            _, old = self._items.popitem(last=False)
            self.nbytes -= old.nbytes

    def __len__(self) -> int:
        return len(self._items)


# -- reading and replay ---------------------------------------------------------------


@dataclass(frozen=True)
class _Basis:
    z_mm: float
    index: int
    weight: float


@dataclass(frozen=True)
class Answer:
    """How the stack answered one grab.

    ``exact``: a frame of that light state at that z (within 1 nm); ``nearest``: a frame
    of that light state at the nearest recorded z within the tolerance; ``superposed``:
    composed from single-source frames. ``dz_mm`` is the largest distance between the
    asked z and a frame used.
    """

    kind: Literal["exact", "nearest", "superposed"]
    dz_mm: float
    frames: tuple[int, ...]
    #: The gain of each frame of a superposed answer (empty otherwise).
    gains: tuple[float, ...] = ()


class Stack:
    """A ``flexinspect-stack/1`` stack opened for replay. Use :func:`open_stack`."""

    def __init__(
        self,
        directory: Path,
        spec: StackSpec,
        doc: YamlDocument,
        *,
        cache_bytes: int = DEFAULT_CACHE_BYTES,
        max_image_pixels: int = DEFAULT_MAX_IMAGE_PIXELS,
        strict: bool = False,
    ) -> None:
        self.directory = directory
        self.spec = spec
        self.doc = doc
        self.frames = spec.frames
        self.max_image_pixels = max_image_pixels
        self.strict = strict
        self._root = directory.resolve()
        self._real_dirs: dict[Path, Path] = {}
        self._paths = [self._resolve_image(i, f) for i, f in enumerate(spec.frames)]
        self._cache = _ByteLRU(cache_bytes)
        self._headers: dict[int, ImageHeader] = {}
        self._first: tuple[int, ImageHeader] | None = None  # what every frame must match
        self.decodes = 0

        # Frames of one light state and z are one grab: one full frame, or the crops
        # (roi_px) of one grab, answered together (``_pieces``: first index -> all).
        by_state: dict[LightState, list[tuple[float, int]]] = {}
        self._pieces: dict[int, list[int]] = {}
        self._group_of: dict[int, int] = {}  # every crop -> the first frame of its grab
        for i, frame in enumerate(spec.frames):
            by_state.setdefault(frame.lights, []).append((frame.z_mm, i))
        for state, entries in by_state.items():
            entries.sort()
            groups: list[list[tuple[float, int]]] = []
            for entry in entries:
                if groups and abs(entry[0] - groups[-1][0][0]) <= _EPS:
                    groups[-1].append(entry)
                else:
                    groups.append([entry])
            for group in groups:
                self._check_group(state, [i for _, i in group])
            by_state[state] = [min(group, key=lambda e: e[1]) for group in groups]
        self._by_state = by_state
        self._full = next(i for i, f in enumerate(spec.frames) if f.roi_px is None)

        basis: dict[str, dict[float, _Basis]] = {}
        for i in sorted(i for entries in by_state.values() for _, i in entries):
            frame = spec.frames[i]
            single = frame.lights.single_source()
            if single is None:
                continue
            name, weight = single
            per_z = basis.setdefault(name, {})
            old = per_z.get(frame.z_mm)
            if old is None or weight > old.weight:  # the brightest recording of a source
                per_z[frame.z_mm] = _Basis(frame.z_mm, i, weight)
        self._basis = {
            name: sorted(per_z.values(), key=lambda b: b.z_mm) for name, per_z in basis.items()
        }

    def _check_group(self, state: LightState, indices: list[int]) -> None:
        """One grab: a full frame alone, or crops (roi_px) of distinct windows."""
        if len(indices) == 1:
            if self.frames[indices[0]].roi_px is not None:
                self._pieces[indices[0]] = indices
                self._group_of[indices[0]] = indices[0]
            return
        order = sorted(indices)
        first = order[0]
        rois: dict[tuple[int, int, int, int], int] = {}
        for i in order:
            roi = self.frames[i].roi_px
            whole = roi is None or self.frames[first].roi_px is None
            k = first if whole else rois.get(roi)  # type: ignore[arg-type]
            if k is not None and k != i:
                raise InputError(
                    f"{self.doc.where(('frames', i))}: frames[{i}] repeats frames[{k}]: "
                    f"both are {state.describe()} at z = {self.frames[i].z_mm:g} mm; "
                    "expected one frame per light state and z (or crops of distinct "
                    "windows, each with its roi_px)"
                )
            if roi is not None:
                rois[roi] = i
        self._pieces[first] = order
        self._group_of.update((i, first) for i in order)

    # -- facts ------------------------------------------------------------------------

    @property
    def path(self) -> Path:
        """The ``stack.yaml`` file."""
        return self.doc.path

    @property
    def pixel_size_mm(self) -> float:
        return self.spec.pixel_size_mm

    @property
    def black_level(self) -> float:
        return self.spec.black_level

    @property
    def saturation(self) -> float:
        return self.spec.saturation

    @property
    def truth(self) -> dict[str, Any] | None:
        return self.spec.truth.model_dump() if self.spec.truth is not None else None

    @property
    def states(self) -> list[LightState]:
        """The distinct light states recorded, in order of first appearance."""
        return list(self._by_state)

    @property
    def basis_sources(self) -> list[str]:
        """The basis sources with at least one single-source frame."""
        return list(self._basis)

    @property
    def n_layers(self) -> int:
        """The highest LED layer any frame lights."""
        return max((f.lights.n_layers_used for f in self.frames), default=0)

    @property
    def z_range(self) -> tuple[float, float]:
        zs = [f.z_mm for f in self.frames]
        return min(zs), max(zs)

    @property
    def single_z_mm(self) -> float | None:
        """The z of every frame when the stack holds frames at one z only, else None."""
        lo, hi = self.z_range
        return lo if hi - lo <= _EPS else None

    @property
    def travel_mm(self) -> tuple[float, float]:
        """The replay stage's travel: ``travel_mm`` when given, else the recorded range;
        ``[z, z]`` for a stack with frames at one z only (a stage that cannot move:
        nothing elsewhere could be answered)."""
        single = self.single_z_mm
        if single is not None:
            return (single, single)
        if self.spec.travel_mm is not None:
            return self.spec.travel_mm
        return self.z_range

    @property
    def start_z_mm(self) -> float:
        """Where a replay stage starts: ``start_z_mm``, else the first frame's z (the
        only z of a one-z stack)."""
        single = self.single_z_mm
        if single is not None:
            return single
        if self.spec.start_z_mm is not None:
            return self.spec.start_z_mm
        return self.frames[0].z_mm

    def z_values(self, state: LightState) -> list[float]:
        """The recorded z of ``state``, ascending (empty when not recorded)."""
        return [z for z, _ in self._by_state.get(state, [])]

    def z_spacing(self, state: LightState) -> float | None:
        """The median z step of ``state``'s frames (None for fewer than two)."""
        zs = self.z_values(state)
        if len(zs) < 2:
            return None
        return float(np.median(np.diff(zs)))

    @property
    def shape(self) -> tuple[int, int]:
        """(rows, columns) of the frames (reads the first frame's header when needed)."""
        if self._first is None:
            self.header(self._full)
        assert self._first is not None
        header = self._first[1]
        return (header.height, header.width)

    # -- frames -----------------------------------------------------------------------

    def _resolve_image(self, i: int, frame: FrameSpec) -> Path:
        # (the place is found only for a message: a document read by libyaml finds
        # positions by reading the file again)
        where = _Where(self.doc, ("frames", i, "image"))
        rel = Path(frame.image)
        if rel.is_absolute() or frame.image.startswith(("/", "\\")):
            raise InputError(
                f"{where}: frames[{i}].image: {frame.image!r} is absolute; expected a path "
                "relative to the stack directory"
            )
        if ".." in rel.parts:
            raise InputError(
                f"{where}: frames[{i}].image: {frame.image!r} goes through '..'; expected a "
                "path inside the stack directory"
            )
        path = self.directory / rel
        root = self._root
        try:
            real = self._real_path(rel)
        except FileNotFoundError:
            raise InputError(
                f"{where}: frames[{i}].image: {frame.image!r} does not exist in {self.directory}"
            ) from None
        except OSError as exc:
            raise InputError(f"{where}: frames[{i}].image: cannot resolve ({exc})") from None
        if not real.is_relative_to(root):
            raise InputError(
                f"{where}: frames[{i}].image: {frame.image!r} is a link to {real}, outside "
                "the stack directory"
            )
        if not real.is_file():
            raise InputError(f"{where}: frames[{i}].image: {frame.image!r} is not a file")
        return path

    def _real_path(self, rel: Path) -> Path:
        """``rel`` resolved (links followed), its directory resolved once per stack: a
        recording names a thousand files in one directory."""
        folder = self._real_dirs.get(rel.parent)
        if folder is None:
            folder = (self.directory / rel.parent).resolve(strict=True)
            self._real_dirs[rel.parent] = folder
        path = folder / rel.name
        if stat.S_ISLNK(os.lstat(path).st_mode):
            return path.resolve(strict=True)
        return path

    def header(self, index: int) -> ImageHeader:
        """The header of frame ``index``, checked against the pixel limit and against
        the first full frame read (same size, same bit depth; a crop: the size of its
        ``roi_px``, inside the full frame), before anything is decoded."""
        header = self._headers.get(index)
        if header is not None:
            return header
        path = self._paths[index]
        try:
            header = read_header(path)
            check_header(path, header, max_pixels=self.max_image_pixels)
        except InputError as exc:
            raise InputError(f"{exc} (frames[{index}] of {self.path})") from None
        roi = self.frames[index].roi_px
        if self._first is None and roi is None:
            self._first = (index, header)
        elif self._first is None:
            self.header(self._full)
        assert self._first is not None
        k, first = self._first
        size, first_size = (header.width, header.height), (first.width, first.height)
        if roi is not None:
            x, y, w, h = roi
            if size != (w, h):
                raise InputError(
                    f"{path}: frames[{index}] is {size[0]} x {size[1]} px but its roi_px "
                    f"{list(roi)} is {w} x {h} px; expected the image of its window"
                )
            if x + w > first.width or y + h > first.height:
                raise InputError(
                    f"{self.doc.where(('frames', index, 'roi_px'))}: frames[{index}].roi_px "
                    f"{list(roi)} reaches beyond the {first.width} x {first.height} px of "
                    f"the full frames (frames[{k}]); expected a window inside them"
                )
        elif size != first_size:
            raise InputError(
                f"{path}: frames[{index}] is {size[0]} x {size[1]} px but frames[{k}] "
                f"is {first_size[0]} x {first_size[1]} px; expected every frame of "
                f"{self.path} to have the same size"
            )
        if header.depth_class != first.depth_class:
            raise InputError(
                f"{path}: frames[{index}] is {header.depth_class}-bit but frames[{k}] "
                f"is {first.depth_class}-bit; expected every frame of {self.path} to "
                "have the same bit depth"
            )
        self._headers[index] = header
        return header

    def _decode(self, index: int) -> np.ndarray:
        header = self.header(index)
        try:
            image = read_image(self._paths[index], max_pixels=self.max_image_pixels, header=header)
        except InputError as exc:
            raise InputError(f"{exc} (frames[{index}] of {self.path})") from None
        self.decodes += 1
        return image

    def image(self, index: int) -> np.ndarray:
        """The decoded frame ``index`` (read-only; cached). A crop (``roi_px``) comes
        as the grab it is part of: every crop of its light state and z pasted into a
        frame of the full size, zero elsewhere; only the crops are decoded."""
        pieces = self._pieces.get(index)
        if pieces is None and index in self._group_of:
            index = self._group_of[index]
            pieces = self._pieces[index]
        cached = self._cache.get(index)
        if cached is not None:
            return cached
        if pieces is None:
            image = self._decode(index)
        else:
            crops = [self._decode(i) for i in pieces]
            image = np.zeros(self.shape, dtype=crops[0].dtype)
            for i, crop in zip(pieces, crops, strict=True):
                x, y, w, h = self.frames[i].roi_px  # type: ignore[misc]
                image[y : y + h, x : x + w] = crop
        image.setflags(write=False)
        self._cache.put(index, image)
        return image

    def crop_windows(self) -> list[Window]:
        """Every distinct ``roi_px`` of the stack (empty: no frame is a crop)."""
        return list(dict.fromkeys(f.roi_px for f in self.frames if f.roi_px is not None))

    def rois(self, index: int) -> list[tuple[int, int, int, int]] | None:
        """The windows the grab of frame ``index`` holds, or None for a full frame."""
        pieces = self._pieces.get(index)
        if pieces is None:
            return None
        return [roi for roi in (self.frames[i].roi_px for i in pieces) if roi is not None]

    def check_headers(self) -> None:
        """Read every frame's header (nothing is decoded): every file a PNG, TIFF or
        JPEG within the pixel limit, all of one size and bit depth."""
        for i in range(len(self.frames)):
            self.header(i)

    def verify(self) -> None:
        """Decode every frame once: every image readable and of one size and depth."""
        self.check_headers()
        for i in range(len(self.frames)):
            self.image(i)

    # -- replay -----------------------------------------------------------------------

    def _nearest(self, zs: list[float], z_mm: float) -> int:
        k = bisect.bisect_left(zs, z_mm)
        if k == 0:
            return 0
        if k == len(zs):
            return len(zs) - 1
        return k if zs[k] - z_mm < z_mm - zs[k - 1] else k - 1

    def _tolerance(self, zs: list[float], k: int) -> float:
        if self.spec.z_tolerance_mm is not None:
            return self.spec.z_tolerance_mm
        if self.strict:
            return STRICT_TOLERANCE_MM
        if len(zs) == 1:
            return SINGLE_Z_TOLERANCE_MM
        gaps = []
        if k > 0:
            gaps.append(zs[k] - zs[k - 1])
        if k < len(zs) - 1:
            gaps.append(zs[k + 1] - zs[k])
        return max(gaps) / 2

    def _match_z(self, zs: list[float], z_mm: float) -> int | None:
        k = self._nearest(zs, z_mm)
        if abs(zs[k] - z_mm) <= self._tolerance(zs, k) + _EPS:
            return k
        return None

    def lookup(self, state: LightState, z_mm: float) -> int | None:
        """Index of the frame with exactly ``state`` nearest ``z_mm`` within tolerance."""
        entries = self._by_state.get(state)
        if not entries:
            return None
        k = self._match_z([z for z, _ in entries], z_mm)
        return None if k is None else entries[k][1]

    def superposition_plan(self, state: LightState, z_mm: float) -> list[tuple[int, float]] | None:
        """``[(frame index, gain)]`` composing ``state`` at ``z_mm``, or None."""
        plan = []
        for source, weight in state.source_weights().items():
            entries = self._basis.get(source)
            if not entries:
                return None
            k = self._match_z([b.z_mm for b in entries], z_mm)
            if k is None:
                return None
            plan.append((entries[k].index, weight / entries[k].weight))
        return plan or None

    def render(self, state: LightState, z_mm: float) -> np.ndarray:
        """The image under ``state`` at ``z_mm`` (DESIGN.md replay rules 1-3)."""
        return self.answer(state, z_mm)[0]

    def answer(
        self,
        state: LightState,
        z_mm: float,
        *,
        windows: Sequence[Window] | None = None,
        check_windows: bool = False,
    ) -> tuple[np.ndarray, Answer]:
        """The image under ``state`` at ``z_mm`` and how it was answered.

        Raises :class:`ReplayError` naming the state, the z and what the stack holds
        when neither a frame of the state nor superposition answers within the
        tolerance (under :attr:`strict`, ``z_tolerance_mm`` or else 0.001 mm). With
        ``check_windows``, an answer from crops (``roi_px``) must hold every one of
        ``windows`` (:meth:`check_windows`), before anything is decoded.
        """
        found = self.locate(state, z_mm)
        if check_windows:
            self.check_windows(found, windows, state, z_mm)
        return self.compose(found), found

    def locate(self, state: LightState, z_mm: float) -> Answer:
        """Which frames answer ``state`` at ``z_mm`` (nothing is decoded); see
        :meth:`answer`."""
        index = self.lookup(state, z_mm)
        if index is not None:
            dz = abs(self.frames[index].z_mm - z_mm)
            kind: Literal["exact", "nearest"] = "exact" if dz <= EXACT_Z_MM else "nearest"
            return Answer(kind, dz, (index,))
        plan = self.superposition_plan(state, z_mm)
        if plan is not None:
            dz = max(abs(self.frames[i].z_mm - z_mm) for i, _ in plan)
            return Answer("superposed", dz, tuple(i for i, _ in plan), tuple(g for _, g in plan))
        raise ReplayError(self._miss_message(state, z_mm))

    def compose(self, found: Answer) -> np.ndarray:
        """The image of an answer :meth:`locate` gave."""
        if found.kind == "superposed":
            return self.superpose(list(zip(found.frames, found.gains, strict=True)))
        return self.image(found.frames[0])

    def check_windows(
        self, found: Answer, windows: Sequence[Window] | None, state: LightState, z_mm: float
    ) -> None:
        """Refuse an answer from crops that do not hold every one of ``windows`` (the
        windows the grab will be read in; None: not known, so no crop can answer).

        Raises
        ------
        ReplayError
            Naming the frame, its windows and the first window outside them.
        """
        for index in found.frames:
            rois = self.rois(index)
            if rois is None:
                continue
            where = (
                f"{self.path}: the grab of {state.describe()} at z = {z_mm:g} mm is "
                f"answered by frames[{index}], which holds only the windows "
                f"{', '.join(str(list(r)) for r in rois)} (roi_px: a recording with "
                "--crop windows)"
            )
            if windows is None:
                raise ReplayError(
                    f"{where}, and the windows the grab is read in are not known (the "
                    "parts were not segmented yet); expected full frames there"
                )
            for window in windows:
                if not covered(window, rois):
                    raise ReplayError(
                        f"{where}; the grab needs the window {list(window)}, which lies "
                        "outside them (the recording segmented other windows: other "
                        "recipes, or a stack of another scene)"
                    )

    def _tolerance_origin(self) -> str:
        if self.spec.z_tolerance_mm is not None:
            return "the stack's z_tolerance_mm"
        if self.strict:
            return "--strict, the stack gives no z_tolerance_mm"
        return "half the z spacing"

    def superpose(self, plan: list[tuple[int, float]]) -> np.ndarray:
        """``black + sum gain_i * (B_i - black)``, clipped to [0, saturation] and rounded
        to the frames' type (the rule of :func:`flexinspect.lighting.superpose`)."""
        frames = [(self.image(index), gain) for index, gain in plan]
        acc = superpose(frames, float(self.black_level), float(self.saturation))
        return quantise(acc, frames[0][0].dtype)

    def _miss_message(self, state: LightState, z_mm: float) -> str:
        strict = "--strict: " if self.strict else ""
        head = f"{self.path}: {strict}no frame for {state.describe()} at z = {z_mm:g} mm"
        zs = self.z_values(state)
        if zs:
            k = self._nearest(zs, z_mm)
            head += (
                f" (the nearest recorded z of that state is {zs[k]:g} mm, "
                f"{abs(zs[k] - z_mm):.4g} mm away; tolerance {self._tolerance(zs, k):g} mm: "
                f"{self._tolerance_origin()})"
            )
        missing = [
            source
            for source in state.source_weights()
            if not self._basis.get(source)
            or self._match_z([b.z_mm for b in self._basis[source]], z_mm) is None
        ]
        if missing:
            head += (
                "; superposition lacks single-source frames of "
                + ", ".join(missing)
                + " near that z"
            )
        held = "; ".join(
            f"{s.describe()} at {_z_summary(self.z_values(s))}" for s in self.states[:8]
        )
        more = f" and {len(self.states) - 8} more states" if len(self.states) > 8 else ""
        return f"{head}; the stack holds {held}{more}"


class _Where:
    """A document's ``file:line:col`` of a place, found when it is formatted."""

    def __init__(self, doc: YamlDocument, loc: Loc) -> None:
        self.doc, self.loc = doc, loc

    def __str__(self) -> str:
        return self.doc.where(self.loc)


def covered(window: Window, rois: Sequence[Window]) -> bool:
    """Whether the crops ``rois`` together cover every pixel of ``window``."""
    x, y, w, h = window
    if w <= 0 or h <= 0:
        return True
    left = np.ones((h, w), dtype=bool)
    for rx, ry, rw, rh in rois:
        x0, y0 = max(rx - x, 0), max(ry - y, 0)
        x1, y1 = min(rx + rw - x, w), min(ry + rh - y, h)
        if x0 < x1 and y0 < y1:
            left[y0:y1, x0:x1] = False
    return not left.any()


def _z_summary(zs: list[float]) -> str:
    if not zs:
        return "no z"
    if len(zs) == 1:
        return f"z = {zs[0]:g} mm"
    return f"{len(zs)} z from {zs[0]:g} to {zs[-1]:g} mm"


def open_stack(
    path: str | Path,
    *,
    cache_bytes: int = DEFAULT_CACHE_BYTES,
    max_image_pixels: int = DEFAULT_MAX_IMAGE_PIXELS,
    strict: bool = False,
) -> Stack:
    """Open a stack directory (or its ``stack.yaml``) for replay.

    Every image path is checked (relative, inside the directory, existing) and every
    (light state, z) must be unique; images are decoded only when asked for, each after
    its header is checked (at most ``max_image_pixels``; the size and bit depth of the
    first frame read). With ``strict``, a grab is answered only within the stack's
    ``z_tolerance_mm`` (0.001 mm when it gives none) of a recorded frame of its light
    state, or of the single-source frames that superpose it.

    Raises
    ------
    InputError
        With one line naming the file, the place and what was expected.
    """
    path = Path(path)
    if path.is_dir():
        directory, yaml_path = path, path / STACK_FILE
    elif path.name == STACK_FILE or path.suffix in (".yaml", ".yml"):
        directory, yaml_path = path.parent, path
    else:
        directory, yaml_path = path, path / STACK_FILE
    if not directory.exists():
        raise InputError(f"{directory}: no such stack directory")
    if not yaml_path.is_file():
        raise InputError(f"{directory}: not a stack: {STACK_FILE} is missing")
    fast = _load_fast(yaml_path)
    if fast is not None:
        spec, doc = fast
    else:
        doc = load_yaml(yaml_path, what="stack file")
        if isinstance(doc.data, dict) and doc.data.get("format") not in (None, FORMAT):
            raise InputError(
                f"{doc.where(('format',))}: format: unknown stack format "
                f"{doc.data.get('format')!r}; expected {FORMAT!r}"
            )
        spec = validate(doc, StackSpec)
    return Stack(
        directory,
        spec,
        doc,
        cache_bytes=cache_bytes,
        max_image_pixels=max_image_pixels,
        strict=strict,
    )


# -- reading stack.yaml fast ----------------------------------------------------------

#: What sends a stack file to the positioned loader at once: anchors, aliases, tags and
#: merge keys (whose limits and rules it enforces).
_NOT_PLAIN = re.compile(r"[&*!]|<<")


#: A text that reads as a number (what :func:`flexinspect.yamlio.validate` checks where
#: the model expects one); anywhere in a stack file it sends it to the slow path.
_NUMBER_LIKE = re.compile(
    r"[-+]?(\d[\d_]*\.?\d*|\.\d+)([eE][-+]?\d+)?|[-+]?(nan|inf|infinity)", re.IGNORECASE
)
_PLAIN_INT = re.compile(r"[-+]?(0|[1-9][0-9]*)")
_PLAIN_FLOAT = re.compile(r"[-+]?(\.[0-9]+|[0-9]+(\.[0-9]*)?)([eE][-+]?[0-9]+)?")
_TAG = "tag:yaml.org,2002:"


class _Slow(Exception):
    """Something the fast path leaves to the positioned loader."""


class _Plain:
    """Plain data from the nodes libyaml composed, for what a recording writes: mappings
    with text keys (none twice), sequences, texts, decimal integers, finite decimal
    floats and nulls. Anything else (booleans, other number spellings, merge keys, a
    text that reads as a number, more nodes or depth than the limits) is :class:`_Slow`:
    the positioned loader reads it, refuses it with its place or reads it its way."""

    def __init__(self, limits: Limits) -> None:
        self.limits = limits
        self.nodes = 0

    def data(self, node: yaml.Node, depth: int = 0) -> Any:
        self.nodes += 1
        if self.nodes > self.limits.max_nodes or depth > self.limits.max_depth:
            raise _Slow
        if isinstance(node, yaml.ScalarNode):
            value, tag = node.value, node.tag
            if tag == _TAG + "str":
                if _NUMBER_LIKE.fullmatch(value.strip()):
                    raise _Slow
                return value
            if tag == _TAG + "int" and _PLAIN_INT.fullmatch(value):
                return int(value)
            if tag == _TAG + "float" and _PLAIN_FLOAT.fullmatch(value):
                return float(value)
            if tag == _TAG + "null":
                return None
            raise _Slow
        if isinstance(node, yaml.SequenceNode) and node.tag == _TAG + "seq":
            return [self.data(item, depth + 1) for item in node.value]
        if isinstance(node, yaml.MappingNode) and node.tag == _TAG + "map":
            out: dict[str, Any] = {}
            for key, item in node.value:
                if not isinstance(key, yaml.ScalarNode) or key.tag != _TAG + "str":
                    raise _Slow
                if key.value in out:
                    raise _Slow  # a key given twice: the positioned loader names both lines
                out[key.value] = self.data(item, depth + 1)
            return out
        raise _Slow


class _LazyPositions(YamlDocument):
    """A document read by libyaml: positions are found (by the positioned loader) only
    when an error message asks for one."""

    def __init__(self, path: Path, data: Any) -> None:
        super().__init__(path=path, data=data, positions={})
        self._loaded = False

    def _load(self) -> None:
        if not self._loaded:
            self._loaded = True
            try:
                doc = load_yaml(self.path, what="stack file")
            except InputError:
                return  # the file changed since: messages name the file, not the line
            self.positions, self.values = doc.positions, doc.values

    def position(self, loc: Loc) -> Position | None:
        self._load()
        return super().position(loc)

    def where_value(self, loc: Loc) -> str:
        self._load()
        return super().where_value(loc)


def _load_fast(path: Path) -> tuple[StackSpec, YamlDocument] | None:
    """``stack.yaml`` parsed by libyaml (``yaml.CSafeLoader``) and validated, or None
    whenever anything is off (then the positioned loader reads it again, to refuse it
    with a line and column, or to read what libyaml cannot).

    A stack lists every frame: the positioned loader, in pure Python, takes several
    times as long for a recording of a thousand frames (and PyYAML's constructor, in
    Python too, most of libyaml's time: :class:`_Plain` builds the data instead). What
    the positioned loader checks is kept: the size limit and the text rules, a key
    given twice, non-finite numbers and texts read as numbers, the node and depth
    limits; anchors, aliases, tags and merge keys go to it directly.
    """
    if not getattr(yaml, "__with_libyaml__", False):
        return None
    limits = Limits.for_kind("stack file")
    try:
        if path.stat().st_size > limits.max_bytes:
            return None
        text = path.read_bytes().decode("utf-8")
    except (OSError, UnicodeDecodeError):
        return None
    if _NOT_PLAIN.search(text) or _NOT_TEXT.search(text):
        return None
    loader = yaml.CSafeLoader(text)
    try:
        node = loader.get_single_node()
        data = _Plain(limits).data(node) if node is not None else None
    except (_Slow, yaml.YAMLError, ValueError, TypeError, RecursionError):
        return None
    finally:
        loader.dispose()
    if not isinstance(data, dict):
        return None
    try:
        return StackSpec.model_validate(data), _LazyPositions(path, data)
    except ValidationError:
        return None


# -- writing --------------------------------------------------------------------------


class StackWriter:
    """Write a stack frame by frame; ``stack.yaml`` is written atomically at the end.

    Examples
    --------
    >>> import numpy as np, tempfile
    >>> from flexinspect.lightstate import LightState
    >>> d = tempfile.mkdtemp()
    >>> with StackWriter(d, pixel_size_mm=0.05) as w:
    ...     _ = w.add(np.zeros((4, 6), np.uint8), 0.0, LightState(backlight=100))
    >>> open_stack(d).shape
    (4, 6)
    """

    def __init__(
        self,
        directory: str | Path,
        *,
        pixel_size_mm: float,
        black_level: float = 0.0,
        saturation: float = 255.0,
        start_z_mm: float | None = None,
        z_tolerance_mm: float | None = None,
        travel_mm: tuple[float, float] | None = None,
        overwrite: bool = False,
        frame_dir: str = "frames",
        smallest: bool = False,
    ) -> None:
        self.directory = Path(directory)
        #: Write every image as small as the format allows (:func:`write_image`).
        self.smallest = smallest
        #: (rows, columns) of the full frames, once one is written.
        self.shape: tuple[int, int] | None = None
        if (self.directory / STACK_FILE).exists() and not overwrite:
            raise InputError(
                f"{self.directory}: a stack is already there; choose another --out or "
                "remove it first"
            )
        if self.directory.exists() and not self.directory.is_dir():
            raise InputError(f"{self.directory}: exists and is not a directory")
        (self.directory / frame_dir).mkdir(parents=True, exist_ok=True)
        self._frame_dir = frame_dir
        self._header: dict[str, Any] = {
            "format": FORMAT,
            "pixel_size_mm": float(pixel_size_mm),
            "black_level": float(black_level),
            "saturation": float(saturation),
        }
        if start_z_mm is not None:
            self._header["start_z_mm"] = float(start_z_mm)
        if travel_mm is not None:
            self._header["travel_mm"] = [float(travel_mm[0]), float(travel_mm[1])]
        if z_tolerance_mm is not None:
            self._header["z_tolerance_mm"] = float(z_tolerance_mm)
        self.frames: list[dict[str, Any]] = []
        self._truth: dict[str, Any] | None = None
        self._seen: set[tuple[LightState, float, tuple[int, int, int, int] | None]] = set()
        self.closed = False

    def add(
        self,
        image: np.ndarray,
        z_mm: float,
        lights: LightState,
        *,
        roi_px: tuple[int, int, int, int] | None = None,
    ) -> str:
        """Write one frame; returns its path relative to the stack directory.

        With ``roi_px`` (x, y, w, h), ``image`` is that window of a grab (a crop: one
        of several of the same light state and z, each of its own window). A second
        frame for the same light state, z and window replaces nothing: it is refused.
        """
        key = (lights, round(float(z_mm), 9), roi_px)
        if key in self._seen:
            raise ValueError(f"a frame for {lights.describe()} at z = {z_mm:g} mm is already in")
        if roi_px is not None and image.shape != (roi_px[3], roi_px[2]):
            raise ValueError(f"a crop of {image.shape[::-1]} px for roi_px {list(roi_px)}")
        rel = f"{self._frame_dir}/{len(self.frames):04d}.png"
        write_image(self.directory / rel, image, smallest=self.smallest)
        self._seen.add(key)
        frame: dict[str, Any] = {"image": rel, "z_mm": float(z_mm), "lights": lights.to_dict()}
        if roi_px is not None:
            frame["roi_px"] = [int(v) for v in roi_px]
        elif self.shape is None:
            self.shape = (int(image.shape[0]), int(image.shape[1]))
        self.frames.append(frame)
        return rel

    def read_back(self, indices: Sequence[int]) -> np.ndarray:
        """The grab that frames ``indices`` were written for, read back from the files:
        a full frame, or its crops pasted into a frame of the full frames' size (zero
        elsewhere), as a replay answers it."""
        images = [read_image(self.directory / self.frames[i]["image"]) for i in indices]
        if len(indices) == 1 and "roi_px" not in self.frames[indices[0]]:
            return images[0]
        if self.shape is None:
            raise ValueError("crops need a full frame before them: it gives their size")
        out = np.zeros(self.shape, dtype=images[0].dtype)
        for i, crop in zip(indices, images, strict=True):
            x, y, w, h = self.frames[i]["roi_px"]
            out[y : y + h, x : x + w] = crop
        return out

    def set_truth(self, truth: dict[str, Any] | None) -> None:
        self._truth = truth

    def close(self) -> Path:
        """Write ``stack.yaml`` (temporary file, then rename) and return its path."""
        if not self.frames:
            raise ValueError("a stack needs at least one frame")
        data = dict(self._header)
        data["frames"] = self.frames
        if self._truth is not None:
            data["truth"] = _plain(self._truth)
        target = self.directory / STACK_FILE
        text = yaml.safe_dump(data, sort_keys=False, default_flow_style=None)
        write_atomic(target, text, what="the stack")
        self.closed = True
        return target

    def __enter__(self) -> StackWriter:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        if exc_type is None and not self.closed:
            self.close()


def write_stack(
    directory: str | Path,
    frames: Iterable[tuple[np.ndarray, float, LightState]],
    **header: Any,
) -> Path:
    """Write a whole stack from ``(image, z_mm, lights)`` triples; see StackWriter."""
    truth = header.pop("truth", None)
    with StackWriter(directory, **header) as writer:
        for image, z_mm, lights in frames:
            writer.add(image, z_mm, lights)
        writer.set_truth(truth)
    return Path(directory) / STACK_FILE


def _plain(value: Any) -> Any:
    """Numpy scalars, tuples and arrays as plain YAML-safe Python data."""
    if isinstance(value, dict):
        return {str(k): _plain(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_plain(v) for v in value]
    if isinstance(value, np.ndarray):
        return _plain(value.tolist())
    if isinstance(value, np.generic):
        return value.item()
    return value
