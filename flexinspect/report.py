"""Reports, format ``flexinspect-report/1`` (DESIGN.md, "Reports"), and their writers.

One report per run: the tool, the recipes (name and sha256), the station or stack, the
start time and durations, one entry per segmented object in segmentation order, and a
summary of verdicts. The JSON file is written atomically (a temporary file, then a
rename; :mod:`flexinspect.fsio`), so a reader never sees half a report, with the usual
permissions; ``-`` writes it to standard output. It is always JSON: a non-finite value
(a bug upstream) is written as ``null`` and named in ``message``. A run that is
interrupted still writes what it measured, marked ``interrupted: true``.
"""

from __future__ import annotations

import json
import math
import sys
from pathlib import Path
from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field

from flexinspect.fsio import write_atomic

SCHEMA = "flexinspect-report/1"
#: The report path that means standard output (``--out -``).
STDOUT = "-"
Verdict = Literal["pass", "fail", "error"]
Severity = Literal["failure", "error", "note"]


class _Model(BaseModel):
    model_config = ConfigDict(extra="forbid")


class Stats(_Model):
    """Mean, standard deviation, minimum and maximum of a list of values (mm)."""

    n: int = 0
    mean: float | None = None
    std: float | None = None
    min: float | None = None
    max: float | None = None

    @classmethod
    def of(cls, values: list[float]) -> Stats:
        if not values:
            return cls()
        n = len(values)
        mean = sum(values) / n
        var = sum((v - mean) ** 2 for v in values) / n
        return cls(n=n, mean=mean, std=var**0.5, min=min(values), max=max(values))


class RecipeRef(_Model):
    family: str
    path: str
    sha256: str


class Source(_Model):
    kind: Literal["simulate", "replay", "station"]
    path: str
    name: str = ""


class FocusReport(_Model):
    window_px: tuple[int, int, int, int]
    z_mm: float
    measure: str
    search: str
    acquisitions: int
    curve: list[tuple[float, float]]
    travel_mm: float
    reversals: int
    confidence: float
    focused: bool
    reason: str | None = None
    noise_sigma: float | None = Field(
        None, description="Sensor noise of the frames in the window (grey levels)."
    )
    snr: float | None = Field(
        None,
        description="Rise of the focus curve over the focus measure of the frames' own "
        "noise; a focused window needs at least the search's min_snr.",
    )
    bracketed: bool | None = Field(
        None, description="The peak had visited neighbours within one fine step on both sides."
    )
    fallback: Literal["projector"] | None = Field(
        None,
        description="The focus was searched again under the pattern projector because "
        "the curve under the recipe's focus lights was not significant "
        "(autofocus.fallback); the fields above are the projector's search.",
    )
    fallback_reason: str | None = Field(
        None, description="With a fallback: why the first search was not focused."
    )
    attempts: list[dict[str, Any]] | None = Field(
        None,
        description="With a fallback: every search (lights, z_mm, focused, reason, snr, "
        "acquisitions), in order.",
    )

    served_z_mm: float | None = Field(
        None,
        description="Where the chip's lit frames were grabbed: its own z, or the z of its "
        "light group (the tray plan), where it is at least relative_sharpness of its peak.",
    )
    relative_sharpness: float | None = Field(
        None,
        description="The focus measure at served_z_mm over its peak, from the window's own "
        "curve (1: lit at its own best z).",
    )

    @classmethod
    def of(cls, result: Any, window_px: tuple[int, int, int, int], **extra: Any) -> FocusReport:
        """The report of a search result (:class:`flexinspect.vision.autofocus.FocusResult`)
        on the window it focused on; ``extra`` are fields of the focus step (the
        projector's fallback)."""
        data = {k: v for k, v in result.to_dict().items() if k in cls.model_fields}
        return cls(window_px=window_px, **{**data, **extra})


class CandidateReport(_Model):
    lights: dict[str, Any]
    quality: float
    leads_found: int | None = Field(None, description="When verified: leads measured.")
    h_w: float
    h_b: float
    sigma_w: float
    sigma_b: float
    threshold: float

    @classmethod
    def of(cls, lights: dict[str, Any], q: Any) -> CandidateReport:
        """A candidate light state with its eq. 17 terms
        (:class:`flexinspect.vision.illumination.BinarizationQuality`)."""
        return cls(
            lights=lights,
            quality=q.q,
            h_w=q.h_w,
            h_b=q.h_b,
            sigma_w=q.sigma_w,
            sigma_b=q.sigma_b,
            threshold=q.threshold,
        )


