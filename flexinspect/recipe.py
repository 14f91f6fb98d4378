"""Recipes: one YAML file per chip family, validated by pydantic.

A recipe says how to recognise a family in the backlight image (its silhouette), how to
segment, focus and light it, and what its leads and body must measure. Unknown keys are
errors (``extra="forbid"``); every error is reported as ``file:line:col: field.path:
message`` by :mod:`flexinspect.yamlio`.

A recipe that loads never fails later for a recipe reason. Three layers of checks:

- each value on its own: types, signs, and *plausibility*: every size lies within the
  range of real SMD packages (:data:`RANGES`), and a value 1000 or 25.4 times off says
  which unit it looks like (micrometres, mils, inches);
- the recipe as a whole (:meth:`Recipe.problems`): leads narrower than their pitch, the
  body and the leads inside the silhouette, segmentation areas that let the part through,
  focus steps against the travel, ``fail_on`` against what the recipe measures; every
  geometry :mod:`flexinspect.vision.leads` accepts;
- the recipe against a station (:func:`check_station`): LED layers, travel, pixel size,
  field of view, saturation; and the recipes against each other (:func:`load_recipes`):
  families and silhouettes that can be told apart.
"""

from __future__ import annotations

import contextvars
import hashlib
import math
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Annotated, Any, Literal

from pydantic import (
    BaseModel,
    ConfigDict,
    Field,
    NonNegativeFloat,
    PositiveFloat,
    PositiveInt,
    ValidationInfo,
    field_validator,
    model_validator,
)

from flexinspect.errors import InputError
from flexinspect.lightstate import LightState
from flexinspect.report import CHECKS
from flexinspect.station.base import is_fixed_travel
from flexinspect.station.limits import StationLimits
from flexinspect.vision.autofocus import DEFAULT_SEARCH, SEARCHES
from flexinspect.vision.focus import DEFAULT_MEASURE, MEASURES
from flexinspect.vision.leads import LeadGeometry
from flexinspect.yamlio import DocumentError, Loc, YamlDocument, format_loc, load_yaml, validate

SCHEMA_ID = "flexinspect-recipe/1"

# -- plausibility -------------------------------------------------------------------------


def _n(x: float) -> str:
    """A number in four significant digits: 1.27, 0.4, 1270 (not 1.2700000000000002)."""
    return f"{float(f'{x:.4g}'):.12g}"


def _n1(x: float) -> str:
    """A size with one decimal at least, as drawings give them: 6.0, 4.9, 1.27."""
    text = _n(x)
    return text if "." in text or "e" in text else f"{text}.0"


#: What a number off by a unit factor looks like: (unit, mm per unit).
LENGTH_UNITS = (("micrometres", 1e-3), ("mils", 0.0254), ("inches", 25.4), ("metres", 1e3))
AREA_UNITS = (
    ("square micrometres", 1e-6),
    ("square mils", 0.0254**2),
    ("square inches", 25.4**2),
)


@dataclass(frozen=True)
class Plausible:
    """The range of a size that real parts (or stations) take, in mm (mm2 for areas)."""

    lo: float
    hi: float
    what: str
    area: bool = False

    @property
    def unit(self) -> str:
        return "mm2" if self.area else "mm"

    def describe(self) -> str:
        if math.isinf(self.hi):
            return f"at least {_n(self.lo)} {self.unit}"
        if self.lo == 0:
            return f"at most {_n(self.hi)} {self.unit}"
        return f"{_n(self.lo)} .. {_n(self.hi)} {self.unit}"

    def contains(self, value: float) -> bool:
        return self.lo <= value <= self.hi

    def problem(self, value: float, label: str = "") -> str | None:
        """None when ``value`` is plausible; else the sentence, with the unit it looks
        like when a unit factor brings it into the range."""
        if self.contains(value):
            return None
        text = f"{label}{_n(value)} {self.unit} is not a plausible {self.what} ({self.describe()})"
        units = AREA_UNITS if self.area else LENGTH_UNITS
        hints = [
            f"{name} ({_n(value * factor)} {self.unit})"
            for name, factor in units
            # (with a little room for rounding: 0.2 / 25.4 * 25.4 < 0.2)
            if value > 0 and self.lo * (1 - 1e-9) <= value * factor <= self.hi * (1 + 1e-9)
        ]
        if hints:
            text += "; it looks like " + " or ".join(hints)
        return text

    def limits(self) -> tuple[Plausible, Plausible]:
        """The ranges of a tolerance's min and max: within half and twice the range."""
        return (
            Plausible(self.lo / 2, math.inf, f"lower limit of a {self.what}", self.area),
            Plausible(0.0, 2 * self.hi, f"upper limit of a {self.what}", self.area),
        )


