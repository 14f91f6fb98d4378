"""The part library: materials and package families, as data.

A family is one entry of ``library.yaml`` (or of ``families:`` in a scene file) of one
of three generic package *kinds*, each interpreted by a geometry builder in
:mod:`flexinspect.sim.geometry`:

``gull-wing-dual``
    A moulded body with gull-wing leads on its two long sides (SOIC, SOP, TSOP). Lead
    pins are numbered as on a data sheet seen from above: pin 1 at the -u end of the
    -v row, counting along +u, then back along the +v row.
``two-terminal-chip``
    A rectangular chip (resistor, capacitor) with a metallised termination at each end;
    terminal 1 at -u, terminal 2 at +u.
``can-on-base``
    An aluminium electrolytic capacitor: a square plastic base with chamfered corners, a
    round can on it, and two flat terminals protruding beyond the base at -u (1) and
    +u (2).

Local part coordinates (u, v) are in mm from the part centre, u along the part's length
(the lead rows of a gull-wing part run along u); a placement rotates them onto stage
(x, y) counter-clockwise by ``rotation_deg``.
"""

from __future__ import annotations

import functools
from importlib import resources
from typing import Annotated, Literal

from pydantic import BaseModel, ConfigDict, Field, model_validator

from flexinspect.errors import InputError
from flexinspect.yamlio import parse_yaml, validate

Positive = Annotated[float, Field(gt=0)]
NonNegative = Annotated[float, Field(ge=0)]
Corner = Literal["++", "+-", "-+", "--"]


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class Material(_Strict):
    """Reflection coefficients of one surface (Roh et al. 2002, eq. 10)."""

    k_diff: NonNegative = Field(description="K_diff: Lambertian (diffuse) coefficient")
    k_spec: NonNegative = Field(description="K_spec = k1 F: Torrance-Sparrow coefficient")
    k_g: Positive = Field(description="k_g = k2 / g: the specular lobe's sharpness")


# -- gull-wing dual-row ---------------------------------------------------------------


class GullWingBody(_Strict):
    length_mm: Positive
    width_mm: Positive
    height_mm: Positive = Field(description="top of the body above the board")
    standoff_mm: NonNegative = 0.1
    bevel_mm: NonNegative = Field(0.1, description="rounding of the top edges (mould draft)")
    material: str = "epoxy"


class GullWingLeads(_Strict):
    per_side: Annotated[int, Field(ge=1, le=200)]
    pitch_mm: Positive
    width_mm: Positive
    span_mm: Positive = Field(description="lead tip to lead tip across the body")
    thickness_mm: Positive = 0.2
    shoulder_height_mm: Positive = Field(description="top of a lead where it leaves the body")
    shoulder_mm: NonNegative = Field(description="flat length before the bend")
    bend_mm: Positive = Field(description="horizontal length of the bend down to the foot")
    material: str = "tin"


class GullWingFamily(_Strict):
    kind: Literal["gull-wing-dual"]
    description: str = ""
    body: GullWingBody
    leads: GullWingLeads
    focus: Literal["leads", "top"] = "leads"

    @model_validator(mode="after")
    def _fits(self) -> GullWingFamily:
        b, ld = self.body, self.leads
        reach = (ld.span_mm - b.width_mm) / 2
        if reach <= 0:
            raise ValueError("leads.span_mm must exceed body.width_mm")
        if ld.shoulder_mm + ld.bend_mm >= reach:
            raise ValueError(
                f"leads.shoulder_mm + leads.bend_mm must be less than the lead reach "
                f"(span - width) / 2 = {reach:.3f} mm"
            )
        row = ld.pitch_mm * (ld.per_side - 1) + ld.width_mm
        if row > b.length_mm + 1e-9:
            raise ValueError(f"a lead row ({row:.3f} mm) is longer than body.length_mm")
        if ld.per_side > 1 and ld.width_mm >= ld.pitch_mm:
            raise ValueError("leads.width_mm must be less than leads.pitch_mm")
        if not ld.thickness_mm < ld.shoulder_height_mm < b.height_mm:
            raise ValueError("need leads.thickness_mm < leads.shoulder_height_mm < body.height_mm")
        return self


# -- two-terminal chip ----------------------------------------------------------------


