"""The focus step's policy: search, and fall back to the pattern projector.

The paper's autofocus unit is a pattern projector and a camera on a z stage (Roh et al.
2002, Fig. 1): the projector gives texture to surfaces that have none. Here the search
runs first under the recipe's focus light state; when its curve is not significant (the
noise-based test of :func:`flexinspect.vision.autofocus.focus_significance`: a plain
surface rises a few spreads of the measure's own noise, a textured one hundreds), the
search is repeated under the projector (:func:`needs_projector`, :func:`focus_window`).

What the simulator shows (``fixtures/scenes/textureless.yaml``, a 2512 resistor's plain
overglaze top, ``docs/projector.md``): under all LED layers the top's curve rises 1 to 2
spreads (not significant); under the projector *alone* it rises 270 to 830 and the
search ends 0.02 to 0.06 mm from the top; under the projector *plus* the LED layers it
rises only 45 to 290 and ends up to 0.13 mm away (the even LED light adds shot noise and
lifts the dark cells of the pattern, lowering its contrast). So the fallback state is
the projector alone, :data:`PROJECTOR_FOCUS`: every other source off.

The projector is for focusing only: the step after the focus (illumination) applies its
own complete light states, in which the projector is off (a recipe whose candidates
light it is refused, ``flexinspect.recipe.Illumination``), so its pattern never reaches
the eq. 17 rating or the lead measurement.

Pure policy over three callables (``stage.move_z``, ``camera.grab``, ``lights_apply``):
nothing here imports a backend, the simulator or the procedure.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any, Literal

import numpy as np

from flexinspect.lightstate import LightState
from flexinspect.vision import autofocus as af
from flexinspect.vision.leads import LeadGeometry

__all__ = [
    "FALLBACKS",
    "PROJECTOR_FOCUS",
    "FocusAttempt",
    "FocusOutcome",
    "focus_group",
    "focus_window",
    "needs_projector",
    "plain_top_window",
    "top_window",
]

#: The values of a recipe's ``autofocus.fallback``.
FALLBACKS = ("projector", "none")
Fallback = Literal["projector", "none"]

#: The light state of the projector fallback: the projector at 100 %, every other source
#: off (the simulator shows the LED layers only lower the pattern's contrast).
PROJECTOR_FOCUS = LightState(projector=100.0)

#: The least side (pixels) of a focus window on the body top.
MIN_TOP_PX = 8
#: What ``autofocus.region: top`` keeps clear of the top's edges (mm).
TOP_MARGIN_MM = 0.5


@dataclass(frozen=True)
class FocusAttempt:
    """One search: the light state it ran under and its result."""

    lights: LightState
    result: af.FocusResult

    @property
    def grabs(self) -> int:
        """Frames this search grabbed."""
        return self.result.acquisitions

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready summary (for a report's ``focus.attempts``)."""
        r = self.result
        return {
            "lights": self.lights.to_dict(),
            "z_mm": float(r.z_mm),
            "focused": bool(r.focused),
            "reason": r.reason,
            "snr": r.snr,
            "acquisitions": int(r.acquisitions),
        }


@dataclass(frozen=True)
class FocusOutcome:
    """What the focus step did for one window.

    Attributes
    ----------
    result : FocusResult
        The result used: the last search (the stage is at its ``z_mm``).
    attempts : tuple of FocusAttempt
        Every search in order: one, or two when the projector was used.
    fallback : "projector" or None
        The fallback used (None: the first search was used).
    """

    result: af.FocusResult
    attempts: tuple[FocusAttempt, ...]
    fallback: Literal["projector"] | None = None

    @property
    def grabs(self) -> int:
        """Frames grabbed by every search of this window."""
        return sum(a.grabs for a in self.attempts)

    @property
    def lights(self) -> LightState:
        """The light state the result used was searched under."""
        return self.attempts[-1].lights

    @property
    def fallback_reason(self) -> str | None:
        """Why the fallback was used: the first search's reason (None without one)."""
        return self.attempts[0].result.reason if self.fallback is not None else None

    def report_fields(self) -> dict[str, Any]:
        """The fields a chip's ``focus`` report gains: ``fallback`` (``"projector"`` or
        None), ``fallback_reason`` and ``attempts`` (only when there were two)."""
        return {
            "fallback": self.fallback,
            "fallback_reason": self.fallback_reason,
            "attempts": [a.to_dict() for a in self.attempts] if len(self.attempts) > 1 else None,
        }


def needs_projector(result: af.FocusResult, *, min_snr: float = af.DEFAULT_MIN_SNR) -> bool:
    """Whether a search failed for want of texture, so that the projector can help.

    True when the result is not focused because its curve is flat or its peak is not
    significant, or it stopped at a travel limit or ran out of budget on a curve that
    never rose ``min_snr`` spreads above its frames' noise (a plain surface lets the
    search wander). False when focused, when the fine step does not bracket (a recipe
    problem no texture fixes), and when the curve is significant but peaks at a limit
    (there is texture; it is in focus outside the travel).
    """
    if result.focused or result.reason is None:
        return False
    reason = result.reason
    if reason.startswith(af.REASON_BRACKET):
        return False
    if reason.startswith((af.REASON_FLAT, af.REASON_WEAK)):
        return True
    return result.snr is None or result.snr < min_snr


