"""Light by superposition against the exhaustive search, on the fixture scenes.

For every part of the fixture scenes (``fixtures/scenes/*.yaml`` with parts; the
simulated station, noise on), the stage is moved to the part's focus z from the scene's
truth, the window and the leads' mask come from the backlight segmentation as in the
procedure, and the illumination step (:func:`flexinspect.illumination_search.
search_illumination`, the shipped recipes, verification by lead measurement) runs:

* ``exhaustive``: every on/off candidate grabbed (the measured Q of each state);
* ``superposition``: one frame per source, candidates synthesised, one confirming grab;
* ``superposition`` with ``levels: continuous``.

Prints per chip the chosen states, and then: the share of chips where superposition
chose the exhaustive search's state, the Spearman rank correlation of predicted against
measured Q over all on/off states (pooled over the chips, after removing each chip's
mean rank, and the median and smallest per chip; ``scipy.stats.spearmanr``), grabs per
chip of each search, CPU time per chip (process time, median, against exhaustive in the
same run), the station time of the grabs and light changes on the issue's cost model (a
grab 40 ms, an LED change 5 ms, a diffuser change 50 ms), and the continuous gain in Q
over the best on/off state (predicted and measured). Goals: same choice for >= 95 % of
chips, rank correlation >= 0.95.

Usage: ``python bench/superposition.py [--scene SCENE ...]``. Prints, never asserts.
"""

from __future__ import annotations

import argparse
import os
import platform
import statistics
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from scipy.stats import spearmanr

from flexinspect.illumination_search import IlluminationOutcome, search_illumination
from flexinspect.lightstate import LightState
from flexinspect.procedure import match_recipe
from flexinspect.recipe import LoadedRecipe, load_recipes
from flexinspect.sim.scene import load_scene
from flexinspect.station.base import Station
from flexinspect.station.simulated import SimulatedStation
from flexinspect.vision import leads as vl
from flexinspect.vision.segment import Blob, segment

ROOT = Path(__file__).resolve().parent.parent
RECIPES = sorted((ROOT / "recipes").glob("*.yaml"))


@dataclass
class ChipSetup:
    """One part to light: its blob, recipe, focus z, window and leads' mask."""

    blob: Blob
    recipe: LoadedRecipe
    z_mm: float
    window: tuple[int, int, int, int]
    mask: np.ndarray | None
    geometry: vl.LeadGeometry


def scene_chips(station: Station, recipes: list[LoadedRecipe]) -> list[ChipSetup]:
    """The parts of a simulated scene as the procedure sees them: segmented under its
    first recipe's backlight, matched to a recipe, focus z from the scene's truth."""
    seg = recipes[0].recipe.segmentation
    ps = station.pixel_size_mm
    station.lights.apply(seg.lights)
    frame = station.camera.grab()
    result = segment(
        frame,
        seg.threshold,
        polarity=seg.polarity,
        min_area_px=max(1, int(min(r.recipe.segmentation.min_area_mm2 for r in recipes) / ps**2)),
        max_area_px=int(max(r.recipe.segmentation.max_area_mm2 for r in recipes) / ps**2) + 1,
        margin_px=round(max(r.recipe.segmentation.margin_mm for r in recipes) / ps),
        full_scale=station.saturation,
    )
    truth = station.truth
    assert truth is not None
    parts = truth["parts"]
    out = []
    for blob in result.blobs:
        match = match_recipe(blob, recipes, ps)
        if blob.touches_border or match.recipe is None:
            continue
        cx, cy = blob.centroid_px
        part = min(
            parts, key=lambda p: (p["centroid_px"][0] - cx) ** 2 + (p["centroid_px"][1] - cy) ** 2
        )
        geometry = match.recipe.recipe.lead_geometry()
        out.append(
            ChipSetup(blob, match.recipe, float(part["focus_z_mm"]), blob.window_px,
                      leads_mask(frame.shape, blob, geometry, ps, match.recipe), geometry)
        )  # fmt: skip
    return out


