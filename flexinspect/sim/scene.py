"""The scene file of the simulator (``flexinspect schema scene``).

A scene gives the camera, the sensor, the z stage, the illumination (LED ring layers,
backlight, pattern projector) and the parts placed on the stage. It is YAML, validated
by the pydantic models below; :func:`load_scene` then checks what a model cannot see by
itself (unknown family, overlapping parts, parts outside the field of view, optics that
cannot work) and names the file, line and field of the first problem.

Coordinates (see ``docs/simulator.md``): stage x, y in mm, z up, z = 0 on the stage
surface; the camera looks straight down; image columns grow with +x and rows grow with
-y (the image is a top view with y up); the stage point ``camera.center_mm`` is at the
image centre.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path
from typing import Annotated, Any, Literal

from pydantic import BaseModel, ConfigDict, Field, model_validator

from flexinspect.errors import InputError
from flexinspect.sim.parts import (
    CanFamily,
    ChipFamily,
    Family,
    GullWingFamily,
    Library,
    Material,
    default_library,
    family_materials,
)
from flexinspect.yamlio import Loc, YamlDocument, load_model, parse_yaml, validate

SCENE_FORMAT = "flexinspect-scene/1"

Positive = Annotated[float, Field(gt=0)]
NonNegative = Annotated[float, Field(ge=0)]
Angle = Annotated[float, Field(ge=0, lt=90)]


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class CameraModel(_Strict):
    """Image geometry and thin-lens defocus."""

    image_size: tuple[
        Annotated[int, Field(ge=8, le=16384)], Annotated[int, Field(ge=8, le=16384)]
    ] = Field((1280, 960), description="columns, rows")
    pixel_size_mm: Positive = Field(0.02, description="object-side size of one pixel")
    center_mm: tuple[float, float] = Field(
        (0.0, 0.0), description="stage x, y on the optical axis (image centre)"
    )
    working_distance_mm: Positive = Field(
        150.0, description="lens (pinhole) height above the stage surface"
    )
    aperture_mm: Positive = Field(18.0, description="entrance pupil diameter")
    blur_per_mm: Positive | None = Field(
        None,
        description="object-side blur-circle diameter per mm of defocus "
        "(default aperture_mm / working_distance_mm, the thin-lens value)",
    )
    blur_floor_px: NonNegative = Field(0.6, description="Gaussian sigma of the in-focus blur")
    focal_height_at_zero_mm: float = Field(
        0.0, description="height above the stage surface of the focal plane at stage z = 0"
    )
    defocus_layer_mm: Positive = Field(
        0.1, description="height step of the layers that defocus blurs separately"
    )
    supersample: Annotated[int, Field(ge=1, le=16)] = Field(
        4,
        description="area-coverage anti-aliasing: pixels on a geometric edge (part, "
        "material or depth boundary) are shaded at k x k sub-samples (a multi-jittered "
        "pattern) and averaged; 1 samples every pixel at its centre only",
    )

    @property
    def blur_per_mm_value(self) -> float:
        """The blur-circle diameter per mm of defocus actually used."""
        if self.blur_per_mm is not None:
            return self.blur_per_mm
        return self.aperture_mm / self.working_distance_mm

    @property
    def field_mm(self) -> tuple[float, float, float, float]:
        """The field of view as (x_min, x_max, y_min, y_max) in stage mm (pixel edges)."""
        w, h = self.image_size
        cx, cy = self.center_mm
        p = self.pixel_size_mm
        return (cx - w * p / 2, cx + w * p / 2, cy - h * p / 2, cy + h * p / 2)


class SensorModel(_Strict):
    """Gain, offset, noise and quantisation of the camera's sensor."""

    gain: Positive = Field(1.0, description="DN per unit of rendered radiance")
    black_level: NonNegative = Field(2.0, description="offset in DN")
    saturation: Positive | None = Field(None, description="largest DN (default 2**bit_depth-1)")
    read_noise: NonNegative = Field(1.0, description="read noise, DN rms")
    shot_noise: NonNegative = Field(
        0.05, description="shot-noise variance per DN of signal (1 / electrons per DN)"
    )
    bit_depth: Literal[8, 10, 12, 14, 16] = 8
    seed: int = Field(0, description="seed of the noise generator")

    @property
    def saturation_value(self) -> float:
        full = float(2**self.bit_depth - 1)
        return full if self.saturation is None else float(self.saturation)

    @model_validator(mode="after")
    def _levels(self) -> SensorModel:
        full = 2**self.bit_depth - 1
        if self.saturation is not None and self.saturation > full:
            raise ValueError(f"saturation must be at most {full} for bit_depth {self.bit_depth}")
        if self.black_level >= self.saturation_value:
            raise ValueError("black_level must be below saturation")
        return self