class ContinuousReport(_Model):
    """``levels: continuous``: the optimised state against the best on/off state."""

    lights: dict[str, Any] = Field(description="The optimised light state.")
    predicted_quality: float
    measured_quality: float = Field(description="Q of the real grab of the optimised state.")
    gain_predicted: float = Field(description="Over the best on/off state, synthesised.")
    gain_measured: float = Field(description="Over the best on/off state, real grabs.")
    evaluations: int
    kept: bool = Field(description="The optimised state replaced the on/off one.")


class IlluminationReport(_Model):
    chosen: dict[str, Any]
    quality: float
    region: Literal["window", "leads"]
    candidates: list[CandidateReport]
    search: Literal["exhaustive", "superposition"] | None = Field(
        None,
        description="exhaustive: every candidate grabbed, its terms measured; "
        "superposition: every candidate synthesised from single-source frames, its terms "
        "predicted.",
    )
    grabs: int | None = Field(None, description="Frames the illumination step grabbed.")
    predicted_quality: float | None = Field(
        None, description="Q of the chosen state's synthesis (superposition)."
    )
    measured_quality: float | None = Field(None, description="Q of the chosen state's real grab.")
    basis_levels: dict[str, list[float]] | None = Field(
        None,
        description="Levels (%) each source's frames were grabbed at, brightest first "
        "(superposition; lower levels where a frame saturated).",
    )
    continuous: ContinuousReport | None = None

    @classmethod
    def of(cls, outcome: Any, region: Literal["window", "leads"]) -> IlluminationReport:
        """The report of an :class:`flexinspect.illumination_search.IlluminationOutcome`."""
        cands = [
            CandidateReport(
                lights=c.state.to_dict(),
                quality=c.quality.q,
                leads_found=c.leads_found,
                h_w=c.quality.h_w,
                h_b=c.quality.h_b,
                sigma_w=c.quality.sigma_w,
                sigma_b=c.quality.sigma_b,
                threshold=c.quality.threshold,
            )
            for c in outcome.candidates
        ]
        cont = outcome.continuous
        return cls(
            chosen=outcome.chosen.to_dict(),
            quality=outcome.quality.q,
            region=region,
            candidates=cands,
            search=outcome.search,
            grabs=outcome.grabs,
            predicted_quality=outcome.predicted_quality,
            measured_quality=outcome.measured_quality,
            basis_levels=outcome.basis_levels or None,
            continuous=None
            if cont is None
            else ContinuousReport(
                lights=cont.state.to_dict(),
                predicted_quality=cont.predicted_quality,
                measured_quality=cont.measured_quality,
                gain_predicted=cont.gain_predicted,
                gain_measured=cont.gain_measured,
                evaluations=cont.evaluations,
                kept=cont.kept,
            ),
        )


class LeadReport(_Model):
    side: str
    index: int
    center_px: tuple[float, float]
    center_mm: tuple[float, float] = Field(description="In the part frame, from its centre.")
    width_mm: float
    length_mm: float
    offset_mm: float = Field(description="From the nominal position along the row.")
    row_offset_mm: float = Field(0.0, description="From the row's fitted line.")


class LeadsReport(_Model):
    count: int
    expected: int
    per_side: dict[str, int]
    pitch_mm: Stats
    width_mm: Stats
    length_mm: Stats
    leads: list[LeadReport]
    missing: list[dict[str, Any]] = Field(default_factory=list)
    extra: list[dict[str, Any]] = Field(default_factory=list)

    @classmethod
    def of(cls, m: Any, expected: int) -> LeadsReport:
        """The report of a lead measurement (:class:`flexinspect.vision.leads.
        LeadMeasurement`); ``pitch_mm`` is along the row (for a two-terminal part, the
        spacing of its terminals), as the judgement compares it."""
        return cls(
            count=len(m.leads),
            expected=expected,
            per_side=dict(m.per_side),
            pitch_mm=Stats.of([pt.mm for pt in m.pitches]),
            width_mm=Stats.of([lead.width_mm for lead in m.leads]),
            length_mm=Stats.of([lead.length_mm for lead in m.leads]),
            leads=[
                LeadReport(
                    side=lead.side,
                    index=lead.index or 0,
                    center_px=tuple(lead.center_px),
                    center_mm=tuple(lead.center_mm),
                    width_mm=lead.width_mm,
                    length_mm=lead.length_mm,
                    offset_mm=lead.offset_mm,
                    row_offset_mm=lead.row_offset_mm,
                )
                for lead in m.leads
            ],
            missing=[{"side": s, "position": i} for s, i in m.missing],
            extra=[
                {"side": e.side, "center_px": list(e.center_px), "center_mm": list(e.center_mm)}
                for e in m.extra
            ],
        )