def leads_mask(
    shape: tuple[int, ...],
    blob: Blob,
    geometry: vl.LeadGeometry,
    ps: float,
    item: LoadedRecipe,
) -> np.ndarray | None:
    """The procedure's mask of where the leads should be, on the window."""
    if item.recipe.illumination.region != "leads":
        return None
    margin = max(2.0, 0.5 * min(geometry.lead_width_mm, geometry.lead_length_mm) / ps)
    full = vl.lead_mask((int(shape[0]), int(shape[1])), geometry, blob.centroid_px,
                        blob.angle_deg, ps, margin_px=margin)  # fmt: skip
    x, y, w, h = blob.window_px
    mask = full[y : y + h, x : x + w]
    return mask if mask.any() else None


def verifier(station: Station, chip: ChipSetup) -> Callable[[np.ndarray], vl.LeadMeasurement]:
    """The lead measurement of a window crop, placed in a frame as the procedure does."""
    shape = station.camera.grab().shape

    def verify(crop: np.ndarray) -> vl.LeadMeasurement:
        frame = np.zeros(shape, crop.dtype)
        x, y, w, h = chip.window
        frame[y : y + h, x : x + w] = crop
        return vl.measure_leads(frame, chip.geometry, chip.blob.centroid_px, chip.blob.angle_deg,
                                station.pixel_size_mm, window=chip.window,
                                full_scale=station.saturation)  # fmt: skip

    return verify


#: The issue's cost model of a station (seconds): a grab, an LED change, a diffuser change.
COST_GRAB, COST_LED, COST_DIFFUSER = 0.040, 0.005, 0.050


def station_seconds(states: list[LightState]) -> float:
    """What the grabs of ``states`` cost on the cost model, from all off."""
    total = 0.0
    before = LightState()
    for state in states:
        n = max(len(state.leds), len(before.leds), 3)
        leds = [state.led(k) for k in range(1, n + 1)] != [before.led(k) for k in range(1, n + 1)]
        diff = [state.diffuser(k) if state.led(k) else 0.0 for k in range(1, n + 1)] != [
            before.diffuser(k) if before.led(k) else 0.0 for k in range(1, n + 1)
        ]
        total += COST_GRAB + COST_LED * leds + COST_DIFFUSER * diff
        before = state
    return total


GRABBED: list[LightState] = []


def light(
    station: Station, chip: ChipSetup, search: str, levels: str = "candidates"
) -> IlluminationOutcome[vl.LeadMeasurement]:
    cfg = chip.recipe.recipe.illumination.model_copy(update={"search": search, "levels": levels})
    GRABBED.clear()

    def grab(state: LightState) -> np.ndarray:
        GRABBED.append(state)
        station.lights.apply(state)
        return station.camera.grab()

    return search_illumination(
        grab,
        station.lights.n_layers,
        chip.window,
        chip.mask,
        cfg,
        verifier(station, chip),
        expected_leads=chip.geometry.n_leads,
        saturation=station.saturation,
        black=station.black_level,
    )


def short(state: LightState) -> str:
    """Per layer: ``--`` off, ``C`` / ``D`` on clear / diffused at 100 %; dimmed or a
    partial diffuser as ``LED%:DIFFUSER%``."""
    cells = []
    for k in range(1, 4):
        a, d = state.led(k), state.diffuser(k)
        if a <= 0:
            cells.append("--")
        elif a == 100 and d in (0, 100):
            cells.append("D" if d else "C")
        else:
            cells.append(f"{a:.0f}:{d:.0f}")
    return "/".join(cells)


def with_seed(path: Path, seed: int) -> Station:
    """The simulated station of a scene file, its sensor noise drawn from ``seed``."""
    scene, _ = load_scene(path)
    sensor = scene.sensor.model_copy(update={"seed": scene.sensor.seed + 1000 * seed})
    return SimulatedStation.from_scene(scene.model_copy(update={"sensor": sensor}))


@dataclass
class Looks:
    """What the real grabs of one light state showed on one chip, over the searches:
    eq. 17 and the leads found (``None``: grabbed but not measured)."""

    q: list[float]
    leads: list[int | None]


