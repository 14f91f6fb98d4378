"""Recipes: one YAML file per chip family, validated by pydantic.

A recipe says how to recognise a family in the backlight image (its silhouette), how to
segment, focus and light it, and what its leads and body must measure. Unknown keys are
errors (``extra="forbid"``); every error is reported as ``file:line:col: field.path:
message`` by :mod:`flexinspect.yamlio`.
"""

from __future__ import annotations

import hashlib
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
from flexinspect.station.lightstate import LightState
from flexinspect.vision.autofocus import DEFAULT_SEARCH, SEARCHES
from flexinspect.vision.focus import DEFAULT_MEASURE, MEASURES
from flexinspect.yamlio import DocumentError, YamlDocument, load_yaml, validate

SCHEMA_ID = "flexinspect-recipe/1"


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
        if lo > hi:
            raise ValueError(f"min ({lo:g}) must not exceed max ({hi:g})")
        if not lo <= self.nom <= hi:
            raise ValueError(f"nom ({self.nom:g}) must lie within min .. max ({lo:g} .. {hi:g})")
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


class Silhouette(_Model):
    """The footprint of the part in the backlight image: the sides of its
    minimum-area rectangle, leads included, in mm."""

    length_mm: PositiveFloat = Field(description="Long side of the silhouette.")
    width_mm: PositiveFloat = Field(description="Short side of the silhouette.")
    tolerance_mm: PositiveFloat = Field(0.5, description="Allowed deviation of each side.")

    @field_validator("width_mm")
    @classmethod
    def _sides(cls, v: float, info: ValidationInfo) -> float:
        length = info.data.get("length_mm")
        if length is not None and v > length:
            raise ValueError(f"must not exceed length_mm ({length:g})")
        return v

    @property
    def aspect_ratio(self) -> float:
        return self.length_mm / self.width_mm


class Morphology(_Model):
    open_px: Annotated[int, Field(ge=0)] = 0
    close_px: Annotated[int, Field(ge=0)] = 0


class Segmentation(_Model):
    """Step 1: backlight, threshold, blobs, windows."""

    lights: LightState = Field(default_factory=LightState.backlight_only)
    z_mm: float | None = Field(None, description="Where to take the backlight image.")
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
        return v

    @field_validator("max_area_mm2")
    @classmethod
    def _areas(cls, v: float, info: ValidationInfo) -> float:
        lo = info.data.get("min_area_mm2")
        if lo is not None and lo > v:
            raise ValueError(f"must not be below min_area_mm2 ({lo:g})")
        return v


class Autofocus(_Model):
    """Step 2: the autofocus of each window."""

    lights: LightState = Field(default_factory=lambda: LightState.all_leds(3))
    measure: str = DEFAULT_MEASURE
    search: str = DEFAULT_SEARCH
    start_mm: float | None = Field(None, description="Default: where the stage is.")
    coarse_step_mm: PositiveFloat = 0.5
    fine_step_mm: PositiveFloat = 0.1
    travel_mm: tuple[float, float] | None = Field(None, description="Default: the stage's.")
    max_acquisitions: Annotated[int, Field(ge=3)] = 40
    region: Literal["leads", "window"] = Field(
        "leads",
        description="Focus on the nominal place of one row of leads (or one terminal), or "
        "on the whole window (the paper).",
    )

    @field_validator("lights")
    @classmethod
    def _lit(cls, v: LightState) -> LightState:
        if v.is_off():
            raise ValueError("some source must be lit to focus")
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

    @field_validator("fine_step_mm")
    @classmethod
    def _fine(cls, v: float, info: ValidationInfo) -> float:
        coarse = info.data.get("coarse_step_mm")
        if coarse is not None and v > coarse:
            raise ValueError(f"must not exceed coarse_step_mm ({coarse:g})")
        return v

    @field_validator("travel_mm")
    @classmethod
    def _travel(cls, v: tuple[float, float] | None) -> tuple[float, float] | None:
        if v is not None and v[0] >= v[1]:
            raise ValueError(f"expected [low, high] with low < high (got {list(v)})")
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

    @model_validator(mode="after")
    def _non_empty(self) -> Illumination:
        if isinstance(self.candidates, list):
            if not self.candidates:
                raise ValueError("candidates: at least one light state is needed")
            for i, state in enumerate(self.candidates):
                if state.is_off():
                    raise ValueError(f"candidates[{i}]: every source is off")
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
    count: PositiveInt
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
        return v


class Body(_Model):
    length_mm: Tolerance
    width_mm: Tolerance


FAILURES = ("missing_lead", "extra_lead", "bent_lead", "pitch", "width", "length", "body")


class Inspection(_Model):
    """Step 4: what the leads and the body must measure."""

    leads: Leads
    body: Body | None = None
    fail_on: list[Literal[FAILURES]] = Field(  # type: ignore[valid-type]
        default_factory=lambda: list(FAILURES),
        description="Which findings fail a chip; the others are reported only.",
    )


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


def load_recipe(path: str | Path) -> LoadedRecipe:
    """Read and validate one recipe file.

    Raises :class:`DocumentError` (exit status 2) listing every error with its place.
    """
    path = Path(path)
    doc = load_yaml(path, what="recipe")
    recipe = validate(doc, Recipe)
    sha = hashlib.sha256(path.read_bytes()).hexdigest()
    return LoadedRecipe(recipe, doc, sha)


def load_recipes(paths: list[str | Path], *, n_layers: int | None = None) -> list[LoadedRecipe]:
    """Load several recipes; families must be unique. With ``n_layers``, every light
    state the recipes name must fit a station with that many LED layers."""
    loaded: list[LoadedRecipe] = []
    errors: list[str] = []
    for path in paths:
        try:
            loaded.append(load_recipe(path))
        except DocumentError as exc:
            errors.extend(exc.messages)
    if errors:
        raise DocumentError(errors)
    seen: dict[str, LoadedRecipe] = {}
    for item in loaded:
        if item.family in seen:
            raise InputError(
                f"{item.where('family')}: family: {item.family!r} is also the family of "
                f"{seen[item.family].path}; expected one recipe per family"
            )
        seen[item.family] = item
        if n_layers is not None:
            check_layers(item, n_layers)
    return loaded


def check_layers(item: LoadedRecipe, n_layers: int) -> None:
    """Refuse a light state that lights a layer the station lacks."""
    r = item.recipe
    states: list[tuple[tuple[str | int, ...], LightState]] = [
        (("segmentation", "lights"), r.segmentation.lights),
        (("autofocus", "lights"), r.autofocus.lights),
    ]
    if isinstance(r.illumination.candidates, list):
        states += [
            (("illumination", "candidates", i), s) for i, s in enumerate(r.illumination.candidates)
        ]
    for loc, state in states:
        if state.n_layers_used > n_layers:
            field = ".".join(str(p) if isinstance(p, str) else f"[{p}]" for p in loc)
            field = field.replace(".[", "[")
            raise InputError(
                f"{item.doc.where(loc)}: {field}: lights LED layer {state.n_layers_used}, but "
                f"the station has {n_layers} layers"
            )