class BodyReport(_Model):
    length_mm: float | None = None
    width_mm: float | None = None
    angle_deg: float = Field(
        description="The part's u axis (along its lead rows; through its two terminals), "
        "refined from the leads: degrees from the image's +x axis (right) towards +y "
        "(down), i.e. clockwise on the screen, in (-90, 90]. A part turned "
        "counter-clockwise by r on the stage (y up) reads -r. Pin 1 is at the -u end of "
        "the -v row (+v is a quarter turn counter-clockwise from +u on the screen); a "
        "part symmetric under a half turn reads as its twin turned by 180 degrees."
    )
    length_source: Literal["lit", "silhouette"] | None = Field(
        None, description="The image the length was measured on (None: not measured)."
    )
    width_source: Literal["lit", "silhouette"] | None = Field(
        None, description="The image the width was measured on (None: not measured)."
    )

    @classmethod
    def of(cls, m: Any, sources: tuple[str | None, str | None]) -> BodyReport:
        """The body of a lead measurement and the image each side was measured on."""
        return cls(
            length_mm=m.body_length_mm,
            width_mm=m.body_width_mm,
            angle_deg=m.angle_deg,
            length_source=sources[0],
            width_source=sources[1],
        )


#: The vocabulary of a finding's ``check``: what was compared with the recipe.
CHECKS = (
    "missing_lead",
    "extra_lead",
    "bent_lead",
    "pitch",
    "width",
    "length",
    "body_length",
    "body_width",
    "focus",
    "illumination",
    "unmeasured",
    "segmentation",
    "recipe_match",
    "border",
    "measurement",
    "drift",
    "interrupted",
)
Check = Literal[CHECKS]  # type: ignore[valid-type]


class LeadRef(_Model):
    side: str
    index: int


class Finding(_Model):
    """One failure or note of a chip, as data: what was checked, on which lead, the
    measured value against its limits, and the sentence that ``failures`` or ``notes``
    carries."""

    check: Check = Field(description="What was checked (a fixed vocabulary).")
    severity: Severity = Field(
        description="failure: the part is out of its recipe (verdict fail); error: the chip "
        "could not be judged (verdict error: not in focus, unmeasured, no recipe); note: "
        "reported only."
    )
    lead: LeadRef | None = Field(None, description="The lead, where there is one.")
    measured: float | None = None
    min: float | None = None
    max: float | None = None
    unit: str | None = Field(None, description="Of measured, min and max (mm, deg, ...).")
    message: str


class ReplayReport(_Model):
    """How a replayed stack answered a chip's grabs."""

    exact: int = Field(0, description="A frame of the light state at that z.")
    nearest: int = Field(
        0, description="A frame of the light state at the nearest z within the tolerance."
    )
    superposed: int = Field(0, description="Composed from single-source frames.")


