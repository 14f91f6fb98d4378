"""The tray plan: a backlight sweep that finds every part sharp, and frames shared by many
windows.

The camera sees the whole field and the lights are global, so one grab serves every
window whose part is in focus where it was taken. The procedure
(:mod:`flexinspect.procedure`) plans a tray in three moves, and this module holds the
parts that are not the Fig. 10 steps themselves:

1. **Backlight sweep** (:func:`backlight_sweep`). A silhouette taken far from a part's
   height is blurred: the thin leads of a SOIC fade out of it and the part matches no
   recipe (issue 9: on a station with a shallow depth of field, 3 of 4 good SOIC-8 parts
   at 1.5 mm of defocus). The sweep grabs the backlight at coarse steps from where the
   stage is, up and then down, until the outline sharpness of every object seen so far
   has passed its peak (or the travel ends); one grab serves every object. Each part is
   then taken from the frame where its own outline is sharpest (:func:`choose_parts`),
   and the sharpness curve of any window over the sweep gives the height the window is
   sharp at (:meth:`Sweep.height_of`), where its autofocus starts.
2. **Focus groups** (:func:`focus_groups`): windows focused under the same light state
   and measure whose heights lie close together are focused by one search whose every
   grab is measured in every window of the group
   (:func:`flexinspect.focusing.focus_group`).
3. **Light groups**: windows that one z serves (each at least
   :data:`MIN_RELATIVE_SHARPNESS` of its own peak sharpness there) share the frames of
   the illumination step, which a :class:`FrameCache` keyed by light state hands to the
   search of every chip of the group.

Nothing here knows a backend: the sweep runs over ``move(z) -> z`` and ``grab() ->
frame`` callables.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np

from flexinspect.lightstate import LightState
from flexinspect.vision.autofocus import parabolic_peak
from flexinspect.vision.focus import tenengrad
from flexinspect.vision.segment import Blob, Segmentation, reading_order

Window = tuple[int, int, int, int]

__all__ = [
    "MIN_RELATIVE_SHARPNESS",
    "FrameCache",
    "Sweep",
    "SweepFrame",
    "backlight_sweep",
    "choose_parts",
    "cluster_heights",
]

#: A window is served by a z where its focus measure is at least this share of its peak
#: (its own curve, interpolated): the light groups' criterion.
MIN_RELATIVE_SHARPNESS = 0.9
#: A sweep keeps going in a direction while some object's outline sharpness at the last
#: frame that way exceeds the one before by more than this share (a flat or noisy curve
#: does not drive the sweep over the whole travel).
RISE = 0.02
#: Two objects of different frames are one part when their boxes overlap by more than
#: this share of the smaller box.
SAME_PART_OVERLAP = 0.2


@dataclass
class SweepFrame:
    """One backlight frame of the sweep: where it was taken and what it segmented to."""

    z_mm: float
    image: np.ndarray = field(repr=False)
    segmentation: Segmentation = field(repr=False)


def outline_sharpness(image: np.ndarray, window: Window) -> float:
    """How sharp the outlines in ``window`` are: the Tenengrad (mean squared Sobel
    gradient) of the backlight frame there. A silhouette's edge spreads as it defocuses,
    and the squared gradient falls with it."""
    return float(tenengrad(image, window))


@dataclass
class Sweep:
    """The frames of a backlight sweep, in the order grabbed."""

    frames: list[SweepFrame]
    step_mm: float
    #: why the sweep stopped (``bracketed``, ``travel``, ``budget``, ``one z``)
    stopped: str = "bracketed"
    _curves: dict[Window, list[float]] = field(default_factory=dict, repr=False)

    @property
    def z_mm(self) -> list[float]:
        """The z of each frame, in the order grabbed."""
        return [f.z_mm for f in self.frames]

    def curve(self, window: Window) -> list[float]:
        """The outline sharpness of ``window`` in every frame (in the order grabbed)."""
        x, y, w, h = (int(v) for v in window)
        key = (x, y, w, h)
        cached = self._curves.get(key)
        if cached is None or len(cached) < len(self.frames):
            start = 0 if cached is None else len(cached)
            values = list(cached or [])
            values += [outline_sharpness(f.image, key) for f in self.frames[start:]]
            self._curves[key] = values
            cached = values
        return cached

    def best_frame(self, window: Window) -> int:
        """The frame where ``window`` is sharpest."""
        values = self.curve(window)
        return int(np.argmax(values))

    def height_of(self, window: Window) -> float | None:
        """The z where ``window``'s outlines are sharpest: the vertex of the parabola
        through the best frame and its neighbours in z (eq. 16 of the paper, on the log
        of the sharpness, which is a parabola for a Gaussian-shaped curve); the best
        frame's z at the end of the sweep. None when the curve is flat (nothing there
        sharpens)."""
        values = self.curve(window)
        order = sorted(range(len(values)), key=lambda i: self.frames[i].z_mm)
        zs = [self.frames[i].z_mm for i in order]
        fs = [values[i] for i in order]
        if not fs or max(fs) <= 0 or max(fs) - min(fs) <= 1e-12 * max(fs):
            return None
        k = int(np.argmax(fs))
        if 0 < k < len(fs) - 1 and min(fs[k - 1], fs[k + 1]) > 0:
            logs = [math.log(v) for v in fs[k - 1 : k + 2]]
            return float(parabolic_peak(zs[k - 1], logs[0], zs[k], logs[1], zs[k + 1], logs[2]))
        return float(zs[k])

    def release(self) -> None:
        """Drop the frames' pixels (the plan keeps only what it chose)."""
        for f in self.frames:
            f.image = np.empty((0, 0), dtype=f.image.dtype)
        self._curves.clear()


