"""The inspection procedure of Roh et al. 2002, Fig. 10, over Lights, Stage and Camera.

1. **Segment**: backlight only; binarize (Ridler-Calvard by default), blob analysis,
   one window per object plus a margin; match each blob to a recipe by its silhouette.
2. **Autofocus** each window with its recipe's light state, measure and search.
3. **Adjust illumination**: at the focused z, grab every candidate light state, rate it
   by the binarization quality of eq. 17 on the window (or on where the leads should
   be), keep the best.
4. **Inspect** the leads in the best image: count per side, width, length, pitch, bent
   leads, body size, each against the recipe.
5. Next window; the caller writes the report.

The procedure takes the station's three interfaces and never knows which backend it
runs on. Chips are appended to the report as they are done, so a fault or Ctrl-C in a
later chip loses nothing already measured.
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from typing import Any

import cv2
import numpy as np

from flexinspect import focusing
from flexinspect.errors import InputError
from flexinspect.illumination_search import search_illumination
from flexinspect.judge import focus_finding, judge_leads, split, verdict_of
from flexinspect.lightstate import LightState
from flexinspect.recipe import LoadedRecipe, Recipe
from flexinspect.report import (
    BodyReport,
    ChipReport,
    Finding,
    FocusReport,
    IlluminationReport,
    LeadsReport,
    ReplayReport,
    Report,
    SegmentationReport,
    Summary,
)
from flexinspect.station.base import Station, fixed_z_mm
from flexinspect.station.instrumented import InstrumentedStation
from flexinspect.vision import autofocus as af
from flexinspect.vision import leads as vl
from flexinspect.vision.segment import Blob, segment

Progress = Callable[[str], None]


@dataclass
class ChipArtifacts:
    """What a chip leaves besides its report entry: images for people to look at."""

    chip: ChipReport
    best_image: np.ndarray | None = None
    measurement: Any = None
    focus_curve: list[tuple[float, float]] = field(default_factory=list)


ChipSink = Callable[[ChipArtifacts], None]


@dataclass(frozen=True)
class Match:
    recipe: LoadedRecipe | None
    score: float
    reason: str


def match_recipe(blob: Blob, recipes: list[LoadedRecipe], pixel_size_mm: float) -> Match:
    """The recipe whose silhouette fits ``blob`` best, or None with the reason.

    A recipe fits when both sides of the blob's minimum-area rectangle are within the
    recipe's tolerance of its silhouette; among those the smallest relative deviation
    wins.
    """
    length = blob.length_px * pixel_size_mm
    width = blob.width_px * pixel_size_mm
    best: tuple[float, LoadedRecipe] | None = None
    closest: tuple[float, LoadedRecipe] | None = None
    for item in recipes:
        sil = item.recipe.silhouette
        score = max(abs(length - sil.length_mm), abs(width - sil.width_mm)) / sil.tolerance_mm
        if closest is None or score < closest[0]:
            closest = (score, item)
        if score <= 1.0 and (best is None or score < best[0]):
            best = (score, item)
    if best is not None:
        return Match(best[1], best[0], "")
    what = f"silhouette {length:.2f} x {width:.2f} mm matches no recipe"
    if closest is not None:
        sil = closest[1].recipe.silhouette
        what += (
            f" (closest: {closest[1].family}, {sil.length_mm:g} x {sil.width_mm:g} mm "
            f"+- {sil.tolerance_mm:g})"
        )
    return Match(None, float("inf") if closest is None else closest[0], what)


def lead_geometry(recipe: Recipe) -> vl.LeadGeometry:
    """The nominal lead geometry of a recipe, for :mod:`flexinspect.vision.leads`."""
    return recipe.lead_geometry()


#: The most light states one chip may try: every on/off state of six layers (3**6 - 1).
#: The on/off set grows as 3**n - 1 (16 layers: 43 million grabs); a station with more
#: layers needs a list of candidates.
MAX_CANDIDATES = 3**6 - 1


def n_candidates(recipe: Recipe, n_layers: int) -> int:
    """How many light states the recipe's illumination step tries on a station of
    ``n_layers`` LED layers, without listing them."""
    cands = recipe.illumination.candidates
    return len(cands) if isinstance(cands, list) else 3**n_layers - 1


def check_candidates(item: LoadedRecipe, n_layers: int) -> None:
    """Refuse, before anything moves, a recipe that would try more than
    :data:`MAX_CANDIDATES` light states per chip."""
    n = n_candidates(item.recipe, n_layers)
    if n > MAX_CANDIDATES:
        raise InputError(
            f"{item.where('illumination', 'candidates')}: illumination.candidates: "
            f"{{on_off: all}} on a station of {n_layers} LED layers is {n} light states per "
            f"chip; at most {MAX_CANDIDATES}: expected a list of candidate light states"
        )


class Procedure:
    """Runs Fig. 10 on a station for a set of recipes."""

    def __init__(
        self,
        station: Station,
        recipes: list[LoadedRecipe],
        *,
        progress: Progress | None = None,
        chip_sink: ChipSink | None = None,
        on_focused: Callable[[float], None] | None = None,
    ) -> None:
        """``on_focused(z_mm)`` is called after each window's autofocus (a recorder
        grabs its basis frames there)."""
        if not recipes:
            raise ValueError("recipes: at least one recipe is needed")
        for item in recipes:
            check_candidates(item, station.lights.n_layers)
        self.station = station
        #: the station as the steps see it: counted and timed around it
        self.io = InstrumentedStation(station)
        self.recipes = recipes
        self.progress = progress or (lambda _line: None)
        self.chip_sink = chip_sink
        self.on_focused = on_focused
        #: time in the image kernels (segmentation, focus measures, eq. 17, leads)
        self.kernel_s: dict[str, float] = {}
        self._shape: tuple[int, int] | None = None
        #: the segmentation (backlight) frame: the silhouettes the body is measured on,
        #: and the picture of the field
        self.segmentation_image: np.ndarray | None = None

    # -- the run ------------------------------------------------------------------------

    def run(self, report: Report) -> Report:
        """Fill ``report`` with the segmentation and one chip after another.

        Exceptions propagate (the caller writes the report, marked interrupted); the
        chips done so far are already in ``report.chips``.
        """
        t0 = time.perf_counter()
        durations = report.durations_s
        blobs = self._segment(report)
        durations["segment"] = time.perf_counter() - t0
        for k, blob in enumerate(blobs, start=1):
            chip = self._chip(k, len(blobs), blob)
            report.chips.append(chip.chip)
            report.summary = Summary.of(report.chips)
            # Announced only once it is in the report: a stop right after the line
            # keeps the chip.
            self.progress(_progress_line(k, len(blobs), chip.chip))
            for step, seconds in chip.chip.durations_s.items():
                durations[step] = durations.get(step, 0.0) + seconds
            if self.chip_sink is not None:
                t_io = time.perf_counter()
                self.chip_sink(chip)
                durations["images"] = durations.get("images", 0.0) + time.perf_counter() - t_io
        if not blobs:
            report.message = "no object found in the backlight image" + self._frame_levels()
        durations["procedure"] = time.perf_counter() - t0
        report.profile_s = {
            "kernels": dict(self.kernel_s),
            "station": dict(self.io.seconds),
        }
        report.summary = Summary.of(report.chips)
        return report

    def _frame_levels(self) -> str:
        """What the backlight frame holds, to tell an empty stage from a dark frame."""
        image = self.segmentation_image
        if image is None or image.size == 0:
            return ""
        lo, hi = float(np.min(image)), float(np.max(image))
        full = self.station.saturation
        return (
            f" (its grey levels span {lo:g} .. {hi:g} of the camera's full scale {full:g}; "
            "a part must differ from the stage by 10 % of the full scale)"
        )

    def _segment(self, report: Report) -> list[Blob]:
        seg = self.recipes[0].recipe.segmentation
        ps = self.station.pixel_size_mm
        self.io.lights.apply(seg.lights)
        if seg.z_mm is not None:
            self.io.stage.move_z(seg.z_mm)
        image = self.io.camera.grab()
        self.segmentation_image = image
        self._shape = (int(image.shape[0]), int(image.shape[1]))
        min_area = min(r.recipe.segmentation.min_area_mm2 for r in self.recipes)
        max_area = max(r.recipe.segmentation.max_area_mm2 for r in self.recipes)
        margin = max(r.recipe.segmentation.margin_mm for r in self.recipes)
        t = time.perf_counter()
        result = segment(
            image,
            seg.threshold,
            polarity=seg.polarity,
            min_area_px=max(1, int(min_area / ps**2)),
            max_area_px=int(max_area / ps**2) + 1,
            margin_px=round(margin / ps),
            open_px=seg.morphology.open_px,
            close_px=seg.morphology.close_px,
            full_scale=self.station.saturation,
        )
        self.kernel_s["segment"] = time.perf_counter() - t
        report.segmentation = SegmentationReport.of(
            result, seg.lights.to_dict(), self.io.stage.z_mm, ps
        )
        self.progress(f"segmented {len(result.blobs)} object(s) (threshold {result.threshold:.1f})")
        return result.blobs

    def _chip(self, k: int, n: int, blob: Blob) -> ChipArtifacts:
        ps = self.station.pixel_size_mm
        before = self.io.tally()
        match = match_recipe(blob, self.recipes, ps)
        chip = ChipReport.of_blob(k, blob, ps, match.recipe.family if match.recipe else None)
        art = ChipArtifacts(chip=chip)
        if blob.touches_border:
            self._conclude(
                chip,
                [
                    Finding(
                        check="border",
                        severity="error",
                        message="touches the image border: not inspected",
                    )
                ],
            )
        elif match.recipe is None:
            self._conclude(
                chip, [Finding(check="recipe_match", severity="error", message=match.reason)]
            )
        else:
            self._inspect_chip(art, blob, match.recipe)
        cost = self.io.tally() - before
        chip.acquisitions = cost.grabs
        chip.round_trips = cost.round_trips
        if cost.replay is not None:
            chip.replay = ReplayReport(**asdict(cost.replay))
        return art

    def _inspect_chip(self, art: ChipArtifacts, blob: Blob, item: LoadedRecipe) -> None:
        chip = art.chip
        recipe = item.recipe
        times = chip.durations_s
        # 2. autofocus
        t = time.perf_counter()
        geometry = lead_geometry(recipe)
        focus_window = self._focus_window(recipe, blob, geometry)
        focus, focus_fields = self._focus(recipe, focus_window)
        times["focus"] = time.perf_counter() - t
        chip.focus = FocusReport.of(focus, focus_window, **focus_fields)
        art.focus_curve = chip.focus.curve
        # 3. illumination
        t = time.perf_counter()
        measured_s = self.kernel_s.get("inspect", 0.0)
        best_image, illum, measurement = self._illuminate(recipe, blob, geometry)
        verify_s = self.kernel_s.get("inspect", 0.0) - measured_s  # lead measurements
        times["illumination"] = time.perf_counter() - t - verify_s
        chip.illumination = illum
        art.best_image = best_image
        # 4. inspection
        t = time.perf_counter()
        if measurement is None:
            measurement = self._measure(best_image, blob, geometry)
        measurement, sources = self._body_from_silhouette(recipe, measurement, geometry)
        art.measurement = measurement
        findings = judge_leads(recipe, measurement)
        times["inspect"] = time.perf_counter() - t + verify_s
        chip.leads = LeadsReport.of(measurement, recipe.inspection.leads.count)
        chip.body = BodyReport.of(measurement, sources)
        if focus.search == FIXED_FOCUS:
            findings.insert(0, Finding(check="focus", severity="note", message=str(focus.reason)))
        elif not focus.focused:
            findings.insert(0, focus_finding(focus.reason))
        self._conclude(chip, findings)

    @staticmethod
    def _conclude(chip: ChipReport, findings: list[Finding]) -> None:
        chip.findings.extend(findings)
        failures, notes = split(findings)
        chip.failures.extend(failures)
        chip.notes.extend(notes)
        chip.verdict = verdict_of(chip.findings)

    def _body_from_silhouette(
        self, recipe: Recipe, m: vl.LeadMeasurement, geometry: vl.LeadGeometry
    ) -> tuple[vl.LeadMeasurement, tuple[str | None, str | None]]:
        """Fill the body sides the lit image did not show from the backlight silhouette
        (along a gull-wing part's rows the silhouette is the body); which image each
        side came from."""
        length, width = m.body_length_mm, m.body_width_mm
        if geometry.layout == "dual":
            # The lit image shows where a gull-wing lead turns bright, not the body's
            # side; the silhouette between the leads is the body itself.
            width = None
        sources: list[str | None] = [
            "lit" if length is not None else None,
            "lit" if width is not None else None,
        ]
        if (length is None or width is None) and self.segmentation_image is not None:
            t = time.perf_counter()
            sil = vl.silhouette_body(
                self.segmentation_image,
                geometry,
                m.center_px,
                m.angle_deg,
                self.station.pixel_size_mm,
                polarity=recipe.segmentation.polarity,
                full_scale=self.station.saturation,
            )
            self.kernel_s["inspect"] = self.kernel_s.get("inspect", 0.0) + time.perf_counter() - t
            if length is None and sil[0] is not None:
                length, sources[0] = sil[0], "silhouette"
            if width is None and sil[1] is not None:
                width, sources[1] = sil[1], "silhouette"
            if width is None and m.body_width_mm is not None:
                width, sources[1] = m.body_width_mm, "lit"
            m = dataclasses.replace(m, body_length_mm=length, body_width_mm=width)
        return m, (sources[0], sources[1])

    def _measure(
        self, image: np.ndarray, blob: Blob, geometry: vl.LeadGeometry
    ) -> vl.LeadMeasurement:
        t = time.perf_counter()
        measurement = vl.measure_leads(
            image,
            geometry,
            blob.centroid_px,
            blob.angle_deg,
            self.station.pixel_size_mm,
            window=blob.window_px,
            full_scale=self.station.saturation,
        )
        self.kernel_s["inspect"] = self.kernel_s.get("inspect", 0.0) + time.perf_counter() - t
        return measurement

    def _focus_window(
        self, recipe: Recipe, blob: Blob, geometry: vl.LeadGeometry
    ) -> tuple[int, int, int, int]:
        """The window to focus on: the blob's, or the nominal place of one row of leads
        (one terminal) with a margin, so that the leads, not the body top, are sharp."""
        if self._shape is None:
            return blob.window_px
        if recipe.autofocus.region == "top":
            top = focusing.plain_top_window(
                self._shape, geometry, blob.centroid_px, blob.angle_deg, self.station.pixel_size_mm
            )
            return top or blob.window_px
        if recipe.autofocus.region == "window":
            return blob.window_px
        ps = self.station.pixel_size_mm
        margin = max(3.0, 0.25 * min(geometry.lead_width_mm, geometry.lead_length_mm) / ps)
        mask = vl.lead_mask(
            self._shape,
            geometry,
            blob.centroid_px,
            blob.angle_deg,
            ps,
            margin_px=margin,
            sides=[geometry.sides[0]],
            # a gull-wing lead rises to the body: focus on its foot, which lies on the pad
            outer_fraction=0.5 if geometry.layout == "dual" else 1.0,
        )
        x, y, w, h = cv2.boundingRect(mask.astype(np.uint8))
        if w < 8 or h < 8:
            return blob.window_px
        return (int(x), int(y), int(w), int(h))

    def _focus(
        self, recipe: Recipe, window: tuple[int, int, int, int]
    ) -> tuple[af.FocusResult, dict[str, Any]]:
        """Autofocus on ``window`` (with the projector when the window has no texture,
        :mod:`flexinspect.focusing`): the result and the fields its report gains."""
        cfg = recipe.autofocus
        stage = self.io.stage
        self.io.lights.apply(cfg.lights)
        travel = cfg.travel_mm or stage.travel_mm
        lo, hi = stage.travel_mm
        travel = (max(travel[0], lo), min(travel[1], hi))
        if fixed_z_mm(stage) is not None:
            return _fixed_focus(stage.z_mm, cfg.measure), {}
        start = cfg.start_mm if cfg.start_mm is not None else stage.z_mm
        start = min(max(start, travel[0]), travel[1])
        t = time.perf_counter()
        station0 = self.io.tally().station_s
        outcome = focusing.focus_window(
            stage,
            self.io.camera,
            self.io.lights.apply,
            lights=cfg.lights,
            fallback=cfg.fallback,
            search=cfg.search,
            measure=cfg.measure,
            window=window,
            start_mm=start,
            coarse_step_mm=cfg.coarse_step_mm,
            fine_step_mm=cfg.fine_step_mm,
            travel_mm=travel,
            max_acquisitions=cfg.max_acquisitions,
        )
        result = outcome.result
        spent = time.perf_counter() - t - (self.io.tally().station_s - station0)
        self.kernel_s["focus"] = self.kernel_s.get("focus", 0.0) + spent
        if self.on_focused is not None:
            self.on_focused(result.z_mm)
        return result, outcome.report_fields()

    def _illuminate(
        self, recipe: Recipe, blob: Blob, geometry: vl.LeadGeometry
    ) -> tuple[np.ndarray, IlluminationReport, vl.LeadMeasurement | None]:
        """Choose the light state at the focused z (:mod:`flexinspect.illumination_search`):
        by superposition of one frame per source (the default) or by grabbing every
        candidate, each rated by eq. 17 on where the leads should be.

        With ``verify`` (the default) the candidates are measured in order of quality
        until one shows every lead the recipe expects; that one is chosen (else the one
        that showed the most). The paper's criterion alone can prefer a state that
        binarizes the part well but not its leads (a white chip body as bright as its
        terminations); the measurement settles it.
        """
        cfg = recipe.illumination
        ps = self.station.pixel_size_mm
        window = blob.window_px
        mask = None
        if cfg.region == "leads" and self._shape is not None:
            x, y, w, h = window
            margin = max(2.0, 0.5 * min(geometry.lead_width_mm, geometry.lead_length_mm) / ps)
            full = vl.lead_mask(self._shape, geometry, blob.centroid_px, blob.angle_deg, ps,
                                margin_px=margin)  # fmt: skip
            mask = full[y : y + h, x : x + w]
            if not mask.any():
                mask = None

        def grab(state: LightState) -> np.ndarray:
            self.io.lights.apply(state)
            return self.io.camera.grab()

        # One frame for every candidate the verification measures: the measurement reads
        # only the window, where each crop is pasted in turn (zero elsewhere).
        scratch: list[np.ndarray] = []

        def verify(crop: np.ndarray) -> vl.LeadMeasurement:
            if not scratch or scratch[0].dtype != crop.dtype:
                scratch[:] = [self._frame(crop, window)]
            else:
                x, y, w, h = window
                scratch[0][y : y + h, x : x + w] = crop
            return self._measure(scratch[0], blob, geometry)

        t = time.perf_counter()
        station0 = self.io.tally().station_s
        measured0 = self.kernel_s.get("inspect", 0.0)
        # Only the window of each frame is kept (a window is about 1 % of a frame).
        outcome = search_illumination(
            grab,
            self.station.lights.n_layers,
            window,
            mask,
            cfg,
            verify,
            expected_leads=geometry.n_leads,
            saturation=self.station.saturation,
            black=self.station.black_level,
        )
        spent = time.perf_counter() - t - (self.io.tally().station_s - station0)
        spent -= self.kernel_s.get("inspect", 0.0) - measured0  # the lead measurements
        self.kernel_s["illumination"] = self.kernel_s.get("illumination", 0.0) + spent
        illum = IlluminationReport.of(outcome, "leads" if mask is not None else "window")
        return self._frame(outcome.crop, window), illum, outcome.measurement

    def _frame(self, crop: np.ndarray, window: tuple[int, int, int, int]) -> np.ndarray:
        """A full frame holding ``crop`` at ``window`` (zero elsewhere): what the lead
        measurement and the pictures read of a candidate, which only keeps its window."""
        assert self._shape is not None
        frame = np.zeros(self._shape, dtype=crop.dtype)
        x, y, w, h = window
        frame[y : y + h, x : x + w] = crop
        return frame


#: The ``search`` of a window that was not focused because the stage has one z.
FIXED_FOCUS = "none"


def _fixed_focus(z_mm: float, measure: str) -> af.FocusResult:
    """The focus of a stage that cannot move (a stack recorded at one z): not searched;
    the chip is inspected where the stage is, with a note."""
    return af.FocusResult(
        z_mm=z_mm,
        measure=measure,
        search=FIXED_FOCUS,
        acquisitions=0,
        curve=[],
        travel_mm=0.0,
        reversals=0,
        confidence=0.0,
        focused=False,
        reason=f"focus not searched: the stage has one z ({z_mm:.4f} mm); inspected there",
        peak_value=float("nan"),
    )


def _progress_line(k: int, n: int, chip: ChipReport) -> str:
    head = f"chip {k}/{n} {chip.family or '(no recipe)'}: {chip.verdict}"
    parts = []
    if chip.focus is not None:
        parts.append(f"z {chip.focus.z_mm:.3f} mm")
    if chip.leads is not None:
        parts.append(f"{chip.leads.count}/{chip.leads.expected} leads")
        if chip.leads.pitch_mm.mean is not None:
            what = "spacing" if "-u" in chip.leads.per_side else "pitch"
            parts.append(f"{what} {chip.leads.pitch_mm.mean:.3f} mm")
    parts.append(f"{chip.acquisitions} frames")
    if chip.round_trips is not None:
        parts.append(f"{chip.round_trips} Modbus round trips")
    tail = f" ({', '.join(parts)})" if parts else ""
    reason = f": {chip.failures[0]}" if chip.failures else ""
    more = f" (+{len(chip.failures) - 1} more)" if len(chip.failures) > 1 else ""
    return head + tail + reason + more


__all__ = [
    "ChipArtifacts",
    "Match",
    "Procedure",
    "lead_geometry",
    "match_recipe",
]