class ChipReport(_Model):
    id: int
    family: str | None
    bbox_px: tuple[int, int, int, int]
    window_px: tuple[int, int, int, int]
    centroid_px: tuple[float, float] = Field(
        description="The silhouette's centroid (x, y) in pixels of the full frame; pixel "
        "centres at integer coordinates."
    )
    centroid_mm: tuple[float, float] | None = Field(
        None,
        description="centroid_px times the pixel size: the field frame, x right and y "
        "down from the centre of the image's top-left pixel, in mm.",
    )
    area_mm2: float
    silhouette_mm: tuple[float, float] = Field(description="Long and short side.")
    angle_deg: float = Field(
        description="The backlight silhouette's long side (its minimum-area rectangle): "
        "degrees from the image's +x axis (right) towards +y (down), i.e. clockwise on "
        "the screen, in (-90, 90]. It equals body.angle_deg (mod 180) where the long side "
        "is the u axis (chips, capacitors), and body.angle_deg +- 90 for a SOIC, whose "
        "long side is the lead span, across the rows."
    )
    touches_border: bool = False
    focus: FocusReport | None = None
    illumination: IlluminationReport | None = None
    leads: LeadsReport | None = None
    body: BodyReport | None = None
    verdict: Verdict
    failures: list[str] = Field(default_factory=list)
    notes: list[str] = Field(default_factory=list, description="Findings that do not fail.")
    findings: list[Finding] = Field(
        default_factory=list, description="Every failure and note as an object."
    )
    durations_s: dict[str, float] = Field(default_factory=dict)
    acquisitions: int = Field(
        0,
        description="The frames that served the chip (the sum of frames): with the tray "
        "plan many chips share a frame, so the run's own count is the report's grabs.",
    )
    frames: dict[str, int] = Field(
        default_factory=dict,
        description="The frames that served the chip by step: sweep (the backlight frames "
        "it was found and matched in), focus (its focus search, shared with its group), "
        "illumination (the frames its light state was chosen on, shared with its light "
        "group).",
    )
    round_trips: int | None = Field(
        None,
        description="Controller requests of the chip alone (chip plan), or of its own "
        "lighting and inspection (tray plan: the shared steps are the run's).",
    )
    replay: ReplayReport | None = Field(
        None, description="On a replayed stack: how its grabs were answered."
    )
    images: dict[str, str] = Field(default_factory=dict)

    @classmethod
    def of_result(cls, r: Any, pixel_size_mm: float) -> ChipReport:
        """The report of a chip the procedure finished
        (:class:`flexinspect.procedure.ChipResult`)."""
        chip = cls.of_blob(r.index, r.blob, pixel_size_mm, r.family)
        if r.focus is not None and r.focus_window is not None:
            chip.focus = FocusReport.of(
                r.focus,
                r.focus_window,
                **r.focus_fields,
                served_z_mm=r.served_z_mm,
                relative_sharpness=r.relative_sharpness,
            )
        if r.illumination is not None:
            chip.illumination = IlluminationReport.of(r.illumination, r.illumination_region)
        if r.measurement is not None:
            chip.leads = LeadsReport.of(r.measurement, r.expected_leads)
            chip.body = BodyReport.of(r.measurement, r.body_sources)
        chip.findings = list(r.findings)
        chip.failures = list(r.failures)
        chip.notes = list(r.notes)
        chip.verdict = r.verdict
        chip.durations_s = dict(r.durations_s)
        chip.frames = dict(r.frames)
        chip.acquisitions = r.acquisitions
        chip.round_trips = r.round_trips
        if r.replay is not None:
            chip.replay = ReplayReport(
                exact=r.replay.exact, nearest=r.replay.nearest, superposed=r.replay.superposed
            )
        return chip

    @classmethod
    def of_blob(cls, k: int, blob: Any, pixel_size_mm: float, family: str | None) -> ChipReport:
        """A chip as segmented (:class:`flexinspect.vision.segment.Blob`), not yet
        judged (verdict ``error`` until it is)."""
        ps = pixel_size_mm
        return cls(
            id=k,
            family=family,
            bbox_px=blob.bbox_px,
            window_px=blob.window_px,
            centroid_px=blob.centroid_px,
            centroid_mm=(blob.centroid_px[0] * ps, blob.centroid_px[1] * ps),
            area_mm2=blob.area_px * ps**2,
            silhouette_mm=(blob.length_px * ps, blob.width_px * ps),
            angle_deg=blob.angle_deg,
            touches_border=blob.touches_border,
            verdict="error",
        )


class Summary(_Model):
    total: int = 0
    passed: int = Field(0, alias="pass")
    failed: int = Field(0, alias="fail")
    error: int = 0

    model_config = ConfigDict(extra="forbid", populate_by_name=True, serialize_by_alias=True)

    @classmethod
    def of(cls, chips: list[ChipReport]) -> Summary:
        verdicts = [c.verdict for c in chips]
        return cls(
            total=len(chips),
            passed=verdicts.count("pass"),
            failed=verdicts.count("fail"),
            error=verdicts.count("error"),
        )


class Tool(_Model):
    name: str = "flexinspect"
    version: str


class SweepReport(_Model):
    z_mm: list[float] = Field(description="Every backlight frame's z, in the order grabbed.")
    step_mm: float | None = None
    stopped: str = Field(
        description="Why the sweep stopped: bracketed (every outline passed its sharpest), "
        "travel (an end of the travel), budget, or one z (one frame: segmentation.z_mm, "
        "sweep: off, or a stage or stack of one z)."
    )