# The ranges include every real SMD package, from the 01005 chip (0.4 x 0.2 mm, EIA-198 /
# IEC 60115-8 case 0402 metric; terminations 0.1 +- 0.05 mm) to fine-pitch QFPs, large
# aluminium electrolytic cans and SMD power modules.
RANGES = {
    # JEDEC JEP95 / MO-xxx: 0.3 mm pitch QFP and TSOP (the finest leaded pitch in
    # production) to 2.54 mm (0.1 in) for DIP/TO-style leads formed for SMD.
    "pitch": Plausible(0.3, 2.54, "lead pitch"),
    # Two terminals: distance between their centres, from a 01005 chip (0.3 mm) to the
    # largest cans and modules.
    "terminal_pitch": Plausible(0.2, 80.0, "distance between terminal centres"),
    # Gull-wing and J leads: 0.1 mm (0.3 mm pitch QFP, lead 0.1-0.15) to the 3 mm tabs of
    # power packages (DPAK leads 0.9, D2PAK 1.3, PowerSO tabs).
    "width": Plausible(0.1, 3.0, "lead width"),
    # Terminations across the part: a 01005 chip's 0.2 mm to a 2225 MLCC's 6.4 mm and the
    # terminals of large power inductors and can bases (up to ~20 mm).
    "terminal_width": Plausible(0.1, 20.0, "terminal width"),
    # Visible lead length: 01005 terminations (0.05 at their minimum, 0.1 nominal) to the
    # leads of power packages and the terminals of 18 mm cans (~5 mm).
    "length": Plausible(0.05, 6.0, "lead length"),
    # Bodies: 0.2 mm (the short side of a 01005) to 60 mm (SMD power modules; a
    # QFP-304 is 40 x 40 mm, an 18 mm can's base 19 x 19 mm).
    "body": Plausible(0.2, 60.0, "body size"),
    # Silhouettes (lead tip to lead tip): 01005 0.4 x 0.2 mm to 80 mm.
    "silhouette_length": Plausible(0.4, 80.0, "silhouette length"),
    "silhouette_width": Plausible(0.2, 80.0, "silhouette width"),
    "silhouette_tolerance": Plausible(0.005, 5.0, "silhouette tolerance"),
    # A bent lead: from 5 um (coplanarity-class limits) to 5 mm.
    "offset": Plausible(0.005, 5.0, "bent-lead offset"),
    # Blob areas: up to an 80 x 80 mm silhouette (6400 mm2), with room to spare.
    "min_area": Plausible(0.0, 6400.0, "smallest blob area", area=True),
    "max_area": Plausible(0.01, 10000.0, "largest blob area", area=True),
    # A window margin beyond 10 mm only adds neighbours to the window.
    "margin": Plausible(0.0, 10.0, "window margin"),
    # Focus hops: 1 um (a microscope's depth of field) to 2 mm (a coarse step on a long
    # travel; the depth of field of a machine-vision lens is 0.1-1 mm).
    "step": Plausible(0.001, 2.0, "focus step"),
    # The backlight sweep's step: a silhouette between two frames is at most half a step
    # from one; beyond 5 mm every lens but a telecentric one blurs thin leads away.
    "sweep_step": Plausible(0.01, 5.0, "backlight sweep step"),
    # z stages of inspection stations: 0.1 mm (a piezo) to 300 mm.
    "travel": Plausible(0.1, 300.0, "z travel"),
    # Object-side pixels: 0.5 um (a microscope objective) to 2 mm (a wide field).
    "pixel_size": Plausible(0.0005, 2.0, "pixel size"),
}

#: A coarse step longer than this fraction of the travel leaves the search 3 points.
MAX_STEP_FRACTION = 0.25
#: Narrower than this many pixels, a lead's edges cannot be found.
MIN_LEAD_PX = 2.0
MAX_ACQUISITIONS = 1000


def _light_problem(state: LightState) -> str | None:
    """A light state written as fractions (``leds: [1.0, 1.0, 1.0]``: 1 %)."""
    levels = [state.backlight, *state.leds, state.projector]
    lit = [v for v in levels if v > 0]
    if lit and max(lit) <= 1.0:
        return (
            f"{state.describe()}: every lit source is at {_n(max(lit))} % or less, which "
            "looks like a fraction; light levels are percent 0-100"
        )
    for k, d in enumerate(state.diffusers, start=1):
        if 0 < d <= 1.0 and state.led(k) > 0:
            return (
                f"diffusers[{k - 1}]: {_n(d)} % looks like a fraction (or true); diffuser "
                "levels are percent 0-100 (100: fully diffused)"
            )
    return None


class _Model(BaseModel):
    model_config = ConfigDict(extra="forbid")


class Tolerance(_Model):
    """A dimension as JEDEC gives it: minimum, nominal, maximum (mm)."""

    min: float | None = None
    nom: float
    max: float | None = None
    optional: bool = Field(
        False,
        description="When true, a chip on which this characteristic cannot be measured "
        "gets a note; otherwise its verdict is error (never pass unmeasured).",
    )

    @model_validator(mode="after")
    def _ordered(self) -> Tolerance:
        lo = self.min if self.min is not None else self.nom
        hi = self.max if self.max is not None else self.nom
        if self.min is not None and self.min < 0:
            raise ValueError(f"min ({self.min:g}) must be >= 0: a size is never negative")
        if lo > hi:
            raise ValueError(f"min ({lo:g}) must not exceed max ({hi:g})")
        if not lo <= self.nom <= hi:
            raise ValueError(f"nom ({self.nom:g}) must lie within min .. max ({lo:g} .. {hi:g})")
        if lo == hi:
            raise ValueError(
                f"min and max are both {lo:g}: no measurement equals a number exactly; "
                "expected a tolerance band, min < max"
            )
        return self

    @property
    def lo(self) -> float:
        return self.min if self.min is not None else self.nom

    @property
    def hi(self) -> float:
        return self.max if self.max is not None else self.nom

    def contains(self, value: float) -> bool:
        return self.lo <= value <= self.hi

    def describe(self) -> str:
        return f"{self.lo:g} .. {self.hi:g} mm (nominal {self.nom:g})"

    def check(self, rng: Plausible) -> Tolerance:
        """Raise ``ValueError`` unless nom, min and max are plausible for ``rng``."""
        problem = rng.problem(self.nom)
        lower, upper = rng.limits()
        if problem is None and self.max is not None:
            problem = upper.problem(self.max, "max ")
        if problem is None and self.min is not None and self.min > 0:
            problem = lower.problem(self.min, "min ")
        if problem is not None:
            raise ValueError(problem)
        return self


def _plausible(value: float, key: str) -> float:
    problem = RANGES[key].problem(value)
    if problem is not None:
        raise ValueError(problem)
    return value


