"""The inspection procedure of Roh et al. 2002, Fig. 10, planned for a tray.

The steps run in one direction, each on what the one before produced:

1. **Segment** (:func:`flexinspect.tray.backlight_sweep`): the backlight only, a coarse
   sweep over the travel until every object's outline has passed its sharpest; each part
   is taken from the frame where its own outline is sharpest and matched to a recipe by
   its silhouette there. The sweep also tells each focus window's height.
2. **Focus**: with the tray plan (the default), the windows focused under the same
   light state and measure whose heights lie close together form a group, focused by
   one search whose every grab is measured in every window of the group
   (:func:`flexinspect.focusing.focus_group`); with ``plan="chip"`` each window alone,
   from its height.
3. **Light** (:func:`flexinspect.illumination_search.search_illumination`): the windows
   that one z serves (each at least :data:`flexinspect.tray.MIN_RELATIVE_SHARPNESS` of
   its own peak sharpness there) share the frames of the illumination step: the basis
   frames of the superposition are grabbed once per group.
4. **Inspect** the leads in the chosen image: count per side, width, length, pitch,
   bent leads, body size (the body from the part's sharpest silhouette).
5. **Judge** against the recipe (:mod:`flexinspect.judge`).

:meth:`Procedure.run` yields what it produces as it goes (:class:`Segmented`,
:class:`Focused`, :class:`ChipDone`); the caller (:mod:`flexinspect.job`) owns the
report, the progress lines and the pictures. The procedure takes the station's three
interfaces and never knows which backend it runs on; the station is counted and timed by
a wrapper around it (:mod:`flexinspect.station.instrumented`), not inside the steps.
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, field
from typing import Any, Literal

import cv2
import numpy as np

from flexinspect import focusing, tray
from flexinspect.errors import InputError
from flexinspect.illumination_search import IlluminationOutcome, search_illumination
from flexinspect.judge import focus_finding, judge_leads, split, verdict_of
from flexinspect.lightstate import LightState
from flexinspect.recipe import LoadedRecipe, Recipe
from flexinspect.report import ChipReport, Finding
from flexinspect.station.base import ReplayCounts, Station, is_fixed_travel
from flexinspect.station.instrumented import InstrumentedStation, Tally
from flexinspect.vision import autofocus as af
from flexinspect.vision import leads as vl
from flexinspect.vision.segment import Blob, Segmentation, segment

Window = tuple[int, int, int, int]

#: The plans: ``tray`` shares frames among the windows one grab serves; ``chip`` handles
#: each chip alone (the paper's Fig. 10 loop).
PLANS = ("tray", "chip")
Plan = Literal["tray", "chip"]

#: Heights (from the sweep) further apart than this many coarse focus steps are focused
#: by separate searches: walking between them costs about what a second search does.
GROUP_GAP_STEPS = 3.0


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


# ----------------------------------------------------------------------------- results


@dataclass(frozen=True)
class Segmented:
    """Step 1 done: the backlight sweep and the parts found in it.

    ``segmentation`` is the frame the field picture shows (the one most parts were taken
    from), ``z_mm`` where it was grabbed; ``sweep_z_mm`` every frame of the sweep in the
    order grabbed; ``parts`` how many parts the sweep found; ``message`` why none was
    found, when none was.
    """

    segmentation: Segmentation
    lights: LightState
    z_mm: float
    sweep_z_mm: tuple[float, ...]
    sweep_step_mm: float | None
    sweep_stopped: str
    parts: int
    image: np.ndarray = field(repr=False)
    message: str | None = None


@dataclass(frozen=True)
class Focused:
    """One focus search done: the windows it measured and where each is sharpest."""

    chips: tuple[int, ...]
    z_mm: tuple[float, ...]
    grabs: int
    lights: LightState


@dataclass
class ChipResult:
    """Everything the procedure found for one chip, in the order it found it.

    ``frames`` counts the frames that served the chip by step (``sweep``: every backlight
    frame of the sweep, all of which were measured in its window; ``focus``: the frames of
    its focus search, shared with the other windows of its group; ``illumination``: the
    frames its light state was chosen on, shared with its light group). ``served_z_mm`` is
    where its lit frames were grabbed and ``relative_sharpness`` its focus measure there
    over its peak (1 when it was lit at its own best z).
    """

    index: int
    blob: Blob
    family: str | None
    findings: list[Finding] = field(default_factory=list)
    verdict: str = "error"
    failures: list[str] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)
    focus: af.FocusResult | None = None
    focus_window: Window | None = None
    focus_fields: dict[str, Any] = field(default_factory=dict)
    illumination: IlluminationOutcome[Any] | None = None
    illumination_region: Literal["window", "leads"] = "window"
    best_image: np.ndarray | None = field(default=None, repr=False)
    measurement: vl.LeadMeasurement | None = None
    body_sources: tuple[str | None, str | None] = (None, None)
    expected_leads: int = 0
    frames: dict[str, int] = field(default_factory=dict)
    served_z_mm: float | None = None
    relative_sharpness: float | None = None
    durations_s: dict[str, float] = field(default_factory=dict)
    round_trips: int | None = None
    replay: ReplayCounts | None = None

    @property
    def acquisitions(self) -> int:
        """The frames that served the chip (shared frames counted for each chip)."""
        return sum(self.frames.values())

    def conclude(self, findings: Sequence[Finding]) -> None:
        """Add findings and judge: the verdict they call for, failures and notes."""
        self.findings.extend(findings)
        failures, notes = split(findings)
        self.failures.extend(failures)
        self.notes.extend(notes)
        self.verdict = verdict_of(self.findings)


@dataclass(frozen=True)
class ChipDone:
    """One chip done (the last event about it)."""

    result: ChipResult


Event = Segmented | Focused | ChipDone


@dataclass
class _Chip:
    """A matched chip on its way through the steps."""

    result: ChipResult
    blob: Blob
    item: LoadedRecipe
    geometry: vl.LeadGeometry
    silhouette: np.ndarray | None
    window: Window
    height_mm: float | None
    outcome: focusing.FocusOutcome | None = None


# ----------------------------------------------------------------------------- the run


class Procedure:
    """Runs Fig. 10 on a station for a set of recipes.

    Parameters
    ----------
    station
        The station (any backend).
    recipes
        The recipes to match parts to.
    plan
        ``"tray"`` (default): frames shared among the windows one grab serves;
        ``"chip"``: each chip focused and lit alone.
    on_focused
        ``on_focused(z_mm)`` is called where the lit frames of a chip (or of a light
        group) are about to be taken (a recorder grabs its basis frames there).
    """

    def __init__(
        self,
        station: Station,
        recipes: list[LoadedRecipe],
        *,
        plan: Plan = "tray",
        on_focused: Callable[[float], None] | None = None,
    ) -> None:
        if not recipes:
            raise ValueError("recipes: at least one recipe is needed")
        if plan not in PLANS:
            raise ValueError(f"plan: expected one of {', '.join(PLANS)} (got {plan!r})")
        for item in recipes:
            check_candidates(item, station.lights.n_layers)
        self.station = station
        #: the station as the steps see it: counted and timed around it
        self.io = InstrumentedStation(station)
        self.recipes = recipes
        self.plan: Plan = plan
        self.on_focused = on_focused
        #: time in the image kernels (segmentation, focus measures, eq. 17, leads)
        self.kernel_s: dict[str, float] = {}
        #: seconds of each step over the run
        self.durations_s: dict[str, float] = {}
        self._shape: tuple[int, int] | None = None
        #: the frame of the field picture (the sweep frame most parts were taken from)
        self.segmentation_image: np.ndarray | None = None
        #: chips matched but not finished (kept by the caller when the run stops)
        self._pending: dict[int, ChipResult] = {}

    # -- the pieces the caller reads ----------------------------------------------------

    def tally(self) -> Tally:
        """What the station was asked so far."""
        return self.io.tally()

    def unfinished(self) -> list[ChipResult]:
        """The chips segmented and matched but not finished when the run stopped, with
        what was measured of them (their focus), judged ``error``."""
        out = []
        for r in sorted(self._pending.values(), key=lambda r: r.index):
            if not r.findings:
                r.conclude(
                    [
                        Finding(
                            check="interrupted",
                            severity="error",
                            message="the run stopped before this chip was inspected",
                        )
                    ]
                )
            out.append(r)
        return out

    def profile(self) -> dict[str, dict[str, float]]:
        """Where the time went: the image kernels and the station."""
        return {"kernels": dict(self.kernel_s), "station": dict(self.io.seconds)}

    def _add(self, what: str, seconds: float) -> None:
        self.durations_s[what] = self.durations_s.get(what, 0.0) + seconds

    def _kernel(self, what: str, seconds: float) -> None:
        self.kernel_s[what] = self.kernel_s.get(what, 0.0) + seconds

    # -- the run ------------------------------------------------------------------------

    def run(self) -> Iterator[Event]:
        """Run the steps, yielding what each produces (see the module docstring).

        Exceptions propagate; the chips yielded so far are the caller's, and
        :meth:`unfinished` gives those matched but not finished.
        """
        t0 = time.perf_counter()
        seg, parts = self._segment()
        self._add("segment", time.perf_counter() - t0)
        yield seg
        chips: list[_Chip] = []
        for k, part in enumerate(parts, start=1):
            t = time.perf_counter()
            chip, done = self._match(k, part)
            self._add("match", time.perf_counter() - t)
            if done is not None:
                yield ChipDone(done)
            elif chip is not None:
                chips.append(chip)
                self._pending[k] = chip.result
        if self.plan == "chip":
            for chip in chips:
                before = self.io.tally()
                yield from self._focus_groups([chip])
                yield from self._light_group([chip], before)
        else:
            for group in self._plan_focus(chips):
                yield from self._focus_groups(group)
            for members in self._plan_light(chips):
                yield from self._light_group(members, None)
        self._add("procedure", time.perf_counter() - t0)

    # -- 1. segmentation ------------------------------------------------------------------

    def _segment_frame(self, image: np.ndarray) -> Segmentation:
        seg = self.recipes[0].recipe.segmentation
        ps = self.station.pixel_size_mm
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
        self._kernel("segment", time.perf_counter() - t)
        return result

    def sweep_step_mm(self) -> float:
        """The backlight sweep's step: the recipe's ``segmentation.sweep_step_mm``, else
        twice the smallest coarse focus step of the recipes (a part between two frames is
        at most one coarse step from the nearer one)."""
        seg = self.recipes[0].recipe.segmentation
        if seg.sweep_step_mm is not None:
            return float(seg.sweep_step_mm)
        return 2.0 * min(r.recipe.autofocus.coarse_step_mm for r in self.recipes)

    def _segment(self) -> tuple[Segmented, list[tray.Part]]:
        seg = self.recipes[0].recipe.segmentation
        stage = self.io.stage
        self.io.lights.apply(seg.lights)
        if seg.z_mm is not None:
            stage.move_z(seg.z_mm)
        sweeping = seg.z_mm is None and seg.sweep == "auto" and not is_fixed_travel(stage.travel_mm)
        choices = None
        if sweeping and self.station.z_values is not None:
            choices = self.station.z_values(seg.lights)
        step = self.sweep_step_mm() if sweeping else None
        sweep = tray.backlight_sweep(
            stage.move_z,
            self.io.camera.grab,
            self._segment_frame,
            start_mm=stage.z_mm,
            travel_mm=stage.travel_mm if sweeping else (stage.z_mm, stage.z_mm),
            step_mm=step or 1.0,
            z_choices=choices,
        )
        t = time.perf_counter()
        parts = tray.choose_parts(sweep)
        self._kernel("segment", time.perf_counter() - t)
        first = sweep.frames[0]
        self._shape = (int(first.image.shape[0]), int(first.image.shape[1]))
        self._sweep = sweep
        if parts:
            counts = np.bincount([p.frame for p in parts], minlength=len(sweep.frames))
            shown = int(np.argmax(counts))
        else:
            shown = 0
        frame = sweep.frames[shown]
        self.segmentation_image = frame.image
        message = None
        if not parts:
            message = "no object found in the backlight image" + self._frame_levels(first.image)
            if len(sweep.frames) > 1:
                zs = sweep.z_mm
                message += (
                    f"; nor in any of the {len(zs)} frames of the backlight sweep "
                    f"(z {min(zs):g} .. {max(zs):g} mm)"
                )
        event = Segmented(
            segmentation=frame.segmentation,
            lights=seg.lights,
            z_mm=frame.z_mm,
            sweep_z_mm=tuple(sweep.z_mm),
            sweep_step_mm=step,
            sweep_stopped=sweep.stopped,
            parts=len(parts),
            image=frame.image,
            message=message,
        )
        return event, parts

    def _frame_levels(self, image: np.ndarray) -> str:
        """What the backlight frame holds, to tell an empty stage from a dark frame."""
        if image.size == 0:
            return ""
        lo, hi = float(np.min(image)), float(np.max(image))
        full = self.station.saturation
        return (
            f" (its grey levels span {lo:g} .. {hi:g} of the camera's full scale {full:g}; "
            "a part must differ from the stage by 10 % of the full scale)"
        )

    def _match(self, k: int, part: tray.Part) -> tuple[_Chip | None, ChipResult | None]:
        """Match a part; a chip that cannot be inspected is done at once."""
        ps = self.station.pixel_size_mm
        blob = part.blob
        match = match_recipe(blob, self.recipes, ps)
        result = ChipResult(
            index=k,
            blob=blob,
            family=match.recipe.family if match.recipe else None,
            frames={"sweep": len(self._sweep.frames)},
        )
        if blob.touches_border:
            result.conclude(
                [
                    Finding(
                        check="border",
                        severity="error",
                        message="touches the image border: not inspected",
                    )
                ]
            )
            return None, result
        if match.recipe is None:
            result.conclude([Finding(check="recipe_match", severity="error", message=match.reason)])
            return None, result
        recipe = match.recipe.recipe
        geometry = lead_geometry(recipe)
        result.expected_leads = recipe.inspection.leads.count
        window = self._focus_window(recipe, blob, geometry)
        height = self._sweep.height_of(window) if len(self._sweep.frames) > 1 else None
        silhouette = self._sweep.frames[part.frame].image
        return (
            _Chip(result, blob, match.recipe, geometry, silhouette, window, height),
            None,
        )

    # -- 2. focus -------------------------------------------------------------------------

    def _plan_focus(self, chips: list[_Chip]) -> list[list[_Chip]]:
        """Focus groups: the same focus settings, heights within
        :data:`GROUP_GAP_STEPS` coarse steps of a neighbour. A recipe that names a search
        other than the default one is focused alone with it."""
        by_key: dict[Any, list[_Chip]] = {}
        alone: list[list[_Chip]] = []
        for chip in chips:
            cfg = chip.item.recipe.autofocus
            if cfg.search != af.DEFAULT_SEARCH:
                alone.append([chip])
                continue
            key = (
                cfg.lights,
                cfg.measure,
                cfg.coarse_step_mm,
                cfg.fine_step_mm,
                cfg.travel_mm,
                cfg.start_mm,
                cfg.max_acquisitions,
                cfg.fallback,
            )
            by_key.setdefault(key, []).append(chip)
        groups: list[list[_Chip]] = []
        for members in by_key.values():
            gap = GROUP_GAP_STEPS * members[0].item.recipe.autofocus.coarse_step_mm
            for idx in tray.cluster_heights([c.height_mm for c in members], gap):
                groups.append([members[i] for i in idx])
        return groups + alone

    def _focus_groups(self, group: list[_Chip]) -> Iterator[Focused]:
        """Focus one group (one chip with the chip plan) and yield what was found."""
        t = time.perf_counter()
        station0 = self.io.tally().station_s
        cfg = group[0].item.recipe.autofocus
        stage = self.io.stage
        lo, hi = stage.travel_mm
        travel = cfg.travel_mm or (lo, hi)
        travel = (max(travel[0], lo), min(travel[1], hi))
        grabs0 = self.io.grabs
        if is_fixed_travel(stage.travel_mm):
            for chip in group:
                chip.outcome = focusing.FocusOutcome(
                    _fixed_focus(stage.z_mm, cfg.measure),
                    (),
                )
        else:
            heights = [c.height_mm for c in group]
            known = [h for h in heights if h is not None]
            if cfg.start_mm is not None:
                start = cfg.start_mm
            elif known:
                start = float(np.median(known))
            else:
                start = stage.z_mm
            start = min(max(start, travel[0]), travel[1])
            params: dict[str, Any] = {
                "measure": cfg.measure,
                "coarse_step_mm": cfg.coarse_step_mm,
                "fine_step_mm": cfg.fine_step_mm,
                "travel_mm": travel,
                "max_acquisitions": cfg.max_acquisitions,
            }
            if len(group) == 1:
                outcomes = [
                    focusing.focus_window(
                        stage,
                        self.io.camera,
                        self.io.lights.apply,
                        lights=cfg.lights,
                        fallback=cfg.fallback,
                        search=cfg.search,
                        window=group[0].window,
                        start_mm=start,
                        **params,
                    )
                ]
            else:
                outcomes = focusing.focus_group(
                    stage,
                    self.io.camera,
                    self.io.lights.apply,
                    lights=cfg.lights,
                    fallback=cfg.fallback,
                    windows=[c.window for c in group],
                    hints_mm=heights,
                    start_mm=start,
                    **params,
                )
            for chip, outcome in zip(group, outcomes, strict=True):
                chip.outcome = outcome
        grabs = self.io.grabs - grabs0
        seconds = time.perf_counter() - t
        self._kernel("focus", seconds - (self.io.tally().station_s - station0))
        self._add("focus", seconds)
        for chip in group:
            assert chip.outcome is not None
            r = chip.result
            r.focus = chip.outcome.result
            r.focus_window = chip.window
            r.focus_fields = chip.outcome.report_fields()
            r.frames["focus"] = chip.outcome.grabs
            r.durations_s["focus"] = seconds / len(group)
        yield Focused(
            chips=tuple(c.result.index for c in group),
            z_mm=tuple(float(c.result.focus.z_mm) for c in group if c.result.focus),
            grabs=grabs,
            lights=cfg.lights,
        )

    # -- 3. light groups ---------------------------------------------------------------------

    def _plan_light(self, chips: list[_Chip]) -> list[list[_Chip]]:
        """Light groups: chips one z serves, in the order of their z (one monotone
        pass of the stage)."""
        if not chips:
            return []
        results = [c.outcome.result for c in chips if c.outcome is not None]
        assert len(results) == len(chips)
        if is_fixed_travel(self.io.stage.travel_mm):
            return [chips]
        clusters = af.group_by_focus(results, min_relative=tray.MIN_RELATIVE_SHARPNESS)
        groups: list[list[_Chip]] = []
        for z, members in sorted(clusters, key=lambda c: c[0]):
            group = [chips[i] for i in members]
            for chip in group:
                chip.result.served_z_mm = float(z)
            groups.append(group)
        return groups

    def _light_group(self, members: list[_Chip], before: Tally | None) -> Iterator[ChipDone]:
        """Light and inspect the chips of one light group at its z; the frames of the
        illumination step are shared through a :class:`flexinspect.tray.FrameCache`."""
        stage = self.io.stage
        first = members[0].result
        if first.served_z_mm is None:
            assert first.focus is not None
            first.served_z_mm = float(first.focus.z_mm)
        z = first.served_z_mm
        if not is_fixed_travel(stage.travel_mm) and abs(stage.z_mm - z) > 1e-9:
            stage.move_z(z)
        if self.on_focused is not None:
            self.on_focused(stage.z_mm)
        cache = tray.FrameCache(self.io.lights.apply, self.io.camera.grab)
        for chip in members:
            r = chip.result
            r.served_z_mm = float(stage.z_mm)
            if r.focus is not None and r.focus.curve and r.focus.search != FIXED_FOCUS:
                r.relative_sharpness = af.relative_sharpness(r.focus, r.served_z_mm)
            start = before or self.io.tally()
            self._light_and_inspect(chip, cache)
            # the chip alone (``before``, taken before its focus): everything it cost;
            # in a light group: its own lighting and inspection (the shared frames are
            # the run's, in the report's top-level ``grabs``)
            cost = self.io.tally() - start
            r.round_trips = cost.round_trips
            r.replay = cost.replay
            before = None
            self._pending.pop(r.index, None)
            yield ChipDone(r)
        cache.clear()

    def _light_and_inspect(self, chip: _Chip, cache: tray.FrameCache) -> None:
        r = chip.result
        recipe = chip.item.recipe
        times = r.durations_s
        t = time.perf_counter()
        measured_s = self.kernel_s.get("inspect", 0.0)
        best_image, outcome, region = self._illuminate(recipe, chip.blob, chip.geometry, cache)
        verify_s = self.kernel_s.get("inspect", 0.0) - measured_s  # lead measurements
        times["illumination"] = time.perf_counter() - t - verify_s
        r.illumination = outcome
        r.illumination_region = region
        r.best_image = best_image
        r.frames["illumination"] = outcome.grabs
        # 4. inspection
        t = time.perf_counter()
        measurement = outcome.measurement
        if measurement is None:
            measurement = self._measure(best_image, chip.blob, chip.geometry)
        measurement, sources = self._body_from_silhouette(
            recipe, measurement, chip.geometry, chip.silhouette
        )
        r.measurement = measurement
        r.body_sources = sources
        # 5. judgement
        findings = judge_leads(recipe, measurement)
        times["inspect"] = time.perf_counter() - t + verify_s
        self._add("illumination", times["illumination"])
        self._add("inspect", times["inspect"])
        focus = r.focus
        assert focus is not None
        if focus.search == FIXED_FOCUS:
            findings.insert(0, Finding(check="focus", severity="note", message=str(focus.reason)))
        elif not focus.focused:
            findings.insert(0, focus_finding(focus.reason))
        r.conclude(findings)

    def _body_from_silhouette(
        self,
        recipe: Recipe,
        m: vl.LeadMeasurement,
        geometry: vl.LeadGeometry,
        silhouette: np.ndarray | None,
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
        if (length is None or width is None) and silhouette is not None:
            t = time.perf_counter()
            sil = vl.silhouette_body(
                silhouette,
                geometry,
                m.center_px,
                m.angle_deg,
                self.station.pixel_size_mm,
                polarity=recipe.segmentation.polarity,
                full_scale=self.station.saturation,
            )
            self._kernel("inspect", time.perf_counter() - t)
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
        self._kernel("inspect", time.perf_counter() - t)
        return measurement

    def _focus_window(self, recipe: Recipe, blob: Blob, geometry: vl.LeadGeometry) -> Window:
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

    def _illuminate(
        self,
        recipe: Recipe,
        blob: Blob,
        geometry: vl.LeadGeometry,
        grab: Callable[[LightState], np.ndarray],
    ) -> tuple[np.ndarray, IlluminationOutcome[vl.LeadMeasurement], Literal["window", "leads"]]:
        """Choose the light state at the z the stage is at
        (:mod:`flexinspect.illumination_search`): by superposition of one frame per
        source (the default) or by grabbing every candidate, each rated by eq. 17 on
        where the leads should be; ``grab(state)`` gives the frame under a state (shared
        by the chips of a light group).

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
        self._kernel("illumination", spent)
        region: Literal["window", "leads"] = "leads" if mask is not None else "window"
        return self._frame(outcome.crop, window), outcome, region

    def _frame(self, crop: np.ndarray, window: Window) -> np.ndarray:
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


__all__ = [
    "PLANS",
    "ChipArtifacts",
    "ChipDone",
    "ChipResult",
    "Event",
    "Focused",
    "Match",
    "Procedure",
    "Segmented",
    "lead_geometry",
    "match_recipe",
]