class SegmentationReport(_Model):
    threshold: float
    lights: dict[str, Any]
    z_mm: float = Field(description="Where the frame of the field picture was grabbed.")
    blobs: int
    rejected: list[dict[str, Any]] = Field(default_factory=list)
    sweep: SweepReport | None = Field(
        None,
        description="The backlight sweep: each part was matched in the frame where its "
        "outline is sharpest.",
    )

    @classmethod
    def of(
        cls, result: Any, lights: dict[str, Any], z_mm: float, pixel_size_mm: float
    ) -> SegmentationReport:
        """The report of a segmentation (:class:`flexinspect.vision.segment.
        Segmentation`) taken under ``lights`` at ``z_mm``."""
        return cls(
            threshold=result.threshold,
            lights=lights,
            z_mm=z_mm,
            blobs=len(result.blobs),
            rejected=[
                {"bbox_px": list(bbox), "area_mm2": area * pixel_size_mm**2, "reason": why}
                for bbox, area, why in result.rejected
            ],
        )


class Report(_Model):
    """The whole run."""

    schema_: str = Field(SCHEMA, alias="schema")
    tool: Tool
    recipes: list[RecipeRef]
    source: Source
    started_at: str
    durations_s: dict[str, float] = Field(default_factory=dict)
    profile_s: dict[str, dict[str, float]] = Field(
        default_factory=dict,
        description="Where the time went: the image kernels and the station (grabs, "
        "moves, light changes).",
    )
    plan: Literal["tray", "chip"] | None = Field(
        None,
        description="tray: frames shared by the windows one grab serves; chip: each chip "
        "focused and lit alone.",
    )
    grabs: int | None = Field(
        None,
        description="Frames the run grabbed (shared frames once); chips' acquisitions "
        "count the frames that served each.",
    )
    round_trips: int | None = Field(
        None, description="Controller requests of the whole run (a Modbus station)."
    )
    segmentation: SegmentationReport | None = None
    chips: list[ChipReport] = Field(default_factory=list)
    summary: Summary = Field(default_factory=Summary)
    interrupted: bool = False
    error: str | None = None
    message: str | None = None
    warnings: list[str] = Field(
        default_factory=list,
        description="What the run found suspicious but did not stop for (e.g. a recipe "
        "that differs from the one the replayed stack was recorded with).",
    )

    model_config = ConfigDict(extra="forbid", populate_by_name=True, serialize_by_alias=True)

    def to_json(self) -> str:
        """JSON text (see :func:`report_json`: no NaN or Infinity, ever)."""
        return report_json(self)


def report_json_schema() -> dict[str, Any]:
    """The JSON Schema of a report, generated from :class:`Report`."""
    schema = Report.model_json_schema(by_alias=True)
    schema["$id"] = "https://flexinspect.invalid/schema/report-1.json"
    schema["title"] = SCHEMA
    return schema


def _finite(value: Any, where: str, bad: list[str]) -> Any:
    """``value`` (JSON data) with every non-finite float replaced by None, its place
    appended to ``bad``."""
    if isinstance(value, float):
        if math.isfinite(value):
            return value
        bad.append(where or "(top)")
        return None
    if isinstance(value, dict):
        return {k: _finite(v, f"{where}.{k}" if where else str(k), bad) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_finite(v, f"{where}[{i}]", bad) for i, v in enumerate(value)]
    return value


def report_json(report: Report) -> str:
    """The report as JSON text, never with NaN or Infinity (they are not JSON).

    A non-finite measured value is a bug upstream: it is written as ``null`` and the
    places are named in the report's ``message`` (so the CLI prints them).
    """
    bad: list[str] = []
    data = _finite(report.model_dump(mode="json", by_alias=True), "", bad)
    if bad:
        more = f" and {len(bad) - 5} more" if len(bad) > 5 else ""
        note = (
            f"non-finite value(s) written as null (a bug; please report it): "
            f"{', '.join(bad[:5])}{more}"
        )
        if note not in (report.message or ""):
            report.message = f"{report.message}; {note}" if report.message else note
        data["message"] = report.message
    return json.dumps(data, indent=2, allow_nan=False) + "\n"


def write_report(report: Report, path: str | Path) -> Path:
    """Write the report as JSON, atomically (``-``: to standard output)."""
    text = report.to_json()
    if str(path) == STDOUT:
        sys.stdout.write(text)
        sys.stdout.flush()
        return Path(STDOUT)
    return write_atomic(path, text)