class StageModel(_Strict):
    """The z stage (it carries the camera) and the stage plate the parts lie on."""

    travel_mm: tuple[float, float] = (-5.0, 15.0)
    start_z_mm: float = 0.0
    resolution_mm: NonNegative = Field(0.0, description="step of the z stage (0 = exact)")
    material: str = Field("stage", description="material of the stage plate seen from above")

    @model_validator(mode="after")
    def _travel(self) -> StageModel:
        lo, hi = self.travel_mm
        if not lo < hi:
            raise ValueError("travel_mm must be [lowest, highest] with lowest < highest")
        if not lo <= self.start_z_mm <= hi:
            raise ValueError("start_z_mm must lie within travel_mm")
        return self


class LedLayer(_Strict):
    """One LED ring layer with its controllable diffuser (paper section 2, Fig. 1)."""

    radius_mm: Positive
    height_mm: Positive = Field(description="height of the ring above the stage surface")
    leds: Annotated[int, Field(ge=1, le=720)] = 16
    tilt_deg: Angle | None = Field(
        None,
        description="LED axis from the downward vertical, inward (default: aim at "
        "the optical axis on the stage surface)",
    )
    azimuth_deg: float = Field(0.0, description="azimuth of the first LED")
    power: Positive = Field(0.007, description="Phi, the emitting intensity of one LED (eq. 1)")
    deviation_deg: Annotated[float, Field(gt=0, le=90)] = Field(
        15.0, description="sigma of eq. 1, diffuser clear"
    )
    diffused_deviation_deg: Annotated[float, Field(gt=0, le=90)] = Field(
        22.0, description="sigma of eq. 1 behind the diffuser"
    )
    diffuser_transmission: Annotated[float, Field(gt=0, le=1)] = 0.9
    diffuser_spread_deg: Annotated[float, Field(ge=0, le=45)] = Field(
        8.0,
        description="angular radius of a diffused LED seen from the stage (an "
        "extended source: it broadens specular highlights)",
    )

    @model_validator(mode="after")
    def _diffuser(self) -> LedLayer:
        if self.diffused_deviation_deg < self.deviation_deg:
            raise ValueError("diffused_deviation_deg must not be below deviation_deg")
        return self

    @property
    def tilt_value_deg(self) -> float:
        if self.tilt_deg is not None:
            return self.tilt_deg
        return math.degrees(math.atan2(self.radius_mm, self.height_mm))


def _default_layers() -> tuple[LedLayer, ...]:
    return (
        LedLayer(radius_mm=20.0, height_mm=150.0, leds=12),
        LedLayer(radius_mm=50.0, height_mm=60.0, leds=16),
        LedLayer(radius_mm=60.0, height_mm=20.0, leds=24),
    )


class BacklightModel(_Strict):
    """The backlight panel under the translucent stage."""

    radiance: Positive = Field(230.0, description="radiance of the bare stage at 100 %")
    falloff: Annotated[float, Field(ge=0, lt=1)] = Field(
        0.08, description="relative loss of brightness at the field corners"
    )