class Silhouette(_Model):
    """The footprint of the part in the backlight image: the sides of its
    minimum-area rectangle, leads included, in mm."""

    length_mm: PositiveFloat = Field(description="Long side of the silhouette.")
    width_mm: PositiveFloat = Field(description="Short side of the silhouette.")
    tolerance_mm: PositiveFloat = Field(0.5, description="Allowed deviation of each side.")

    @field_validator("length_mm")
    @classmethod
    def _length(cls, v: float) -> float:
        return _plausible(v, "silhouette_length")

    @field_validator("width_mm")
    @classmethod
    def _sides(cls, v: float, info: ValidationInfo) -> float:
        _plausible(v, "silhouette_width")
        length = info.data.get("length_mm")
        if length is not None and v > length:
            raise ValueError(f"must not exceed length_mm ({length:g})")
        return v

    @field_validator("tolerance_mm")
    @classmethod
    def _tolerance(cls, v: float, info: ValidationInfo) -> float:
        _plausible(v, "silhouette_tolerance")
        width = info.data.get("width_mm")
        if width is not None and v >= width:
            raise ValueError(
                f"must be below width_mm ({width:g}): a tolerance as large as a side "
                "matches specks of dust"
            )
        return v

    @property
    def aspect_ratio(self) -> float:
        return self.length_mm / self.width_mm

    def describe(self) -> str:
        return f"{_n1(self.length_mm)} x {_n1(self.width_mm)} mm +- {_n1(self.tolerance_mm)}"

    def overlaps(self, other: Silhouette) -> bool:
        """True when some part (long side >= short side) fits both within their
        tolerances, the test :func:`flexinspect.procedure.match_recipe` applies."""
        long_lo = max(self.length_mm - self.tolerance_mm, other.length_mm - other.tolerance_mm)
        long_hi = min(self.length_mm + self.tolerance_mm, other.length_mm + other.tolerance_mm)
        short_lo = max(self.width_mm - self.tolerance_mm, other.width_mm - other.tolerance_mm)
        short_hi = min(self.width_mm + self.tolerance_mm, other.width_mm + other.tolerance_mm)
        return long_lo <= long_hi and short_lo <= short_hi and short_lo <= long_hi


class Morphology(_Model):
    open_px: Annotated[int, Field(ge=0, le=100)] = 0
    close_px: Annotated[int, Field(ge=0, le=100)] = 0


class Segmentation(_Model):
    """Step 1: backlight, threshold, blobs, windows."""

    lights: LightState = Field(default_factory=LightState.backlight_only)
    z_mm: float | None = Field(
        None,
        description="Where to take the backlight image (one frame, no sweep). Default: "
        "a sweep over the travel from where the stage is (see sweep).",
    )
    sweep: Literal["auto", "off"] = Field(
        "auto",
        description="auto: grab the backlight at coarse steps over the travel until every "
        "part's outline has passed its sharpest, and match each part where it is sharpest "
        "(its height also starts its autofocus); off: one frame where the stage is.",
    )
    sweep_step_mm: PositiveFloat | None = Field(
        None,
        description="The sweep's step. Default: twice the smallest coarse focus step of "
        "the recipes.",
    )
    threshold: Literal["isodata", "otsu"] | Annotated[float, Field(ge=0)] = "isodata"
    polarity: Literal["dark", "bright"] = "dark"
    min_area_mm2: NonNegativeFloat = 0.5
    max_area_mm2: PositiveFloat = 1000.0
    margin_mm: NonNegativeFloat = 0.5
    morphology: Morphology = Field(default_factory=Morphology)

    @field_validator("lights")
    @classmethod
    def _lit(cls, v: LightState) -> LightState:
        if v.is_off():
            raise ValueError("some source must be lit (the backlight, to see silhouettes)")
        problem = _light_problem(v)
        if problem is not None:
            raise ValueError(problem)
        return v

    @field_validator("min_area_mm2")
    @classmethod
    def _min_area(cls, v: float) -> float:
        return _plausible(v, "min_area")

    @field_validator("max_area_mm2")
    @classmethod
    def _areas(cls, v: float, info: ValidationInfo) -> float:
        _plausible(v, "max_area")
        lo = info.data.get("min_area_mm2")
        if lo is not None and lo > v:
            raise ValueError(f"must not be below min_area_mm2 ({lo:g})")
        return v

    @field_validator("margin_mm")
    @classmethod
    def _margin(cls, v: float) -> float:
        return _plausible(v, "margin")

    @field_validator("sweep_step_mm")
    @classmethod
    def _sweep_step(cls, v: float | None) -> float | None:
        return None if v is None else _plausible(v, "sweep_step")


class Autofocus(_Model):
    """Step 2: the autofocus of each window."""

    lights: LightState = Field(default_factory=lambda: LightState.all_leds(3))
    measure: str = DEFAULT_MEASURE
    search: str = DEFAULT_SEARCH
    start_mm: float | None = Field(None, description="Default: where the stage is.")
    coarse_step_mm: PositiveFloat = 0.5
    fine_step_mm: PositiveFloat = 0.1
    travel_mm: tuple[float, float] | None = Field(None, description="Default: the stage's.")
    max_acquisitions: Annotated[int, Field(ge=3, le=MAX_ACQUISITIONS)] = 40
    region: Literal["leads", "window", "top"] = Field(
        "leads",
        description="Focus on the nominal place of one row of leads (or one terminal), on "
        "the whole window (the paper), or on the plain body top between the leads, clear "
        "of every edge (flexinspect.focusing.top_window).",
    )
    fallback: Literal["projector", "none"] = Field(
        "projector",
        description="When the focus curve under `lights` is not significant (a textureless "
        "surface), search again under the pattern projector alone (flexinspect.focusing).",
    )

    @field_validator("lights")
    @classmethod
    def _lit(cls, v: LightState) -> LightState:
        if v.is_off():
            raise ValueError("some source must be lit to focus")
        problem = _light_problem(v)
        if problem is not None:
            raise ValueError(problem)
        return v

    @field_validator("measure")
    @classmethod
    def _measure(cls, v: str) -> str:
        if v not in MEASURES:
            raise ValueError(f"unknown focus measure {v!r}; expected one of " + ", ".join(MEASURES))
        return v

    @field_validator("search")
    @classmethod
    def _search(cls, v: str) -> str:
        if v not in SEARCHES:
            raise ValueError(f"unknown search {v!r}; expected one of " + ", ".join(SEARCHES))
        return v

    @field_validator("coarse_step_mm")
    @classmethod
    def _coarse(cls, v: float) -> float:
        return _plausible(v, "step")

    @field_validator("fine_step_mm")
    @classmethod
    def _fine(cls, v: float, info: ValidationInfo) -> float:
        _plausible(v, "step")
        coarse = info.data.get("coarse_step_mm")
        if coarse is not None and v > coarse:
            raise ValueError(f"must not exceed coarse_step_mm ({coarse:g})")
        return v

    @field_validator("travel_mm")
    @classmethod
    def _travel(cls, v: tuple[float, float] | None) -> tuple[float, float] | None:
        if v is None:
            return v
        if v[0] >= v[1]:
            raise ValueError(f"expected [low, high] with low < high (got {list(v)})")
        problem = RANGES["travel"].problem(v[1] - v[0])
        if problem is not None:
            raise ValueError(f"[{_n(v[0])}, {_n(v[1])}]: a span of {problem}")
        return v


