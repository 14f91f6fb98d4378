"""Autofocus search: find the working distance z at which a window is in focus.

The paper's search is hill climbing (Roh et al. 2002, section 4.2): a climbing mode with
the hopping distance dz (eq. 15), a three-point peak estimate (eq. 16), then the same
again with the fine step. :func:`hill_climb` implements it exactly; :func:`bracket` is
a search of our own that needs fewer acquisitions for the same accuracy (see its
docstring for what ``bench/autofocus.py`` measured); :func:`scan` is the exhaustive
baseline. :func:`autofocus` dispatches by name through :data:`SEARCHES`.

:func:`autofocus_windows` is one search for a group of windows: the camera sees the whole
field and the lights are global, so every frame it grabs is measured in every window and
each window gets the result a search of its own would judge from that curve.
:func:`group_by_focus` then clusters the windows so that one z serves each cluster, by
:func:`relative_sharpness`.

Every search runs over a *source*, either

* a stage and a camera, duck-typed (:class:`ZStage`, :class:`Camera`): the stage has
  ``move_z(z_mm) -> float`` (moves, returns where it actually is) and optionally the
  attributes ``travel_mm = (min, max)`` and ``z_mm`` (where it is now); the camera has
  ``grab() -> ndarray``. Pass them as ``search(stage, camera)`` or ``search((stage,
  camera))``, or pass one object that has both ``move_z`` and ``grab``;
* or any function from z (mm) to an image, ``search(image_at)``; ``travel_mm`` must then
  be given.

All bookkeeping goes through a :class:`FocusProbe`: it moves, grabs, crops the window
first and computes the focus measure on the window only, records the visited ``(z, F)``
curve in order, counts acquisitions, travel and direction reversals, refuses to move
outside the travel limits (``ValueError``; it never clamps), and stops the search when
the acquisition budget is spent.

A z that was already measured is not measured again: the probe returns the cached value
(the scene is static while we focus) without moving or grabbing. Only real moves count
travel, so a search that goes back to a z it measured still pays for the moves it makes
afterwards.

Nothing here imports ``flexinspect.station``, ``flexinspect.sim`` or the CLI.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np

from flexinspect.vision.focus import DEFAULT_MEASURE, Window, crop_window, get_measure

__all__ = [
    "DEFAULT_MIN_SNR",
    "DEFAULT_SEARCH",
    "GROUP_SEARCH",
    "REASON_BRACKET",
    "REASON_BUDGET",
    "REASON_FLAT",
    "REASON_LIMIT",
    "REASON_WEAK",
    "SEARCHES",
    "Camera",
    "FocusProbe",
    "FocusResult",
    "GroupFocus",
    "ZStage",
    "autofocus",
    "autofocus_windows",
    "bracket",
    "fine_bracketed",
    "focus_confidence",
    "focus_significance",
    "frame_noise",
    "group_by_focus",
    "hill_climb",
    "parabolic_peak",
    "relative_sharpness",
    "scan",
    "sharpness_interval",
]

#: A focus measure: ``f(image, window=None) -> float`` (larger is sharper).
MeasureFn = Callable[..., float]
#: A z (mm) -> image function, the second kind of source.
ImageAtZ = Callable[[float], Any]

#: A measured point: (z_mm, focus value).
_Point = tuple[float, float]

#: Positions closer than this (mm) are the same position.
_Z_EPS = 1e-9

#: Reason strings (the tests and the CLI look for these words).
REASON_BUDGET = "acquisition budget exhausted"
REASON_LIMIT = "peak at travel limit"
REASON_FLAT = "flat focus curve"
REASON_WEAK = "peak not significant"
REASON_BRACKET = "peak not bracketed at the fine step"

#: The default of ``min_snr``: the least rise of a focus curve, in standard deviations
#: of the focus measure of the frames' own noise, for a peak to count (pure noise rises
#: about 4 over 40 frames; see focus_significance).
DEFAULT_MIN_SNR = 12.0
#: The noise of rounding to whole grey levels: the least noise a frame can have.
QUANTISATION_SIGMA = 1.0 / math.sqrt(12.0)


class ZStage(Protocol):
    """What a search needs of a z stage (``travel_mm`` and ``z_mm`` are optional)."""

    def move_z(self, z_mm: float) -> float:
        """Move to ``z_mm``; return where the stage actually is."""
        ...


class Camera(Protocol):
    """What a search needs of a camera."""

    def grab(self) -> np.ndarray:
        """One grayscale frame."""
        ...


class _BudgetExhausted(Exception):
    """Raised by the probe when a search asks for one acquisition too many."""


# --------------------------------------------------------------------------- result


@dataclass(frozen=True)
class FocusResult:
    """The outcome of one autofocus search.

    Attributes
    ----------
    z_mm : float
        The best z found; the stage ends there (the actual position it reported).
    measure : str
        Name of the focus measure.
    search : str
        Name of the search.
    acquisitions : int
        Images grabbed and measured.
    curve : list of (float, float)
        Every measured ``(z_mm, value)``, in visiting order.
    travel_mm : float
        Total distance moved (sum of ``|moves|``), from the stage's position before the
        search when it was known, else from the first z; includes the backlash moves.
    reversals : int
        How many times the direction of motion changed.
    confidence : float
        In [0, 1]: ``prominence * unimodality`` of the visited curve (see
        :func:`focus_confidence`).
    focused : bool
        False when the peak lies at a travel limit, the curve is flat, the budget ran
        out, or ``confidence < min_confidence``.
    reason : str or None
        Why not focused (None when focused).
    peak_value : float
        The largest measured value (NaN when nothing was measured).
    params : dict
        The resolved arguments of the search (JSON-ready), like bluesky's plan metadata.
    noise_sigma : float or None
        The sensor noise of the frames in the window (grey levels, the least of the
        visited frames' estimates, at least the quantisation noise), see
        :func:`focus_significance`.
    noise_floor : float or None
        The focus measure of noise alone of that sigma on a window of that size.
    snr : float or None
        The rise of the curve (largest minus smallest visited value) in standard
        deviations of the measure on noise alone. Below ``min_snr`` the result is not
        focused.
    bracketed : bool
        The best visited point has visited neighbours within one fine step on both
        sides (the peak was bracketed at the fine step); otherwise not focused.
    """

    z_mm: float
    measure: str
    search: str
    acquisitions: int
    curve: list[tuple[float, float]]
    travel_mm: float
    reversals: int
    confidence: float
    focused: bool
    reason: str | None
    peak_value: float
    params: dict[str, Any] = field(default_factory=dict)
    noise_sigma: float | None = None
    noise_floor: float | None = None
    snr: float | None = None
    bracketed: bool = False

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready data (``curve`` as ``[[z_mm, value], ...]``)."""
        return {
            "z_mm": float(self.z_mm),
            "measure": self.measure,
            "search": self.search,
            "acquisitions": int(self.acquisitions),
            "curve": [[float(z), float(v)] for z, v in self.curve],
            "travel_mm": float(self.travel_mm),
            "reversals": int(self.reversals),
            "confidence": float(self.confidence),
            "focused": bool(self.focused),
            "reason": self.reason,
            "peak_value": None if math.isnan(self.peak_value) else float(self.peak_value),
            "params": _json_ready(self.params),
            "noise_sigma": self.noise_sigma,
            "noise_floor": self.noise_floor,
            "snr": self.snr,
            "bracketed": self.bracketed,
        }


def _json_ready(value: Any) -> Any:
    if isinstance(value, Mapping):
        return {str(k): _json_ready(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_json_ready(v) for v in value]
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value


# ------------------------------------------------------------------- peak estimates


def parabolic_peak(
    z_prev: float, f_prev: float, z_peak: float, f_peak: float, z_next: float, f_next: float
) -> float:
    """The z of the vertex of the parabola through three measures (eq. 16).

    Parameters
    ----------
    z_prev, f_prev : float
        One neighbour of the best point (in the paper, ``z_{T-1}``, the side the search
        came from).
    z_peak, f_peak : float
        The best point, ``z_T``.
    z_next, f_next : float
        The other neighbour, ``z_{T+1}``.

    Returns
    -------
    float
        The vertex, clipped to ``[min(z), max(z)]``. For equally spaced points with
        signed hopping distance ``dz = z_next - z_peak`` it is
        ``z_T + (dz / 2) * (D_b - D_f) / (D_b + D_f)`` with ``D_f = F(z_T) - F(z_{T+1})``
        and ``D_b = F(z_T) - F(z_{T-1})``: it moves toward the higher neighbour and is
        ``z_T`` for a symmetric triple. When the three points do not bracket a maximum
        (the middle value is not above the chord of the other two, or the vertex lies
        beyond the outer points) it returns the z of the largest value. The order of
        the two neighbours does not matter.

    Notes
    -----
    The extracted text of eq. 16 reads ``z* = z_{T-1} + ...``, which would return
    ``z_{T-1}`` for a symmetric peak; the vertex of the parabola is about ``z_T``.

    References
    ----------
    Roh et al. 2002, section 4.2, eq. 16.

    Examples
    --------
    >>> parabolic_peak(0.0, 1.0, 1.0, 2.0, 2.0, 1.0)
    1.0
    >>> round(parabolic_peak(0.0, 0.0, 1.0, 3.0, 2.0, 2.0), 6)  # toward the higher side
    1.25
    """
    pts = sorted(((z_prev, f_prev), (z_peak, f_peak), (z_next, f_next)))
    (za, fa), (zb, fb), (zc, fc) = pts
    if not (za < zb < zc):
        return float(max(pts, key=lambda p: p[1])[0])
    # Middle above the chord <=> the parabola is concave (it has a maximum). A vertex
    # beyond the outer points is clipped to the higher of them.
    chord = fa + (fc - fa) * (zb - za) / (zc - za)
    if not fb > chord:
        best = max(pts, key=lambda p: p[1])
        return float(zb if fb >= best[1] else best[0])
    num = (zb - za) ** 2 * (fb - fc) - (zb - zc) ** 2 * (fb - fa)
    den = (zb - za) * (fb - fc) - (zb - zc) * (fb - fa)
    z = zb - 0.5 * num / den
    return float(min(max(z, za), zc))


def _log_parabolic_peak(
    a: tuple[float, float], b: tuple[float, float], c: tuple[float, float]
) -> float:
    """Vertex of the parabola through ``(z, log F)``: the Gaussian through three
    measures. Falls back to :func:`parabolic_peak` when a value is not positive."""
    if min(a[1], b[1], c[1]) > 0:
        return parabolic_peak(a[0], math.log(a[1]), b[0], math.log(b[1]), c[0], math.log(c[1]))
    return parabolic_peak(a[0], a[1], b[0], b[1], c[0], c[1])


def focus_confidence(curve: list[tuple[float, float]]) -> float:
    """How clearly the visited focus curve shows one peak, in [0, 1].

    ``confidence = prominence * unimodality`` over the measured points sorted by z, with
    ``p`` the index of the largest value ``F_p``:

    * ``prominence = min(drop_left, drop_right)``, where ``drop_left = (F_p - min(F
      left of p)) / |F_p|`` is how far the curve was seen to fall on the left of the
      peak, relative to its height, and likewise on the right: 0 when nothing was
      measured on one side (a peak at the edge of what was seen, e.g. at a travel
      limit), 1 when the curve falls to 0 on both sides.
    * ``unimodality = max(0, 1 - 2 W / V)``, with ``V`` the total variation of the
      curve (sum of ``|F_{i+1} - F_i|``) and ``W`` the part of it that goes the wrong way
      (falling before the peak or rising after it): 1 for a clean single peak, about 0
      for a curve that is only noise.

    The prominence is a relative change of the measure, so ``min_confidence`` must lie
    above the relative noise of the measure for noise not to pass for a peak. For the
    Sobel variance of a window of pure noise (2 % of full scale) that noise is about
    3 % at 128 x 128 pixels but 10-17 % at 32 x 32: the default 0.1 suits windows of
    about 64 x 64 pixels and more; raise it for smaller windows.

    A test such as "peak > mean + 2 std of the visited values" is not used: a good
    search puts most of its samples close to the peak, so on a sharp, well found peak
    the visited values are mostly high and that test fails.
    """
    if len(curve) < 3:
        return 0.0
    pts = sorted(curve)
    f = np.array([v for _, v in pts], dtype=float)
    p = int(np.argmax(f))
    top = float(f[p])
    if p == 0 or p == len(f) - 1 or top == 0:
        return 0.0
    drops = [(top - float(side.min())) / abs(top) for side in (f[:p], f[p + 1 :])]
    prominence = min(1.0, max(0.0, min(drops)))
    d = np.diff(f)
    total = float(np.abs(d).sum())
    if total <= 0:
        return 0.0
    wrong = float(-d[:p][d[:p] < 0].sum() + d[p:][d[p:] > 0].sum())
    unimodality = max(0.0, 1.0 - 2.0 * wrong / total)
    return float(prominence * unimodality)


def frame_noise(image: np.ndarray, *, max_pixels: int = 1 << 18) -> float:
    """The standard deviation of the sensor noise of one frame (grey levels).

    The robust wavelet estimate of Donoho and Johnstone (the median absolute value of
    the finest diagonal wavelet coefficients / 0.6745), as
    :func:`skimage.restoration.estimate_sigma` computes it: edges and texture hardly
    raise it. Large frames are estimated on their central ``max_pixels``.
    """
    # skimage.restoration imports scipy.stats (about 1.5 s): only when a focus needs it.
    from skimage.restoration import estimate_sigma

    arr = np.asarray(image, dtype=np.float32)
    rows, cols = arr.shape
    if rows * cols > max_pixels:
        side = int(math.sqrt(max_pixels))
        r0, c0 = max((rows - side) // 2, 0), max((cols - side) // 2, 0)
        arr = arr[r0 : r0 + side, c0 : c0 + side]
    if min(arr.shape) < 4:
        return QUANTISATION_SIGMA
    return float(estimate_sigma(arr))


@dataclass(frozen=True)
class Significance:
    """How far a focus curve rises above what the frames' own noise makes of it."""

    sigma: float | None
    floor: float | None
    spread: float | None
    snr: float | None


#: Noisy copies of the best frame measured for the spread of the peak value.
_NOISE_FRAMES = 16


def focus_significance(probe: FocusProbe, *, seed: int = 0) -> Significance:
    """The rise of the visited curve in units of the focus measure's own noise.

    ``sigma`` is the least noise estimate of the visited frames (:func:`frame_noise`;
    the most defocused frame has the least texture left to bias it), and never below
    the quantisation noise ``1/sqrt(12)``. ``floor`` is the measure of frames of pure
    Gaussian noise of that sigma, of the window's size: what noise alone makes of the
    measure. ``spread`` is how much the measure of the best frame moves when noise of
    that sigma is added to it again (the standard deviation over 16 seeded draws): the
    fluctuation of the peak value that the frames' noise causes, signal-times-noise
    terms included. ``snr = (max F - min F) / spread``.

    A window of pure noise rises by the range of its draws, a few spreads; a dim light
    or a textureless surface by little more, however "unimodal" its curve looks; a
    surface with texture in focus rises by thousands. None when fewer than two frames
    were measured, or the measure is a callable of the caller's (its response to noise
    is not known).
    """
    values = [v for _, v in probe.curve]
    if (
        len(values) < 2
        or probe.noise_sigma is None
        or probe.noise_shape is None
        or probe.peak_frame is None
        or not probe.named_measure
    ):
        return Significance(probe.noise_sigma, None, None, None)
    sigma = max(probe.noise_sigma, QUANTISATION_SIGMA)
    rng = np.random.default_rng(seed)
    peak = probe.peak_frame
    floor = float(probe._measure(probe.noise_mean + sigma * rng.standard_normal(peak.shape)))
    draws = [
        float(probe._measure(peak + sigma * rng.standard_normal(peak.shape).astype(np.float32)))
        for _ in range(_NOISE_FRAMES)
    ]
    spread = float(np.std(draws, ddof=1))
    rise = max(values) - min(values)
    if not (math.isfinite(spread) and spread > 0):
        return Significance(sigma, floor, spread, None)
    return Significance(sigma, floor, spread, rise / spread)


def fine_bracketed(curve: list[tuple[float, float]], fine_mm: float) -> bool:
    """Whether the best visited point has visited neighbours no farther than one fine
    step (and a little for the stage's rounding) on both sides: the peak was bracketed
    at the fine step, so the estimate between them is within a fine step."""
    if len(curve) < 3:
        return False
    best_z = max(curve, key=lambda p: p[1])[0]
    reach = 1.05 * fine_mm + 1e-6
    left = any(0 < best_z - z <= reach for z, _ in curve)
    right = any(0 < z - best_z <= reach for z, _ in curve)
    return left and right


# ------------------------------------------------------------------------- the probe


class FocusProbe:
    """Moves, grabs, measures and keeps the books for one search.

    Parameters
    ----------
    stage : ZStage or None
        The z stage; None when ``image_at`` is given.
    camera : Camera or None
        The camera; None when ``image_at`` is given.
    image_at : callable or None
        A z (mm) -> image function, instead of a stage and a camera.
    travel_mm : (float, float)
        The travel limits; a move outside them raises ``ValueError`` before anything
        moves.
    measure : str or callable
        A name in :data:`flexinspect.vision.focus.MEASURES` or a callable
        ``f(image) -> float``.
    window : (x, y, w, h) or None
        The window (x = column of the left edge, y = row of the top edge); the image is
        cropped to it *before* the measure is computed.
    max_acquisitions : int
        The budget: asking for one more acquisition stops the search.

    Attributes
    ----------
    curve : list of (float, float)
        Every measured ``(z_mm, value)``, in visiting order (actual z).
    acquisitions : int
        Images grabbed and measured.
    travel_mm : float
        Sum of ``|moves|``, from the stage's ``z_mm`` before the first move when the
        stage tells it, else from the first z.
    reversals : int
        Changes of the direction of motion.
    moves : list of float
        Every position moved to (actual), including moves without an acquisition.
    position : float or None
        Where the stage is.

    Notes
    -----
    :meth:`sample` returns the cached value for a z already measured, without moving
    or grabbing: the scene is static while the search runs.
    """

    def __init__(
        self,
        stage: ZStage | None = None,
        camera: Camera | None = None,
        *,
        image_at: ImageAtZ | None = None,
        travel_mm: tuple[float, float],
        measure: str | MeasureFn = DEFAULT_MEASURE,
        window: Window | None = None,
        max_acquisitions: int = 40,
    ) -> None:
        if image_at is None and (stage is None or camera is None):
            raise ValueError("FocusProbe needs a stage and a camera, or image_at")
        self.stage = stage
        self.camera = camera
        self.image_at = image_at
        self.travel = (float(travel_mm[0]), float(travel_mm[1]))
        self.measure_name, self._measure = _resolve_measure(measure)
        #: A measure of the library (by name): its noise floor is known (a callable of
        #: the caller's may not even look at the image).
        self.named_measure = isinstance(measure, str)
        self.window = window
        self.max_acquisitions = int(max_acquisitions)
        self.curve: list[tuple[float, float]] = []
        self.moves: list[float] = []
        self.acquisitions = 0
        self.travel_mm = 0.0
        self.reversals = 0
        self.last_direction = 0
        self._cache: dict[float, tuple[float, float]] = {}
        #: The least noise estimate of the frames measured (grey levels), the mean grey
        #: level and the shape of the window it came from (see focus_significance).
        self.noise_sigma: float | None = None
        self.noise_mean = 0.0
        self.noise_shape: tuple[int, int] | None = None
        #: The window of the frame with the largest value so far.
        self.peak_frame: np.ndarray | None = None
        #: Where the stage is (None until known: a z -> image source before its first z).
        self.position: float | None = _stage_z(stage)

    def move(self, z_mm: float) -> float:
        """Move to ``z_mm`` (no acquisition); return the actual position."""
        lo, hi = self.travel
        if not (lo <= z_mm <= hi):
            raise ValueError(
                f"refusing to move to z = {z_mm:g} mm: outside the travel limits "
                f"[{lo:g}, {hi:g}] mm"
            )
        actual = float(z_mm)
        if self.stage is not None:
            reported = self.stage.move_z(z_mm)
            if reported is not None:  # a stage that does not report: trust the target
                actual = float(reported)
        if self.position is not None:
            delta = actual - self.position
            self.travel_mm += abs(delta)
            if abs(delta) > _Z_EPS:
                direction = 1 if delta > 0 else -1
                if self.last_direction and direction != self.last_direction:
                    self.reversals += 1
                self.last_direction = direction
        self.position = actual
        self.moves.append(actual)
        return actual

    def sample(self, z_mm: float) -> tuple[float, float]:
        """Measure at ``z_mm``: ``(actual z, focus value)``; cached per z."""
        key = round(float(z_mm), 9)
        if key in self._cache:
            return self._cache[key]
        if self.acquisitions >= self.max_acquisitions:
            raise _BudgetExhausted
        z = self.move(z_mm)
        point = self.record(z, self.frame(z))
        self._cache[key] = point
        return point

    def frame(self, z_mm: float) -> Any:
        """One frame where the stage is (``z_mm``, its actual position): the camera's
        grab, or ``image_at(z_mm)`` for a function source. No move, no books."""
        if self.image_at is not None:
            return self.image_at(z_mm)
        assert self.camera is not None
        return self.camera.grab()

    def record(self, z_mm: float, image: Any) -> tuple[float, float]:
        """Measure ``image``, grabbed at ``z_mm``, on the window and add it to the books
        (curve, acquisitions, noise estimate, peak frame): :meth:`sample` after its move
        and grab, or a group search that shares one frame among the probes of its
        windows (:func:`autofocus_windows`)."""
        value = self.measure_image(image)
        self.acquisitions += 1
        self.curve.append((z_mm, value))
        return z_mm, value

    def measure_image(self, image: Any) -> float:
        """The focus measure of ``image`` on the window only."""
        arr = np.asarray(image)
        if self.window is not None:
            arr = crop_window(arr, self.window)
        value = float(self._measure(arr))
        if not math.isfinite(value):
            raise ValueError(f"measure {self.measure_name!r} returned {value!r}")
        if not self.curve or value > max(v for _, v in self.curve):
            self.peak_frame = np.array(arr, dtype=np.float32)
        sigma = frame_noise(arr)
        if self.noise_sigma is None or sigma < self.noise_sigma:
            self.noise_sigma = sigma
            self.noise_mean = float(arr.mean())
            self.noise_shape = (int(arr.shape[0]), int(arr.shape[1]))
        return value

    def approach(self, z_mm: float, direction: int, backlash_mm: float) -> float:
        """Go to ``z_mm`` arriving while moving in ``direction`` (+1 or -1).

        When the last move would come from the wrong side, first move past the target
        by ``backlash_mm`` (clipped to the travel), then to it. No acquisition. At a
        travel limit that leaves no room to go past, the target is reached directly.
        """
        pos = self.position
        if pos is not None and abs(z_mm - pos) <= _Z_EPS and self.last_direction == direction:
            return pos
        if pos is None or (z_mm - pos) * direction <= _Z_EPS:
            lo, hi = self.travel
            pre = min(max(z_mm - direction * backlash_mm, lo), hi)
            if abs(pre - z_mm) > _Z_EPS:
                self.move(pre)
        return self.move(z_mm)


def _stage_z(stage: object) -> float | None:
    """The stage's current z when it tells (a finite ``z_mm`` attribute), else None."""
    z = getattr(stage, "z_mm", None) if stage is not None else None
    if isinstance(z, bool) or not isinstance(z, int | float | np.number):
        return None
    value = float(z)
    return value if math.isfinite(value) else None


def _resolve_measure(measure: str | MeasureFn) -> tuple[str, MeasureFn]:
    if isinstance(measure, str):
        return measure, get_measure(measure)
    if callable(measure):
        return str(getattr(measure, "__name__", repr(measure))), measure
    raise ValueError(f"measure: expected a measure name or a callable (got {measure!r})")


# ------------------------------------------------------------------ configuration


@dataclass(frozen=True)
class _Config:
    start: float
    coarse: float
    fine: float
    lo: float
    hi: float
    approach: int
    backlash: float
    min_confidence: float
    min_snr: float

    def clip(self, z: float) -> float:
        return min(max(z, self.lo), self.hi)


@dataclass(frozen=True)
class _Outcome:
    z: float
    reason: str | None = None


def _split_source(source: Any, camera: Any) -> tuple[ZStage | None, Camera | None, ImageAtZ | None]:
    if camera is not None:
        if not hasattr(source, "move_z") or not hasattr(camera, "grab"):
            raise TypeError("source: with a camera, source must be a stage with move_z()")
        return source, camera, None
    if isinstance(source, tuple | list) and len(source) == 2:
        return _split_source(source[0], source[1])
    if hasattr(source, "move_z") and hasattr(source, "grab"):
        return source, source, None
    if callable(source):
        return None, None, source
    raise TypeError(
        "source: expected (stage, camera), an object with move_z() and grab(), "
        f"or a function from z to an image (got {type(source).__name__})"
    )


def _number(name: str, value: Any) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float | np.number):
        raise ValueError(f"{name}: must be a number (got {value!r})")
    v = float(value)
    if not math.isfinite(v):
        raise ValueError(f"{name}: must be finite (got {value!r})")
    return v


def _configure(
    search: str,
    source: Any,
    camera: Any,
    *,
    start_mm: float | None,
    coarse_step_mm: float,
    fine_step_mm: float,
    travel_mm: tuple[float, float] | None,
    max_acquisitions: int,
    approach: int,
    backlash_mm: float | None,
    measure: str | MeasureFn,
    window: Window | None,
    min_confidence: float,
    min_snr: float,
) -> tuple[FocusProbe, _Config, dict[str, Any]]:
    stage, cam, image_at = _split_source(source, camera)
    coarse = _number("coarse_step_mm", coarse_step_mm)
    if coarse <= 0:
        raise ValueError(f"coarse_step_mm: must be > 0 (got {coarse_step_mm!r})")
    fine = _number("fine_step_mm", fine_step_mm)
    if fine <= 0:
        raise ValueError(f"fine_step_mm: must be > 0 (got {fine_step_mm!r})")
    if fine > coarse:
        raise ValueError(
            f"fine_step_mm: must be <= coarse_step_mm {coarse:g} (got {fine_step_mm!r})"
        )
    if travel_mm is None:
        travel_mm = getattr(stage, "travel_mm", None) if stage is not None else None
        if travel_mm is None:
            raise ValueError("travel_mm: required when the stage does not give travel_mm")
    try:
        lo_raw, hi_raw = travel_mm
    except (TypeError, ValueError):
        raise ValueError(f"travel_mm: expected (min, max) (got {travel_mm!r})") from None
    lo, hi = _number("travel_mm", lo_raw), _number("travel_mm", hi_raw)
    if not lo < hi:
        raise ValueError(f"travel_mm: min must be < max (got {travel_mm!r})")
    if start_mm is None:
        here = _stage_z(stage)
        start = here if here is not None else 0.5 * (lo + hi)
    else:
        start = _number("start_mm", start_mm)
    if not lo <= start <= hi:
        raise ValueError(f"start_mm: must lie inside travel_mm [{lo:g}, {hi:g}] (got {start:g})")
    if (
        isinstance(max_acquisitions, bool)
        or not isinstance(max_acquisitions, int | np.integer)
        or max_acquisitions < 3
    ):
        raise ValueError(f"max_acquisitions: must be an integer >= 3 (got {max_acquisitions!r})")
    if isinstance(approach, bool) or approach not in (1, -1):
        raise ValueError(f"approach: must be +1 or -1 (got {approach!r})")
    backlash = coarse if backlash_mm is None else _number("backlash_mm", backlash_mm)
    if backlash < 0:
        raise ValueError(f"backlash_mm: must be >= 0 (got {backlash_mm!r})")
    backlash = min(backlash, hi - lo)
    min_conf = _number("min_confidence", min_confidence)
    if not 0.0 <= min_conf <= 1.0:
        raise ValueError(f"min_confidence: must be in [0, 1] (got {min_confidence!r})")
    snr = _number("min_snr", min_snr)
    if snr < 0:
        raise ValueError(f"min_snr: must be >= 0 (got {min_snr!r})")
    if window is not None:
        window = _check_window("window", window)
    probe = FocusProbe(
        stage,
        cam,
        image_at=image_at,
        travel_mm=(lo, hi),
        measure=measure,
        window=window,
        max_acquisitions=int(max_acquisitions),
    )
    cfg = _Config(start, coarse, fine, lo, hi, int(approach), backlash, min_conf, snr)
    params: dict[str, Any] = {
        "search": search,
        "start_mm": start,
        "coarse_step_mm": coarse,
        "fine_step_mm": fine,
        "travel_mm": [lo, hi],
        "max_acquisitions": int(max_acquisitions),
        "approach": int(approach),
        "backlash_mm": backlash,
        "measure": probe.measure_name,
        "window": None if window is None else list(window),
        "min_confidence": min_conf,
        "min_snr": snr,
        "source": "stage+camera" if image_at is None else "function",
    }
    return probe, cfg, params


def _check_window(name: str, window: Any) -> Window:
    """``window`` as ``(x, y, w, h)`` of ints; ``ValueError`` naming ``name`` if it is not
    one (x, y >= 0, w, h > 0)."""
    try:
        x, y, w, h = (int(v) for v in window)
    except (TypeError, ValueError):
        raise ValueError(f"{name}: expected (x, y, w, h) (got {window!r})") from None
    if w <= 0 or h <= 0 or x < 0 or y < 0:
        raise ValueError(f"{name}: expected x, y >= 0 and w, h > 0 (got {window!r})")
    return (x, y, w, h)


def _run(
    name: str,
    core: Callable[[FocusProbe, _Config], _Outcome],
    source: Any,
    camera: Any,
    kwargs: dict[str, Any],
) -> FocusResult:
    probe, cfg, params = _configure(name, source, camera, **kwargs)
    try:
        outcome = core(probe, cfg)
    except _BudgetExhausted:
        best = max(probe.curve, key=lambda p: p[1])[0] if probe.curve else cfg.start
        outcome = _Outcome(
            best, f"{REASON_BUDGET} ({probe.acquisitions} of {probe.max_acquisitions})"
        )
    z_final = probe.approach(outcome.z, cfg.approach, cfg.backlash)
    return _finish(name, probe, probe, cfg, params, outcome, z_final)


def _finish(
    name: str,
    books: FocusProbe,
    motion: FocusProbe,
    cfg: _Config,
    params: dict[str, Any],
    outcome: _Outcome,
    z_mm: float,
) -> FocusResult:
    """The result of a search of one window: the rules that decide ``focused``.

    ``books`` holds the window's measures (its curve, acquisitions, noise estimate and
    peak frame), ``motion`` the stage's books (travel, reversals): the same probe for a
    single search, a window's probe and the group's mover for :func:`autofocus_windows`,
    so that every window of a group is judged exactly as a search of its own would be.
    ``outcome`` is what the search concluded (its estimate and a reason, or None);
    ``z_mm`` the z reported (where a single search left the stage; a group's estimate).
    In order: a curve of equal values is flat; a confidence below ``min_confidence`` is
    weak; a fine step above a quarter of the travel cannot bracket; a rise below
    ``min_snr`` spreads of the noise is weak; a best point without measured neighbours
    within a fine step on both sides is not bracketed. The first reason found stands
    (the fine-step check overrides).
    """
    values = [v for _, v in books.curve]
    reason = outcome.reason
    if _all_equal(books):
        flat = f"{REASON_FLAT}: all {len(values)} measured values are equal"
        reason = flat if reason is None or reason.startswith(REASON_FLAT) else f"{flat}; {reason}"
    confidence = focus_confidence(books.curve)
    if reason is None and confidence < cfg.min_confidence:
        reason = (
            f"{REASON_WEAK}: confidence {confidence:.3f} < min_confidence {cfg.min_confidence:g}"
        )
    if 4 * cfg.fine > cfg.hi - cfg.lo:
        reason = (
            f"{REASON_BRACKET}: the fine step {cfg.fine:g} mm is not below a quarter of the "
            f"travel ({cfg.hi - cfg.lo:g} mm)"
        )
    sig = focus_significance(books)
    if reason is None and sig.snr is not None and sig.snr < cfg.min_snr:
        reason = (
            f"{REASON_WEAK}: the curve rises {sig.snr:.1f} x the spread of the measure on "
            f"its frames' noise (sigma {sig.sigma:.3g} grey levels), needs {cfg.min_snr:g}"
        )
    bracketed = fine_bracketed(books.curve, cfg.fine)
    if reason is None and not bracketed:
        reason = f"{REASON_BRACKET} ({cfg.fine:g} mm)"
    return FocusResult(
        z_mm=z_mm,
        measure=books.measure_name,
        search=name,
        acquisitions=books.acquisitions,
        curve=list(books.curve),
        travel_mm=motion.travel_mm,
        reversals=motion.reversals,
        confidence=confidence,
        focused=reason is None,
        reason=reason,
        peak_value=max(values) if values else math.nan,
        params=params,
        noise_sigma=sig.sigma,
        noise_floor=sig.floor,
        snr=sig.snr,
        bracketed=bracketed,
    )


def _limit_reason(z: float, cfg: _Config) -> str:
    return f"{REASON_LIMIT} z = {z:g} mm (travel [{cfg.lo:g}, {cfg.hi:g}] mm)"


def _all_equal(probe: FocusProbe) -> bool:
    values = [v for _, v in probe.curve]
    return len(values) > 1 and max(values) == min(values)


# ----------------------------------------------------------------------- hill climb


@dataclass(frozen=True)
class _Pass:
    z: float  # the peak estimate (or the limit)
    at_limit: bool
    peak: _Point  # z_T, the best measure of the pass
    ahead: _Point | None  # z_{T+1}, None at a travel limit


def _climb(probe: FocusProbe, cfg: _Config, z0: float, step: float, direction: int) -> _Pass:
    """One climbing pass (eq. 15) and its three-point estimate (eq. 16)."""
    here = probe.sample(z0)
    d = direction
    if abs(here[0] - (cfg.hi if d > 0 else cfg.lo)) <= _Z_EPS:
        d = -d  # no room in the initial direction
    ahead = probe.sample(cfg.clip(here[0] + d * step))
    if abs(ahead[0] - here[0]) <= _Z_EPS:  # no room either way: travel < _Z_EPS
        return _Pass(here[0], True, here, None)
    if ahead[1] < here[1]:
        # Went down: the start is beyond the peak; climb the other way from z0.
        d = -d
        behind, cur = ahead, here
    else:
        behind, cur = here, ahead
    while True:
        if abs(cur[0] - (cfg.hi if d > 0 else cfg.lo)) <= _Z_EPS:
            return _Pass(cur[0], True, cur, None)
        nxt = probe.sample(cfg.clip(cur[0] + d * step))
        if (nxt[0] - cur[0]) * d <= _Z_EPS:  # the stage did not get any further
            return _Pass(cur[0], True, cur, None)
        if nxt[1] < cur[1]:
            # F(z_{T-1}) <= F(z_T) > F(z_{T+1})
            if behind[1] == cur[1]:  # a plateau of equal values: its middle
                z = _plateau_middle(probe.curve, cur)
            else:
                z = parabolic_peak(behind[0], behind[1], cur[0], cur[1], nxt[0], nxt[1])
            return _Pass(z, False, cur, nxt)
        behind, cur = cur, nxt


def _plateau_middle(curve: list[_Point], peak: _Point) -> float:
    """The middle of the run of visited points (sorted by z) around ``peak`` whose
    values all equal ``peak``'s."""
    pts = sorted(curve)
    i = pts.index(peak)
    j, k = i, i
    while j > 0 and pts[j - 1][1] == peak[1]:
        j -= 1
    while k < len(pts) - 1 and pts[k + 1][1] == peak[1]:
        k += 1
    return 0.5 * (pts[j][0] + pts[k][0])


def _hill_climb_core(probe: FocusProbe, cfg: _Config) -> _Outcome:
    coarse = _climb(probe, cfg, cfg.start, cfg.coarse, +1)
    if _all_equal(probe):
        return _Outcome(coarse.z, f"{REASON_FLAT}")
    # The fine pass starts at the estimate, heading toward the higher coarse neighbour
    # (inward from a limit).
    peak = coarse.peak
    if coarse.ahead is None:
        d = -1 if abs(peak[0] - cfg.hi) <= _Z_EPS else 1
    elif abs(coarse.z - peak[0]) > _Z_EPS:
        d = 1 if coarse.z > peak[0] else -1
    else:
        d = 1 if coarse.ahead[0] > peak[0] else -1
    fine = _climb(probe, cfg, coarse.z, cfg.fine, d)
    if fine.at_limit:
        return _Outcome(fine.z, _limit_reason(fine.z, cfg))
    return _Outcome(fine.z)


# ------------------------------------------------------------------------- bracket

#: Growth of the hopping distance while bracketing (1 = constant steps).
_GROWTH = 1.25
#: A change of F by less than this fraction of the larger value is not significant.
_SIGNIFICANT = 0.2
#: The final neighbours of the best point are at most this many fine steps away.
_FINAL_SPACING = 1.0
#: The exponent p of the blur model F ~ sigma**-p used to interpolate wide brackets.
_V_POWER = 1.0
#: Brackets wider than this many final spacings on one side use the V model.
_V_WIDE = 2.0


def _walk(
    probe: FocusProbe, cfg: _Config, start: _Point, d: int, best: _Point | None = None
) -> tuple[list[_Point], bool]:
    """Step from ``start`` in direction ``d`` until F falls significantly below the best
    value seen (``best``, else the best of this walk) (True) or a travel limit is
    reached (False). Returns the points in walking order, ``start`` first.
    The hopping distance starts at the coarse step and grows by ``_GROWTH`` each step."""
    pts = [start]
    best = start if best is None or start[1] > best[1] else best
    step = cfg.coarse
    bound = cfg.hi if d > 0 else cfg.lo
    while abs(pts[-1][0] - bound) > _Z_EPS:
        nxt = probe.sample(cfg.clip(pts[-1][0] + d * step))
        if (nxt[0] - pts[-1][0]) * d <= _Z_EPS:  # the stage did not get any further
            break
        pts.append(nxt)
        if nxt[1] > best[1]:
            best = nxt
        elif nxt[1] < best[1] * (1 - _SIGNIFICANT):
            return pts, True
        step = abs(nxt[0] - pts[-2][0]) * _GROWTH
    return pts, False


def _neighbours(pts: list[_Point], best: _Point) -> tuple[_Point | None, _Point | None]:
    below = [p for p in pts if p[0] < best[0]]
    above = [p for p in pts if p[0] > best[0]]
    return (max(below) if below else None, min(above) if above else None)


def _bracket_core(probe: FocusProbe, cfg: _Config) -> _Outcome:
    h = cfg.fine * _FINAL_SPACING
    start = probe.sample(cfg.start)
    # Head for the longer part of the travel: with no other knowledge, it is the more
    # likely to hold the peak.
    d = 1 if cfg.hi - start[0] >= start[0] - cfg.lo else -1
    pts, dropped = _walk(probe, cfg, start, d)
    best = max(pts, key=lambda p: p[1])
    rose = best[1] * (1 - _SIGNIFICANT) > start[1]
    if best is start or not (dropped or rose):
        # The peak is behind the start, or this side showed nothing: the other side.
        more, _ = _walk(probe, cfg, start, -d)
        pts = pts + more[1:]
        best = max(pts, key=lambda p: p[1])
    if _all_equal(probe):
        return _Outcome(best[0], REASON_FLAT)
    # Make sure F was seen to fall significantly on both sides of the best point (or
    # that a travel limit is there): it is the evidence that this is a peak.
    for side in (1, -1, 1):
        best = max(pts, key=lambda p: p[1])
        beyond = [p for p in pts if (p[0] - best[0]) * side > _Z_EPS]
        if not beyond or min(p[1] for p in beyond) < best[1] * (1 - _SIGNIFICANT):
            continue
        outer = max(beyond, key=lambda p: p[0] * side)
        more, _ = _walk(probe, cfg, outer, side, best)
        pts = pts + more[1:]
    best = max(pts, key=lambda p: p[1])
    a, c = _neighbours(pts, best)
    if a is not None and c is not None:
        return _Outcome(_refine(probe, a, best, c, h, cfg.approach))
    # The best point is at a travel limit: one fine step inward tells a peak at the limit
    # from one just inside it.
    inward = 1 if a is None else -1
    inner = probe.sample(cfg.clip(best[0] + inward * cfg.fine))
    far = [p for p in pts if (p[0] - inner[0]) * inward > _Z_EPS]
    if inner[1] <= best[1] or not far:
        return _Outcome(best[0], _limit_reason(best[0], cfg))
    other = min(far, key=lambda p: abs(p[0] - inner[0]))
    lo_pt, hi_pt = (best, other) if inward > 0 else (other, best)
    return _Outcome(_refine(probe, lo_pt, inner, hi_pt, h, cfg.approach))


def _v_peak(a: _Point, b: _Point, c: _Point, power: float) -> float | None:
    """The apex of the V through three measures transformed to ``g = F**(-1/power)``.

    If ``F ~ sigma**-power`` and the blur ``sigma`` grows linearly with ``|z - z0|``,
    ``g`` is a V with its apex at ``z0``: two of the points fix the slope of one branch,
    the third (with equal and opposite slope) the apex. None when not applicable."""
    if min(a[1], b[1], c[1]) <= 0:
        return None
    (za, ga), (zb, gb), (zc, gc) = ((p[0], p[1] ** (-1.0 / power)) for p in (a, b, c))
    found = []
    m = (ga - gb) / (zb - za)  # a, b on the left branch, apex in [zb, zc]
    if m > 0:
        x = 0.5 * (zb + zc) - (gc - gb) / (2 * m)
        if zb <= x <= zc:
            found.append(x)
    m = (gc - gb) / (zc - zb)  # b, c on the right branch, apex in [za, zb]
    if m > 0:
        x = 0.5 * (za + zb) + (ga - gb) / (2 * m)
        if za <= x <= zb:
            found.append(x)
    if not found:
        return None
    return sum(found) / len(found)


def _refine(probe: FocusProbe, a: _Point, b: _Point, c: _Point, h: float, approach: int) -> float:
    """Shrink the bracket ``a < b < c`` (``b`` best) until both sides are <= ``h``;
    return the Gaussian (log-parabola) vertex of the final triple.

    When both of b's neighbours are missing, the one on the ``approach`` side is
    measured first, so that the search tends to end below (for ``approach=+1``) the
    result and the final move arrives from the right side without a backlash detour."""
    tol = h * (1 + 1e-9)
    while (b[0] - a[0]) > tol or (c[0] - b[0]) > tol:
        left, right = b[0] - a[0], c[0] - b[0]
        u = None
        if max(left, right) > _V_WIDE * h:
            u = _v_peak(a, b, c, _V_POWER)
        if u is None:
            u = _log_parabolic_peak(a, b, c)
        side = 1 if u > b[0] else -1
        room = right if side > 0 else left
        offset = abs(u - b[0])
        if offset >= 0.5 * h and room > h:
            # The vertex is a better centre than b: measure it (not too near the end).
            target = b[0] + side * min(offset, room - 0.5 * h)
        else:
            # The vertex is at b: measure b's missing neighbour, one fine spacing away.
            both_missing = left > tol and right > tol
            side = approach if both_missing else (1 if right > tol else -1)
            room = right if side > 0 else left
            target = b[0] + side * (h if room > 1.5 * h else 0.5 * room)
        pt = probe.sample(target)
        if not (a[0] < pt[0] < c[0]) or abs(pt[0] - b[0]) <= _Z_EPS:
            break  # the stage cannot resolve finer positions
        if pt[1] > b[1]:
            if pt[0] > b[0]:
                a, b = b, pt
            else:
                c, b = b, pt
        elif pt[0] > b[0]:
            c = pt
        else:
            a = pt
    return _log_parabolic_peak(a, b, c)


# ----------------------------------------------------------------------------- scan


def _scan_core(probe: FocusProbe, cfg: _Config) -> _Outcome:
    n = math.floor((cfg.hi - cfg.lo) / cfg.fine + 1e-9)
    zs = [min(cfg.lo + i * cfg.fine, cfg.hi) for i in range(n + 1)]
    if cfg.hi - zs[-1] > _Z_EPS:
        zs.append(cfg.hi)
    if abs(cfg.start - cfg.hi) < abs(cfg.start - cfg.lo):
        zs.reverse()  # start from the nearer end
    pts = sorted(probe.sample(z) for z in zs)
    i = max(range(len(pts)), key=lambda k: pts[k][1])
    if i == 0 or i == len(pts) - 1:
        return _Outcome(pts[i][0], _limit_reason(pts[i][0], cfg))
    (za, fa), (zb, fb), (zc, fc) = pts[i - 1], pts[i], pts[i + 1]
    return _Outcome(parabolic_peak(za, fa, zb, fb, zc, fc))


# ---------------------------------------------------------------------- public API

_DOC_PARAMS = """
    Parameters
    ----------
    source : (stage, camera), stage, or callable
        A stage with ``move_z`` (and optionally ``travel_mm``, ``z_mm``) followed by a
        camera with ``grab``; or one object with both; or a function z (mm) -> image.
    camera : Camera, optional
        The camera when ``source`` is the stage.
    start_mm : float, optional
        Where the search starts; default the stage's current z, else the middle of the
        travel.
    coarse_step_mm : float
        The coarse hopping distance dz (> 0).
    fine_step_mm : float
        The fine hopping distance (0 < fine <= coarse).
    travel_mm : (float, float), optional
        Travel limits; default ``stage.travel_mm``. Never exceeded.
    max_acquisitions : int
        The acquisition budget (>= 3); when spent the result has ``focused=False``.
    approach : {+1, -1}
        The final move to the result is made moving in this direction (backlash).
    backlash_mm : float, optional
        How far past the result to go first when the last move would arrive from the
        wrong side; default the coarse step, clipped to the travel.
    measure : str or callable
        Focus measure name (``flexinspect.vision.focus.MEASURES``) or ``f(image)``.
    window : (x, y, w, h), optional
        Only this window of each image is measured.
    min_confidence : float
        Below this :func:`focus_confidence` the result is not focused.
    min_snr : float
        Below this rise over the noise floor (:func:`focus_significance`) the result is
        not focused; 0 turns the test off.

    Returns
    -------
    FocusResult
"""

_DOC_EXAMPLE = """
    Examples
    --------
    A simulated source: a seeded texture blurred in proportion to the distance from the
    true focus at z = 1.3 mm.

    >>> import cv2, numpy as np
    >>> texture = np.random.default_rng(0).uniform(0, 255, (64, 64)).astype(np.float32)
    >>> def image_at(z_mm):
    ...     return cv2.GaussianBlur(texture, (0, 0), 0.4 + 3.0 * abs(z_mm - 1.3))
    >>> r = {name}(image_at, start_mm=-2.0, coarse_step_mm=0.5, fine_step_mm=0.1,
    ...     travel_mm=(-3.0, 3.0){extra})
    >>> r.focused, abs(r.z_mm - 1.3) < 0.1, r.acquisitions <= {acq}
    (True, True, True)
"""


def hill_climb(
    source: Any,
    camera: Camera | None = None,
    /,
    *,
    start_mm: float | None = None,
    coarse_step_mm: float = 0.5,
    fine_step_mm: float = 0.1,
    travel_mm: tuple[float, float] | None = None,
    max_acquisitions: int = 40,
    approach: int = 1,
    backlash_mm: float | None = None,
    measure: str | MeasureFn = DEFAULT_MEASURE,
    window: Window | None = None,
    min_confidence: float = 0.1,
    min_snr: float = DEFAULT_MIN_SNR,
) -> FocusResult:
    kwargs = dict(locals())
    del kwargs["source"], kwargs["camera"]
    return _run("hill_climb", _hill_climb_core, source, camera, kwargs)


def bracket(
    source: Any,
    camera: Camera | None = None,
    /,
    *,
    start_mm: float | None = None,
    coarse_step_mm: float = 0.5,
    fine_step_mm: float = 0.1,
    travel_mm: tuple[float, float] | None = None,
    max_acquisitions: int = 40,
    approach: int = 1,
    backlash_mm: float | None = None,
    measure: str | MeasureFn = DEFAULT_MEASURE,
    window: Window | None = None,
    min_confidence: float = 0.1,
    min_snr: float = DEFAULT_MIN_SNR,
) -> FocusResult:
    kwargs = dict(locals())
    del kwargs["source"], kwargs["camera"]
    return _run("bracket", _bracket_core, source, camera, kwargs)


def scan(
    source: Any,
    camera: Camera | None = None,
    /,
    *,
    start_mm: float | None = None,
    coarse_step_mm: float = 0.5,
    fine_step_mm: float = 0.1,
    travel_mm: tuple[float, float] | None = None,
    max_acquisitions: int = 40,
    approach: int = 1,
    backlash_mm: float | None = None,
    measure: str | MeasureFn = DEFAULT_MEASURE,
    window: Window | None = None,
    min_confidence: float = 0.1,
    min_snr: float = DEFAULT_MIN_SNR,
) -> FocusResult:
    kwargs = dict(locals())
    del kwargs["source"], kwargs["camera"]
    return _run("scan", _scan_core, source, camera, kwargs)


hill_climb.__doc__ = (
    """The paper's hill-climbing search (Roh et al. 2002, section 4.2).

    Climbing mode with the coarse hopping distance dz (eq. 15): measure F(z0), step to
    z0 + dz (toward +z, or -z from the upper limit); if F went down the start is beyond
    the peak and the search climbs the other way; it continues while F rises (or stays
    equal) until F(z_{T-1}) <= F(z_T) > F(z_{T+1}), then estimates the peak from the
    three measures (eq. 16, :func:`parabolic_peak`; the middle of a plateau of equal
    values). The same is done again from that estimate with the fine step, first toward
    the higher coarse neighbour. Steps are shortened at a travel limit; a climb that
    reaches a limit still rising stops there (``focused=False``, "peak at travel limit").
    A curve of equal values is reported as flat and stops after the coarse pass.
"""
    + _DOC_PARAMS
    + _DOC_EXAMPLE.format(name="hill_climb", extra="", acq=20)
)

bracket.__doc__ = (
    """Bracket the peak with growing steps, then refine the bracket: our own search.

    1. **Bracket.** Measure the start, then step toward the longer part of the travel
       (with nothing else known, the likelier to hold the peak), the hopping distance
       starting at the coarse step and growing by 1.25 each step, until F falls
       *significantly* (by more than 20 %) below the best value seen. If the best value
       is the start, or that side showed no significant rise, walk the other side from
       the start the same way. Then make sure F was seen to fall significantly on both
       sides of the best point, walking on where it did not (a wide peak), so that the
       evidence for a peak is there. Changes smaller than 20 % are taken for noise: far
       from focus, where the curve is flat, the walk keeps going instead of turning at
       the first noisy dip, which is where hill climbing gets lost.
    2. **Refine** the bracket ``a < b < c`` (b the best so far). While a side is wider
       than two fine steps, the next z is the apex of the V through the three points
       in ``1 / F``: a focus measure falls roughly as ``1 / sigma`` of the blur, and the
       blur grows linearly with ``|z - z_focus|``, so ``1 / F`` is nearly a V with its
       apex at the focus, and the apex lands within about one fine step of the focus
       from a coarse bracket. Closer in, it is the vertex of the Gaussian through the
       three (a parabola through ``log F``). A vertex within half a fine step of b is
       not measured; b's missing neighbour one fine step away is (the one on the
       ``approach`` side first, so the search tends to end where the final move
       arrives from the right side). Until both neighbours of b are within one fine
       step.
    3. **Estimate**: the Gaussian vertex of that final triple (a sharp focus peak is much
       closer to a Gaussian than to a parabola at the fine step).

    A best point at a travel limit is checked one fine step inward: if F is lower there,
    the result is the limit with ``focused=False`` ("peak at travel limit").

    What ``bench/autofocus.py`` measured (128 x 128 1/f texture, Sobel variance, DOF
    0.25 mm, fine step DOF / 2, coarse step 2 DOF, 8-bit images, 2 % noise, linear blur,
    200 trials): from starts within 10 DOF of the focus, median error 0.06 fine step,
    95th percentile 0.11, 7.1 acquisitions on average (12 at most), against
    hill_climb's 0.08, 0.18 and 7.9; from starts anywhere in the 40-DOF travel, the
    95th percentile stays 0.11 fine step where hill_climb's is 58 fine steps (it climbs
    noise in the flat tails and stops on it). The price: about 15 % more travel than
    hill_climb from near starts, and at 5 % noise more acquisitions (8.5 against 7.6)
    where hill_climb fails one time in eight. Better accuracy with fewer acquisitions
    at 1-2 % noise, and no lost searches: that is why it is :data:`DEFAULT_SEARCH`.
"""
    + _DOC_PARAMS
    + _DOC_EXAMPLE.format(name="bracket", extra="", acq=14)
)

scan.__doc__ = (
    """Exhaustive scan of the whole travel at the fine step (a baseline).

    Measures every fine step from the end of travel nearer the start to the other end,
    then refines the largest value with :func:`parabolic_peak` on its two neighbours.
    It needs ``travel / fine_step + 1`` acquisitions: raise ``max_acquisitions``.
"""
    + _DOC_PARAMS
    + _DOC_EXAMPLE.format(name="scan", extra=", max_acquisitions=100", acq=100)
)

#: The searches by name.
SEARCHES: dict[str, Callable[..., FocusResult]] = {
    "hill_climb": hill_climb,
    "bracket": bracket,
    "scan": scan,
}

#: The default search (chosen by ``bench/autofocus.py``; see :func:`bracket`).
DEFAULT_SEARCH = "bracket"


def autofocus(
    source: Any,
    camera: Camera | None = None,
    /,
    *,
    search: str = DEFAULT_SEARCH,
    **params: Any,
) -> FocusResult:
    """Run the search named ``search`` (a key of :data:`SEARCHES`) on ``source``.

    ``autofocus(stage, camera, ...)``, ``autofocus((stage, camera), ...)`` and
    ``autofocus(image_at, travel_mm=..., ...)`` are all accepted; ``params`` are the
    search's keyword arguments. An unknown search raises ``ValueError`` listing the
    choices.

    Examples
    --------
    >>> import cv2, numpy as np
    >>> texture = np.random.default_rng(0).uniform(0, 255, (64, 64)).astype(np.float32)
    >>> def image_at(z_mm):
    ...     return cv2.GaussianBlur(texture, (0, 0), 0.4 + 3.0 * abs(z_mm - 1.3))
    >>> r = autofocus(image_at, search="hill_climb", start_mm=2.5, travel_mm=(-3.0, 3.0))
    >>> r.search, r.focused, round(r.z_mm, 1)
    ('hill_climb', True, 1.3)
    """
    try:
        fn = SEARCHES[search]
    except (KeyError, TypeError):
        raise ValueError(
            f"search: unknown search {search!r}; choose one of {', '.join(sorted(SEARCHES))}"
        ) from None
    if camera is None:
        return fn(source, **params)
    return fn(source, camera, **params)


# ------------------------------------------------------------------ group search

#: The name of the group search (``FocusResult.search`` of its results).
GROUP_SEARCH = "group"
#: Rounds of fine sampling at most, each one monotone sweep over the union of targets.
_FINE_ROUNDS = 4
#: A position within this fraction of a fine step of a lattice point (or of a travel
#: limit) is on it: the stage reports where it actually is (to its resolution), and the
#: walk steps on from there.
_LATTICE_EPS = 0.05


@dataclass(frozen=True)
class _Lattice:
    """The z positions of a group search: ``anchor + n * step`` inside ``[lo, hi]``, and
    the two travel limits. Every position is computed from its integer n, so one z is
    always the same float and the probe's cache recognises it."""

    anchor: float
    step: float
    lo: float
    hi: float

    def at(self, n: int) -> float:
        # Rounded to 1e-12 mm: 0.9 rather than 0.9000000000000001 in the curves.
        return min(max(round(self.anchor + n * self.step, 12), self.lo), self.hi)

    def snap(self, z: float) -> float:
        """The position nearest ``z``."""
        return self.at(round((z - self.anchor) / self.step))

    def shift(self, z: float, k: int) -> float:
        """The position ``k`` (non-zero) lattice steps from ``z`` (a lattice point or a
        limit between two), clipped to the travel."""
        n = (z - self.anchor) / self.step
        base = math.floor(n + _LATTICE_EPS) if k > 0 else math.ceil(n - _LATTICE_EPS)
        return self.at(base + k)


class _GroupProbe:
    """One stage and one camera for many windows: every frame is measured in each.

    ``mover`` (a :class:`FocusProbe` without a window) moves the stage and keeps the
    motion's books (travel, reversals, moves); ``members[i]`` keeps window i's books
    (curve, acquisitions, noise estimate, peak frame) through
    :meth:`FocusProbe.record`, and never moves. The budget counts grabs."""

    def __init__(self, mover: FocusProbe, members: list[FocusProbe]) -> None:
        self.mover = mover
        self.members = members
        self.grabs = 0
        self.z_samples: list[float] = []
        self._cache: dict[float, float] = {}
        #: The mean grey level and the shape of each window's least sharp frame so far,
        #: for :class:`_WalkSignificance`.
        self.low: list[tuple[float, tuple[int, int]] | None] = [None] * len(members)

    def has(self, z_mm: float) -> bool:
        return round(float(z_mm), 9) in self._cache

    def sample(self, z_mm: float) -> float:
        """Move to ``z_mm``, grab one frame, measure it in every window; the actual z.
        A z already sampled is not grabbed again."""
        key = round(float(z_mm), 9)
        if key in self._cache:
            return self._cache[key]
        if self.grabs >= self.mover.max_acquisitions:
            raise _BudgetExhausted
        z = self.mover.move(z_mm)
        image = self.mover.frame(z)
        for i, member in enumerate(self.members):
            _, value = member.record(z, image)
            if self.low[i] is None or value < min(v for _, v in member.curve[:-1]):
                crop = np.asarray(crop_window(np.asarray(image), member.window))
                self.low[i] = (float(crop.mean()), (int(crop.shape[0]), int(crop.shape[1])))
        self.grabs += 1
        self.z_samples.append(z)
        self._cache[key] = z
        return z

    def extent(self, d: int) -> float:
        """The outermost z sampled on side ``d``."""
        return max(self.z_samples) if d > 0 else min(self.z_samples)


def _best(curve: list[_Point]) -> _Point:
    return max(curve, key=lambda p: p[1])


def _varies(curve: list[_Point]) -> bool:
    """The curve changed by more than ``_SIGNIFICANT`` of its largest value."""
    values = [v for _, v in curve]
    return max(values) * (1 - _SIGNIFICANT) > min(values)


class _WalkSignificance:
    """Whether each window's curve has shown a peak rather than the noise of the far
    tails: it changed by more than ``_SIGNIFICANT`` (the rule of :func:`bracket`'s walk)
    *and* it rises at least ``min_snr`` times the spread of the measure on noise alone
    (16 seeded frames of Gaussian noise of the window's sigma about its least sharp
    frame's mean, of the window's size; not tested for a measure of the caller's, whose
    response to noise is not known).

    Far from focus a window of 64 x 64 pixels varies by 10 % from frame to frame on
    noise alone, so a 20 % "fall" on both sides of a noisy point happens there, and the
    walk would stop on it; this test tells that from a peak. It is not
    :func:`focus_significance` (noise added again to the best frame): on a frame with
    texture the measure's spread grows with the texture (signal-times-noise terms), and
    on a frame of noise, noise added again doubles its variance, so that spread would
    call a coarse sample on the shoulder of a real peak insignificant, while it stands
    far above the frame-to-frame spread of the tails, which noise alone sets. Memoised
    per curve length."""

    def __init__(self, gp: _GroupProbe, cfg: _Config) -> None:
        self.gp = gp
        self.cfg = cfg
        self._memo: dict[int, tuple[int, bool]] = {}
        self._spreads: dict[tuple[int, float, float], float] = {}

    def spread(self, i: int) -> float | None:
        """The spread of window i's measure on noise alone (None when not known)."""
        probe = self.gp.members[i]
        low = self.gp.low[i]
        if not probe.named_measure or probe.noise_sigma is None or low is None:
            return None
        sigma = max(probe.noise_sigma, QUANTISATION_SIGMA)
        key = (i, sigma, low[0])
        if key not in self._spreads:
            rng = np.random.default_rng(0)
            draws = [
                float(probe._measure(low[0] + sigma * rng.standard_normal(low[1])))
                for _ in range(_NOISE_FRAMES)
            ]
            self._spreads[key] = float(np.std(draws, ddof=1))
        return self._spreads[key]

    def __call__(self, i: int) -> bool:
        probe = self.gp.members[i]
        n = len(probe.curve)
        hit = self._memo.get(i)
        if hit is not None and hit[0] == n:
            return hit[1]
        ok = _varies(probe.curve)
        spread = self.spread(i) if ok else None
        if spread is not None and math.isfinite(spread) and spread > 0:
            values = [v for _, v in probe.curve]
            ok = (max(values) - min(values)) / spread >= self.cfg.min_snr
        self._memo[i] = (n, ok)
        return ok


def _at_limit(z: float, d: int, cfg: _Config) -> bool:
    """``z`` is the travel limit on side ``d`` (as near as the stage gets to it)."""
    return abs(z - (cfg.hi if d > 0 else cfg.lo)) <= max(_Z_EPS, _LATTICE_EPS * cfg.fine)


def _needs_side(
    curve: list[_Point],
    d: int,
    extent: float,
    cfg: _Config,
    hint: float | None,
    tol: float,
    significant: bool,
) -> bool:
    """Whether the coarse walk must go on toward ``d`` for this window. Not when the walk
    is at the travel limit there; not when the window's curve is significant (see
    :class:`_WalkSignificance`) and fell by ``_SIGNIFICANT`` beyond its best point on that
    side (the rule of :func:`bracket`'s walk); not when the window has a height estimate,
    its curve is not significant and the walk is ``tol`` past the estimate (a window
    without texture gives up there instead of dragging its group to both limits)."""
    if _at_limit(extent, d, cfg):
        return False
    if significant:
        best = _best(curve)
        beyond = [v for z, v in curve if (z - best[0]) * d > _Z_EPS]
        return not (beyond and min(beyond) < best[1] * (1 - _SIGNIFICANT))
    return not (hint is not None and (extent - hint) * d >= tol - _Z_EPS)


def _estimate(a: _Point, b: _Point, c: _Point, fine: float) -> float:
    """The peak estimate from the best point ``b`` and its measured neighbours, as
    :func:`_refine` makes it: the V apex in ``1 / F`` across a wide bracket, else the
    Gaussian (log-parabola) vertex."""
    h = fine * _FINAL_SPACING
    if max(b[0] - a[0], c[0] - b[0]) > _V_WIDE * h:
        u = _v_peak(a, b, c, _V_POWER)
        if u is not None:
            return u
    return _log_parabolic_peak(a, b, c)


def _fine_targets(
    curve: list[_Point], cfg: _Config, lat: _Lattice, sampled: Callable[[float], bool]
) -> list[float]:
    """The lattice positions this window still wants: none when its best point has
    measured neighbours within one fine step on both sides (or is at a travel limit
    with its inward fine neighbour measured); else the position nearest its peak
    estimate and that position's two lattice neighbours (the best point's missing
    neighbours when those are all ``sampled`` already, so that every round progresses)."""
    best = _best(curve)
    a, c = _neighbours(curve, best)
    reach = 1.05 * cfg.fine + 1e-6  # as fine_bracketed
    if a is None and c is None:
        return []
    if a is None or c is None:
        inward = 1 if a is None else -1
        if not _at_limit(best[0], -inward, cfg):
            return []  # the edge of a walk bounded by a height estimate: nothing to refine
        other = c if a is None else a
        assert other is not None
        if abs(other[0] - best[0]) <= reach:
            return []
        return [lat.shift(best[0], inward)]
    if best[0] - a[0] <= reach and c[0] - best[0] <= reach:
        return []
    p = lat.snap(_estimate(a, best, c, cfg.fine))
    out = [p, lat.shift(p, -1), lat.shift(p, 1)]
    if all(sampled(z) for z in out):
        out = []
        if best[0] - a[0] > reach:
            out.append(lat.shift(best[0], -1))
        if c[0] - best[0] > reach:
            out.append(lat.shift(best[0], 1))
    return out


def _group_coarse(
    gp: _GroupProbe,
    cfg: _Config,
    lat: _Lattice,
    hints: list[float | None],
    tol: float,
    significant: _WalkSignificance,
) -> None:
    """The coarse walk: until no window needs either side (see :func:`_needs_side`)."""
    m = max(1, round(cfg.coarse / cfg.fine))
    known = [h for h in hints if h is not None]
    if known:
        # Cover the estimates and a coarse step beyond them, in one monotone sweep from
        # the end nearer the stage.
        n_lead = round((float(np.median(known)) - lat.anchor) / lat.step)
        unit = m * lat.step
        lead = lat.at(n_lead)
        j_lo = round((min(known) - cfg.coarse - lead) / unit)
        j_hi = round((max(known) + cfg.coarse - lead) / unit)
        zs = sorted({lat.at(n_lead + j * m) for j in range(j_lo, j_hi + 1)})
        here = gp.mover.position
        d = 1
        if here is not None and abs(here - zs[-1]) < abs(here - zs[0]):
            zs.reverse()
            d = -1
        for z in zs:
            gp.sample(z)
    else:
        gp.sample(cfg.start)
        # As bracket: head for the longer part of the travel first.
        d = 1 if cfg.hi - cfg.start >= cfg.start - cfg.lo else -1
    stuck = {1: False, -1: False}

    def needing(side: int) -> bool:
        if stuck[side]:
            return False
        ext = gp.extent(side)
        return any(
            _needs_side(member.curve, side, ext, cfg, hints[i], tol, significant(i))
            for i, member in enumerate(gp.members)
        )

    # Each leg's hopping distance starts at the coarse step and grows by 1.25 a step, as
    # in bracket's walk (in whole fine steps: every sample stays on the lattice).
    k = m
    while True:
        if not needing(d):
            d, k = -d, m
            if not needing(d):
                return
        ext = gp.extent(d)
        z = gp.sample(lat.shift(ext, d * k))
        if (z - ext) * d <= _Z_EPS:  # the stage did not get any further
            stuck[d] = True
        k = max(k + 1, round(k * _GROWTH))


def _group_fine(gp: _GroupProbe, cfg: _Config, lat: _Lattice, skip: list[bool]) -> None:
    """Fine rounds: each samples the union of the windows' targets (:func:`_fine_targets`)
    in one sweep moving in ``approach`` (arriving at the first from the approach side,
    past it by the backlash distance first when needed), until no window wants more."""
    for _ in range(_FINE_ROUNDS):
        targets: dict[float, float] = {}
        for i, member in enumerate(gp.members):
            if skip[i]:
                continue
            for z in _fine_targets(member.curve, cfg, lat, gp.has):
                if not gp.has(z):
                    targets[round(z, 9)] = z
        if not targets:
            return
        zs = sorted(targets.values(), key=lambda z: z * cfg.approach)
        if gp.grabs >= gp.mover.max_acquisitions:
            raise _BudgetExhausted  # before a backlash move that no grab would follow
        pos = gp.mover.position
        if pos is not None and (zs[0] - pos) * cfg.approach <= _Z_EPS:
            pre = cfg.clip(zs[0] - cfg.approach * cfg.backlash)
            if abs(pre - pos) > _Z_EPS and abs(pre - zs[0]) > _Z_EPS:
                gp.mover.move(pre)
        for z in zs:
            gp.sample(z)


def _group_outcome(probe: FocusProbe, cfg: _Config, budget: str | None) -> _Outcome:
    """What the group search concluded for one window (``budget``: the reason when the
    budget ran out before this window had what it wanted)."""
    curve = probe.curve
    if not curve:
        return _Outcome(cfg.start, budget)
    best = _best(curve)
    if budget is not None:
        return _Outcome(best[0], budget)
    if _all_equal(probe):
        return _Outcome(best[0], REASON_FLAT)
    a, c = _neighbours(curve, best)
    if a is None or c is None:
        if (a is None and _at_limit(best[0], -1, cfg)) or (
            c is None and _at_limit(best[0], 1, cfg)
        ):
            return _Outcome(best[0], _limit_reason(best[0], cfg))
        return _Outcome(best[0])
    return _Outcome(_estimate(a, best, c, cfg.fine))


def _group_core(
    gp: _GroupProbe, cfg: _Config, hints: list[float | None], tol: float
) -> list[_Outcome]:
    lat = _Lattice(cfg.start, cfg.fine, cfg.lo, cfg.hi)
    significant = _WalkSignificance(gp, cfg)
    skip = [False] * len(gp.members)
    exhausted = False
    try:
        _group_coarse(gp, cfg, lat, hints, tol, significant)
        # A curve that is not significant after the walk will not be focused, and its
        # "peak" is wherever the noise put it: no fine samples for it.
        skip = [not significant(i) for i in range(len(gp.members))]
        _group_fine(gp, cfg, lat, skip)
    except _BudgetExhausted:
        exhausted = True
    reason = f"{REASON_BUDGET} ({gp.grabs} of {gp.mover.max_acquisitions})"
    out = []
    for i, member in enumerate(gp.members):
        unfinished = exhausted and bool(member.curve)
        if unfinished:
            ends = {d: gp.extent(d) for d in (1, -1)}
            sig = significant(i)
            unfinished = any(
                _needs_side(member.curve, d, ends[d], cfg, hints[i], tol, sig) for d in (1, -1)
            ) or (sig and bool(_fine_targets(member.curve, cfg, lat, gp.has)))
        out.append(_group_outcome(member, cfg, reason if unfinished or not member.curve else None))
    return out


@dataclass(frozen=True)
class GroupFocus:
    """The outcome of one focus search for a group of windows (:func:`autofocus_windows`).

    Attributes
    ----------
    results : tuple of FocusResult
        One per window, in the order of the windows: each judged on its own curve (every
        frame of the search measured in that window) by the rules of a single search;
        ``z_mm`` is that window's estimate (the stage is not moved there),
        ``acquisitions`` every frame of the search, ``travel_mm`` and ``reversals`` the
        group's, ``search`` ``"group"``, ``params`` the group's with the window's
        ``window`` and ``hint_mm``.
    grabs : int
        Frames grabbed: the cost of the search, shared by every window.
    z_samples : tuple of float
        The z of every grab, in order (actual positions).
    travel_mm : float
        Total distance moved, backlash moves included.
    reversals : int
        Changes of the direction of motion.
    params : dict
        The resolved arguments (JSON-ready), with ``windows`` and ``hints_mm``.
    search : str
        ``"group"``.
    """

    results: tuple[FocusResult, ...]
    grabs: int
    z_samples: tuple[float, ...]
    travel_mm: float
    reversals: int
    params: dict[str, Any] = field(default_factory=dict)
    search: str = GROUP_SEARCH

    def relative_sharpness(self, index: int, z_mm: float) -> float:
        """:func:`relative_sharpness` of window ``index`` at ``z_mm``."""
        return relative_sharpness(self.results[index], z_mm)

    def clusters(self, *, min_relative: float = 0.9) -> list[tuple[float, list[int]]]:
        """:func:`group_by_focus` of the results."""
        return group_by_focus(self.results, min_relative=min_relative)

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready data."""
        return {
            "search": self.search,
            "grabs": int(self.grabs),
            "z_samples": [float(z) for z in self.z_samples],
            "travel_mm": float(self.travel_mm),
            "reversals": int(self.reversals),
            "params": _json_ready(self.params),
            "results": [r.to_dict() for r in self.results],
        }


def autofocus_windows(
    source: Any,
    camera: Camera | None = None,
    /,
    *,
    windows: Sequence[Window],
    start_mm: float | None = None,
    hints_mm: Sequence[float | None] | None = None,
    coarse_step_mm: float = 0.5,
    fine_step_mm: float = 0.1,
    travel_mm: tuple[float, float] | None = None,
    max_acquisitions: int = 40,
    approach: int = 1,
    backlash_mm: float | None = None,
    measure: str | MeasureFn = DEFAULT_MEASURE,
    min_confidence: float = 0.1,
    min_snr: float = DEFAULT_MIN_SNR,
    hint_tolerance_mm: float | None = None,
) -> GroupFocus:
    """One focus search for many windows: every frame grabbed is measured in each.

    The camera sees the whole field and the lights are global, so one grab at one z
    serves every window whose part is in focus there: for k parts of about one height a
    group search costs about what one search costs, where k searches cost k times it.

    The search samples a lattice of z, ``start + n * fine_step`` (and the travel limits),
    so that every sample is shared by the windows that want it:

    1. **Coarse walk.** With height estimates (``hints_mm``), first one monotone sweep
       over the estimates and a coarse step beyond them (at the lattice multiple
       nearest the coarse step), from the end nearer the stage; without, the start,
       then toward the longer part of the travel. The walk goes on in its direction
       while some window needs that side, and turns when none does, until no window
       needs either. A window needs a side until its curve fell by 20 % (the rule of
       :func:`bracket`'s walk) beyond its best point on that side and the curve is
       *significant* (it rises ``min_snr`` times the spread of the measure on its least
       sharp frame: far from focus a small window varies by 10 % on noise alone, and a
       20 % "fall" on both sides of a noisy point would stop the walk in the tails), or
       the walk is at the travel limit there. A window with an estimate whose curve is
       not significant stops needing a side once the walk is ``hint_tolerance_mm``
       past its estimate (a window without texture would otherwise drag its group to
       both limits). Each leg's step starts at the coarse step and grows by 1.25 a
       step, as in :func:`bracket`, in whole fine steps.
    2. **Fine rounds**: for each window, its peak estimate from its best point and that
       point's measured neighbours (the V apex in ``1 / F`` across a wide bracket, the
       Gaussian vertex across a narrow one, as :func:`bracket` refines), the lattice
       position nearest it and that position's two neighbours; the union over the
       windows, deduplicated, visited in one sweep moving in ``approach`` (past the first
       by the backlash distance when the stage is on the wrong side). Repeated (at most
       4 rounds) while a window's best point lacks a measured neighbour within one fine
       step on a side (its maximum is at the edge of its fine samples). A best point at
       a travel limit wants its inward fine neighbour (a lower value there makes it a
       "peak at travel limit"). Windows whose curve is not significant get no fine
       samples: they will not be focused, and their "peak" is wherever noise put it.
    3. **Estimate** per window: the Gaussian vertex through its best point and its
       neighbours, a fine step apart, as :func:`bracket` estimates.

    Every window's result is then judged exactly as a single search's (confidence,
    ``min_snr``, bracketed at the fine step, the reasons ``REASON_*``); a window that
    still needed samples when the budget ran out is "acquisition budget exhausted"
    (with the best z seen), the others keep their results. The stage is left at the
    last sample; the caller moves it where it needs (e.g. to a cluster's z of
    :func:`group_by_focus`, with its backlash approach).

    What ``bench/autofocus.py`` measured (64 x 64 windows of 1/f texture side by side,
    the scene and steps of :func:`bracket`'s figures, 2 % noise, linear blur, starts
    anywhere in the travel, 100 trials): 8 windows within +-0.25 DOF of one height took
    10.1 grabs on average (16 at most) where 8 brackets took 70.9 (median ratio 0.14);
    4 windows 9.8 against 35.3; one window 9.2 against 8.8. Spread over +-2 DOF, 4
    windows took 14.1 against 37.2; with height estimates (1 DOF error) 8 windows took
    7.8. Every textured window was focused (the brackets: 98 %), median error 0.07
    fine step and 95th percentile 0.105 (the brackets: 0.05 and 0.12); a window without
    texture was never focused, and with estimates it did not widen the walk (9.0 grabs
    for 4 windows against 15.9 without).

    Parameters
    ----------
    source, camera
        As for :func:`bracket`: a stage and a camera, one object with both, or a
        function z (mm) -> image (then ``travel_mm`` is required).
    windows : sequence of (x, y, w, h)
        The windows (at least one), each measured on its own.
    start_mm : float, optional
        The lattice's anchor and, without estimates, the first sample; default the
        stage's z, else the middle of the travel.
    hints_mm : sequence of (float or None), optional
        One height estimate per window (e.g. from a backlight sweep), None where unknown;
        clipped into the travel.
    coarse_step_mm, fine_step_mm, travel_mm, backlash_mm, measure, min_confidence, min_snr
        As for :func:`bracket`.
    max_acquisitions : int
        The budget of grabs for the whole group (>= 3).
    approach : {+1, -1}
        The fine samples are taken moving in this direction.
    hint_tolerance_mm : float, optional
        How far past its estimate the walk goes for a window whose curve is not
        significant; default two coarse steps.

    Returns
    -------
    GroupFocus

    Examples
    --------
    Three patches of a seeded texture, in focus at 1.0, 1.05 and 1.8 mm:

    >>> import cv2, numpy as np
    >>> rng = np.random.default_rng(0)
    >>> texture = cv2.GaussianBlur(rng.uniform(0, 255, (64, 192)).astype(np.float32), (0, 0), 1)
    >>> peaks = (1.0, 1.05, 1.8)
    >>> def image_at(z_mm):
    ...     return np.hstack([
    ...         cv2.GaussianBlur(texture[:, 64 * i : 64 * i + 64], (0, 0), 0.5 + 2 * abs(z_mm - z0))
    ...         for i, z0 in enumerate(peaks)])
    >>> g = autofocus_windows(image_at, windows=[(0, 0, 64, 64), (64, 0, 64, 64),
    ...     (128, 0, 64, 64)], start_mm=-1.0, travel_mm=(-3.0, 3.0))
    >>> [(r.focused, round(r.z_mm, 2)) for r in g.results]
    [(True, 1.0), (True, 1.05), (True, 1.8)]
    >>> g.grabs <= 16  # three single searches: about 30
    True
    >>> [(round(z, 2), members) for z, members in g.clusters(min_relative=0.9)]
    [(1.02, [0, 1]), (1.8, [2])]
    """
    kwargs = dict(locals())
    for key in ("source", "camera", "windows", "hints_mm", "hint_tolerance_mm"):
        del kwargs[key]
    mover, cfg, params = _configure(GROUP_SEARCH, source, camera, window=None, **kwargs)
    if isinstance(windows, str | bytes) or not isinstance(windows, Sequence) or not windows:
        raise ValueError(
            f"windows: expected a non-empty sequence of (x, y, w, h) (got {windows!r})"
        )
    wins = [_check_window(f"windows[{i}]", w) for i, w in enumerate(windows)]
    if hints_mm is None:
        hints: list[float | None] = [None] * len(wins)
    else:
        if isinstance(hints_mm, str | bytes) or not isinstance(hints_mm, Sequence):
            raise ValueError(f"hints_mm: expected a sequence of numbers or None (got {hints_mm!r})")
        if len(hints_mm) != len(wins):
            raise ValueError(
                f"hints_mm: expected one per window ({len(wins)}), got {len(hints_mm)}"
            )
        hints = [
            None if h is None else cfg.clip(_number(f"hints_mm[{i}]", h))
            for i, h in enumerate(hints_mm)
        ]
    if hint_tolerance_mm is None:
        tol = 2 * cfg.coarse
    else:
        tol = _number("hint_tolerance_mm", hint_tolerance_mm)
        if tol < 0:
            raise ValueError(f"hint_tolerance_mm: must be >= 0 (got {hint_tolerance_mm!r})")
    del params["window"]
    params.update(windows=[list(w) for w in wins], hints_mm=list(hints), hint_tolerance_mm=tol)
    members = [
        FocusProbe(
            mover.stage,
            mover.camera,
            image_at=mover.image_at,
            travel_mm=mover.travel,
            measure=measure,
            window=w,
            max_acquisitions=mover.max_acquisitions,
        )
        for w in wins
    ]
    gp = _GroupProbe(mover, members)
    outcomes = _group_core(gp, cfg, hints, tol)
    shared = {k: v for k, v in params.items() if k not in ("windows", "hints_mm")}
    results = tuple(
        _finish(
            GROUP_SEARCH,
            member,
            mover,
            cfg,
            {**shared, "window": list(w), "hint_mm": h},
            outcome,
            outcome.z,
        )
        for member, w, h, outcome in zip(members, wins, hints, outcomes, strict=True)
    )
    return GroupFocus(
        results=results,
        grabs=gp.grabs,
        z_samples=tuple(gp.z_samples),
        travel_mm=mover.travel_mm,
        reversals=mover.reversals,
        params=params,
    )


# ------------------------------------------------------------ relative sharpness


@dataclass(frozen=True)
class _PeakModel:
    """A window's focus curve as :func:`relative_sharpness` reads it."""

    zs: np.ndarray  # sorted z of the curve (one value per z, the largest)
    fs: np.ndarray
    z_peak: float
    f_peak: float
    #: Where the vertex model applies: [a, c], the best point's measured neighbours.
    span: tuple[float, float] | None
    #: The three points the vertex model goes through, and whether it is in log F.
    triple: tuple[_Point, _Point, _Point] | None
    log: bool
    #: The vertex model's value at its vertex (log F when ``log``).
    y_peak: float = 0.0

    def relative(self, z: float) -> float:
        if z < self.zs[0] - _Z_EPS or z > self.zs[-1] + _Z_EPS:
            return 0.0
        if self.span is not None and self.triple is not None and self.span[0] <= z <= self.span[1]:
            y = _lagrange(self.triple, z, self.log)
            # In log F the ratio is exp(y - y_peak): exactly 1 at the vertex.
            rel = math.exp(y - self.y_peak) if self.log else y / self.y_peak
        else:
            rel = float(np.interp(z, self.zs, self.fs)) / self.f_peak
        return min(1.0, max(0.0, rel))


def _lagrange(triple: tuple[_Point, _Point, _Point], z: float, log: bool) -> float:
    """The parabola through the triple (in log F when ``log``) at ``z``."""
    (za, fa), (zb, fb), (zc, fc) = triple
    ya, yb, yc = (math.log(f) for f in (fa, fb, fc)) if log else (fa, fb, fc)
    return (
        ya * (z - zb) * (z - zc) / ((za - zb) * (za - zc))
        + yb * (z - za) * (z - zc) / ((zb - za) * (zb - zc))
        + yc * (z - za) * (z - zb) / ((zc - za) * (zc - zb))
    )


def _peak_model(curve: Sequence[tuple[float, float]]) -> _PeakModel | None:
    """The model of a curve, or None when it is empty or its best value is not > 0."""
    if not curve:
        return None
    pts = [(float(z), float(v)) for z, v in curve]
    best = _best(pts)
    if not best[1] > 0:
        return None
    merged: dict[float, float] = {}
    for z, v in pts:
        merged[z] = max(v, merged.get(z, -math.inf))
    zs = np.array(sorted(merged), dtype=float)
    fs = np.array([merged[z] for z in zs], dtype=float)
    a, c = _neighbours(pts, best)
    if a is None or c is None:
        return _PeakModel(zs, fs, best[0], best[1], None, None, False)
    # The same vertex as _log_parabolic_peak (the estimate of bracket and of the group
    # search), so that the model's peak is the result's z_mm.
    log = min(a[1], best[1], c[1]) > 0
    ya, yb, yc = (math.log(p[1]) for p in (a, best, c)) if log else (a[1], best[1], c[1])
    chord = ya + (yc - ya) * (best[0] - a[0]) / (c[0] - a[0])
    if not yb > chord:
        return _PeakModel(zs, fs, best[0], best[1], None, None, False)
    triple = (a, best, c)
    z_peak = parabolic_peak(a[0], ya, best[0], yb, c[0], yc)
    y_peak = _lagrange(triple, z_peak, log)
    f_peak = math.exp(y_peak) if log else y_peak
    return _PeakModel(zs, fs, z_peak, f_peak, (a[0], c[0]), triple, log, y_peak)


def relative_sharpness(result: FocusResult, z_mm: float) -> float:
    """The window's focus measure at ``z_mm`` relative to its peak, in [0, 1].

    Read from the result's curve: between the best measured point's two neighbours, the
    parabola through the three in log F (the Gaussian whose vertex is the peak estimate
    of :func:`bracket` and :func:`autofocus_windows`; in F when a value is not
    positive); elsewhere, linear interpolation between the measured points; outside the
    measured range 0 (nothing is known there). The peak is that Gaussian's vertex and
    its value (the best measured point and its value when the three do not make a
    maximum), so the sharpness is 1.0 exactly at ``result.z_mm`` for a group or bracket
    result and falls away from it on both sides. 0.0 for a curve whose best value is not
    positive. It tells how much of its focus a window keeps when another z is chosen.
    """
    z = _number("z_mm", z_mm)
    model = _peak_model(result.curve)
    return 0.0 if model is None else model.relative(z)


def _crossing(model: _PeakModel, inside: float, outside: float, level: float) -> float:
    """Bisect a monotone piece between ``inside`` (relative >= level) and ``outside``
    (below it): the innermost z found with relative >= level, to 1e-9 mm."""
    for _ in range(200):
        if abs(outside - inside) <= 1e-9:
            break
        mid = 0.5 * (inside + outside)
        if model.relative(mid) >= level:
            inside = mid
        else:
            outside = mid
    return inside


def _interval(model: _PeakModel, level: float) -> tuple[float, float]:
    ends = []
    for d in (-1, 1):
        breaks = [float(z) for z in model.zs if (z - model.z_peak) * d > _Z_EPS]
        breaks.sort(key=lambda z: z * d)
        inside = model.z_peak
        for z in breaks:
            if model.relative(z) < level:
                inside = _crossing(model, inside, z, level)
                break
            inside = z
        ends.append(inside)
    return ends[0], ends[1]


def sharpness_interval(result: FocusResult, min_relative: float = 0.9) -> tuple[float, float]:
    """The z range around the window's peak where :func:`relative_sharpness` stays at
    least ``min_relative``: ``(low, high)``, the connected part that holds the peak.

    Each piece of the curve's model is monotone on each side of the peak (the Gaussian
    within its span, straight lines between measured points), so the range is found by
    walking outward from the peak to the first measured point below ``min_relative``
    and bisecting that piece; its ends are inside (the sharpness there is at least
    ``min_relative``). It ends at the last measured point when the curve stays above.
    ``(z_mm, z_mm)`` for a curve whose best value is not positive.
    """
    level = _check_relative(min_relative)
    model = _peak_model(result.curve)
    if model is None:
        return (result.z_mm, result.z_mm)
    return _interval(model, level)


def _check_relative(min_relative: float) -> float:
    level = _number("min_relative", min_relative)
    if not 0.0 < level <= 1.0:
        raise ValueError(f"min_relative: must be in (0, 1] (got {min_relative!r})")
    return level


def _max_min_z(models: list[_PeakModel], lo: float, hi: float) -> float:
    """The z in ``[lo, hi]`` that maximises the least relative sharpness of the models:
    the best of a grid, the ends and the peaks inside, refined by a golden-section
    search in the grid cells next to it (the least of unimodal functions is unimodal,
    and within one cell it is close enough to it)."""
    if hi - lo <= 1e-9:
        return 0.5 * (lo + hi)

    def worst(z: float) -> float:
        return min(m.relative(z) for m in models)

    grid = list(np.linspace(lo, hi, 65))
    # The peaks first: on a tie (a cluster of one) the peak itself is kept.
    cands = [*(m.z_peak for m in models if lo <= m.z_peak <= hi), *grid]
    best = max(cands, key=worst)
    cell = (hi - lo) / 64
    a, b = max(lo, best - cell), min(hi, best + cell)
    ratio = (math.sqrt(5) - 1) / 2
    x1, x2 = b - ratio * (b - a), a + ratio * (b - a)
    f1, f2 = worst(x1), worst(x2)
    for _ in range(60):
        if f1 < f2:
            a, x1, f1 = x1, x2, f2
            x2 = a + ratio * (b - a)
            f2 = worst(x2)
        else:
            b, x2, f2 = x2, x1, f1
            x1 = b - ratio * (b - a)
            f1 = worst(x1)
    refined = x1 if f1 >= f2 else x2
    return refined if worst(refined) > worst(best) else best


def group_by_focus(
    results: Sequence[FocusResult], *, min_relative: float = 0.9
) -> list[tuple[float, list[int]]]:
    """Cluster the windows so that one z serves each cluster.

    Every member of a cluster keeps at least ``min_relative`` of its peak sharpness at
    the cluster's z (:func:`relative_sharpness`); there are as few clusters as possible;
    each cluster's z maximises its least member's relative sharpness. A window not
    focused (or whose curve has no positive peak) is a cluster of its own at its own
    ``z_mm``.

    Returns
    -------
    list of (z_mm, [indices])
        The clusters sorted by z; indices into ``results``, ascending.

    Notes
    -----
    Window i can share a z exactly inside its interval ``I_i``
    (:func:`sharpness_interval`), so a cluster is a set of intervals with a common point.
    Greedy: take the interval with the smallest right end ``r``, put every remaining
    interval that starts at or before ``r`` into its cluster (they all contain ``r``:
    none ends before it), repeat. It is minimal: the first interval of each cluster lies
    entirely right of the previous cluster's ``r``, so those first intervals are
    pairwise disjoint, and no z serves two disjoint intervals: any clustering needs at
    least that many clusters. The z of a cluster is then chosen inside the intersection
    of its members' intervals (where every member is at least ``min_relative``) to
    maximise the least member's sharpness.
    """
    level = _check_relative(min_relative)
    models: dict[int, _PeakModel] = {}
    spans: dict[int, tuple[float, float]] = {}
    clusters: list[tuple[float, list[int]]] = []
    for i, r in enumerate(results):
        model = _peak_model(r.curve) if r.focused else None
        if model is None:
            clusters.append((float(r.z_mm), [i]))
            continue
        models[i] = model
        spans[i] = _interval(model, level)
    remaining = sorted(spans, key=lambda i: (spans[i][1], spans[i][0], i))
    while remaining:
        stab = spans[remaining[0]][1]
        members = [i for i in remaining if spans[i][0] <= stab]
        remaining = [i for i in remaining if spans[i][0] > stab]
        lo = max(spans[i][0] for i in members)
        hi = min(spans[i][1] for i in members)
        z = _max_min_z([models[i] for i in members], lo, hi)
        clusters.append((float(z), sorted(members)))
    clusters.sort(key=lambda c: (c[0], c[1][0]))
    return clusters
