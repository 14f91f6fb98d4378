"""Lead measurement in the best-lit image (Roh et al. 2002, section 5, Fig. 10 step 4).

Under the LED ring the leads (specular tin) are bright, the epoxy body and the stage dark;
the paper inspects "the number, the size, and the pitch of the leads". This module
measures them with sub-pixel edges and reports what it finds; pass or fail against
tolerances is the procedure's job.

The part frame
--------------
Coordinates (u, v) run from the part's centre: u along the lead rows of a ``"dual"``
part (its ``body_length_mm``), or along the axis through the two terminals of a
``"two-terminal"`` part; v across. Seen in the image, +u points along ``angle_deg``
(degrees from the column axis towards the row axis, the convention of
:attr:`flexinspect.vision.segment.Blob.angle_deg`) and +v a quarter turn against it, so
the frame is right-handed with y up (the simulator's stage frame: its counter-clockwise
``rotation_deg`` r appears as ``angle_deg = -r``). Sides are named by their outward
direction: ``"-v"`` and ``"+v"`` (dual), ``"-u"`` and ``"+u"`` (two-terminal). Leads are
numbered as on a data sheet: pin 1 at the -u end of the -v row, counting along +u, then
back along the +v row; terminals 1 (-u) and 2 (+u).

A part whose leads are symmetric under a half turn looks the same rotated by 180
degrees, and nothing in these images tells pin 1: the frame is taken with ``angle_deg``
in (-90, 90] (or nearest the hint when the hint, with ``axis="u"``, lies outside), so a
part placed the other way round is reported as its twin (side -v <-> +v, pin k <-> k + n).

Method
------
1. **Orientation.** The hint (the backlight silhouette's rectangle, ambiguous by 90 and
   180 degrees) gives two candidate frames a quarter turn apart; the one whose nominal
   lead rectangles are brightest against the gaps between them wins (for a SOIC-8 the
   silhouette's long side is the lead span, 6.00 > 4.90 mm, across the rows).
2. **Detection.** For each side, the image is resampled in the part frame
   (``cv2.remap``) over the band where the leads should be; the profile along the row
   (a high percentile across the band) is cut at half-way between the gaps and the
   brightest lead into runs: one candidate lead per run. A nominal position without a
   run is a missing lead (a lead is never invented); a run at no nominal position is an
   extra lead.
3. **Sub-pixel edges.** Each lead is resampled along its own centre line at a quarter
   pixel (bicubic): cross profiles in slices along the lead give its two side edges,
   and a profile along it gives its inner end (the body edge) and its tip. Each edge is
   the crossing, found coming from outside the lead and interpolated linearly, of the
   level half-way between the lead's plateau next to the edge and the background beyond
   it, both medians of the profile 3 to 8 px from the edge. Width is the contrast-weighted
   mean over the slices, corrected for the lead's slant; the slices' centres fit the
   lead's centre line (a bent lead is a slanted line).
4. **Pose.** The part's centre and angle are refitted to the leads' centres against
   their nominal places (a least-squares rigid fit, Procrustes, with leads far off their
   places left out), and steps 2-3 repeat until the pose is still.

References
----------
Roh, Lee, Kim, Cho, "A Visual Inspection System with Flexible Illumination and
Auto-focusing", Proc. SPIE 4902, 2002, section 5.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Collection
from dataclasses import asdict, dataclass, field
from typing import Any, Literal

import cv2
import numpy as np

from flexinspect.vision.scale import full_scale_of

Layout = Literal["dual", "two-terminal"]
Axis = Literal["long", "u"]
Window = tuple[int, int, int, int]

_STEP = 0.25  # sampling step of the edge profiles, px
_NEAR = 3.0  # plateau / background windows start this far from an edge, px
_SPAN = 5.0  # ... and are this long, px
_PAD = 9.0  # profiles reach this far beyond a lead's expected edges, px
_STEP_SIGMAS = 6.0  # least step of a lead's end against its local background: profile sigmas
_STEP_FRACTION = 0.04  # ... and fraction of the lead's contrast


@dataclass(frozen=True)
class LeadGeometry:
    """The nominal lead geometry of a family, in mm (the recipe's numbers).

    Parameters
    ----------
    layout : {"dual", "two-terminal"}
        ``"dual"``: two rows of leads along the body's length (on its sides at
        v = +-body_width / 2, SOIC); ``"two-terminal"``: one lead at each end of the body
        length (a chip's metallised terminations, a capacitor's terminals).
    per_side : int
        Leads in each row (1 for two-terminal parts).
    pitch_mm : float or None
        Dual: centre-to-centre distance of neighbouring leads in a row (required when
        ``per_side`` > 1). Two-terminal: the distance between the two terminals' centres
        if known; None lets the image decide whether the terminals lie within the body
        length (a chip, centres at +-(body_length - lead_length) / 2) or protrude beyond
        it (a capacitor, +-(body_length + lead_length) / 2).
    lead_width_mm : float
        Width of a lead across its own axis (for a two-terminal part: across u).
    lead_length_mm : float
        Visible length of a lead: from the body edge to the tip (dual, a capacitor's
        terminal), or a chip termination's length.
    body_length_mm, body_width_mm : float
        The body along u and along v.

    Examples
    --------
    >>> soic8 = LeadGeometry("dual", 4, 1.27, 0.41, 1.05, 4.90, 3.90)
    >>> soic8.n_leads, soic8.sides, soic8.envelope_mm
    (8, ('-v', '+v'), (4.9, 6.0))
    """

    layout: Layout
    per_side: int
    pitch_mm: float | None
    lead_width_mm: float
    lead_length_mm: float
    body_length_mm: float
    body_width_mm: float

    def __post_init__(self) -> None:
        if self.layout not in ("dual", "two-terminal"):
            raise ValueError(f"layout: expected 'dual' or 'two-terminal', got {self.layout!r}")
        if not isinstance(self.per_side, int) or self.per_side < 1:
            raise ValueError(f"per_side: must be an integer >= 1 (got {self.per_side!r})")
        if self.layout == "two-terminal" and self.per_side != 1:
            raise ValueError(f"per_side: a two-terminal part has 1 lead per side ({self.per_side})")
        for name in ("lead_width_mm", "lead_length_mm", "body_length_mm", "body_width_mm"):
            value = getattr(self, name)
            if not (isinstance(value, int | float) and math.isfinite(value) and value > 0):
                raise ValueError(f"{name}: must be a finite number > 0 (got {value!r})")
        if self.pitch_mm is not None and not (math.isfinite(self.pitch_mm) and self.pitch_mm > 0):
            raise ValueError(f"pitch_mm: must be > 0 or None (got {self.pitch_mm!r})")
        if self.layout == "dual" and self.per_side > 1:
            if self.pitch_mm is None:
                raise ValueError("pitch_mm: required when a row has more than one lead")
            if self.pitch_mm <= self.lead_width_mm:
                raise ValueError(
                    f"pitch_mm: must exceed lead_width_mm ({self.pitch_mm} <= {self.lead_width_mm})"
                )

    @property
    def n_leads(self) -> int:
        """The nominal number of leads."""
        return 2 * self.per_side

    @property
    def sides(self) -> tuple[str, str]:
        """The two sides, by outward direction in the part frame."""
        return ("-v", "+v") if self.layout == "dual" else ("-u", "+u")

    @property
    def envelope_mm(self) -> tuple[float, float]:
        """Extent (along u, along v) of the rectangle holding body and leads."""
        if self.layout == "dual":
            row = (self.per_side - 1) * (self.pitch_mm or 0.0) + self.lead_width_mm
            return (
                round(max(self.body_length_mm, row), 9),
                round(self.body_width_mm + 2 * self.lead_length_mm, 9),
            )
        reach = (
            self.pitch_mm + self.lead_length_mm
            if self.pitch_mm is not None
            else self.body_length_mm
        )
        return (
            round(max(self.body_length_mm, reach), 9),
            round(max(self.body_width_mm, self.lead_width_mm), 9),
        )

    def terminal_centres_mm(self) -> tuple[float, ...]:
        """Two-terminal parts: the candidate distances of a terminal's centre from the
        part centre (one when ``pitch_mm`` is given, else inside and protruding)."""
        if self.pitch_mm is not None:
            return (self.pitch_mm / 2,)
        half, l2 = self.body_length_mm / 2, self.lead_length_mm / 2
        return (half - l2, half + l2)

    def nominal_leads(self) -> list[tuple[str, int, float]]:
        """(side, index, across position in mm) of each nominal lead, in pin order.

        The across position is u for a dual part, v (0) for a two-terminal one.
        """
        if self.layout == "two-terminal":
            return [("-u", 1, 0.0), ("+u", 2, 0.0)]
        n, p = self.per_side, self.pitch_mm or 0.0
        out = [("-v", k + 1, (k - (n - 1) / 2) * p) for k in range(n)]
        out += [("+v", n + k + 1, ((n - 1) / 2 - k) * p) for k in range(n)]
        return out


@dataclass(frozen=True)
class Lead:
    """One measured lead.

    ``center_px`` is (x, y) in full-frame pixels; ``center_mm`` is (u, v) in the part
    frame from the measured part centre. ``width`` is across the lead's own axis,
    ``length`` from its inner end (the body edge, or a termination's inner edge) to its
    tip. ``offset_mm``: displacement of the lead's tip along the row from its nominal
    place (positive towards +u for dual parts, +v for two-terminal ones); ``sweep_mm``:
    how far the tip lies along the row from the lead's root (a bent lead); ``row_offset_mm``:
    the tip's distance outward from the line fitted through the tips of its row (for a
    side with one lead: from its nominal tip). ``contrast``: lead plateau minus background,
    in the image's grey levels. ``index`` is the nominal pin number (None for an extra
    lead).
    """

    side: str
    index: int | None
    center_px: tuple[float, float]
    center_mm: tuple[float, float]
    tip_px: tuple[float, float]
    width_mm: float
    length_mm: float
    width_px: float
    length_px: float
    offset_mm: float
    sweep_mm: float
    row_offset_mm: float
    contrast: float

    def to_dict(self) -> dict[str, Any]:
        """A JSON-ready mapping (floats rounded to 1e-4)."""
        return _rounded(asdict(self))


@dataclass(frozen=True)
class Pitch:
    """The distance along the row between the centres of two neighbouring leads ``a``
    and ``b`` (nominal neighbours, both found) on ``side``; for a two-terminal part the
    distance between the two terminals' centres (``side`` empty, ``a`` = 1, ``b`` = 2)."""

    side: str
    a: int
    b: int
    mm: float