def focus_window(
    stage: af.ZStage,
    camera: af.Camera,
    lights_apply: Callable[[LightState], None],
    *,
    lights: LightState,
    fallback: Fallback = "projector",
    projector: LightState = PROJECTOR_FOCUS,
    search: str = af.DEFAULT_SEARCH,
    start_mm: float | None = None,
    **params: Any,
) -> FocusOutcome:
    """Autofocus one window under ``lights``; repeat under the projector when needed.

    Parameters
    ----------
    stage, camera
        ``stage.move_z(z) -> z`` (with ``travel_mm`` and ``z_mm`` when it has them) and
        ``camera.grab() -> image``, as :func:`flexinspect.vision.autofocus.autofocus`
        takes them.
    lights_apply
        Sets the station's light state (the procedure's counted ``apply``).
    lights
        The recipe's ``autofocus.lights``: the first search runs under it.
    fallback
        ``"projector"`` (the recipe default): when the first search is not focused for
        want of texture (:func:`needs_projector`), apply ``projector`` and search again
        with the same parameters from the same start; ``"none"``: one search.
    projector
        The fallback's light state (default :data:`PROJECTOR_FOCUS`, the projector
        alone).
    search, start_mm, **params
        The search and its keyword arguments (``window``, ``measure``,
        ``coarse_step_mm``, ``fine_step_mm``, ``travel_mm``, ``max_acquisitions``,
        ``min_snr``, ...). ``start_mm`` None: where the stage is when the call begins;
        both searches start there.

    Returns
    -------
    FocusOutcome
        The result used (the last search; the stage is at its z and the lights are
        those of that search), every attempt and the fallback used. The illumination
        step must apply its own light states afterwards (they set every source, the
        projector off).
    """
    if fallback not in FALLBACKS:
        raise ValueError(f"fallback: expected one of {', '.join(FALLBACKS)} (got {fallback!r})")
    if start_mm is None:
        start_mm = _stage_z(stage)
    lights_apply(lights)
    first = af.autofocus(stage, camera, search=search, start_mm=start_mm, **params)
    attempts = [FocusAttempt(lights, first)]
    min_snr = float(params.get("min_snr", af.DEFAULT_MIN_SNR))
    if fallback == "none" or not needs_projector(first, min_snr=min_snr):
        return FocusOutcome(first, tuple(attempts))
    lights_apply(projector)
    second = af.autofocus(stage, camera, search=search, start_mm=start_mm, **params)
    attempts.append(FocusAttempt(projector, second))
    return FocusOutcome(second, tuple(attempts), fallback="projector")


def focus_group(
    stage: af.ZStage,
    camera: af.Camera,
    lights_apply: Callable[[LightState], None],
    *,
    lights: LightState,
    windows: Sequence[tuple[int, int, int, int]],
    hints_mm: Sequence[float | None] | None = None,
    fallback: Fallback = "projector",
    projector: LightState = PROJECTOR_FOCUS,
    start_mm: float | None = None,
    **params: Any,
) -> list[FocusOutcome]:
    """Autofocus several windows with one search whose every grab is measured in every
    window (:func:`flexinspect.vision.autofocus.autofocus_windows`); the windows that
    need the projector (:func:`needs_projector`) are searched again together under it.

    ``hints_mm`` are the windows' heights from the backlight sweep (None: unknown);
    ``params`` the search's keyword arguments (``measure``, ``coarse_step_mm``,
    ``fine_step_mm``, ``travel_mm``, ``max_acquisitions``, ...). Returns one
    :class:`FocusOutcome` per window, in order; each attempt's result counts the frames
    that served the window (all the frames of its group's search).
    """
    if fallback not in FALLBACKS:
        raise ValueError(f"fallback: expected one of {', '.join(FALLBACKS)} (got {fallback!r})")
    if start_mm is None:
        start_mm = _stage_z(stage)
    hints = list(hints_mm) if hints_mm is not None else [None] * len(windows)
    lights_apply(lights)
    first = af.autofocus_windows(
        stage, camera, windows=list(windows), start_mm=start_mm, hints_mm=hints, **params
    )
    outcomes = [FocusOutcome(r, (FocusAttempt(lights, r),)) for r in first.results]
    if fallback == "none":
        return outcomes
    min_snr = float(params.get("min_snr", af.DEFAULT_MIN_SNR))
    redo = [i for i, r in enumerate(first.results) if needs_projector(r, min_snr=min_snr)]
    if not redo:
        return outcomes
    lights_apply(projector)
    second = af.autofocus_windows(
        stage,
        camera,
        windows=[windows[i] for i in redo],
        start_mm=start_mm,
        hints_mm=[hints[i] for i in redo],
        **params,
    )
    for i, r in zip(redo, second.results, strict=True):
        outcomes[i] = FocusOutcome(
            r, (FocusAttempt(lights, first.results[i]), FocusAttempt(projector, r)), "projector"
        )
    return outcomes