class OnOff(_Model):
    """Every on/off combination of the LED layers and their diffusers."""

    on_off: Literal["all"]


class Illumination(_Model):
    """Step 3: the candidate light states and the criterion (eq. 17)."""

    candidates: OnOff | list[LightState] = Field(
        default_factory=lambda: OnOff(on_off="all"),
        description="A list of light states, or {on_off: all}.",
    )
    criterion: Literal["eq17"] = "eq17"
    w: PositiveFloat = Field(100.0, description="Scale factor of eq. 17.")
    region: Literal["window", "leads"] = Field(
        "leads", description="Score the whole window, or a mask of where the leads should be."
    )
    verify: bool = Field(
        True,
        description="Measure the leads under the candidates in order of quality and keep "
        "the best one on which every lead is found.",
    )
    search: Literal["superposition", "exhaustive"] = Field(
        "superposition",
        description="superposition: grab one frame per source at the focused z, "
        "synthesise and rate every candidate, confirm the chosen one with one real grab; "
        "exhaustive: grab every candidate.",
    )
    levels: Literal["candidates", "continuous"] = Field(
        "candidates",
        description="candidates: the levels the candidates name; continuous: optimise "
        "each layer's intensity and diffuser level (0-100 %) on the synthesised images "
        "from the best candidate, confirmed by a real grab (needs search: superposition).",
    )

    @model_validator(mode="after")
    def _non_empty(self) -> Illumination:
        if isinstance(self.candidates, list):
            if not self.candidates:
                raise ValueError("candidates: at least one light state is needed")
            for i, state in enumerate(self.candidates):
                if state.is_off():
                    raise ValueError(f"candidates[{i}]: every source is off")
                if state.projector > 0:
                    raise ValueError(
                        f"candidates[{i}]: the projector is lit ({state.projector:g} %); its "
                        "pattern is for focusing and would be measured as leads: expected "
                        "the projector off (0) in every candidate"
                    )
        if self.levels == "continuous" and self.search != "superposition":
            raise ValueError(
                "levels: continuous optimises on synthesised images: expected search: superposition"
            )
        return self

    def states(self, n_layers: int = 3) -> list[LightState]:
        if isinstance(self.candidates, OnOff):
            return LightState.on_off_combinations(n_layers)
        return list(self.candidates)


SIDES = {"dual": 2, "two-terminal": 2}


class Leads(_Model):
    """The leads: a chip's terminations and a capacitor's terminals count as leads."""

    layout: Literal["dual", "two-terminal"] = Field(
        description="dual: rows on the two long sides; two-terminal: one lead at each end; "
        "(Rows on all four sides, QFP, are not measured yet.)"
    )
    count: Annotated[int, Field(ge=1, le=1000)]
    per_side: PositiveInt
    pitch_mm: Tolerance | None = Field(None, validate_default=True)
    width_mm: Tolerance
    length_mm: Tolerance
    max_offset_mm: PositiveFloat = Field(
        0.1, description="A lead further than this from its nominal place is bent."
    )

    @field_validator("per_side")
    @classmethod
    def _per_side(cls, v: int, info: ValidationInfo) -> int:
        layout, count = info.data.get("layout"), info.data.get("count")
        if layout is None or count is None:
            return v
        if layout == "two-terminal" and v != 1:
            raise ValueError("a two-terminal part has one lead at each end: expected 1")
        sides = SIDES[layout]
        if count != sides * v:
            raise ValueError(
                f"count ({count}) must be {sides} x per_side ({v}) for the {layout} layout"
            )
        return v

    @field_validator("pitch_mm")
    @classmethod
    def _pitch(cls, v: Tolerance | None, info: ValidationInfo) -> Tolerance | None:
        per_side = info.data.get("per_side")
        if v is None and per_side is not None and per_side > 1:
            raise ValueError("required when a side has more than one lead")
        if v is not None:
            two = info.data.get("layout") == "two-terminal"
            v.check(RANGES["terminal_pitch" if two else "pitch"])
        return v

    @field_validator("width_mm")
    @classmethod
    def _width(cls, v: Tolerance, info: ValidationInfo) -> Tolerance:
        two = info.data.get("layout") == "two-terminal"
        return v.check(RANGES["terminal_width" if two else "width"])

    @field_validator("length_mm")
    @classmethod
    def _length(cls, v: Tolerance) -> Tolerance:
        return v.check(RANGES["length"])

    @field_validator("max_offset_mm")
    @classmethod
    def _offset(cls, v: float) -> float:
        return _plausible(v, "offset")


class Body(_Model):
    length_mm: Tolerance
    width_mm: Tolerance

    @field_validator("length_mm", "width_mm")
    @classmethod
    def _size(cls, v: Tolerance) -> Tolerance:
        return v.check(RANGES["body"])


#: The checks a chip can fail on, as :data:`flexinspect.report.CHECKS` names them.
FAILURES = (
    "missing_lead",
    "extra_lead",
    "bent_lead",
    "pitch",
    "width",
    "length",
    "body_length",
    "body_width",
)
#: What ``fail_on`` accepts: the checks and ``body``, which stands for both body checks.
FAIL_ON = (*FAILURES, "body")
BODY_CHECKS = ("body", "body_length", "body_width")
assert set(FAILURES) <= set(CHECKS), "fail_on names checks of the report's vocabulary"