def _regions(frames: Sequence[SweepFrame]) -> list[Window]:
    """The windows of every object seen so far (one per box, duplicates dropped)."""
    seen: dict[Window, None] = {}
    for f in frames:
        for b in f.segmentation.blobs:
            seen.setdefault(b.window_px, None)
    return list(seen)


def _rising(sweep: Sweep, region: Window, toward: int) -> bool:
    """Whether ``region``'s sharpness still rises at the end of the sampled z toward
    ``toward`` (+1 up, -1 down): its best frame is the last one that way and beats the
    one before by more than :data:`RISE` (with one frame only: always)."""
    values = sweep.curve(region)
    order = sorted(range(len(values)), key=lambda i: sweep.frames[i].z_mm * toward)
    edge, before = order[-1], order[-2] if len(order) > 1 else None
    if int(np.argmax(values)) != edge:
        return False
    if before is None:
        return True
    return values[edge] > values[before] * (1.0 + RISE)


def backlight_sweep(
    move: Callable[[float], float],
    grab: Callable[[], np.ndarray],
    segment: Callable[[np.ndarray], Segmentation],
    *,
    start_mm: float,
    travel_mm: tuple[float, float],
    step_mm: float,
    z_choices: Sequence[float] | None = None,
    max_frames: int | None = None,
) -> Sweep:
    """Grab the backlight from ``start_mm`` up, then down, at ``step_mm``, until every
    object's outline has passed its sharpest.

    Parameters
    ----------
    move, grab
        ``move(z)`` moves the stage (the backlight is on) and returns where it is;
        ``grab()`` returns a frame there.
    segment
        The segmentation of one frame (the recipe's threshold, areas, margin).
    start_mm, travel_mm
        Where the stage is, and its travel: the sweep stays inside it and samples its
        ends when a step would pass them.
    step_mm
        The coarse step. A part between two frames is at most ``step_mm / 2`` from one of
        them: the step must keep that blur small enough to match a silhouette.
    z_choices
        The only z at which the station can answer the backlight (a replayed stack): the
        sweep samples those nearest to its steps; one z means one frame.
    max_frames
        The budget (default: one frame per step over the travel, plus its ends).

    Returns
    -------
    Sweep
        The frames in the order grabbed (the first at ``start_mm``) and why it stopped.

    The first frame is taken where the stage is. Then, while the sharpness of some
    object's window (every object of every frame so far) is highest at the top frame
    and still rising there (:data:`RISE`), a frame one step above the top; then the same
    downward. An object sharpest inside the sampled range is bracketed: the parabola
    through its best frame and neighbours gives its height (:meth:`Sweep.height_of`).
    """
    lo, hi = float(travel_mm[0]), float(travel_mm[1])
    if not step_mm > 0:
        raise ValueError(f"step_mm: must be > 0 (got {step_mm!r})")
    choices = None
    if z_choices is not None:
        choices = sorted({float(z) for z in z_choices if lo - 1e-9 <= float(z) <= hi + 1e-9})
        if not choices:
            choices = None
    if max_frames is None:
        max_frames = math.floor((hi - lo) / step_mm) + 3
    frames: list[SweepFrame] = []

    def take(z: float) -> None:
        actual = move(z)
        image = grab()
        frames.append(SweepFrame(float(actual), image, segment(image)))

    def next_z(toward: int) -> float | None:
        sampled = [f.z_mm for f in frames]
        edge = max(sampled) if toward > 0 else min(sampled)
        if choices is not None:
            ahead = [z for z in choices if (z - edge) * toward > 1e-9]
            if not ahead:
                return None
            target = edge + toward * step_mm
            # the nearest recorded z to the step, but never one already sampled
            return min(ahead, key=lambda z: abs(z - target))
        target = edge + toward * step_mm
        limit = hi if toward > 0 else lo
        if (limit - edge) * toward <= 1e-9:
            return None
        if (target - limit) * toward > 0:
            target = limit
        return target

    start = min(max(float(start_mm), lo), hi)
    if choices is not None:
        start = min(choices, key=lambda z: abs(z - start))
    take(start)
    sweep = Sweep(frames, float(step_mm))
    if choices is not None and len(choices) == 1:
        sweep.stopped = "one z"
        return sweep
    if hi - lo <= 1e-9:
        sweep.stopped = "one z"
        return sweep
    stopped = "bracketed"
    for toward in (1, -1):
        while True:
            regions = _regions(frames)
            # nothing seen yet: look on over the whole travel for something
            if regions and not any(_rising(sweep, r, toward) for r in regions):
                break
            if len(frames) >= max_frames:
                stopped = "budget"
                break
            z = next_z(toward)
            if z is None:
                # an end of the travel with an outline still sharpening toward it (one
                # frame only says nothing of a rise)
                if len(frames) > 1 and any(_rising(sweep, r, toward) for r in regions):
                    stopped = "travel"
                break
            take(z)
    sweep.stopped = stopped
    return sweep