class ProjectorModel(_Strict):
    """The pattern projector used for focusing: a random binary texture."""

    irradiance: Positive = Field(60.0, description="irradiance of a lit pattern cell at 100 %")
    angle_deg: Angle = Field(10.0, description="projection axis from the vertical (along +x)")
    period_mm: Positive = Field(0.12, description="size of one pattern cell on the stage")
    fill: Annotated[float, Field(gt=0, lt=1)] = 0.5
    seed: int = 7


class IlluminationModel(_Strict):
    layers: tuple[LedLayer, ...] = Field(default_factory=_default_layers, min_length=1)
    backlight: BacklightModel = Field(default_factory=BacklightModel)
    projector: ProjectorModel = Field(default_factory=ProjectorModel)


class MissingLead(_Strict):
    kind: Literal["missing_lead"]
    lead: Annotated[int, Field(ge=1)]


class BentLead(_Strict):
    kind: Literal["bent_lead"]
    lead: Annotated[int, Field(ge=1)]
    offset_mm: float = Field(description="lateral offset of the lead tip along its row")


class LeadWidth(_Strict):
    kind: Literal["lead_width"]
    lead: Annotated[int, Field(ge=1)]
    width_mm: Positive


class Rotation(_Strict):
    kind: Literal["rotation"]
    deg: float = Field(description="rotation added to the placement, counter-clockwise")


class Offset(_Strict):
    kind: Literal["offset"]
    dx_mm: float = 0.0
    dy_mm: float = 0.0


Defect = Annotated[
    MissingLead | BentLead | LeadWidth | Rotation | Offset, Field(discriminator="kind")
]


class PartPlacement(_Strict):
    """One part on the stage: its nominal pose and its defects."""

    family: str
    id: str | None = None
    x_mm: float = 0.0
    y_mm: float = 0.0
    rotation_deg: float = Field(0.0, description="counter-clockwise, seen from above")
    z_offset_mm: NonNegative = Field(0.0, description="height of the part's seat above the stage")
    defects: tuple[Defect, ...] = ()

    @property
    def pose(self) -> tuple[float, float, float]:
        """Actual (x_mm, y_mm, rotation_deg): the nominal pose plus offset/rotation defects."""
        x, y, r = self.x_mm, self.y_mm, self.rotation_deg
        for d in self.defects:
            if isinstance(d, Offset):
                x, y = x + d.dx_mm, y + d.dy_mm
            elif isinstance(d, Rotation):
                r += d.deg
        return x, y, r


class Scene(_Strict):
    """A simulated station and what lies on its stage."""

    format: Literal["flexinspect-scene/1"] = "flexinspect-scene/1"
    name: str = "scene"
    camera: CameraModel = Field(default_factory=CameraModel)
    sensor: SensorModel = Field(default_factory=SensorModel)
    stage: StageModel = Field(default_factory=StageModel)
    illumination: IlluminationModel = Field(default_factory=IlluminationModel)
    materials: dict[str, Material] = Field(
        default_factory=dict, description="materials added to (or replacing) the library's"
    )
    families: dict[str, Family] = Field(
        default_factory=dict, description="families added to (or replacing) the library's"
    )
    parts: tuple[PartPlacement, ...] = ()

    def library(self) -> Library:
        """The built-in library with this scene's materials and families."""
        return default_library().merged(Library(materials=self.materials, families=self.families))


def scene_json_schema() -> dict[str, Any]:
    """JSON Schema of the scene file (``flexinspect schema scene``)."""
    schema = Scene.model_json_schema()
    schema["$id"] = SCENE_FORMAT
    schema["title"] = "flexinspect scene"
    return schema


# -- loading and the checks after validation --------------------------------------------


def load_scene(path: str | Path) -> tuple[Scene, YamlDocument]:
    """Read, validate and check a scene file.

    Raises :class:`InputError` with one line ``file:line:col: field: message``.
    """
    scene, doc = load_model(path, Scene, what="scene")
    check_scene(scene, doc)
    return scene, doc