class Inspection(_Model):
    """Step 4: what the leads and the body must measure."""

    leads: Leads
    body: Body | None = None
    fail_on: list[Literal[FAIL_ON]] = Field(  # type: ignore[valid-type]
        default_factory=lambda: list(FAILURES),
        description="Which findings fail a chip; the others are reported only. 'body' "
        "stands for body_length and body_width.",
    )


# While set, Recipe leaves its whole-recipe checks to load_recipe, which reports them at
# their file positions (a model validator can only report at the top level).
_POSITIONED = contextvars.ContextVar("flexinspect_recipe_positioned", default=False)


class Recipe(_Model):
    """One chip family."""

    family: str = Field(min_length=1, pattern=r"^[A-Za-z0-9][A-Za-z0-9._-]*$")
    description: str = ""
    version: int | str = 1
    silhouette: Silhouette
    segmentation: Segmentation = Field(default_factory=Segmentation)
    autofocus: Autofocus = Field(default_factory=Autofocus)
    illumination: Illumination = Field(default_factory=Illumination)
    inspection: Inspection

    @model_validator(mode="after")
    def _consistent(self) -> Recipe:
        if not _POSITIONED.get():
            problems = self.problems()
            if problems:
                raise ValueError("; ".join(f"{format_loc(loc)}: {m}" for loc, m in problems))
        return self

    def lead_geometry(self) -> LeadGeometry:
        """The nominal lead geometry, for :mod:`flexinspect.vision.leads`. Without a
        body section the body is the silhouette (two terminals) or the silhouette less
        the leads (dual)."""
        leads = self.inspection.leads
        body = self.inspection.body
        sil = self.silhouette
        if body is not None:
            body_length, body_width = body.length_mm.nom, body.width_mm.nom
        elif leads.layout == "two-terminal":
            body_length, body_width = sil.length_mm, sil.width_mm
        else:
            body_length, body_width = sil.width_mm, sil.length_mm - 2 * leads.length_mm.nom
        return LeadGeometry(
            layout="two-terminal" if leads.layout == "two-terminal" else "dual",
            per_side=leads.per_side,
            pitch_mm=leads.pitch_mm.nom if leads.pitch_mm is not None else None,
            lead_width_mm=leads.width_mm.nom,
            lead_length_mm=leads.length_mm.nom,
            body_length_mm=body_length,
            body_width_mm=body_width,
        )

    def problems(self) -> list[tuple[Loc, str]]:
        """What makes this recipe inconsistent, as (field path, sentence) pairs: the
        checks that involve more than one field."""
        out: list[tuple[Loc, str]] = []
        out += _lead_problems(self)
        if not out:
            out += _silhouette_problems(self)
        out += _autofocus_problems(self.autofocus)
        if isinstance(self.illumination.candidates, list):
            for i, state in enumerate(self.illumination.candidates):
                problem = _light_problem(state)
                if problem is not None:
                    out.append((("illumination", "candidates", i), problem))
        out += _fail_on_problems(self.inspection)
        return out


LEADS: Loc = ("inspection", "leads")


def _lead_problems(r: Recipe) -> list[tuple[Loc, str]]:
    out: list[tuple[Loc, str]] = []
    leads, sil = r.inspection.leads, r.silhouette
    width, length, pitch = leads.width_mm, leads.length_mm, leads.pitch_mm
    if pitch is not None and leads.layout == "dual" and leads.per_side > 1:
        if width.nom >= pitch.nom:
            out.append(
                (
                    (*LEADS, "width_mm"),
                    f"{_n(width.nom)} mm is not below the lead pitch ({_n(pitch.nom)} mm); "
                    "expected leads narrower than their pitch",
                )
            )
        elif width.hi >= pitch.lo:
            out.append(
                (
                    (*LEADS, "width_mm"),
                    f"max {_n(width.hi)} mm reaches the smallest pitch ({_n(pitch.lo)} mm), "
                    "where neighbouring leads touch; expected max below pitch_mm.min",
                )
            )
        if leads.max_offset_mm >= pitch.nom / 2:
            out.append(
                (
                    (*LEADS, "max_offset_mm"),
                    f"{_n(leads.max_offset_mm)} mm is half the pitch or more: a lead bent "
                    f"that far lies on its neighbour's place; expected less than "
                    f"{_n(pitch.nom / 2)} mm",
                )
            )
    body = r.inspection.body
    dual_row = pitch is not None and leads.layout == "dual" and leads.per_side > 1
    if dual_row and pitch is not None and body is not None and not out:
        row = (leads.per_side - 1) * pitch.nom + width.nom
        if row > body.length_mm.hi:
            out.append(
                (
                    ("inspection", "body", "length_mm"),
                    f"the body ({_n(body.length_mm.hi)} mm at most) is shorter than its row of "
                    f"{leads.per_side} leads ({_n(row)} mm: {leads.per_side - 1} x pitch + "
                    "width); expected a body at least as long as the row",
                )
            )
    if pitch is not None and leads.layout == "dual" and leads.per_side == 1:
        out.append(
            (
                (*LEADS, "pitch_mm"),
                "a row of one lead has no pitch to measure (every chip would be unmeasured); "
                "expected no pitch_mm, or per_side above 1",
            )
        )
    if pitch is not None and leads.layout == "two-terminal" and pitch.nom <= length.nom:
        out.append(
            (
                (*LEADS, "pitch_mm"),
                f"{_n(pitch.nom)} mm between the terminal centres is not more than a "
                f"terminal's length ({_n(length.nom)} mm), so the terminals overlap; "
                "expected pitch_mm above length_mm",
            )
        )
    if leads.layout == "dual" and r.inspection.body is None and pitch is not None:
        row = (leads.per_side - 1) * pitch.nom + width.nom
        if row > sil.width_mm + sil.tolerance_mm:
            out.append(
                (
                    LEADS,
                    f"the row of leads ({_n(row)} mm) is longer than the silhouette's width "
                    f"({_n(sil.width_mm)} mm), so the body cannot be derived from the "
                    "silhouette; expected an inspection.body section (length_mm along the "
                    "rows)",
                )
            )
    if leads.layout == "dual" and r.inspection.body is None and 2 * length.nom >= sil.length_mm:
        out.append(
            (
                (*LEADS, "length_mm"),
                f"two leads of {_n(length.nom)} mm leave no body within the silhouette "
                f"length ({_n(sil.length_mm)} mm, lead tip to lead tip); expected length_mm "
                f"below {_n(sil.length_mm / 2)} mm, or an inspection.body section",
            )
        )
    if out:
        return out
    try:
        r.lead_geometry()
    except ValueError as exc:  # a safety net: the checks above should have said it
        out.append((LEADS, f"not a lead geometry the inspection can measure ({exc})"))
    return out


