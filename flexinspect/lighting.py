"""Light by superposition: the image under any light state from single-source frames.

Light transport is linear. A frame grabbed with one basis source ``i`` lit at level
``a_i`` (a fraction of full power, :func:`flexinspect.lightstate.basis_sources` names
the sources) is ``B_i = black + a_i * S_i + noise``; the image under a light state whose
weights (:meth:`LightState.source_weights`) are ``w_i`` is then predicted as

    I = black + sum_i (w_i / a_i) * (B_i - black),   clipped to [0, saturation]

A partial diffuser level blends the clear and the diffused frame of its layer linearly
(it is in the weights). The clip models the camera: a synthesised image saturates where
a real grab would. This module is the one home of that rule; the stack replay
(:mod:`flexinspect.stack`) and the illumination search
(:mod:`flexinspect.illumination_search`) both call :func:`superpose`.

Basis levels. A frame is only a faithful measure of its source where it does not
saturate: a saturated pixel says "at least this bright", so dimming it (a continuous
level, or a gain below 1) would predict too dark a pixel. :func:`grab_basis` grabs every
source at 100 % first and then, while a source's frame has saturated pixels in the region
that is rated, grabs it again at a lower level (the rung of one ladder, 2 ** (-k / 2), at
or below the level times ``max(0.1, (1 - f) / 2)`` for a saturated fraction ``f``), at
most ``max_regrabs`` times per source. The frames of a source are merged as a
high-dynamic-range image at level 100 %: each pixel from the brightest frame in which it
is not saturated, scaled by its level (``black + (B - black) / a``), so that on/off
states keep the noise of one grab where nothing saturates and dimmed states are
predicted where the 100 % frame saturated. Where the 100 % frame saturated, a state
lighting the source at full power is predicted saturated (the frame's ``clipped``
mask): the dimmer frame's estimate there carries its noise times ``1 / a`` and would
often fall just below the saturation, where the camera delivers the saturation.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np

from flexinspect.lightstate import BACKLIGHT, PROJECTOR, LightState, led_source

#: Most extra grabs of one source at a lower level when its frame saturates.
DEFAULT_MAX_REGRABS = 3


@dataclass(frozen=True)
class BasisFrame:
    """One source's frame: ``image`` grabbed with only ``source`` lit at ``level``
    (a fraction of full power, 0 < level <= 1).

    ``clipped`` (optional, the shape of ``image``) marks the pixels at which a frame of
    the source grabbed at ``level`` was at the saturation: there the source is known to
    be at least that bright, so any state lighting it at least as strongly (with the
    others adding light) saturates, whatever value a dimmer frame estimated for it.
    """

    source: str
    image: np.ndarray
    level: float
    clipped: np.ndarray | None = field(default=None, compare=False, repr=False)

    def __post_init__(self) -> None:
        if not 0.0 < self.level <= 1.0:
            raise ValueError(f"{self.source}: level must be in (0, 1], got {self.level}")
        if self.clipped is not None and np.shape(self.clipped) != np.shape(self.image):
            raise ValueError(
                f"{self.source}: clipped has shape {np.shape(self.clipped)}, "
                f"the image {np.shape(self.image)}"
            )


@dataclass(frozen=True)
class Basis:
    """Single-source frames at one z (same shape), the camera's black level and its
    saturation (the largest value a frame can hold)."""

    frames: Mapping[str, BasisFrame]
    black: float
    saturation: float
    #: how many grabs made it (basis frames, regrabs at lower levels, the dark frame)
    grabs: int = 0
    #: sources whose dimmest frame still saturated in the rated region
    saturated: tuple[str, ...] = ()
    #: the camera's sample type (synthesised frames are rounded to it)
    sample_type: str | None = None
    #: the levels (percent) each source was grabbed at, brightest first
    grabbed_levels: Mapping[str, tuple[float, ...]] = field(default_factory=dict)

    @property
    def sources(self) -> list[str]:
        return list(self.frames)

    @property
    def dtype(self) -> np.dtype:
        if self.sample_type is not None:
            return np.dtype(self.sample_type)
        first = next(iter(self.frames.values()))
        return np.asarray(first.image).dtype

    def levels(self) -> dict[str, list[float]]:
        """The levels (percent) each source was grabbed at, brightest first."""
        if self.grabbed_levels:
            return {name: list(v) for name, v in self.grabbed_levels.items()}
        return {name: [100.0 * f.level] for name, f in self.frames.items()}

    def missing(self, state: LightState) -> list[str]:
        """The sources ``state`` lights that the basis has no frame of."""
        return [s for s in state.source_weights() if s not in self.frames]

    def crop(self, window: tuple[int, int, int, int]) -> Basis:
        """The same basis on ``window`` (x, y, w, h) only."""
        x, y, w, h = window
        return self._map(lambda img: img[y : y + h, x : x + w])

    def select(self, mask: np.ndarray) -> Basis:
        """The same basis on the pixels of ``mask`` only (1-D frames): composing then
        costs what the rated pixels cost."""
        return self._map(lambda img: img[mask])

    def _map(self, fn: Callable[[np.ndarray], np.ndarray]) -> Basis:
        frames = {
            name: BasisFrame(
                name,
                np.ascontiguousarray(fn(np.asarray(f.image))),
                f.level,
                None if f.clipped is None else np.ascontiguousarray(fn(f.clipped)),
            )
            for name, f in self.frames.items()
        }
        return Basis(frames, self.black, self.saturation, self.grabs, self.saturated,
                     str(self.dtype), self.grabbed_levels)  # fmt: skip


def superpose(
    frames: Sequence[tuple[np.ndarray, float]], black: float, saturation: float
) -> np.ndarray:
    """``black + sum gain_i * (B_i - black)``, clipped to ``[0, saturation]`` (float32).

    ``frames`` are ``(B_i, gain_i)``, the gain being the weight asked over the weight
    the frame was grabbed at. The result is not rounded: round it to the camera's type
    where a frame is wanted (:func:`quantise`).
    """
    if not frames:
        raise ValueError("superpose: at least one frame is needed")
    shape = np.asarray(frames[0][0]).shape
    acc = np.zeros(shape, np.float32)
    total = 0.0
    for image, gain in frames:
        img = np.asarray(image)
        if img.shape != shape:
            raise ValueError(f"superpose: frame shape {img.shape} differs from {shape}")
        acc += np.float32(gain) * img.astype(np.float32, copy=False)
        total += gain
    acc += np.float32(black * (1.0 - total))
    np.clip(acc, 0.0, float(saturation), out=acc)
    return acc


def compose(basis: Basis, state: LightState) -> np.ndarray:
    """The image under ``state`` predicted from ``basis`` (float32, clipped to
    ``[0, saturation]``); an unlit state gives the black level.

    Raises ``ValueError`` naming the sources the basis lacks.
    """
    missing = basis.missing(state)
    if missing:
        raise ValueError(
            f"{state.describe()}: the basis has no frame of {', '.join(missing)} "
            f"(it has {', '.join(basis.sources) or 'none'})"
        )
    weights = state.source_weights()
    if not weights:
        first = next(iter(basis.frames.values()))
        return np.full(np.asarray(first.image).shape, basis.black, np.float32)
    plan = [(basis.frames[s].image, w / basis.frames[s].level) for s, w in weights.items()]
    out = superpose(plan, basis.black, basis.saturation)
    # Where a source lit at least as strongly as in a frame that saturated there, the
    # camera saturates: a dimmer frame's estimate of that pixel carries its noise
    # scaled by the inverse level and would often fall just below the saturation.
    for name, gain in zip(weights, (g for _, g in plan), strict=True):
        clipped = basis.frames[name].clipped
        if clipped is not None and gain >= 1.0 - 1e-9:
            out[clipped] = np.float32(basis.saturation)
    return out


def quantise(image: np.ndarray, dtype: np.dtype | type) -> np.ndarray:
    """A synthesised image as the camera would deliver it: rounded to ``dtype``."""
    return np.rint(image).astype(dtype)


def candidate_sources(states: Iterable[LightState]) -> list[str]:
    """The basis sources the states light, in the order of
    :func:`~flexinspect.lightstate.basis_sources` (the illumination candidates light
    only LED layers: the backlight and projector come in only when a state lights
    them)."""
    used: set[str] = set()
    for state in states:
        used.update(state.source_weights())
    layers = sorted(
        {int(s[3:].split(".")[0]) for s in used if s.startswith("led")},
    )
    order = [BACKLIGHT] if BACKLIGHT in used else []
    for k in layers:
        order += [n for n in (led_source(k, False), led_source(k, True)) if n in used]
    if PROJECTOR in used:
        order.append(PROJECTOR)
    return order


def source_state(source: str, level: float = 1.0) -> LightState:
    """The light state lighting only ``source`` at ``level`` (a fraction)."""
    pct = 100.0 * level
    if source == BACKLIGHT:
        return LightState(backlight=pct)
    if source == PROJECTOR:
        return LightState(projector=pct)
    head, _, kind = source.partition(".")
    if not head.startswith("led") or kind not in ("clear", "diffused"):
        raise ValueError(f"unknown source {source!r}")
    k = int(head[3:])
    leds = tuple(pct if i == k else 0.0 for i in range(1, k + 1))
    diff = tuple(100.0 if (i == k and kind == "diffused") else 0.0 for i in range(1, k + 1))
    return LightState(leds=leds, diffusers=diff)


def basis_states(sources: Iterable[str]) -> list[LightState]:
    """One light state per source, each at 100 % (the grabs of a basis)."""
    return [source_state(s) for s in sources]


def level_rung(target: float, min_level: float = 0.01) -> float:
    """The brightest level of the ladder ``2 ** (-k / 2)`` (k = 1, 2, ...; 70.7 %, 50 %,
    35.4 %, 25 %, ...) at or below ``target``, never below ``min_level``, rounded to
    0.1 %.

    Levels from one ladder rather than from each frame's own saturated fraction make
    the regrabs of chips at the same z the same light states, so a caller that caches
    frames by light state (several chips of one tray group) grabs them once.
    """
    if target <= min_level:
        return min_level
    k = max(1, math.ceil(-2.0 * math.log2(target) - 1e-9))
    return max(min_level, round(2.0 ** (-k / 2.0), 3))


def grab_basis(
    grab: Callable[[LightState], np.ndarray],
    sources: Sequence[str],
    *,
    saturation: float,
    black: float | None = None,
    region: Callable[[np.ndarray], np.ndarray] | None = None,
    max_regrabs: int = DEFAULT_MAX_REGRABS,
    min_level: float = 0.01,
) -> Basis:
    """Grab the frames of each source where the stage is, at levels at which it does
    not saturate in ``region``, and the dark frame when ``black`` is not known.

    ``grab(state)`` returns a frame under ``state`` (the caller applies the lights).
    ``region(frame)`` gives the pixels that count for saturation (e.g. the window or the
    leads' mask; default the whole frame). Every source is grabbed at 100 % first (the
    same grabs for every window at this z, in the same order); then, while a source's
    frame has pixels at the saturation in the region, it is grabbed again at the rung of
    :func:`level_rung` at or below the level times ``max(0.1, (1 - f) / 2)`` (``f`` the
    saturated fraction), at most ``max_regrabs`` times and never below ``min_level``:
    at most ``len(sources) * (1 + max_regrabs) + 1`` grabs. The dark frame's mean is the
    black level. The frames of a source are merged at level 100 % (float32; see the
    module docstring); the pixels its 100 % frame showed at the saturation are kept as
    the frame's ``clipped`` mask (:func:`compose` saturates them at full power).
    """
    if not sources:
        raise ValueError("grab_basis: at least one source is needed")
    pick = region or (lambda img: img)
    n = 0
    grabbed: dict[str, list[tuple[float, np.ndarray]]] = {}
    for source in sources:
        grabbed[source] = [(1.0, np.asarray(grab(source_state(source, 1.0))))]
        n += 1
    dtype = grabbed[sources[0]][0][1].dtype
    still: list[str] = []
    for source in sources:
        frames = grabbed[source]
        level, image = frames[0]
        for _ in range(max_regrabs):
            values = np.asarray(pick(image))
            frac = float(np.count_nonzero(values >= saturation)) / max(1, values.size)
            if frac == 0.0 or level <= min_level:
                break
            level = level_rung(level * max(0.1, (1.0 - frac) / 2.0), min_level)
            image = np.asarray(grab(source_state(source, level)))
            n += 1
            frames.append((level, image))
        if np.count_nonzero(np.asarray(pick(image)) >= saturation):
            still.append(source)
    if black is None:
        dark = grab(LightState())
        n += 1
        black = float(np.mean(np.asarray(pick(dark)), dtype=np.float64))
    merged = {}
    for name, frames in grabbed.items():
        full = frames[0][1] >= saturation
        merged[name] = BasisFrame(name, merge_levels(frames, black, saturation), 1.0,
                                  full if full.any() else None)  # fmt: skip
    levels = {
        name: tuple(round(100.0 * lv, 1) for lv, _ in frames) for name, frames in grabbed.items()
    }
    return Basis(merged, float(black), float(saturation), n, tuple(still),
                 str(dtype), levels)  # fmt: skip


def merge_levels(
    frames: Sequence[tuple[float, np.ndarray]], black: float, saturation: float
) -> np.ndarray:
    """One source's frames ``(level, B)`` (brightest first) as one frame at level 1
    (float32): each pixel from the brightest frame in which it is below the saturation,
    as ``black + (B - black) / level``; a pixel saturated in every frame keeps the
    dimmest frame's (a lower bound)."""
    level, image = frames[0]
    out = black + (image.astype(np.float32) - np.float32(black)) / np.float32(level)
    saturated = image >= saturation
    for level, image in frames[1:]:
        if not saturated.any():
            break
        scaled = black + (image.astype(np.float32) - np.float32(black)) / np.float32(level)
        out[saturated] = scaled[saturated]
        saturated &= image >= saturation
    return out