def looks_of(runs: dict[str, IlluminationOutcome[vl.LeadMeasurement]]) -> dict[LightState, Looks]:
    """Every real grab of every state on one chip: the exhaustive searches' (each
    candidate) and the superposition's confirming grabs."""
    out: dict[LightState, Looks] = {}
    for label in ("exhaustive", "exhaustive again"):
        for c in runs[label].candidates:
            look = out.setdefault(c.state, Looks([], []))
            look.q.append(c.quality.q)
            look.leads.append(c.leads_found)
    for c in runs["superposition"].candidates:
        if c.measured is not None:
            look = out.setdefault(c.state, Looks([], []))
            look.q.append(c.measured.q)
            look.leads.append(c.real_leads)
    return out


def q_noise(ex: IlluminationOutcome[vl.LeadMeasurement],
            again: IlluminationOutcome[vl.LeadMeasurement]) -> float:  # fmt: skip
    """The noise of one grab's Q on a chip: from the two exhaustive searches' Q of each
    state (a robust sigma of their differences over sqrt(2), so that a state whose
    threshold jumped to another fixed point does not inflate it)."""
    q2 = {c.state: c.quality.q for c in again.candidates}
    d = np.array([c.quality.q - q2[c.state] for c in ex.candidates])
    return float(1.4826 * np.median(np.abs(d - np.median(d))) / np.sqrt(2.0))


def classify(
    runs: dict[str, IlluminationOutcome[vl.LeadMeasurement]], n_leads: int
) -> tuple[str, str]:
    """Why superposition chose another state than the exhaustive search, from the real
    grabs of both states (kind, detail):

    * ``tie``: both states showed every lead on their search's grab and their measured
      Q differ by less than twice the noise of a difference of two grabs' Q;
    * ``edge``: a lead at the edge of detection: real grabs of one of the two states
      disagree on whether every lead shows;
    * ``jump``: real grabs of one of the states differ in Q by more than ten times the
      noise (eq. 17's threshold on another fixed point);
    * ``other``.
    """
    ex, sp = runs["exhaustive"], runs["superposition"]
    looks = looks_of(runs)
    sigma = q_noise(ex, runs["exhaustive again"])
    a, b = ex.chosen, sp.chosen
    qa = next(c.quality.q for c in ex.candidates if c.state == a)
    qb = next(c.quality.q for c in ex.candidates if c.state == b)
    shown = [m.count >= n_leads for m in (ex.measurement, sp.measurement) if m is not None]
    detail = f"Q(ex) {qa:.2f} vs {qb:.2f}, noise of one grab's Q {sigma:.2f}"
    if len(shown) == 2 and all(shown) and abs(qa - qb) <= 2.0 * np.sqrt(2.0) * sigma:
        return "tie", detail
    for state in (a, b):
        full = {n >= n_leads for n in looks[state].leads if n is not None}
        if len(full) > 1:
            return "edge", f"{short(state)} showed every lead on some grabs, not all; " + detail
    for state in (a, b):
        if np.ptp(looks[state].q) > 10.0 * max(sigma, 0.05):
            return "jump", f"{short(state)} Q {min(looks[state].q):.1f}..{max(looks[state].q):.1f}"
    return "other", detail