def parse_scene(text: str, name: str = "<scene>") -> tuple[Scene, YamlDocument]:
    """Like :func:`load_scene` over YAML text; ``name`` stands for the file in errors."""
    doc = parse_yaml(text, name, what="scene")
    scene = validate(doc, Scene)
    check_scene(scene, doc)
    return scene, doc


def _fail(doc: YamlDocument | None, loc: Loc, message: str) -> InputError:
    from flexinspect.yamlio import format_loc

    where = doc.where(loc) if doc is not None else "<scene>"
    return InputError(f"{where}: {format_loc(loc)}: {message}")


def check_scene(scene: Scene, doc: YamlDocument | None = None) -> None:
    """The checks a pydantic model cannot make on its own; raises :class:`InputError`."""
    library = scene.library()
    # Materials used by the scene's own families and by the stage.
    for name, fam in scene.families.items():
        for field, mat in family_materials(fam).items():
            if mat not in library.materials:
                raise _fail(doc, ("families", name, *field.split(".")), f"unknown material {mat!r}")
    if scene.stage.material not in library.materials:
        known = ", ".join(sorted(library.materials))
        raise _fail(
            doc, ("stage", "material"), f"unknown material {scene.stage.material!r} ({known})"
        )
    _check_optics(scene, doc)
    footprints: list[tuple[int, list[tuple[float, float]]]] = []
    for i, part in enumerate(scene.parts):
        family = library.families.get(part.family)
        if family is None:
            known = ", ".join(sorted(library.families))
            raise _fail(
                doc, ("parts", i, "family"), f"unknown family {part.family!r} (known: {known})"
            )
        _check_defects(family, part, i, doc)
        corners = footprint_corners(family, part)
        _check_in_view(scene, corners, i, doc)
        for j, other in footprints:
            if _convex_overlap(corners, other):
                raise _fail(
                    doc,
                    ("parts", i, "x_mm"),
                    f"part {i} ({part.family}) overlaps part {j} ({scene.parts[j].family})",
                )
        footprints.append((i, corners))
    ids = [p.id for p in scene.parts if p.id is not None]
    for i, part in enumerate(scene.parts):
        if part.id is not None and ids.count(part.id) > 1:
            raise _fail(doc, ("parts", i, "id"), f"id {part.id!r} is used by more than one part")


def _check_optics(scene: Scene, doc: YamlDocument | None) -> None:
    cam = scene.camera
    if cam.aperture_mm >= cam.working_distance_mm:
        raise _fail(
            doc,
            ("camera", "aperture_mm"),
            f"must be smaller than working_distance_mm ({cam.working_distance_mm} mm)",
        )
    if cam.blur_per_mm_value > 1.0:
        raise _fail(
            doc,
            ("camera", "blur_per_mm"),
            f"a blur circle wider than the defocus itself ({cam.blur_per_mm_value:.3g} per mm) "
            "is not a lens",
        )
    x0, x1, y0, y1 = cam.field_mm
    half_diag = math.hypot(x1 - x0, y1 - y0) / 2
    if half_diag >= cam.working_distance_mm:
        raise _fail(
            doc,
            ("camera", "pixel_size_mm"),
            "the field of view is wider than the working distance allows "
            f"(half diagonal {half_diag:.1f} mm >= {cam.working_distance_mm} mm)",
        )
    tallest = max((part_top(scene, p) for p in scene.parts), default=0.0)
    if tallest >= cam.working_distance_mm:
        raise _fail(doc, ("camera", "working_distance_mm"), "a part reaches up to the lens")
    for k, layer in enumerate(scene.illumination.layers):
        if layer.height_mm <= tallest:
            raise _fail(
                doc,
                ("illumination", "layers", k, "height_mm"),
                f"the ring must be above the tallest part ({tallest:.2f} mm)",
            )


def lead_count(family: Family) -> int:
    """Nominal number of leads (terminals) of a family."""
    if isinstance(family, GullWingFamily):
        return 2 * family.leads.per_side
    return 2