def _silhouette_problems(r: Recipe) -> list[tuple[Loc, str]]:
    out: list[tuple[Loc, str]] = []
    sil, leads, body = r.silhouette, r.inspection.leads, r.inspection.body
    g = r.lead_geometry()
    t = sil.tolerance_mm
    if body is not None and not _fits(sil, body.length_mm.nom, body.width_mm.nom):
        out.append(
            (
                ("inspection", "body"),
                f"the body, {_n(body.length_mm.nom)} x {_n(body.width_mm.nom)} mm, does not "
                f"fit in the silhouette ({sil.describe()}); expected a body inside the "
                "silhouette",
            )
        )
        return out
    across = max(g.body_width_mm, g.lead_width_mm)
    if leads.layout == "dual":
        shapes = [("body width + 2 x lead length, and the body or the row of leads", g.envelope_mm)]
    elif leads.pitch_mm is not None:
        shapes = [("terminal pitch + lead length", g.envelope_mm)]
    else:
        shapes = [
            ("terminations within the body", (g.body_length_mm, across)),
            (
                "terminals beyond the body: body length + 2 x lead length",
                (g.body_length_mm + 2 * g.lead_length_mm, across),
            ),
        ]
    if not any(_fits(sil, *size, both_ways=True) for _, size in shapes):
        said = " or ".join(f"{_n1(max(s))} x {_n1(min(s))} mm ({how})" for how, s in shapes)
        out.append(
            (
                ("silhouette",),
                f"{sil.describe()} does not match the part the leads and the body make, "
                f"{said}; expected the silhouette of that part",
            )
        )
    seg = r.segmentation
    area_hi = (sil.length_mm + t) * (sil.width_mm + t)
    area_lo = max(0.0, g.body_length_mm - t) * max(0.0, g.body_width_mm - t)
    if area_lo > 0 and seg.min_area_mm2 > area_lo:
        out.append(
            (
                ("segmentation", "min_area_mm2"),
                f"{_n(seg.min_area_mm2)} mm2 would reject parts of this family, whose "
                f"silhouette can cover as little as {_n(area_lo)} mm2 (the body "
                f"{_n(g.body_length_mm)} x {_n(g.body_width_mm)} mm less the tolerance); "
                f"expected at most {_n(area_lo)} mm2",
            )
        )
    if seg.max_area_mm2 < area_hi:
        out.append(
            (
                ("segmentation", "max_area_mm2"),
                f"{_n(seg.max_area_mm2)} mm2 would reject parts of this family, whose "
                f"silhouette ({sil.describe()}) can cover up to {_n(area_hi)} mm2; expected "
                f"at least {_n(area_hi)} mm2",
            )
        )
    return out


def _fits(sil: Silhouette, a: float, b: float, *, both_ways: bool = False) -> bool:
    """Whether a rectangle of sides ``a``, ``b`` fits inside the silhouette plus its
    tolerance (``both_ways``: and is no smaller than it less the tolerance)."""
    long, short = max(a, b), min(a, b)
    t = sil.tolerance_mm + 1e-9
    if long > sil.length_mm + t or short > sil.width_mm + t:
        return False
    return not both_ways or (long >= sil.length_mm - t and short >= sil.width_mm - t)


def _autofocus_problems(cfg: Autofocus) -> list[tuple[Loc, str]]:
    out: list[tuple[Loc, str]] = []
    if cfg.travel_mm is None:
        return out
    lo, hi = cfg.travel_mm
    out += _travel_problems(cfg, (lo, hi), "travel_mm")
    if cfg.start_mm is not None and not lo <= cfg.start_mm <= hi:
        out.append(
            (
                ("autofocus", "start_mm"),
                f"{_n(cfg.start_mm)} mm lies outside travel_mm ({_n(lo)} .. {_n(hi)} mm); "
                "expected a start inside the travel",
            )
        )
    return out


def _travel_problems(
    cfg: Autofocus, travel: tuple[float, float], whose: str
) -> list[tuple[Loc, str]]:
    """The steps and the scan's budget against a travel (the recipe's or the station's)."""
    out: list[tuple[Loc, str]] = []
    lo, hi = travel
    span = hi - lo
    if cfg.coarse_step_mm > MAX_STEP_FRACTION * span * (1 + 1e-9):  # room for rounding
        out.append(
            (
                ("autofocus", "coarse_step_mm"),
                f"{_n(cfg.coarse_step_mm)} mm is more than a quarter of {whose} "
                f"({_n(lo)} .. {_n(hi)} mm); expected at most {_n(MAX_STEP_FRACTION * span)} mm",
            )
        )
    if cfg.search == "scan":
        needed = math.floor(span / cfg.fine_step_mm + 1e-9) + 1
        if needed > cfg.max_acquisitions:
            out.append(
                (
                    ("autofocus", "max_acquisitions"),
                    f"{cfg.max_acquisitions} is fewer than the {needed} acquisitions a scan "
                    f"of {whose} ({_n(lo)} .. {_n(hi)} mm) at fine_step_mm "
                    f"({_n(cfg.fine_step_mm)}) needs; expected at least {needed}, or a "
                    "coarser fine step",
                )
            )
    return out