def _stage_z(stage: object) -> float | None:
    z = getattr(stage, "z_mm", None)
    if isinstance(z, bool) or not isinstance(z, int | float | np.number):
        return None
    value = float(z)
    return value if math.isfinite(value) else None


def top_window(
    shape: tuple[int, int],
    center_px: tuple[float, float],
    angle_deg: float,
    half_px: tuple[float, float],
    *,
    margin_px: float,
) -> tuple[int, int, int, int] | None:
    """The largest axis-aligned window, centred on the part, inside its plain top.

    Parameters
    ----------
    shape : (rows, cols)
        The image's shape (the window is clipped to it).
    center_px : (x, y)
        The part's centre (column, row).
    angle_deg : float
        The direction of the part's u axis in the image (degrees from +x toward +y).
    half_px : (hu, hv)
        Half the plain top's extent along u and v in pixels: for a two-terminal chip the
        body between its terminations, ``(body_length / 2 - lead_length, body_width /
        2)``; for a gull-wing part the body, ``(body_length / 2, body_width / 2)``.
    margin_px : float
        Kept clear of the top's edges (the blur of a bright termination reaches into a
        window at large defocus and makes a false peak there; 0.5 mm keeps a 2512
        resistor's curve flat under the ring light over a 10 mm travel).

    Returns
    -------
    (x, y, w, h) or None
        The window, or None when less than :data:`MIN_TOP_PX` pixels square is left.

    A centred window of half sizes ``(p, q)`` lies inside a rectangle of half sizes
    ``(a, b)`` turned by theta when ``p |cos| + q |sin| <= a`` and ``p |sin| + q |cos| <=
    b``; the area is maximised over ``p`` on a fine grid, among windows at least
    ``MIN_TOP_PX`` on each side.

    Examples
    --------
    >>> top_window((100, 200), (100.0, 50.0), 0.0, (40.0, 20.0), margin_px=5.0)
    (65, 35, 70, 30)
    """
    a = float(half_px[0]) - margin_px
    b = float(half_px[1]) - margin_px
    if a * 2 < MIN_TOP_PX or b * 2 < MIN_TOP_PX:
        return None
    t = math.radians(angle_deg)
    c, s = abs(math.cos(t)), abs(math.sin(t))
    p_max = min(a / c if c > 1e-12 else math.inf, b / s if s > 1e-12 else math.inf)
    p = np.linspace(0.0, p_max, 1025)[1:]
    with np.errstate(divide="ignore", invalid="ignore"):
        q1 = (a - p * c) / s if s > 1e-12 else np.full_like(p, np.inf)
        q2 = (b - p * s) / c if c > 1e-12 else np.full_like(p, np.inf)
    q = np.minimum(q1, q2)
    # half sizes that keep MIN_TOP_PX after rounding inward: a thin sliver of the
    # largest area is no window, a smaller square one is
    least = MIN_TOP_PX / 2 + 1
    area = np.where((p >= least) & (q >= least), p * np.minimum(q, 1e9), -1.0)
    i = int(np.argmax(area))
    if area[i] < 0:
        return None
    hp, hq = float(p[i]), float(min(q[i], 1e9))
    cx, cy = center_px
    rows, cols = shape
    x0 = max(math.ceil(cx - hp), 0)
    y0 = max(math.ceil(cy - hq), 0)
    x1 = min(math.floor(cx + hp), cols)
    y1 = min(math.floor(cy + hq), rows)
    if x1 - x0 < MIN_TOP_PX or y1 - y0 < MIN_TOP_PX:
        return None
    return (int(x0), int(y0), int(x1 - x0), int(y1 - y0))


def plain_top_window(
    shape: tuple[int, int],
    geometry: LeadGeometry,
    center_px: tuple[float, float],
    angle_deg: float,
    pixel_size_mm: float,
    *,
    margin_mm: float = TOP_MARGIN_MM,
) -> tuple[int, int, int, int] | None:
    """The focus window of ``autofocus.region: top``: the part's plain body top.

    ``center_px`` and ``angle_deg`` are the silhouette's centroid and long-side angle
    (:class:`flexinspect.vision.segment.Blob`); the geometry tells whether the long side
    is the part's u axis (a chip, a capacitor) or its v axis (a SOIC, whose lead span is
    longer than its body). The top is the body between a chip's terminations, or the
    whole body of a gull-wing part or of a capacitor whose terminals protrude; the window
    keeps ``margin_mm`` clear of its edges (:func:`top_window`). None when too little is
    left (the caller focuses on the whole window then).
    """
    eu, ev = geometry.envelope_mm
    u_angle = angle_deg if eu >= ev else angle_deg - 90.0
    hu = geometry.body_length_mm / 2
    protrudes = eu > geometry.body_length_mm + 1e-6
    if geometry.layout == "two-terminal" and not protrudes:
        hu -= geometry.lead_length_mm
    hv = geometry.body_width_mm / 2
    return top_window(
        shape,
        center_px,
        u_angle,
        (hu / pixel_size_mm, hv / pixel_size_mm),
        margin_px=margin_mm / pixel_size_mm,
    )