def envelope_half_extents(family: Family, defects: Sequence[Defect] = ()) -> tuple[float, float]:
    """Half length and half width (u, v) of the rectangle holding the part and its leads."""
    if isinstance(family, GullWingFamily):
        ld = family.leads
        n = ld.per_side
        row = ld.pitch_mm * (n - 1) / 2 + ld.width_mm / 2
        extra = 0.0
        for d in defects:
            if isinstance(d, BentLead):
                extra = max(extra, abs(d.offset_mm))
            elif isinstance(d, LeadWidth):
                extra = max(extra, (d.width_mm - ld.width_mm) / 2)
        return max(family.body.length_mm / 2, row + extra), ld.span_mm / 2
    if isinstance(family, ChipFamily):
        wide = max(
            [family.body.width_mm / 2]
            + [d.width_mm / 2 for d in defects if isinstance(d, LeadWidth)]
        )
        return family.body.length_mm / 2, wide
    half = family.base.size_mm / 2
    return half + family.terminals.protrusion_mm, half


def part_top(scene: Scene, part: PartPlacement) -> float:
    """Height of the part's highest point above the stage surface, in mm."""
    fam = scene.library().families.get(part.family)
    if fam is None:
        return part.z_offset_mm
    top = fam.can.top_mm if isinstance(fam, CanFamily) else fam.body.height_mm
    return top + part.z_offset_mm


def _check_defects(family: Family, part: PartPlacement, i: int, doc: YamlDocument | None) -> None:
    n = lead_count(family)
    for k, d in enumerate(part.defects):
        lead = getattr(d, "lead", None)
        if lead is not None and lead > n:
            raise _fail(
                doc,
                ("parts", i, "defects", k, "lead"),
                f"{part.family} has {n} leads (got lead {lead})",
            )
        if isinstance(d, BentLead) and not isinstance(family, GullWingFamily):
            raise _fail(
                doc,
                ("parts", i, "defects", k, "kind"),
                f"bent_lead applies to gull-wing families, not {family.kind}",
            )
        if (
            isinstance(d, LeadWidth)
            and isinstance(family, CanFamily)
            and d.width_mm >= family.base.size_mm
        ):
            raise _fail(doc, ("parts", i, "defects", k, "width_mm"), "wider than the base")


def footprint_corners(family: Family, part: PartPlacement) -> list[tuple[float, float]]:
    """The stage (x, y) corners of the rectangle that holds the part, leads included."""
    hu, hv = envelope_half_extents(family, part.defects)
    x, y, rot = part.pose
    c, s = math.cos(math.radians(rot)), math.sin(math.radians(rot))
    out = []
    for su, sv in ((-1, -1), (1, -1), (1, 1), (-1, 1)):
        u, v = su * hu, sv * hv
        out.append((x + c * u - s * v, y + s * u + c * v))
    return out


def _check_in_view(
    scene: Scene, corners: list[tuple[float, float]], i: int, doc: YamlDocument | None
) -> None:
    x0, x1, y0, y1 = scene.camera.field_mm
    for x, y in corners:
        if not (x0 <= x <= x1 and y0 <= y <= y1):
            raise _fail(
                doc,
                ("parts", i, "x_mm"),
                f"part {i} ({scene.parts[i].family}) reaches outside the field of view "
                f"(x {x0:.2f}..{x1:.2f} mm, y {y0:.2f}..{y1:.2f} mm)",
            )


def _convex_overlap(a: list[tuple[float, float]], b: list[tuple[float, float]]) -> bool:
    """Separating-axis test of two convex polygons (touching edges do not overlap)."""
    for poly in (a, b):
        for k in range(len(poly)):
            x0, y0 = poly[k]
            x1, y1 = poly[(k + 1) % len(poly)]
            nx, ny = y1 - y0, x0 - x1
            pa = [nx * x + ny * y for x, y in a]
            pb = [nx * x + ny * y for x, y in b]
            if max(pa) <= min(pb) + 1e-9 or max(pb) <= min(pa) + 1e-9:
                return False
    return True