@dataclass(frozen=True)
class LeadMeasurement:
    """What :func:`measure_leads` found.

    ``leads`` are the leads at nominal places, in pin order; ``extra`` those at none;
    ``missing`` the (side, index) of nominal places without a lead. ``pitch_mm`` lists
    the distances along the row between the centres of neighbouring leads (nominal
    neighbours both present), side after side; for a two-terminal part it holds the one
    distance between the two terminals' centres. ``body_length_mm`` and ``body_width_mm``
    are None where the image does not show the body's edges.
    """

    angle_deg: float
    center_px: tuple[float, float]
    pixel_size_mm: float
    expected: int
    leads: list[Lead]
    per_side: dict[str, int]
    pitch_mm: list[float]
    missing: list[tuple[str, int]]
    extra: list[Lead]
    body_length_mm: float | None
    body_width_mm: float | None
    notes: list[str] = field(default_factory=list)
    pitches: list[Pitch] = field(default_factory=list)

    @property
    def count(self) -> int:
        """Leads found at nominal places."""
        return len(self.leads)

    def to_dict(self) -> dict[str, Any]:
        """A JSON-ready mapping: the fields plus ``count`` (floats rounded to 1e-4)."""
        out = {
            "count": self.count,
            "expected": self.expected,
            "angle_deg": self.angle_deg,
            "center_px": list(self.center_px),
            "pixel_size_mm": self.pixel_size_mm,
            "per_side": dict(self.per_side),
            "pitch_mm": list(self.pitch_mm),
            "leads": [lead.to_dict() for lead in self.leads],
            "missing": [[side, index] for side, index in self.missing],
            "extra": [lead.to_dict() for lead in self.extra],
            "body_length_mm": self.body_length_mm,
            "body_width_mm": self.body_width_mm,
            "notes": list(self.notes),
        }
        return _rounded(out)