def _fail_on_problems(spec: Inspection) -> list[tuple[Loc, str]]:
    out: list[tuple[Loc, str]] = []
    if "fail_on" not in spec.model_fields_set:
        return out  # the default: every check, each where it applies
    seen: set[str] = set()
    for i, name in enumerate(spec.fail_on):
        loc: Loc = ("inspection", "fail_on", i)
        if name in seen:
            out.append((loc, f"{name!r} is listed twice; expected each check once"))
        seen.add(name)
        if name in BODY_CHECKS and spec.body is None:
            out.append(
                (
                    loc,
                    f"{name!r} needs an inspection.body section (length_mm and width_mm); "
                    f"expected a body section, or {name!r} left out",
                )
            )
        if name == "pitch" and spec.leads.pitch_mm is None:
            out.append(
                (
                    loc,
                    "'pitch' needs inspection.leads.pitch_mm; expected a pitch_mm, or 'pitch' "
                    "left out",
                )
            )
    return out


def recipe_json_schema() -> dict[str, Any]:
    """The JSON Schema of a recipe, generated from :class:`Recipe`."""
    schema = Recipe.model_json_schema()
    schema["$id"] = "https://flexinspect.invalid/schema/recipe-1.json"
    schema["title"] = SCHEMA_ID
    return schema


class LoadedRecipe:
    """A validated recipe with its file, its hash and its YAML positions."""

    def __init__(self, recipe: Recipe, doc: YamlDocument, sha256: str) -> None:
        self.recipe = recipe
        self.doc = doc
        self.sha256 = sha256

    @property
    def path(self) -> Path:
        return self.doc.path

    @property
    def family(self) -> str:
        return self.recipe.family

    def where(self, *loc: str | int) -> str:
        return self.doc.where(tuple(loc))

    def message(self, loc: Loc, text: str) -> str:
        """``file:line:col: field.path: text``."""
        return f"{self.doc.where(loc)}: {format_loc(loc) or '(top level)'}: {text}"


def load_recipe(path: str | Path) -> LoadedRecipe:
    """Read and validate one recipe file.

    Raises :class:`DocumentError` (exit status 2) listing every error with its place.
    """
    path = Path(path)
    doc = load_yaml(path, what="recipe")
    token = _POSITIONED.set(True)
    try:
        recipe = validate(doc, Recipe)
    finally:
        _POSITIONED.reset(token)
    sha = hashlib.sha256(path.read_bytes()).hexdigest()
    item = LoadedRecipe(recipe, doc, sha)
    problems = recipe.problems()
    if problems:
        raise DocumentError([item.message(loc, text) for loc, text in problems])
    return item


def load_recipes(paths: Sequence[str | Path], *, n_layers: int | None = None) -> list[LoadedRecipe]:
    """Load several recipes; families must be unique and silhouettes told apart. With
    ``n_layers``, every light state the recipes name must fit a station with that many
    LED layers (see :func:`check_station` for the rest of a station)."""
    loaded: list[LoadedRecipe] = []
    errors: list[str] = []
    for path in paths:
        try:
            loaded.append(load_recipe(path))
        except DocumentError as exc:
            errors.extend(exc.messages)
    if errors:
        raise DocumentError(errors)
    errors = [text for _, text in cross_problems(loaded)]
    if n_layers is not None:
        for item in loaded:
            errors += [item.message(loc, t) for loc, t in station_problems(item, n_layers=n_layers)]
    if errors:
        raise DocumentError(errors)
    return loaded


def cross_problems(items: Sequence[LoadedRecipe]) -> Iterator[tuple[tuple[int, ...], str]]:
    """What the recipes of one run get wrong together, as (indices of the recipes the
    line is about, positioned line): a family given twice, silhouettes that overlap."""
    families: dict[str, LoadedRecipe] = {}
    for k, item in enumerate(items):
        first = families.setdefault(item.family, item)
        if first is not item:
            yield (
                (k,),
                f"{item.where('family')}: family: {item.family!r} is also the family of "
                f"{first.path}; expected one recipe per family",
            )
    for i, a in enumerate(items):
        for j in range(i + 1, len(items)):
            b = items[j]
            sa, sb = a.recipe.silhouette, b.recipe.silhouette
            if a.family != b.family and sa.overlaps(sb):
                yield (
                    (i, j),
                    f"{a.where('silhouette')}: silhouette: {sa.describe()} cannot be told "
                    f"apart from {b.path} ({sb.describe()}); expected tolerances that do "
                    "not overlap",
                )


# -- the recipe against a station -----------------------------------------------------------


def _light_states(r: Recipe) -> list[tuple[Loc, LightState]]:
    states: list[tuple[Loc, LightState]] = [
        (("segmentation", "lights"), r.segmentation.lights),
        (("autofocus", "lights"), r.autofocus.lights),
    ]
    if isinstance(r.illumination.candidates, list):
        states += [
            (("illumination", "candidates", i), s) for i, s in enumerate(r.illumination.candidates)
        ]
    return states


def station_problems(
    item: LoadedRecipe,
    *,
    n_layers: int | None = None,
    travel_mm: tuple[float, float] | None = None,
    pixel_size_mm: float | None = None,
    saturation: float | None = None,
    field_px: tuple[int, int] | None = None,
) -> list[tuple[Loc, str]]:
    """What keeps a recipe from running on a station, as (field path, sentence)."""
    r = item.recipe
    out: list[tuple[Loc, str]] = []
    if n_layers is not None:
        for loc, state in _light_states(r):
            if state.n_layers_used > n_layers:
                out.append(
                    (
                        loc,
                        f"lights LED layer {state.n_layers_used}, but the station has "
                        f"{n_layers} layers",
                    )
                )
    if travel_mm is not None:
        out += _station_travel_problems(r, (float(travel_mm[0]), float(travel_mm[1])))
    if pixel_size_mm is not None:
        out += _pixel_problems(r, pixel_size_mm, field_px)
    seg = r.segmentation
    level = seg.threshold
    if saturation is not None and not isinstance(level, str) and level >= saturation:
        out.append(
            (
                ("segmentation", "threshold"),
                f"level {_n(level)} is not below the camera's saturation ({_n(saturation)}): "
                f"every pixel falls on one side; expected a level in 0 .. {_n(saturation)}, "
                "or isodata / otsu",
            )
        )
    return out