class ChipBody(_Strict):
    length_mm: Positive
    width_mm: Positive
    height_mm: Positive
    edge_radius_mm: NonNegative = 0.05
    material: str = "ceramic"


class ChipTerminals(_Strict):
    length_mm: Positive
    material: str = "tin"


class ChipFamily(_Strict):
    kind: Literal["two-terminal-chip"]
    description: str = ""
    body: ChipBody
    terminals: ChipTerminals
    focus: Literal["leads", "top"] = "top"

    @model_validator(mode="after")
    def _fits(self) -> ChipFamily:
        if 2 * self.terminals.length_mm >= self.body.length_mm:
            raise ValueError("two terminals.length_mm must be shorter than body.length_mm")
        return self


# -- can on base ----------------------------------------------------------------------


class CanBase(_Strict):
    size_mm: Positive
    height_mm: Positive
    chamfer_mm: NonNegative = 0.0
    chamfered_corners: tuple[Corner, ...] = ()
    material: str = "epoxy"


class Can(_Strict):
    diameter_mm: Positive
    top_mm: Positive
    edge_radius_mm: NonNegative = 0.3
    vent_width_mm: NonNegative = 0.0
    vent_depth_mm: NonNegative = 0.0
    material: str = "aluminium"


class CanTerminals(_Strict):
    width_mm: Positive
    protrusion_mm: Positive
    thickness_mm: Positive = 0.15
    material: str = "tin"


class CanFamily(_Strict):
    kind: Literal["can-on-base"]
    description: str = ""
    base: CanBase
    can: Can
    terminals: CanTerminals
    focus: Literal["leads", "top"] = "top"

    @model_validator(mode="after")
    def _fits(self) -> CanFamily:
        if self.can.diameter_mm > self.base.size_mm * 2**0.5:
            raise ValueError("can.diameter_mm is wider than the base's diagonal")
        if self.can.top_mm <= self.base.height_mm:
            raise ValueError("can.top_mm must be above base.height_mm")
        if self.base.chamfer_mm >= self.base.size_mm / 2:
            raise ValueError("base.chamfer_mm must be less than half of base.size_mm")
        if self.terminals.width_mm >= self.base.size_mm:
            raise ValueError("terminals.width_mm must be less than base.size_mm")
        return self


Family = Annotated[GullWingFamily | ChipFamily | CanFamily, Field(discriminator="kind")]


class Library(_Strict):
    """Materials and families by name."""

    materials: dict[str, Material] = Field(default_factory=dict)
    families: dict[str, Family] = Field(default_factory=dict)

    def merged(self, other: Library) -> Library:
        """This library with ``other``'s materials and families added (or replaced)."""
        return Library(
            materials={**self.materials, **other.materials},
            families={**self.families, **other.families},
        )


def family_materials(family: GullWingFamily | ChipFamily | CanFamily) -> dict[str, str]:
    """The material names a family uses, by the field that names them."""
    if isinstance(family, GullWingFamily):
        return {"body.material": family.body.material, "leads.material": family.leads.material}
    if isinstance(family, ChipFamily):
        return {
            "body.material": family.body.material,
            "terminals.material": family.terminals.material,
        }
    return {
        "base.material": family.base.material,
        "can.material": family.can.material,
        "terminals.material": family.terminals.material,
    }


@functools.cache
def default_library() -> Library:
    """The built-in library (``flexinspect/sim/parts/library.yaml``)."""
    ref = resources.files(__package__).joinpath("library.yaml")
    text = ref.read_text(encoding="utf-8")
    doc = parse_yaml(text, "flexinspect/sim/parts/library.yaml", what="part library")
    library = validate(doc, Library)
    for name, fam in library.families.items():
        for field, mat in family_materials(fam).items():
            if mat not in library.materials:
                where = doc.where(("families", name, *field.split(".")))
                raise InputError(f"{where}: families.{name}.{field}: unknown material {mat!r}")
    return library


__all__ = [
    "Can",
    "CanBase",
    "CanFamily",
    "CanTerminals",
    "ChipBody",
    "ChipFamily",
    "ChipTerminals",
    "Family",
    "GullWingBody",
    "GullWingFamily",
    "GullWingLeads",
    "Library",
    "Material",
    "default_library",
    "family_materials",
]