@dataclass(frozen=True)
class Part:
    """One part of the tray: the blob taken from the frame where it is sharpest."""

    blob: Blob
    frame: int
    #: the blob's outline sharpness in its frame over the best of any frame (1: its
    #: frame is the one where its window is sharpest)
    score: float


def _overlap(a: Window, b: Window) -> float:
    """The overlap of two boxes as a share of the smaller one."""
    ax, ay, aw, ah = a
    bx, by, bw, bh = b
    w = min(ax + aw, bx + bw) - max(ax, bx)
    h = min(ay + ah, by + bh) - max(ay, by)
    if w <= 0 or h <= 0:
        return 0.0
    return (w * h) / max(1, min(aw * ah, bw * bh))


def choose_parts(sweep: Sweep, row_tolerance_px: float | None = None) -> list[Part]:
    """Every part once, each from the frame where its outline is sharpest, in reading
    order.

    Every object of every frame is a candidate, scored by its window's sharpness in its
    own frame over the best of any frame (1.0 when its frame is the window's sharpest).
    Candidates are accepted best score first unless their box overlaps an accepted one
    (:data:`SAME_PART_OVERLAP`): the same part seen in another frame, or two parts blurred
    into one far from their height. So each part comes from its sharpest frame, and no
    object seen in any frame is lost.
    """
    candidates: list[tuple[float, float, int, Blob]] = []
    for i, f in enumerate(sweep.frames):
        for b in f.segmentation.blobs:
            values = sweep.curve(b.window_px)
            best = max(values)
            score = values[i] / best if best > 0 else 0.0
            candidates.append((score, values[i], i, b))
    candidates.sort(key=lambda c: (-c[0], -c[1], c[2]))
    chosen: list[Part] = []
    for score, _value, i, b in candidates:
        if any(_overlap(b.bbox_px, p.blob.bbox_px) > SAME_PART_OVERLAP for p in chosen):
            continue
        chosen.append(Part(b, i, float(score)))
    if not chosen:
        return []
    if row_tolerance_px is None:
        row_tolerance_px = 0.5 * float(np.median([p.blob.bbox_px[3] for p in chosen]))
    order = reading_order([p.blob.centroid_px for p in chosen], row_tolerance_px)
    return [chosen[k] for k in order]


def cluster_heights(heights: Sequence[float | None], gap_mm: float) -> list[list[int]]:
    """Indices grouped so that sorted neighbours within a group are at most ``gap_mm``
    apart; unknown heights (None) join the largest group (one search covers them from
    its start)."""
    known = sorted((h, i) for i, h in enumerate(heights) if h is not None)
    groups: list[list[int]] = []
    last: float | None = None
    for h, i in known:
        if last is None or h - last > gap_mm:
            groups.append([])
        groups[-1].append(i)
        last = h
    unknown = [i for i, h in enumerate(heights) if h is None]
    if unknown:
        if groups:
            max(groups, key=len).extend(unknown)
        else:
            groups.append(unknown)
    return [sorted(g) for g in groups]


class FrameCache:
    """Frames at one z by light state: the illumination step of every chip of a light
    group asks it, and a state grabbed once serves them all.

    ``apply(state)`` sets the lights and ``grab()`` takes a frame (the counted station);
    :attr:`grabs` is what was really grabbed.
    """

    def __init__(self, apply: Callable[[LightState], None], grab: Callable[[], np.ndarray]) -> None:
        self._apply = apply
        self._grab = grab
        self._frames: dict[LightState, np.ndarray] = {}
        self.grabs = 0

    def __call__(self, state: LightState) -> np.ndarray:
        """The frame under ``state`` (grabbed on first use)."""
        frame = self._frames.get(state)
        if frame is None:
            self._apply(state)
            frame = self._grab()
            self._frames[state] = frame
            self.grabs += 1
        return frame

    def __len__(self) -> int:
        return len(self._frames)

    def clear(self) -> None:
        self._frames.clear()