def _station_travel_problems(r: Recipe, station: tuple[float, float]) -> list[tuple[Loc, str]]:
    out: list[tuple[Loc, str]] = []
    cfg = r.autofocus
    slo, shi = station
    if is_fixed_travel(station):
        # A stage of one z (a stack recorded at one z): focus is not searched, the chips
        # are inspected where the stage is (with a note); no step has to fit.
        return out
    said = f"the station's travel ({_n(slo)} .. {_n(shi)} mm)"
    if cfg.travel_mm is not None:
        lo, hi = cfg.travel_mm
        if lo < slo or hi > shi:
            out.append(
                (
                    ("autofocus", "travel_mm"),
                    f"[{_n(lo)}, {_n(hi)}] reaches outside {said}; expected a travel within it",
                )
            )
            return out
        out += _travel_problems(cfg, (lo, hi), "travel_mm")
    else:
        out += _travel_problems(cfg, station, "the station's travel")
    lo, hi = cfg.travel_mm or station
    if cfg.start_mm is not None and not lo <= cfg.start_mm <= hi:
        out.append(
            (
                ("autofocus", "start_mm"),
                f"{_n(cfg.start_mm)} mm lies outside {said}; expected a start inside it",
            )
        )
    step = r.segmentation.sweep_step_mm
    if step is not None and r.segmentation.z_mm is None and step > shi - slo > 0:
        out.append(
            (
                ("segmentation", "sweep_step_mm"),
                f"{_n(step)} mm is longer than {said}; expected a step inside it",
            )
        )
    z = r.segmentation.z_mm
    if z is not None and not slo <= z <= shi:
        out.append(
            (
                ("segmentation", "z_mm"),
                f"{_n(z)} mm lies outside {said}; expected a z inside it",
            )
        )
    return out


def _pixel_problems(
    r: Recipe, ps: float, field_px: tuple[int, int] | None
) -> list[tuple[Loc, str]]:
    out: list[tuple[Loc, str]] = []
    leads, sil = r.inspection.leads, r.silhouette
    at = f"at {_n(ps)} mm per pixel"
    for key, tol in (("width_mm", leads.width_mm), ("length_mm", leads.length_mm)):
        if tol.nom / ps < MIN_LEAD_PX:
            out.append(
                (
                    (*LEADS, key),
                    f"{_n(tol.nom)} mm is {_n(tol.nom / ps)} px {at}, too few to find a "
                    f"lead's edges; expected at least {_n(MIN_LEAD_PX)} px "
                    f"({_n(MIN_LEAD_PX * ps)} mm), or a finer pixel size",
                )
            )
    pitch = leads.pitch_mm
    if pitch is not None and leads.layout == "dual" and leads.per_side > 1:
        gap = pitch.nom - leads.width_mm.nom
        if gap / ps < 1.0:
            out.append(
                (
                    (*LEADS, "pitch_mm"),
                    f"the gap between neighbouring leads, {_n(gap)} mm, is under one pixel "
                    f"{at}, so neighbours merge; expected a gap of at least {_n(ps)} mm",
                )
            )
    if sil.tolerance_mm < ps:
        out.append(
            (
                ("silhouette", "tolerance_mm"),
                f"{_n(sil.tolerance_mm)} mm is under one pixel {at}: no part would match "
                f"reliably; expected at least {_n(ps)} mm",
            )
        )
    if field_px is not None:
        cols, rows = field_px
        long, short = max(cols, rows) * ps, min(cols, rows) * ps
        if sil.length_mm > long or sil.width_mm > short:
            out.append(
                (
                    ("silhouette",),
                    f"{sil.describe()} does not fit in the camera's field ({_n(long)} x "
                    f"{_n(short)} mm, {cols} x {rows} px {at}); expected a part smaller "
                    "than the field",
                )
            )
    return out


def check_station(
    item: LoadedRecipe,
    *,
    n_layers: int,
    travel_mm: tuple[float, float] | None = None,
    pixel_size_mm: float | None = None,
    saturation: float | None = None,
    field_px: tuple[int, int] | None = None,
) -> None:
    """Refuse a recipe the station cannot run, before anything moves: a light state
    that lights a layer the station lacks, focus steps or a recipe travel that do not
    fit the station's travel, a start or segmentation z outside it, leads too narrow to
    measure at the pixel size, a silhouette larger than the field, a threshold level at
    or above the saturation.

    Raises :class:`DocumentError` (exit status 2), one ``file:line:col: field: ...``
    line per problem.
    """
    problems = station_problems(
        item,
        n_layers=n_layers,
        travel_mm=travel_mm,
        pixel_size_mm=pixel_size_mm,
        saturation=saturation,
        field_px=field_px,
    )
    if problems:
        raise DocumentError([item.message(loc, text) for loc, text in problems])


def check_layers(item: LoadedRecipe, n_layers: int) -> None:
    """Refuse a light state that lights a layer the station lacks."""
    check_station(item, n_layers=n_layers)


@dataclass
class CheckResult:
    """What ``recipe check`` found: the recipes without error and every error line."""

    ok: list[LoadedRecipe]
    errors: list[str]


def check_recipe_files(
    paths: Sequence[str | Path],
    limits: StationLimits,
    *,
    also: Sequence[Callable[[LoadedRecipe], None]] = (),
) -> CheckResult:
    """Every check ``run`` makes before anything moves, on each file and on the files
    together, collecting every error line instead of stopping at the first. ``also``
    are further checks of one recipe that raise :class:`InputError` (the procedure's,
    which this module cannot import)."""
    errors: list[str] = []
    loaded: list[LoadedRecipe] = []
    for path in paths:
        try:
            item = load_recipe(path)
        except DocumentError as exc:
            errors.extend(exc.messages)
            continue
        except InputError as exc:
            errors.append(str(exc))
            continue
        lines = [item.message(loc, text) for loc, text in station_problems(item, **limits.kwargs())]
        for extra in also:
            try:
                extra(item)
            except DocumentError as exc:
                lines.extend(exc.messages)
            except InputError as exc:
                lines.append(str(exc))
        if lines:
            errors += lines
            continue
        loaded.append(item)
    bad: set[int] = set()
    for which, line in cross_problems(loaded):
        bad.update(which)
        errors.append(line)
    return CheckResult([item for k, item in enumerate(loaded) if k not in bad], errors)