def _rounded(value: Any) -> Any:
    if isinstance(value, float):
        return round(value, 4)
    if isinstance(value, dict):
        return {k: _rounded(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_rounded(v) for v in value]
    return value


# -- frames -----------------------------------------------------------------------------


@dataclass(frozen=True)
class _Pose:
    cx: float  # window-relative column of the part centre
    cy: float
    theta: float  # radians, +u direction in (col, row)

    def to_image(self, u: np.ndarray, v: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        c, s = math.cos(self.theta), math.sin(self.theta)
        return self.cx + u * c + v * s, self.cy + u * s - v * c


def _side_uv(side: str, a: np.ndarray, s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Part-frame (u, v) of side coordinates: a along the row, s outward from the centre."""
    if side == "-v":
        return a, -s
    if side == "+v":
        return a, s
    if side == "-u":
        return -s, a
    return s, a


def _wrap_deg(angle: float, around: float = 0.0) -> float:
    """``angle`` plus a multiple of 180 in (around - 90, around + 90]."""
    out = (angle - around + 90.0) % 180.0 - 90.0
    if out == -90.0:
        out = 90.0
    return out + around


def _u_angle(geometry: LeadGeometry, angle_deg: float, axis: Axis) -> float:
    """The u-axis angle implied by a hint (degrees)."""
    if axis == "u":
        return angle_deg
    eu, ev = geometry.envelope_mm
    return angle_deg if eu >= ev else angle_deg - 90.0


def lead_mask(
    shape: tuple[int, int],
    geometry: LeadGeometry,
    center_px: tuple[float, float],
    angle_deg: float,
    pixel_size_mm: float,
    *,
    margin_px: float = 2,
    axis: Axis = "long",
    sides: Collection[str] | None = None,
    outer_fraction: float = 1.0,
) -> np.ndarray:
    """Where the leads should be: a boolean mask of the nominal lead rectangles.

    Used to score the illumination on the leads only (eq. 17 on a mask), and, with
    ``sides``, to focus on one row of leads.

    Parameters
    ----------
    shape : tuple of int
        (rows, columns) of the mask.
    geometry : LeadGeometry
        The nominal geometry.
    center_px : tuple of float
        The part's centre (x, y) in pixels (e.g. the silhouette's centroid).
    angle_deg : float
        With ``axis="long"``, the angle of the silhouette's long side
        (:attr:`~flexinspect.vision.segment.Blob.angle_deg`), from which the geometry
        tells the rows' direction; with ``axis="u"``, the part's u axis
        (:attr:`LeadMeasurement.angle_deg`).
    pixel_size_mm : float
        Object-side size of a pixel.
    margin_px : float
        Grown on every side of each rectangle.
    axis : {"long", "u"}
        What ``angle_deg`` is the angle of.
    sides : collection of str, optional
        Only the leads on these sides (names of :attr:`LeadGeometry.sides`).
    outer_fraction : float
        Keep only this outer fraction of each lead's length, toward its tip (e.g. 0.5:
        the foot of a gull-wing lead, the part that lies on the pad).

    Returns
    -------
    ndarray of bool, shape ``shape``
        True on the leads. For a two-terminal part with ``pitch_mm`` None both candidate
        places of each terminal are marked.
    """
    if len(shape) != 2 or min(shape) < 1:
        raise ValueError(f"shape: expected (rows, columns) > 0, got {shape!r}")
    _check_pose_args(center_px, angle_deg, pixel_size_mm)
    if margin_px < 0:
        raise ValueError(f"margin_px: must be >= 0 (got {margin_px})")
    if axis not in ("long", "u"):
        raise ValueError(f"axis: expected 'long' or 'u', got {axis!r}")
    theta = math.radians(_wrap_deg(_u_angle(geometry, angle_deg, axis)))
    pose = _Pose(float(center_px[0]), float(center_px[1]), theta)
    p = pixel_size_mm
    mask = np.zeros(shape, np.uint8)
    half_w = geometry.lead_width_mm / 2 / p + margin_px
    if not 0 < outer_fraction <= 1:
        raise ValueError(f"outer_fraction: expected 0 < f <= 1 (got {outer_fraction})")
    if sides is not None and not set(sides) <= set(geometry.sides):
        raise ValueError(f"sides: expected some of {geometry.sides}, got {sorted(sides)}")
    for side, _, across in geometry.nominal_leads():
        if sides is not None and side not in sides:
            continue
        for s0, s1 in _nominal_ranges(geometry):
            s0 = s1 - outer_fraction * (s1 - s0)
            a0, a1 = across / p - half_w, across / p + half_w
            lo, hi = s0 / p - margin_px, s1 / p + margin_px
            a = np.array([a0, a1, a1, a0])
            s = np.array([lo, lo, hi, hi])
            x, y = pose.to_image(*_side_uv(side, a, s))
            pts = np.stack([x, y], axis=1)
            cv2.fillPoly(mask, [np.round(pts * 16).astype(np.int32)], 1, cv2.LINE_8, 4)
    return mask.astype(bool)


@dataclass(frozen=True)
class NominalLead:
    """Where a lead should be: its side, pin number and rectangle in the image.

    ``corners_px`` are the rectangle's four corners (x, y) in full-frame pixels, in
    order around it; ``center_px`` its centre.
    """

    side: str
    index: int
    center_px: tuple[float, float]
    corners_px: tuple[tuple[float, float], ...]


def nominal_lead_boxes(
    geometry: LeadGeometry,
    center_px: tuple[float, float],
    angle_deg: float,
    pixel_size_mm: float,
    *,
    axis: Axis = "u",
) -> list[NominalLead]:
    """The nominal rectangle of every lead for a part at ``center_px``, ``angle_deg``.

    With the default ``axis="u"`` the pose is a measured one (the
    :attr:`LeadMeasurement.center_px` and :attr:`~LeadMeasurement.angle_deg` of
    :func:`measure_leads`), and the sides and pin numbers are those the measurement uses,
    so the place of a lead it reports missing is the box of the same side and index.
    With ``axis="long"`` the angle is the silhouette's (as for :func:`lead_mask`) and the
    naming holds only up to a half turn. In pin order; for a two-terminal part without
    ``pitch_mm`` each terminal has one box per candidate place
    (:meth:`LeadGeometry.terminal_centres_mm`: within the body length, then protruding).

    Examples
    --------
    >>> g = LeadGeometry("two-terminal", 1, 2.0, 0.5, 0.5, 2.5, 1.0)
    >>> [(b.side, b.index, b.center_px) for b in nominal_lead_boxes(g, (50, 40), 0, 0.1)]
    [('-u', 1, (40.0, 40.0)), ('+u', 2, (60.0, 40.0))]
    """
    _check_pose_args(center_px, angle_deg, pixel_size_mm)
    if axis not in ("long", "u"):
        raise ValueError(f"axis: expected 'long' or 'u', got {axis!r}")
    u_deg = float(angle_deg) if axis == "u" else _wrap_deg(_u_angle(geometry, angle_deg, axis))
    pose = _Pose(float(center_px[0]), float(center_px[1]), math.radians(u_deg))
    p = float(pixel_size_mm)
    half_w = geometry.lead_width_mm / 2 / p
    out: list[NominalLead] = []
    for side, index, across in geometry.nominal_leads():
        for s0, s1 in _nominal_ranges(geometry):
            a = np.array([across / p - half_w, across / p + half_w] * 2)
            a[2:] = a[2:][::-1]
            s = np.array([s0, s0, s1, s1]) / p
            x, y = pose.to_image(*_side_uv(side, a, s))
            mid = _side_uv(side, np.array(across / p), np.array(0.5 * (s0 + s1) / p))
            cx, cy = pose.to_image(*mid)
            out.append(
                NominalLead(
                    side=side,
                    index=index,
                    center_px=(float(cx), float(cy)),
                    corners_px=tuple((float(xi), float(yi)) for xi, yi in zip(x, y, strict=True)),
                )
            )
    return out


def _nominal_ranges(geometry: LeadGeometry) -> list[tuple[float, float]]:
    """Candidate (inner, tip) distances from the centre (mm) of each side's leads."""
    L = geometry.lead_length_mm
    if geometry.layout == "dual":
        return [(geometry.body_width_mm / 2, geometry.body_width_mm / 2 + L)]
    return [(c - L / 2, c + L / 2) for c in geometry.terminal_centres_mm()]


def _check_pose_args(
    center_px: tuple[float, float], angle_deg: float, pixel_size_mm: float
) -> None:
    try:
        cx, cy = (float(v) for v in center_px)
    except (TypeError, ValueError):
        raise ValueError(f"center_px: expected (x, y), got {center_px!r}") from None
    if not (math.isfinite(cx) and math.isfinite(cy)):
        raise ValueError(f"center_px: must be finite (got {center_px!r})")
    if not math.isfinite(float(angle_deg)):
        raise ValueError(f"angle_deg: must be finite (got {angle_deg!r})")
    if not (math.isfinite(float(pixel_size_mm)) and pixel_size_mm > 0):
        raise ValueError(f"pixel_size_mm: must be > 0 (got {pixel_size_mm!r})")


# -- profiles and edges -----------------------------------------------------------------


def _sample(
    img: np.ndarray,
    pose: _Pose,
    side: str,
    a: np.ndarray,
    s: np.ndarray,
    interpolation: int = cv2.INTER_CUBIC,
) -> np.ndarray:
    """Image values at side coordinates (a, s) (px, arrays of one shape, at most 2-D)."""
    u, v = _side_uv(side, a, s)
    x, y = pose.to_image(u, v)
    xs = np.ascontiguousarray(np.atleast_2d(x), dtype=np.float32)
    ys = np.ascontiguousarray(np.atleast_2d(y), dtype=np.float32)
    out = cv2.remap(img, xs, ys, interpolation, borderMode=cv2.BORDER_REPLICATE)
    return out.reshape(np.shape(a))


def _crossing(x: np.ndarray, q: np.ndarray, level: float, from_start: bool) -> float | None:
    """Where ``q`` first rises to ``level`` coming from one end, linearly interpolated."""
    if not from_start:
        r = _crossing(x[::-1], q[::-1], level, True)
        return r
    above = q >= level
    if not above.any() or above[0]:
        return None
    j = int(np.argmax(above))
    q0, q1 = float(q[j - 1]), float(q[j])
    t = (level - q0) / (q1 - q0) if q1 != q0 else 0.5
    return float(x[j - 1] + t * (x[j] - x[j - 1]))


def _between(x: np.ndarray, q: np.ndarray, lo: float, hi: float) -> np.ndarray:
    """The samples of ``q`` whose positions lie in [lo, hi]; ``x`` is ascending (every
    profile here is sampled on an arange), so this is a slice, not a mask."""
    a, b = (lo, hi) if lo <= hi else (hi, lo)
    i0 = int(np.searchsorted(x, a, side="left"))
    i1 = int(np.searchsorted(x, b, side="right"))
    return q[i0:i1]


def _median_between(x: np.ndarray, q: np.ndarray, lo: float, hi: float) -> float | None:
    v = _between(x, q, lo, hi)
    n = len(v)
    if n < 3:
        return None
    # np.median's overhead dominates on these few samples: sort them instead
    v = np.sort(v)
    m = n // 2
    return float(v[m]) if n % 2 else 0.5 * (float(v[m - 1]) + float(v[m]))


@dataclass(frozen=True)
class _Run:
    """A bright run of a profile: its edges, plateau levels next to them, background."""

    left: float
    right: float
    hi_left: float
    hi_right: float
    lo_left: float
    lo_right: float

    @property
    def contrast(self) -> float:
        return 0.5 * (self.hi_left + self.hi_right - self.lo_left - self.lo_right)


def _crossings(x: np.ndarray, q: np.ndarray, level: float) -> tuple[np.ndarray, np.ndarray]:
    """All rising and all falling crossings of ``level`` (linearly interpolated)."""
    above = q >= level
    j = np.flatnonzero(above[1:] != above[:-1])
    q0, q1 = q[j], q[j + 1]
    t = np.where(q1 != q0, (level - q0) / np.where(q1 != q0, q1 - q0, 1.0), 0.5)
    pos = x[j] + t * (x[j + 1] - x[j])
    rising = above[j + 1]
    return pos[rising], pos[~rising]


def _nearest(values: np.ndarray, target: float) -> float | None:
    if not len(values):
        return None
    return float(values[np.argmin(np.abs(values - target))])


def _bright_run(
    x: np.ndarray,
    q: np.ndarray,
    *,
    plateau: str = "edge",
    expect: tuple[float, float] | None = None,
    min_step: float = 0.0,
) -> _Run | None:
    """Sub-pixel edges of the bright run of profile ``q`` (sampled at ``x``, px).

    Coarse edges: without ``expect``, the outermost crossings of half-way between the
    profile's extremes; with ``expect`` (the expected left and right edges), the rising
    and the falling crossing nearest to them of half-way between the run's plateau (90th
    percentile between the expected edges) and the profile's minimum, so that brighter
    things beyond the run (a capacitor's can next to its terminal) do not matter. Then,
    per edge, the plateau (inside) and the background (outside), medians over ``_SPAN``
    px starting ``_NEAR`` px from the coarse edge, and the crossing of their mean nearest
    to the coarse edge. ``plateau="centre"`` takes the plateau as the median of the run's
    middle half instead (a uniform lead across its width).

    ``min_step`` (grey levels, with ``expect``) adapts the edges to the local contrast:
    where no crossing of the run's half level lies near an expected edge (the run meets
    something nearly as bright as itself there: a chip's termination against its white
    body, a side dimly lit), the edge is the crossing of the level half-way between the
    plateau and the local background just beyond that expected edge, provided the
    plateau stands at least ``min_step`` above it; and each refined edge must step by
    ``min_step`` between its plateau and its background.
    """
    if len(q) < 8:
        return None
    if expect is None:
        t0 = 0.5 * (float(q.max()) + float(q.min()))
        left0, right0 = _crossing(x, q, t0, True), _crossing(x, q, t0, False)
    else:
        e0, e1 = expect
        hi0 = _percentile_between(x, q, e0, e1, 90)
        if hi0 is None:
            return None
        t0 = 0.5 * (hi0 + float(q.min()))
        rising, falling = _crossings(x, q, t0)
        left0, right0 = _nearest(rising, e0), _nearest(falling, e1)
        if min_step > 0:
            reach = max(_NEAR + 2.0, 0.2 * (e1 - e0))  # the length's tolerance, about
            if left0 is None or abs(left0 - e0) > reach:
                left0 = _local_edge(x, q, hi0, e0, -1.0, min_step, reach)
            if right0 is None or abs(right0 - e1) > reach:
                right0 = _local_edge(x, q, hi0, e1, 1.0, min_step, reach)
    if left0 is None or right0 is None or right0 - left0 < 1.0:
        return None
    out: list[float] = []
    for _ in range(2):  # refine the windows once around the refined edges
        lo_l = _median_between(x, q, left0 - _NEAR - _SPAN, left0 - _NEAR)
        lo_r = _median_between(x, q, right0 + _NEAR, right0 + _NEAR + _SPAN)
        if plateau == "centre" or right0 - left0 < 2 * (_NEAR + 1):
            quarter = (right0 - left0) / 4
            hi = _median_between(x, q, left0 + quarter, right0 - quarter)
            hi_l = hi_r = hi
        else:
            hi_l = _median_between(x, q, left0 + _NEAR, left0 + _NEAR + _SPAN)
            hi_r = _median_between(x, q, right0 - _NEAR - _SPAN, right0 - _NEAR)
        if lo_l is None or lo_r is None or hi_l is None or hi_r is None:
            return None
        if hi_l - lo_l <= min_step or hi_r - lo_r <= min_step:
            return None
        rising, _ = _crossings(x, q, 0.5 * (hi_l + lo_l))
        _, falling = _crossings(x, q, 0.5 * (hi_r + lo_r))
        left, right = _nearest(rising, left0), _nearest(falling, right0)
        if left is None or right is None or right <= left:
            return None
        left0, right0 = left, right
        out = [left, right, hi_l, hi_r, lo_l, lo_r]
    return _Run(*out)


def _local_edge(
    x: np.ndarray,
    q: np.ndarray,
    plateau: float,
    expected: float,
    outward: float,
    min_step: float,
    reach: float,
) -> float | None:
    """The edge of a bright run near ``expected`` against its local background.

    The background is the line fitted to ``q`` from ``_NEAR`` to ``_NEAR + 3 * _SPAN``
    px beyond ``expected`` (``outward`` -1: the run's left edge, +1: its right edge), so
    a smooth fall of the light across a part is not taken for a step; the plateau the
    median from ``_NEAR`` to ``_NEAR + _SPAN`` px inside (``plateau``, the run's level,
    where that window holds too few samples). The edge is the crossing nearest
    ``expected`` (within ``reach`` px) of the level half-way between them at the edge;
    None where the plateau stands less than ``min_step`` above the background's line
    extended under it.
    """
    a, b = expected + outward * _NEAR, expected + outward * (_NEAR + 3 * _SPAN)
    lo, hi = min(a, b), max(a, b)
    i0 = int(np.searchsorted(x, lo, side="left"))
    i1 = int(np.searchsorted(x, hi, side="right"))
    if i1 - i0 < 8:
        return None
    slope, icpt = np.polyfit(x[i0:i1], q[i0:i1], 1)
    c0, c1 = expected - outward * _NEAR, expected - outward * (_NEAR + _SPAN)
    inside = _median_between(x, q, c0, c1)
    level_in = inside if inside is not None else plateau
    under = float(slope * 0.5 * (c0 + c1) + icpt)
    if level_in - under < min_step:
        return None
    level = 0.5 * (level_in + float(slope * expected + icpt))
    rising, falling = _crossings(x, q, level)
    edge = _nearest(rising if outward < 0 else falling, expected)
    if edge is None or abs(edge - expected) > reach:
        return None
    return edge


def _percentile_between(
    x: np.ndarray, q: np.ndarray, lo: float, hi: float, pct: float
) -> float | None:
    v = _between(x, q, lo, hi)
    return float(np.percentile(v, pct)) if len(v) >= 3 else None


@dataclass(frozen=True)
class _LeadFit:
    """A lead measured in side coordinates (px)."""

    a0: float  # centre line: a(s) = a0 + slope * (s - s_mid)
    slope: float
    inner: float
    tip: float
    width: float
    contrast: float

    @property
    def s_mid(self) -> float:
        return 0.5 * (self.inner + self.tip)

    def a_at(self, s: float) -> float:
        return self.a0 + self.slope * (s - self.s_mid)


def _along_profile(
    img: np.ndarray,
    pose: _Pose,
    side: str,
    a0: float,
    slope: float,
    s_mid: float,
    half_strip: float,
    s_lo: float,
    s_hi: float,
) -> tuple[np.ndarray, np.ndarray]:
    """Mean profile along a lead's centre line over a strip of +-``half_strip`` px."""
    s = np.arange(s_lo, s_hi + _STEP / 2, _STEP)
    t = np.arange(-half_strip, half_strip + 1e-9, 0.5)
    ss, tt = np.meshgrid(s, t)
    aa = a0 + slope * (ss - s_mid) + tt
    return s, _sample(img, pose, side, aa, ss).mean(axis=0)


def _cross_slices(
    img: np.ndarray,
    pose: _Pose,
    side: str,
    fit: _LeadFit,
    half_width: float,
    n_slices: int,
    nominal: tuple[float, float] | None = None,
    min_step: float = 0.0,
) -> list[tuple[float, _Run]]:
    """Cross profiles of slices along the lead (sheared along its centre line).

    ``nominal``: the lead's nominal side edges (along the row, px). Where a slice's run
    comes out under 0.6 of the nominal width (a lead lit less on one side than the other,
    cut short by the half level of its bright side), its edges are looked for again near
    the nominal ones against the local background (:func:`_bright_run` with ``expect``
    and ``min_step``); a lead truly that narrow keeps its edges, the nearest crossings of
    its half level."""
    margin = max(_NEAR, 0.08 * (fit.tip - fit.inner))
    s0, s1 = fit.inner + margin, fit.tip - margin
    if s1 - s0 < 2:
        s0, s1 = fit.inner + 0.25 * (fit.tip - fit.inner), fit.tip - 0.25 * (fit.tip - fit.inner)
    edges = np.linspace(s0, s1, n_slices + 1)
    reach = half_width + _NEAR + _SPAN + 2.0
    t = np.arange(-reach, reach + _STEP / 2, _STEP)
    out = []
    for k in range(n_slices):
        s = np.arange(edges[k], edges[k + 1] + 1e-9, 1.0)
        ss, tt = np.meshgrid(s, t, indexing="ij")
        aa = fit.a_at(0.0) + fit.slope * ss + tt  # a(s) + t
        q = _sample(img, pose, side, aa, ss).mean(axis=0)
        run = _bright_run(t, q, plateau="centre")
        if nominal is not None:
            n0, n1 = nominal
            if run is None or run.right - run.left < 0.6 * (n1 - n0):
                base = fit.a_at(float(s.mean()))
                wide = max(abs(n0 - base), abs(n1 - base), reach - _NEAR - _SPAN - 2.0)
                wide += _NEAR + 3 * _SPAN + 2.0
                tw = np.arange(-wide, wide + _STEP / 2, _STEP)
                ss, tt = np.meshgrid(s, tw, indexing="ij")
                qw = _sample(img, pose, side, fit.a_at(0.0) + fit.slope * ss + tt, ss).mean(axis=0)
                again = _bright_run(
                    tw, qw, plateau="edge", expect=(n0 - base, n1 - base), min_step=min_step
                )
                run = again if again is not None else run
        if run is not None:
            out.append((float(s.mean()), run))
    return out


def _measure_lead(
    img: np.ndarray,
    pose: _Pose,
    side: str,
    a_c: float,
    w_c: float,
    s_range: tuple[float, float],
    n_slices: int = 6,
    noise: float = 0.0,
    nominal: tuple[float, float] | None = None,
) -> _LeadFit | None:
    """Sub-pixel centre line, width, inner end and tip of one lead (side coords, px).

    ``noise`` (the image's noise sigma, grey levels) sets the least step an end of the
    lead must make against what lies beyond it where that is nearly as bright as the
    lead (:func:`_bright_run`'s ``min_step``): ``_STEP_SIGMAS`` sigmas of the profile
    (the mean of the strip across the lead), and at least ``_STEP_FRACTION`` of the
    lead's contrast against the darkest of the profile."""
    s_in, s_out = s_range
    length = s_out - s_in
    fit = _LeadFit(a_c, 0.0, s_in, s_out, w_c, 0.0)
    for _ in range(2):
        half = max(0.3 * fit.width, 1.0)
        s, q = _along_profile(
            img,
            pose,
            side,
            fit.a0,
            fit.slope,
            fit.s_mid,
            half,
            s_in - 0.5 * length - _PAD,
            s_out + 0.5 * length + _PAD,
        )
        hi = _percentile_between(s, q, fit.inner, fit.tip, 90)
        if hi is None:
            return None
        min_step = max(
            _STEP_SIGMAS * noise / math.sqrt(max(2.0 * half, 1.0)),
            _STEP_FRACTION * (hi - float(q.min())),
        )
        run = _bright_run(s, q, expect=(fit.inner, fit.tip), min_step=min_step)
        if run is None:
            return None
        inner, tip = run.left, run.right
        fit = _LeadFit(fit.a_at(0.5 * (inner + tip)), fit.slope, inner, tip, fit.width, 0.0)
        slices = _cross_slices(img, pose, side, fit, 0.5 * fit.width, n_slices, nominal, min_step)
        if not slices:
            return None
        c = np.array([r.contrast for _, r in slices])
        keep = c >= 0.35 * c.max()
        ss = np.array([s for s, _ in slices])[keep]
        centres = np.array([0.5 * (r.left + r.right) for _, r in slices])[keep]
        widths = np.array([r.right - r.left for _, r in slices])[keep]
        wts = c[keep] ** 2
        # centres are offsets t from the current centre line at each slice's s
        base = np.array([fit.a_at(float(si)) for si in ss])
        a_obs = base + centres
        s_mid = fit.s_mid
        if len(ss) >= 3:
            A = np.stack([np.ones_like(ss), ss - s_mid], axis=1) * np.sqrt(wts)[:, None]
            coef, *_ = np.linalg.lstsq(A, a_obs * np.sqrt(wts), rcond=None)
            a0, slope = float(coef[0]), float(coef[1])
        else:
            a0, slope = float(np.average(a_obs, weights=wts)), 0.0
        width = float(np.average(widths, weights=wts)) * math.cos(math.atan(slope))
        fit = _LeadFit(a0, slope, inner, tip, width, float(np.average(c[keep], weights=wts)))
    return fit


def _runs(x: np.ndarray, q: np.ndarray, level: float, min_len: float) -> list[tuple[float, float]]:
    """Intervals of ``x`` where ``q`` > ``level``, at least ``min_len`` long."""
    above = np.concatenate([[False], q > level, [False]])
    d = np.diff(above.astype(np.int8))
    starts, stops = np.flatnonzero(d == 1), np.flatnonzero(d == -1) - 1
    out = []
    for i0, i1 in zip(starts, stops, strict=True):
        if x[i1] - x[i0] >= min_len:
            out.append((float(x[i0]), float(x[i1])))
    return out


def _noise_sigma(img: np.ndarray) -> float:
    """Robust noise estimate: MAD of horizontal neighbour differences / sqrt(2)."""
    if img.shape[1] < 2:
        return 0.0
    d = np.diff(img, axis=1).ravel()
    return float(1.4826 * np.median(np.abs(d - np.median(d))) / math.sqrt(2))


# -- the measurement --------------------------------------------------------------------


@dataclass
class _Candidate:
    side: str
    a_c: float  # px, along the row
    w_c: float  # px
    s_range: tuple[float, float]
    fit: _LeadFit | None = None
    index: int | None = None
    nominal_a: float = 0.0


def _side_scan(
    img: np.ndarray,
    pose: _Pose,
    geometry: LeadGeometry,
    side: str,
    s_range: tuple[float, float],
    p: float,
) -> tuple[np.ndarray, np.ndarray]:
    """Profile along a side's row over the band of its leads (80th percentile across)."""
    s_in, s_out = s_range
    length = s_out - s_in
    if geometry.layout == "dual":
        n, pitch = geometry.per_side, (geometry.pitch_mm or 0.0) / p
        reach = (n - 1) / 2 * pitch + geometry.lead_width_mm / p + 0.5 * max(pitch, 0.0) + _PAD
    else:
        reach = 0.5 * geometry.lead_width_mm / p * 1.6 + _PAD
    a = np.arange(-reach, reach + 0.5, 1.0)
    s = np.linspace(s_in + 0.2 * length, s_out - 0.15 * length, max(int(0.65 * length), 3))
    aa, ss = np.meshgrid(a, s)
    band = _sample(img, pose, side, aa, ss, cv2.INTER_LINEAR)
    return a, np.percentile(band, 80, axis=0)


def _locate_terminal(
    img: np.ndarray, pose: _Pose, geometry: LeadGeometry, side: str, p: float
) -> tuple[float, float]:
    """Two-terminal parts without a pitch: the (inner, tip) range (px) the image supports.

    Each candidate place scores its mean brightness minus the stage just beyond its tip:
    a chip's termination ends at the body's end, a capacitor's terminal 1 lead length
    beyond it.
    """
    ranges = [(s0 / p, s1 / p) for s0, s1 in _nominal_ranges(geometry)]
    if len(ranges) == 1:
        return ranges[0]
    half = 0.3 * geometry.lead_width_mm / p
    lo = min(r[0] for r in ranges) - _PAD
    hi = max(r[1] for r in ranges) + _PAD + _NEAR + _SPAN
    s, q = _along_profile(img, pose, side, 0.0, 0.0, 0.0, half, lo, hi)
    best, best_score = ranges[0], -math.inf
    for s0, s1 in ranges:
        length = s1 - s0
        inside = _median_between(s, q, s0 + 0.2 * length, s1 - 0.2 * length)
        beyond = _median_between(s, q, s1 + _NEAR, s1 + _NEAR + _SPAN)
        if inside is None or beyond is None:
            continue
        if inside - beyond > best_score:
            best, best_score = (s0, s1), inside - beyond
    return best


def _fit_pose(
    pose: _Pose, cands: list[_Candidate], geometry: LeadGeometry, p: float
) -> tuple[_Pose, list[float]]:
    """Rigid least-squares fit (Procrustes) of the leads' centres to their nominal places.

    Returns the new pose and the residual of each candidate (px, NaN for those unused).
    """
    used = [c for c in cands if c.fit is not None and c.index is not None]
    resid = [math.nan] * len(cands)
    if len(used) < 2:
        return pose, resid
    nominal, measured = [], []
    for c in used:
        assert c.fit is not None
        s_nom = 0.5 * (c.s_range[0] + c.s_range[1])
        u, v = _side_uv(c.side, np.array(c.nominal_a), np.array(s_nom))
        nominal.append((float(u), float(v)))
        u, v = _side_uv(c.side, np.array(c.fit.a0), np.array(c.fit.s_mid))
        x, y = pose.to_image(u, v)
        measured.append((float(x), float(y)))
    P = np.array(nominal)
    Q = np.array(measured)
    # Image (x, y) = c + R (u, -v) with R a rotation: fit the reflected model.
    P[:, 1] = -P[:, 1]
    keep = np.ones(len(P), bool)

    def rigid(sel: np.ndarray) -> tuple[float, np.ndarray, np.ndarray]:
        pm, qm = P[sel].mean(axis=0), Q[sel].mean(axis=0)
        H = (P[sel] - pm).T @ (Q[sel] - qm)
        theta = math.atan2(H[0, 1] - H[1, 0], H[0, 0] + H[1, 1])
        R = np.array([[math.cos(theta), -math.sin(theta)], [math.sin(theta), math.cos(theta)]])
        return theta, R, qm - R @ pm

    # Leave out, one at a time, the lead furthest off while it is far beyond the others.
    while True:
        theta, R, centre = rigid(keep)
        r = np.linalg.norm(Q - (P @ R.T + centre), axis=1)
        if keep.sum() <= 2:
            break
        worst = int(np.argmax(np.where(keep, r, -1.0)))
        others = r[keep & (np.arange(len(r)) != worst)]
        if r[worst] <= max(0.75, 4.0 * float(np.median(others))):
            break
        keep[worst] = False
    if len(used) == 2 and used[0].side == used[1].side and geometry.layout == "two-terminal":
        return pose, resid
    r = np.linalg.norm(Q - (P @ R.T + centre), axis=1)
    for c, ri in zip(used, r, strict=True):
        resid[cands.index(c)] = float(ri)
    return _Pose(float(centre[0]), float(centre[1]), theta), resid


def _detect(
    img: np.ndarray,
    pose: _Pose,
    geometry: LeadGeometry,
    p: float,
    min_contrast: float,
) -> tuple[list[_Candidate], list[str]]:
    """Candidate leads on each side, matched to the nominal places (coarse)."""
    notes: list[str] = []
    nominal = geometry.nominal_leads()
    scans = {}
    for side in geometry.sides:
        if geometry.layout == "two-terminal" and geometry.pitch_mm is None:
            s_range = _locate_terminal(img, pose, geometry, side, p)
        else:
            s0, s1 = _nominal_ranges(geometry)[0]
            s_range = (s0 / p, s1 / p)
        a, prof = _side_scan(img, pose, geometry, side, s_range, p)
        scans[side] = (a, prof, s_range)
    hi_all = max(float(np.percentile(prof, 98)) for _, prof, _ in scans.values())
    cands: list[_Candidate] = []
    w_nom = geometry.lead_width_mm / p
    pitch = (geometry.pitch_mm or 0.0) / p
    for side, (a, prof, s_range) in scans.items():
        bg = float(np.percentile(prof, 20 if geometry.layout == "dual" else 5))
        if hi_all - bg < min_contrast:
            continue
        level = bg + 0.5 * (hi_all - bg)
        runs = _runs(a, prof, level, max(0.3 * w_nom, 1.5))
        places = [(idx, acr / p) for sd, idx, acr in nominal if sd == side]
        tol = 0.5 * pitch if geometry.per_side > 1 else 0.5 * w_nom + _PAD
        best: dict[int, tuple[float, _Candidate]] = {}
        for r0, r1 in runs:
            c = _Candidate(side, 0.5 * (r0 + r1), r1 - r0 + 1.0, s_range)
            idx, a_nom = min(places, key=lambda t: abs(t[1] - c.a_c))
            dist = abs(a_nom - c.a_c)
            if dist <= tol and (idx not in best or dist < best[idx][0]):
                if idx in best:
                    cands.append(best[idx][1])  # displaced: the closer run takes the place
                c.index, c.nominal_a = idx, a_nom
                best[idx] = (dist, c)
            else:
                c.nominal_a = a_nom
            if c.index is None:
                cands.append(c)
        cands.extend(c for _, c in best.values())
    return cands, notes


def measure_leads(
    image: np.ndarray,
    geometry: LeadGeometry,
    center_px: tuple[float, float],
    angle_deg: float,
    pixel_size_mm: float,
    *,
    window: Window | None = None,
    axis: Axis = "long",
    min_contrast: float | None = None,
    full_scale: float | None = None,
    max_iterations: int = 4,
) -> LeadMeasurement:
    """Find the leads of one part and measure them with sub-pixel edges.

    Parameters
    ----------
    image : ndarray of shape (M, N)
        The best-lit grayscale image (leads bright): the full frame, or the part's
        window when ``window`` is None and the coordinates are the window's.
    geometry : LeadGeometry
        The family's nominal lead geometry.
    center_px : tuple of float
        Hint of the part's centre (x, y) in full-frame pixels (the silhouette's
        centroid).
    angle_deg : float
        Hint of the orientation: the angle of the silhouette's long side
        (:attr:`~flexinspect.vision.segment.Blob.angle_deg`, ``axis="long"``) or of the
        part's u axis (``axis="u"``), degrees from the column axis towards the row axis.
        Ambiguity by 90 and 180 degrees is resolved from the geometry and the image.
    pixel_size_mm : float
        Object-side size of one pixel.
    window : tuple of int, optional
        (x, y, w, h) of the region of ``image`` to use; coordinates stay full-frame.
    axis : {"long", "u"}
        What ``angle_deg`` is the angle of.
    min_contrast : float, optional
        Least difference between the leads and the gaps between them, in grey levels, for
        a side to hold leads (default: the larger of 8 noise sigmas and 3 % of
        ``full_scale``).
    full_scale : float, optional
        The camera's full scale (the station's saturation; default
        :func:`flexinspect.vision.scale.full_scale_of`).
    max_iterations : int
        Most rounds of detection, measurement and pose refit.

    Returns
    -------
    LeadMeasurement
        Leads in pin order with their centres, widths, lengths and offsets; pitches;
        missing places; extra leads; body size where the image shows it.

    Raises
    ------
    ValueError
        On a bad argument (the message names it).

    References
    ----------
    Roh et al. 2002, section 5 (lead number, size and pitch from the best-lit image).

    Examples
    --------
    >>> img = np.zeros((120, 200), np.uint8)
    >>> for k in range(4):                      # a row of four 10-px leads, 30 px apart
    ...     img[20:45, 45 + 30 * k : 55 + 30 * k] = 200
    ...     img[75:100, 45 + 30 * k : 55 + 30 * k] = 200
    >>> g = LeadGeometry("dual", 4, 0.3, 0.1, 0.25, 1.2, 0.3)
    >>> m = measure_leads(img, g, (94.5, 59.5), 90.0, 0.01)
    >>> m.count, m.missing, [round(w, 3) for w in m.pitch_mm[:3]]
    (8, [], [0.3, 0.3, 0.3])
    """
    img_full = np.asarray(image)
    if img_full.ndim != 2:
        raise ValueError(f"image: expected a 2-D grayscale array, got shape {img_full.shape}")
    if img_full.size == 0:
        raise ValueError("image: is empty")
    if not isinstance(geometry, LeadGeometry):
        raise ValueError(f"geometry: expected a LeadGeometry, got {type(geometry).__name__}")
    _check_pose_args(center_px, angle_deg, pixel_size_mm)
    if axis not in ("long", "u"):
        raise ValueError(f"axis: expected 'long' or 'u', got {axis!r}")
    if max_iterations < 1:
        raise ValueError(f"max_iterations: must be >= 1 (got {max_iterations})")
    if min_contrast is not None and not min_contrast >= 0:
        raise ValueError(f"min_contrast: must be >= 0 (got {min_contrast})")
    rows, cols = img_full.shape
    if window is None:
        x0, y0, w, h = 0, 0, cols, rows
    else:
        try:
            x0, y0, w, h = (int(v) for v in window)
        except (TypeError, ValueError):
            raise ValueError(f"window: expected (x, y, w, h), got {window!r}") from None
        if w < 1 or h < 1 or x0 < 0 or y0 < 0 or x0 + w > cols or y0 + h > rows:
            raise ValueError(f"window: {window!r} does not lie within the image ({cols} x {rows})")
    img = np.ascontiguousarray(img_full[y0 : y0 + h, x0 : x0 + w], dtype=np.float32)
    p = float(pixel_size_mm)
    scale = full_scale_of(img_full, full_scale)
    sigma = _noise_sigma(img)
    contrast_floor = (
        float(min_contrast) if min_contrast is not None else max(8.0 * sigma, 0.03 * scale)
    )
    notes: list[str] = []
    theta0 = _u_angle(geometry, float(angle_deg), axis)
    around = float(angle_deg) if axis == "u" else 0.0
    cx, cy = float(center_px[0]) - x0, float(center_px[1]) - y0
    # 1. Orientation: of the two candidate frames a quarter turn apart, the one whose
    # nominal lead places are brightest against their surroundings.
    pose = _best_frame(img, geometry, cx, cy, theta0, p, notes)
    w_nom = geometry.lead_width_mm / p
    cands: list[_Candidate] = []
    for _ in range(max_iterations):
        cands, _notes = _detect(img, pose, geometry, p, contrast_floor)
        for c in cands:
            c.fit = _measure_lead(
                img,
                pose,
                c.side,
                c.a_c,
                c.w_c,
                c.s_range,
                noise=sigma,
                nominal=_nominal_edges(c, w_nom),
            )
        new_pose, _ = _fit_pose(pose, cands, geometry, p)
        moved = math.hypot(new_pose.cx - pose.cx, new_pose.cy - pose.cy)
        turned = abs(new_pose.theta - pose.theta) * 100.0  # px at 100 px from the centre
        pose = new_pose
        if moved < 0.005 and turned < 0.005:
            break
    # Report in the final frame: re-measure with the final pose once it has moved.
    cands, _notes = _detect(img, pose, geometry, p, contrast_floor)
    for c in cands:
        c.fit = _measure_lead(
            img,
            pose,
            c.side,
            c.a_c,
            c.w_c,
            c.s_range,
            noise=sigma,
            nominal=_nominal_edges(c, w_nom),
        )
    pose = _normalised(pose, around, cands, geometry)
    return _report(img, pose, cands, geometry, p, x0, y0, contrast_floor, notes)


def _nominal_edges(c: _Candidate, w_nom: float) -> tuple[float, float] | None:
    """A candidate's nominal side edges along the row (px), when it has a nominal place."""
    if c.index is None:
        return None
    return (c.nominal_a - 0.5 * w_nom, c.nominal_a + 0.5 * w_nom)


def _normalised(
    pose: _Pose, around: float, cands: list[_Candidate], geometry: LeadGeometry
) -> _Pose:
    """The pose with its angle in (around - 90, around + 90] (a half turn: the twin)."""
    deg = math.degrees(pose.theta)
    wrapped = _wrap_deg(deg, around)
    if abs(wrapped - deg) < 1e-9:
        return pose
    flip = round((wrapped - deg) / 180.0) % 2 == 1
    new = _Pose(pose.cx, pose.cy, math.radians(wrapped))
    if flip:  # rename sides and indices to the half-turned frame
        n = geometry.per_side
        other = {"-v": "+v", "+v": "-v", "-u": "+u", "+u": "-u"}
        for c in cands:
            c.side = other[c.side]
            if c.index is not None:
                c.index = (c.index + n - 1) % (2 * n) + 1
            c.a_c, c.nominal_a = -c.a_c, -c.nominal_a
            if c.fit is not None:
                f = c.fit
                c.fit = _LeadFit(-f.a0, -f.slope, f.inner, f.tip, f.width, f.contrast)
    return new


def _best_frame(
    img: np.ndarray,
    geometry: LeadGeometry,
    cx: float,
    cy: float,
    theta0_deg: float,
    p: float,
    notes: list[str],
) -> _Pose:
    scores = []
    for turn in (0.0, 90.0):
        pose = _Pose(cx, cy, math.radians(_wrap_deg(theta0_deg + turn)))
        scores.append((_frame_score(img, pose, geometry, p), turn, pose))
    scores.sort(key=lambda t: -t[0])
    if scores[0][1] != 0.0:
        notes.append("orientation: the leads lie a quarter turn from the hint's frame")
    return scores[0][2]


def _frame_score(img: np.ndarray, pose: _Pose, geometry: LeadGeometry, p: float) -> float:
    """Mean over the nominal lead places minus the mean of the bands' gaps."""
    w = geometry.lead_width_mm / p
    inside, outside = [], []
    for side in geometry.sides:
        places = [acr / p for sd, _, acr in geometry.nominal_leads() if sd == side]
        for s0, s1 in _nominal_ranges(geometry):
            length = (s1 - s0) / p
            s = np.linspace(s0 / p + 0.2 * length, s1 / p - 0.2 * length, 5)
            lo, hi = min(places) - w - _PAD, max(places) + w + _PAD
            a = np.arange(lo, hi + 0.5, 1.0)
            aa, ss = np.meshgrid(a, s)
            band = _sample(img, pose, side, aa, ss, cv2.INTER_LINEAR).mean(axis=0)
            near = np.min(np.abs(a[:, None] - np.array(places)[None, :]), axis=1)
            inside.append(band[near <= 0.3 * w])
            outside.append(band[near >= 0.5 * w + 2.0])
    ins, outs = np.concatenate(inside), np.concatenate(outside)
    if not len(ins) or not len(outs):
        return 0.0
    return float(ins.mean() - outs.mean())


def _report(
    img: np.ndarray,
    pose: _Pose,
    cands: list[_Candidate],
    geometry: LeadGeometry,
    p: float,
    x0: int,
    y0: int,
    contrast_floor: float,
    notes: list[str],
) -> LeadMeasurement:
    leads: list[Lead] = []
    extra: list[Lead] = []
    # The row lines through the tips (dual sides with two leads or more).
    tips: dict[str, list[tuple[float, float]]] = {}
    for c in cands:
        if c.fit is not None and c.index is not None:
            tips.setdefault(c.side, []).append((c.fit.a_at(c.fit.tip), c.fit.tip))
    lines: dict[str, tuple[float, float]] = {}
    for side, pts in tips.items():
        arr = np.array(pts)
        if len(arr) >= 2:
            slope, icpt = np.polyfit(arr[:, 0], arr[:, 1], 1)
            lines[side] = (float(slope), float(icpt))
    by_index: dict[int, Lead] = {}
    for c in cands:
        f = c.fit
        if f is None:
            continue
        if f.contrast < 0.5 * contrast_floor:
            continue
        u, v = _side_uv(c.side, np.array(f.a0), np.array(f.s_mid))
        xc, yc = pose.to_image(u, v)
        ut, vt = _side_uv(c.side, np.array(f.a_at(f.tip)), np.array(f.tip))
        xt, yt = pose.to_image(ut, vt)
        a_tip = f.a_at(f.tip)
        if c.side in lines:
            slope, icpt = lines[c.side]
            row_off = (f.tip - (slope * a_tip + icpt)) / math.hypot(1.0, slope)
        else:
            row_off = f.tip - c.s_range[1]
        lead = Lead(
            side=c.side,
            index=c.index,
            center_px=(float(xc) + x0, float(yc) + y0),
            center_mm=(float(u) * p, float(v) * p),
            tip_px=(float(xt) + x0, float(yt) + y0),
            width_mm=f.width * p,
            length_mm=(f.tip - f.inner) * p,
            width_px=f.width,
            length_px=f.tip - f.inner,
            offset_mm=(a_tip - c.nominal_a) * p,
            sweep_mm=(a_tip - f.a_at(f.inner)) * p,
            row_offset_mm=row_off * p,
            contrast=f.contrast,
        )
        if c.index is None:
            extra.append(lead)
        else:
            by_index[c.index] = lead
    nominal = geometry.nominal_leads()
    missing = [(side, idx) for side, idx, _ in nominal if idx not in by_index]
    leads = [by_index[idx] for _, idx, _ in nominal if idx in by_index]
    per_side = {side: sum(1 for ld in leads if ld.side == side) for side in geometry.sides}
    pitches: list[Pitch] = []
    if geometry.layout == "dual":
        for side in geometry.sides:
            row = [idx for sd, idx, _ in nominal if sd == side]
            for i0, i1 in itertools.pairwise(row):
                if i0 in by_index and i1 in by_index:
                    d = by_index[i1].center_mm[0] - by_index[i0].center_mm[0]
                    pitches.append(Pitch(side, i0, i1, abs(d)))
    elif 1 in by_index and 2 in by_index:
        d = by_index[2].center_mm[0] - by_index[1].center_mm[0]
        pitches.append(Pitch("", 1, 2, d))
    pitch = [pt.mm for pt in pitches]
    body_length, body_width = _body(img, pose, cands, geometry, p, contrast_floor, notes)
    return LeadMeasurement(
        angle_deg=math.degrees(pose.theta),
        center_px=(pose.cx + x0, pose.cy + y0),
        pixel_size_mm=p,
        expected=geometry.n_leads,
        leads=leads,
        per_side=per_side,
        pitch_mm=pitch,
        missing=missing,
        extra=extra,
        body_length_mm=body_length,
        body_width_mm=body_width,
        notes=notes,
        pitches=pitches,
    )


def _body(
    img: np.ndarray,
    pose: _Pose,
    cands: list[_Candidate],
    geometry: LeadGeometry,
    p: float,
    contrast_floor: float,
    notes: list[str],
) -> tuple[float | None, float | None]:
    """Body length and width (mm) where the leads or the body's own edges show them."""
    fits = {
        side: [c.fit for c in cands if c.side == side and c.fit is not None and c.index]
        for side in geometry.sides
    }
    a_side, b_side = geometry.sides
    fa = [f for f in fits[a_side] if f is not None]
    fb = [f for f in fits[b_side] if f is not None]
    length: float | None = None
    width: float | None = None
    if geometry.layout == "dual":
        if fa and fb:  # the leads leave the body at its sides: the inner ends
            width = float(np.mean([f.inner for f in fa])) + float(np.mean([f.inner for f in fb]))
            width *= p
        length = _body_extent(
            img,
            pose,
            "+u",
            geometry.body_length_mm / 2 / p,
            0.25 * geometry.body_width_mm / p,
            contrast_floor,
        )
        if length is None:
            notes.append("body length: its ends do not stand out from the stage")
        else:
            length *= p
        return length, width
    if fa and fb:
        inner = float(np.mean([fa[0].inner, fb[0].inner]))
        tip = float(np.mean([fa[0].tip, fb[0].tip]))
        # Terminations within the body length end at its ends; protruding terminals leave
        # the body at their inner ends.
        half = geometry.body_length_mm / 2 / p
        length = (2 * tip if abs(tip - half) <= abs(inner - half) else 2 * inner) * p
        # Across the body just inside each terminal (clear of a capacitor's can).
        found = []
        for f, sign in ((fa[0], -1.0), (fb[0], 1.0)):
            w_px = _body_extent(
                img,
                pose,
                "+v",
                geometry.body_width_mm / 2 / p,
                2.0,
                contrast_floor,
                centre_a=sign * (f.inner - _NEAR - 2.0),
            )
            if w_px is not None:
                found.append(w_px)
        if found:
            width = float(np.mean(found)) * p
        else:
            notes.append("body width: its sides do not stand out from the stage")
    return length, width


def _body_extent(
    img: np.ndarray,
    pose: _Pose,
    side: str,
    half_nominal: float,
    half_strip: float,
    contrast_floor: float,
    centre_a: float = 0.0,
) -> float | None:
    """Full extent (px) of the body along ``side``'s axis from a profile through it."""
    reach = 1.3 * half_nominal + _PAD
    s = np.arange(-reach, reach + _STEP / 2, _STEP)
    t = np.linspace(-half_strip, half_strip, max(int(2 * half_strip), 3))
    ss, tt = np.meshgrid(s, t)
    q = _sample(img, pose, side, tt + centre_a, ss).mean(axis=0)
    run = _bright_run(s, q)
    if run is None or run.contrast < contrast_floor:
        return None
    extent = run.right - run.left
    if abs(extent - 2 * half_nominal) > 0.15 * 2 * half_nominal:
        return None
    return extent


# -- the body from the backlight silhouette ---------------------------------------------


def _level_crossing(s: np.ndarray, q: np.ndarray, level: float, k0: int, k1: int) -> float:
    """Where ``q`` crosses ``level`` between samples ``k0`` and ``k1``, interpolated."""
    q0, q1 = float(q[k0]), float(q[k1])
    f = (level - q0) / (q1 - q0) if q1 != q0 else 0.5
    return float(s[k0] + f * (s[k1] - s[k0]))


def _silhouette_extent(
    img: np.ndarray,
    pose: _Pose,
    side: str,
    reach: float,
    offsets: list[float],
    half_strip: float,
    polarity: str,
    min_contrast: float,
) -> float | None:
    """The extent (px) of the silhouette along ``side``'s axis through the centre line
    shifted by each of ``offsets`` (px, across): edges where the profile crosses the
    level halfway between the part and the stage, found outward from the centre; the
    largest over the offsets (a chamfer only shortens). None where nothing stands out."""
    s = np.arange(-reach, reach + _STEP / 2, _STEP)
    t = np.linspace(-half_strip, half_strip, max(int(2 * half_strip) + 1, 3))
    found: list[float] = []
    mid = len(s) // 2
    for a0 in offsets:
        ss, tt = np.meshgrid(s, t)
        q = _sample(img, pose, side, tt + a0, ss).mean(axis=0).astype(np.float64)
        if polarity == "dark":
            q = -q
        inner = float(np.median(q[abs(s) <= max(2.0, 0.15 * reach)]))
        outer = float(
            min(np.median(q[: max(3, len(s) // 20)]), np.median(q[-max(3, len(s) // 20) :]))
        )
        if inner - outer < min_contrast:
            continue
        level = 0.5 * (inner + outer)
        below = q < level
        right = np.flatnonzero(below[mid:])
        left = np.flatnonzero(below[: mid + 1][::-1])
        if not len(right) or not len(left):
            continue
        j = mid + int(right[0])  # first sample below the level going right
        i = mid - int(left[0])  # ... going left
        if j <= 0 or i >= len(s) - 1:
            continue
        found.append(
            _level_crossing(s, q, level, j - 1, j) - _level_crossing(s, q, level, i + 1, i)
        )
    return max(found) if found else None


def silhouette_body(
    image: np.ndarray,
    geometry: LeadGeometry,
    center_px: tuple[float, float],
    angle_deg: float,
    pixel_size_mm: float,
    *,
    polarity: str = "dark",
    full_scale: float,
    reach_mm: float | None = None,
) -> tuple[float | None, float | None]:
    """Body length and width (mm) measured on the backlight silhouette of a part.

    Where the lit image cannot show the body (a black epoxy body on a dark stage), its
    outline still shows against the backlight. The silhouette is the body wherever no
    lead crosses it, so the sides are measured on profiles clear of the leads:

    * dual (gull-wing) parts: the length along the rows through the centre line (the
      leads lie beyond the body's sides), the width across at the middle of each gap
      between neighbouring leads (median);
    * two-terminal parts: the width across through the centre; the length along the
      axis through the centre (terminations within the body, a chip), or on both
      sides of the terminals when they protrude and are narrower than the body (a
      capacitor's base; the longer of the two).

    Each edge is where the profile (bicubic, averaged over a narrow strip) crosses the
    level halfway between the part and the stage, found outward from the centre, so a
    defocused (symmetrically blurred) outline measures the same.

    Parameters
    ----------
    image : ndarray of shape (M, N)
        The backlight frame (full frame).
    geometry : LeadGeometry
        The family's nominal geometry.
    center_px, angle_deg : the part's pose: centre (x, y) in pixels and the angle of its
        u axis (:attr:`LeadMeasurement.angle_deg`).
    pixel_size_mm : float
        Object-side size of one pixel.
    polarity : {"dark", "bright"}
        The silhouette is darker (backlight) or brighter than the stage.
    full_scale : float
        The camera's full scale; a side whose part and stage differ by less than 3 % of
        it is not measured.
    reach_mm : float, optional
        How far from the centre the profiles reach (default 0.75 x the larger side of the
        nominal envelope, at least the nominal body): a body far larger than its recipe
        still measures.

    Returns
    -------
    (length_mm, width_mm) : float or None each
        None for a side whose edges do not stand out.
    """
    img = np.asarray(image)
    if img.ndim != 2:
        raise ValueError(f"image: expected a 2-D grayscale array, got shape {img.shape}")
    _check_pose_args(center_px, angle_deg, pixel_size_mm)
    if polarity not in ("dark", "bright"):
        raise ValueError(f"polarity: expected 'dark' or 'bright', got {polarity!r}")
    p = float(pixel_size_mm)
    env_u, env_v = geometry.envelope_mm
    reach = (reach_mm if reach_mm is not None else 0.75 * max(env_u, env_v)) / p + _PAD
    # Only the neighbourhood of the part: remap from a crop.
    cx, cy = float(center_px[0]), float(center_px[1])
    rows, cols = img.shape
    r = math.ceil(reach) + 4
    x0, y0 = max(int(cx) - r, 0), max(int(cy) - r, 0)
    x1, y1 = min(int(cx) + r + 1, cols), min(int(cy) + r + 1, rows)
    crop = np.ascontiguousarray(img[y0:y1, x0:x1], dtype=np.float32)
    pose = _Pose(cx - x0, cy - y0, math.radians(float(angle_deg)))
    floor = 0.03 * float(full_scale)
    lw = geometry.lead_width_mm / p
    if geometry.layout == "dual":
        strip_u = max(1.0, min(0.25 * geometry.body_width_mm / p, 0.5 * (reach - _PAD)))
        length = _silhouette_extent(crop, pose, "+u", reach, [0.0], strip_u, polarity, floor)
        width: float | None = None
        n, pitch = geometry.per_side, (geometry.pitch_mm or 0.0) / p
        if n > 1 and pitch > lw:
            gaps = [(k + 1 - n / 2) * pitch for k in range(n - 1)]
            strip = max(0.5, 0.2 * (pitch - lw))
            values = [
                w
                for g in gaps
                if (w := _silhouette_extent(crop, pose, "+v", reach, [g], strip, polarity, floor))
                is not None
            ]
            width = float(np.median(values)) if values else None
    else:
        bw = geometry.body_width_mm / p
        width = _silhouette_extent(
            crop, pose, "+v", reach, [0.0], max(1.0, 0.1 * bw), polarity, floor
        )
        protrudes = geometry.envelope_mm[0] > geometry.body_length_mm + 1e-6
        if protrudes and lw < 0.8 * bw:
            off = 0.5 * (0.5 * lw + 0.5 * bw)
            strip = max(1.0, 0.25 * (0.5 * bw - 0.5 * lw))
            length = _silhouette_extent(
                crop, pose, "+u", reach, [-off, off], strip, polarity, floor
            )
        else:
            length = _silhouette_extent(
                crop, pose, "+u", reach, [0.0], max(1.0, 0.1 * bw), polarity, floor
            )
    return (
        None if length is None else length * p,
        None if width is None else width * p,
    )