def explain(runs: dict[str, IlluminationOutcome[vl.LeadMeasurement]], n_leads: int) -> None:
    """The evidence behind a disagreement: the candidates the searches looked at, their
    predicted and measured Q, the leads found on the synthesis and on each real grab,
    the sources that saturated and the grabs that confirmed."""
    ex, again, sp = runs["exhaustive"], runs["exhaustive again"], runs["superposition"]
    looks = looks_of(runs)
    measured = {c.state: c.quality.q for c in ex.candidates}
    order = sorted(sp.candidates, key=lambda c: -c.quality.q)
    keep = {ex.chosen, again.chosen, sp.chosen, *sp.confirmed}
    saturated = list(sp.saturated_sources) or "none"
    print(f"    expected {n_leads} leads; saturated sources {saturated}; basis levels "
          f"{sp.basis_levels}; confirmed {[short(s) for s in sp.confirmed]}")  # fmt: skip
    for rank, c in enumerate(order):
        if rank >= 4 and c.state not in keep:
            continue
        real = ", ".join(
            f"{q:.1f}:{'-' if n is None else n}"
            for q, n in zip(looks[c.state].q, looks[c.state].leads, strict=True)
        )
        synth = "-" if c.leads_found is None else c.leads_found
        print(f"    #{rank:<2} {short(c.state):<9} Qp {c.quality.q:7.2f} "
              f"Qm {measured[c.state]:7.2f} synth leads {synth}; real Q:leads "
              f"(exhaustive, again, confirm) {real}")  # fmt: skip


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--scene", action="append", type=Path)
    parser.add_argument("--seeds", type=int, default=3, help="noise draws per scene")
    parser.add_argument("--explain", action="store_true",
                        help="print the evidence behind each state chosen differently")  # fmt: skip
    args = parser.parse_args()
    scenes = args.scene or [
        p for p in sorted((ROOT / "fixtures/scenes").glob("*.yaml")) if load_scene(p)[0].parts
    ]
    recipes = load_recipes(RECIPES)
    print(
        f"machine: {os.cpu_count()} cores, {platform.machine()}, Python {platform.python_version()}"
    )
    same = 0
    total = 0
    rhos: list[float] = []
    pooled_pred: list[float] = []
    pooled_meas: list[float] = []
    labels = ("exhaustive", "exhaustive again", "superposition", "continuous")
    grabs: dict[str, list[int]] = {k: [] for k in labels}
    seconds: dict[str, list[float]] = {k: [] for k in labels}
    again = 0
    shown = 0
    same_shown = 0
    cost: dict[str, list[float]] = {k: [] for k in labels}
    gains_pred: list[float] = []
    gains_meas: list[float] = []
    kept = 0
    kinds: dict[str, int] = {}
    per_scene: dict[str, list[int]] = {}
    confirmations: list[int] = []
    print(f"{'scene':<20} {'chip':<10} {'exhaustive':<10} {'superpos.':<10} {'continuous':<22} "
          f"{'rho':>6} {'Qp':>7} {'Qm':>7}")  # fmt: skip
    for scene, seed in [(s, k) for s in scenes for k in range(args.seeds)]:
        station = with_seed(scene, seed)
        for chip in scene_chips(station, recipes):
            station.stage.move_z(chip.z_mm)
            # render every source at this z once, so no search pays the renderer's cache
            station.lights.apply(LightState(leds=(100.0,) * 3, diffusers=(50.0,) * 3))
            station.camera.grab()
            runs = {}
            for label, search, levels in (
                ("exhaustive", "exhaustive", "candidates"),
                ("exhaustive again", "exhaustive", "candidates"),
                ("superposition", "superposition", "candidates"),
                ("continuous", "superposition", "continuous"),
            ):
                t = time.process_time()
                runs[label] = light(station, chip, search, levels)
                seconds[label].append(time.process_time() - t)
                cost[label].append(station_seconds(GRABBED))
                grabs[label].append(runs[label].grabs)
            ex, sp, co = runs["exhaustive"], runs["superposition"], runs["continuous"]
            total += 1
            same += ex.chosen == sp.chosen
            again += ex.chosen == runs["exhaustive again"].chosen
            confirmations.append(sp.confirmations)
            tally = per_scene.setdefault(scene.stem, [0, 0, 0])
            tally[0] += 1
            tally[1] += ex.chosen == sp.chosen
            tally[2] += ex.chosen == runs["exhaustive again"].chosen
            if ex.measurement is not None and ex.measurement.count >= chip.geometry.n_leads:
                shown += 1
                same_shown += ex.chosen == sp.chosen
            measured = {c.state: c.quality.q for c in ex.candidates}
            pred = [c.quality.q for c in sp.candidates]
            meas = [measured[c.state] for c in sp.candidates]
            rho = float(spearmanr(pred, meas).statistic)
            rhos.append(rho)
            rp = np.argsort(np.argsort(pred)) - (len(pred) - 1) / 2
            rm = np.argsort(np.argsort(meas)) - (len(meas) - 1) / 2
            pooled_pred += list(rp)
            pooled_meas += list(rm)
            assert co.continuous is not None
            c = co.continuous
            gains_pred.append(c.gain_predicted)
            gains_meas.append(c.gain_measured)
            kept += c.kept
            cont = f"{short(c.state)}{' kept' if c.kept else ''}"
            where = f"{scene.stem}#{seed}"
            print(f"{where:<20} {chip.recipe.family:<10} {short(ex.chosen):<10} "
                  f"{short(sp.chosen):<10} {cont:<22} {rho:6.3f} "
                  f"{sp.predicted_quality or 0:7.1f} {sp.measured_quality:7.1f}")  # fmt: skip
            if ex.chosen != sp.chosen:
                kind, detail = classify(runs, chip.geometry.n_leads)
                kinds[kind] = kinds.get(kind, 0) + 1
                print(f"    differs: {kind}: {detail}")
                if args.explain:
                    explain(runs, chip.geometry.n_leads)
    if not total:
        print("no chips")
        return
    pooled = float(spearmanr(pooled_pred, pooled_meas).statistic)
    print(f"\n{total} chips on {len(scenes)} scenes")
    print(f"same state as exhaustive: {same}/{total} ({100 * same / total:.1f} %) (goal >= 95 %); "
          f"exhaustive run twice (another noise draw) agrees with itself on {again}/{total} "
          f"({100 * again / total:.1f} %)")  # fmt: skip
    print(f"  on the chips whose exhaustive choice shows every lead: {same_shown}/{shown} "
          f"({100 * same_shown / max(1, shown):.1f} %)")  # fmt: skip
    ties = kinds.get("tie", 0)
    print(f"  same state or a measured tie within noise: {same + ties}/{total} "
          f"({100 * (same + ties) / total:.1f} %); the other states chosen: "
          + (", ".join(f"{k} {v}" for k, v in sorted(kinds.items())) or "none"))  # fmt: skip
    print("  per scene (same as exhaustive / exhaustive with itself): " + "; ".join(
        f"{name} {t[1]}/{t[0]}, {t[2]}/{t[0]}" for name, t in per_scene.items()))  # fmt: skip
    print(f"  superposition's confirming grabs per chip: mean "
          f"{statistics.mean(confirmations):.2f}, max {max(confirmations)}")  # fmt: skip
    print(f"Spearman rho, predicted vs measured Q over all on/off states: pooled (ranks within "
          f"each chip) {pooled:.3f}; per chip median {statistics.median(rhos):.3f}, "
          f"min {min(rhos):.3f} (goal >= 0.95)")  # fmt: skip
    base = statistics.median(seconds["exhaustive"])
    print(f"cost model: a grab {1000 * COST_GRAB:.0f} ms, an LED change {1000 * COST_LED:.0f} ms, "
          f"a diffuser change {1000 * COST_DIFFUSER:.0f} ms")  # fmt: skip
    for label in labels:
        ratio = statistics.median(seconds[label]) / base
        print(
            f"{label:<16} grabs per chip mean {statistics.mean(grabs[label]):5.2f} "
            f"max {max(grabs[label]):3d}; CPU per chip (median) x{ratio:.2f} of exhaustive; "
            f"station time on the cost model {1000 * statistics.mean(cost[label]):.0f} ms"
        )
    print(f"continuous: gain in Q over the best on/off state, predicted median "
          f"{statistics.median(gains_pred):+.2f} (max {max(gains_pred):+.2f}), measured median "
          f"{statistics.median(gains_meas):+.2f} (max {max(gains_meas):+.2f}); kept on "
          f"{kept}/{total} chips")  # fmt: skip


if __name__ == "__main__":
    main()
