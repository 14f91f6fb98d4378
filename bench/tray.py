"""Whole runs three ways on the paper scene and the trays: frames, station time, CPU.

On the paper scene (``fixtures/scenes/paper-fig11.yaml``) and the generated trays
(``tray-16``, ``tray-36``: tools/make_tray_scene.py), with the shipped recipes on the
simulated station (noise on), the whole procedure runs

* ``exhaustive``: the recipes with ``illumination.search: exhaustive`` (every candidate
  grabbed, as bench/table1.py rates them), each chip alone (``plan="chip"``);
* ``superposition``: one frame per source, candidates synthesised, each chip alone;
* ``tray``: superposition, the tray plan (``plan="tray"``: a backlight sweep, parts
  grouped by height, one focus search per group, basis frames once per group).

Before the tray plan (a :class:`Procedure` without ``plan``) the procedure runs each
chip alone and ``tray`` is not run; the bench detects the procedure's API (its ``plan``,
``flexinspect.job.inspect_into``, the report's ``grabs``) and runs on either.

Per scene and way it prints, per chip: the frames (the report's ``grabs``, or the sum of
the chips' ``acquisitions`` where the report has no ``grabs``), the light changes (those
that changed an LED level, those that moved a diffuser), the moves and the mm travelled,
the station seconds on the issue's cost model
(:data:`flexinspect.station.instrumented.COST_MODEL`) and the CPU (process) time of the
procedure, both against ``exhaustive`` in the same run; and whether every part got the
same verdict every way (the differences, if any). Goals: <= 10 frames per chip on the
paper scene, <= 5 on tray-16.

The CPU of the procedure is the run's process time less the station's calls, timed in
process time around the station (``InstrumentedStation(clock=time.process_time)``): the
simulator renders in this process, and its rendering is not the procedure's. The CPU is
the median of ``--repeat`` runs; the simulation is deterministic (seeded noise), so the
repeats replay the first run's frames from a temporary directory, checking each grab's
light state and z against the first run's (a run that asks for another frame is run on
the simulator again, and said so): the repeats cost the procedure's CPU, not the
renderer's. The scenes share one renderer each (its basis images are not per run).
Every way first runs once, untimed, on a small scene (a process's first calls cost as
much as a whole run of the paper scene's procedure).

Then family matching from spread starts: on ``fixtures/scenes/shallow-dof.yaml`` (a
shallow depth of field; the stage starting below the parts blurs their silhouettes),
the procedure runs once per start z (``--starts``, evenly from the travel's lowest to
its highest z, the scene's ``stage.start_z_mm`` overridden), and each part of the
scene's truth is paired with the nearest chip of the report: matched when the chip's
family is the part's. Goal: 100 %. The procedure has no cheap early stop after the
matching, so the whole run is done.

Costs on 2 cores: the simulator renders a 2448 x 2048 tray at every new z, so one
exhaustive run of tray-36 is minutes; the default scenes are paper-fig11 and tray-16
(a few minutes in all), ``--scene tray-36`` (or ``--all``) adds tray-36.

Usage: ``python bench/tray.py [--scene NAME|PATH ...] [--all] [--repeat 3] [--starts 8]
[--quick] [--no-starts] [--no-runs]``. Prints, never asserts.
"""

from __future__ import annotations

import argparse
import dataclasses
import inspect
import os
import platform
import statistics
import tempfile
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, cast

import cv2
import numpy as np

from flexinspect import job
from flexinspect.job import new_report
from flexinspect.lightstate import LightState
from flexinspect.procedure import Procedure
from flexinspect.recipe import LoadedRecipe, load_recipes
from flexinspect.report import Report, Source
from flexinspect.sim.scene import Scene, load_scene
from flexinspect.station.base import Camera, Lights, Stage, Station
from flexinspect.station.instrumented import (
    COST_MODEL,
    InstrumentedStation,
    Tally,
    station_cost_s,
)
from flexinspect.station.simulated import (
    SimulatedCamera,
    SimulatedLights,
    SimulatedStage,
    SimulatedStation,
)

ROOT = Path(__file__).resolve().parent.parent
SCENES = ROOT / "fixtures" / "scenes"
RECIPES = sorted((ROOT / "recipes").glob("*.yaml"))
DEFAULT_SCENES = ("paper-fig11", "tray-16")
ALL_SCENES = ("paper-fig11", "tray-16", "tray-36")
SHALLOW = SCENES / "shallow-dof.yaml"
WARM_UP = SCENES / "small-three-parts.yaml"
#: frames per chip the tray plan should need (the issue's goals)
GOALS = {"paper-fig11": 10.0, "tray-16": 5.0}


# -- the ways ---------------------------------------------------------------------------


@dataclass(frozen=True)
class Way:
    """One way to run the procedure: the illumination search and the plan."""

    label: str
    search: str
    plan: str


WAYS = (
    Way("exhaustive", "exhaustive", "chip"),
    Way("superposition", "superposition", "chip"),
    Way("tray", "superposition", "tray"),
)


def has_plans(procedure: Callable[..., Any] = Procedure) -> bool:
    """Whether the procedure takes a ``plan`` (the tray plan has landed)."""
    return "plan" in inspect.signature(procedure).parameters


def procedure_options(way: Way, plans: bool) -> dict[str, Any]:
    """The keyword arguments of :class:`Procedure` for ``way``: its plan where the
    procedure has plans, nothing before (each chip alone: today's way)."""
    return {"plan": way.plan} if plans else {}


def with_search(items: Sequence[LoadedRecipe], search: str) -> list[LoadedRecipe]:
    """The recipes with ``illumination.search`` set to ``search``, the rest as shipped."""
    out = []
    for item in items:
        illum = item.recipe.illumination.model_copy(update={"search": search})
        recipe = item.recipe.model_copy(update={"illumination": illum})
        out.append(LoadedRecipe(recipe, item.doc, item.sha256))
    return out


def report_grabs(report: Report) -> int:
    """The run's frames: the report's ``grabs`` where it has one (the tray plan), else
    the sum of the chips' ``acquisitions`` (the frames each chip cost; the segmentation
    frame is in no chip)."""
    grabs = getattr(report, "grabs", None)
    if isinstance(grabs, int):
        return grabs
    return sum(chip.acquisitions for chip in report.chips)


def per_chip(value: float, chips: int) -> float:
    """``value`` per chip (NaN without chips)."""
    return value / chips if chips else float("nan")


def ratio(value: float, base: float) -> float:
    """``value / base`` (NaN when the base is 0 or NaN)."""
    return value / base if base and base == base else float("nan")


# -- the parts of the truth and the chips of a report ------------------------------------


@dataclass(frozen=True)
class Part:
    """A part of the scene's truth: where its silhouette is and how far a chip's
    centroid may lie from it and still be this part."""

    id: str
    family: str
    centroid_px: tuple[float, float]
    radius_px: float


def truth_parts(truth: Mapping[str, Any] | None) -> list[Part]:
    """The parts of a simulated station's truth; a chip within half the longer side of
    a part's box from its centroid can be that part."""
    parts = []
    for p in (truth or {}).get("parts", []):
        _, _, w, h = p["bbox_px"]
        cx, cy = p["centroid_px"]
        parts.append(
            Part(str(p["id"]), str(p["family"]), (float(cx), float(cy)), max(5.0, 0.5 * max(w, h)))
        )
    return parts


def pair_chips(centroids: Sequence[tuple[float, float]], parts: Sequence[Part]) -> dict[str, int]:
    """Each part's chip: ``{part id: index into centroids}``, nearest pairs first, one
    chip per part and one part per chip, a chip only within the part's radius; a part
    without a chip is left out."""
    pairs = sorted(
        (float(np.hypot(c[0] - p.centroid_px[0], c[1] - p.centroid_px[1])), i, k)
        for i, p in enumerate(parts)
        for k, c in enumerate(centroids)
    )
    out: dict[str, int] = {}
    taken: set[int] = set()
    for d, i, k in pairs:
        part = parts[i]
        if d > part.radius_px or part.id in out or k in taken:
            continue
        out[part.id] = k
        taken.add(k)
    return out


def verdicts_by_part(report: Report, parts: Sequence[Part]) -> dict[str, str | None]:
    """Each part's verdict in ``report`` (None: no chip found at the part)."""
    chips = report.chips
    pairs = pair_chips([c.centroid_px for c in chips], parts)
    return {p.id: chips[pairs[p.id]].verdict if p.id in pairs else None for p in parts}


def failures_by_part(report: Report, parts: Sequence[Part]) -> dict[str, str]:
    """The first failure of each part's chip that has one (why its verdict is what it
    is), by part id."""
    chips = report.chips
    pairs = pair_chips([c.centroid_px for c in chips], parts)
    return {pid: chips[k].failures[0] for pid, k in pairs.items() if chips[k].failures}


def families_by_part(report: Report, parts: Sequence[Part]) -> dict[str, str | None]:
    """Each part's family as the report matched it (None: no recipe, or no chip)."""
    chips = report.chips
    pairs = pair_chips([c.centroid_px for c in chips], parts)
    return {p.id: chips[pairs[p.id]].family if p.id in pairs else None for p in parts}


def verdict_differences(verdicts: Mapping[str, Mapping[str, str | None]]) -> dict[str, str]:
    """The parts whose verdict is not the same in every way (``{way: {part: verdict}}``),
    each with a line such as ``exhaustive pass, tray fail``."""
    ways = list(verdicts)
    part_ids = sorted({p for v in verdicts.values() for p in v})
    out = {}
    for pid in part_ids:
        seen = [verdicts[w].get(pid) for w in ways]
        if len(set(seen)) > 1:
            out[pid] = ", ".join(f"{w} {v or 'no chip'}" for w, v in zip(ways, seen, strict=True))
    return out


def start_zs(travel_mm: tuple[float, float], n: int) -> list[float]:
    """``n`` start heights evenly from the travel's lowest to its highest z (one: the
    middle)."""
    lo, hi = travel_mm
    if n <= 1:
        return [0.5 * (lo + hi)] if n == 1 else []
    return [float(z) for z in np.linspace(lo, hi, n)]


# -- the station: one renderer per scene, fresh devices per run ---------------------------


class Diverged(RuntimeError):
    """A replayed run asked for a frame the first run did not grab at that point."""


GrabKey = tuple[Any, float]


def grab_key(state: LightState, z_mm: float) -> GrabKey:
    """What a grab is a frame of: the light state (as compared) and the z."""
    return (state.canonical(), round(float(z_mm), 9))


class FrameLog:
    """The frames of a run, in order, with the light state and z of each, in a
    directory (a tray run's frames are gigabytes: not kept in memory)."""

    def __init__(self, directory: Path) -> None:
        self.directory = directory
        self.keys: list[GrabKey] = []

    def add(self, key: GrabKey, frame: np.ndarray) -> None:
        np.save(self.directory / f"{len(self.keys):06d}.npy", frame)
        self.keys.append(key)

    def frame(self, k: int) -> np.ndarray:
        return np.asarray(np.load(self.directory / f"{k:06d}.npy"))


class RecordingCamera:
    """A camera that keeps each frame it returns in a :class:`FrameLog`."""

    def __init__(self, camera: Camera, lights: Lights, stage: Stage, log: FrameLog) -> None:
        self.camera, self.lights, self.stage, self.log = camera, lights, stage, log

    def grab(self) -> np.ndarray:
        frame = self.camera.grab()
        self.log.add(grab_key(self.lights.state, self.stage.z_mm), frame)
        return frame


class ReplayingCamera:
    """A camera that answers the k-th grab with the k-th frame of a :class:`FrameLog`,
    when the light state and z are the ones of that frame; else :class:`Diverged`."""

    def __init__(self, lights: Lights, stage: Stage, log: FrameLog) -> None:
        self.lights, self.stage, self.log = lights, stage, log
        self.grabs = 0

    def grab(self) -> np.ndarray:
        k = self.grabs
        key = grab_key(self.lights.state, self.stage.z_mm)
        if k >= len(self.log.keys) or self.log.keys[k] != key:
            then = self.log.keys[k] if k < len(self.log.keys) else "nothing"
            raise Diverged(f"grab {k + 1} asked for {key}, the first run grabbed {then}")
        self.grabs += 1
        return self.log.frame(k)


class SceneStations:
    """Simulated stations of one scene sharing one renderer (noise on): each run gets
    fresh lights, stage and camera, so its noise is the scene's seeded sequence."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self.scene: Scene = load_scene(path)[0]
        self.base = SimulatedStation.from_scene(self.scene, noise=True)
        camera = self.base.camera
        assert isinstance(camera, SimulatedCamera)
        self.renderer = camera.renderer

    @property
    def truth(self) -> dict[str, Any] | None:
        return self.base.truth

    def fresh(
        self, *, start_z_mm: float | None = None, log: FrameLog | None = None, replay: bool = False
    ) -> Station:
        """A new station of the scene: the stage at ``start_z_mm`` (default the
        scene's), its frames recorded into ``log``, or replayed from it."""
        model = self.scene.stage
        start = model.start_z_mm if start_z_mm is None else start_z_mm
        lights = SimulatedLights(len(self.scene.illumination.layers))
        stage = SimulatedStage(model.travel_mm, start, model.resolution_mm)
        camera: Camera
        if replay:
            assert log is not None
            camera = ReplayingCamera(lights, stage, log)
        else:
            camera = SimulatedCamera(self.renderer, lights, stage, noise=True)
            if log is not None:
                camera = RecordingCamera(camera, lights, stage, log)
        return dataclasses.replace(self.base, lights=lights, stage=stage, camera=camera)


# -- one run ---------------------------------------------------------------------------


@dataclass
class Run:
    """One run of the procedure: its report, what the station was asked, the CPU of
    the procedure (process time less the station's calls) and of the station."""

    report: Report
    tally: Tally
    procedure_cpu_s: float
    station_cpu_s: float


def run_into(report: Report, procedure: Procedure) -> Report:
    """Run ``procedure`` into ``report``: through :func:`flexinspect.job.inspect_into`
    where the job owns the report (the tray plan's procedure yields what it finds), or
    by ``procedure.run(report)`` (today's procedure fills the report itself)."""
    inspect_into = getattr(job, "inspect_into", None)
    if inspect_into is not None:
        return cast(Report, inspect_into(report, procedure))
    return cast(Report, cast(Any, procedure).run(report))


def run_once(
    station: Station, recipes: list[LoadedRecipe], options: Mapping[str, Any], source: Path
) -> Run:
    """The whole procedure on ``station``, counted and timed around the station."""
    io = InstrumentedStation(station, clock=time.process_time)
    counted = dataclasses.replace(station, lights=io.lights, stage=io.stage, camera=io.camera)
    report = new_report(recipes, Source(kind="simulate", path=str(source)))
    t = time.process_time()
    run_into(report, Procedure(counted, recipes, **options))
    cpu = time.process_time() - t
    tally = io.tally()
    return Run(report, tally, cpu - tally.station_s, tally.station_s)


def counts(run: Run) -> tuple[Any, ...]:
    """What must be the same in two runs of the same way (the simulation is seeded)."""
    t = run.tally
    return (
        report_grabs(run.report),
        t.grabs,
        t.light_changes,
        t.led_changes,
        t.diffuser_changes,
        t.moves,
        round(t.move_mm, 6),
        tuple(c.verdict for c in run.report.chips),
    )


@dataclass
class WayFigures:
    """A way's figures on a scene: the first run and the CPU of every repeat."""

    way: Way
    run: Run
    cpu_s: list[float]
    notes: list[str]

    @property
    def chips(self) -> int:
        return len(self.run.report.chips)

    @property
    def station_s(self) -> float:
        return station_cost_s(self.run.tally)

    @property
    def cpu_median_s(self) -> float:
        return statistics.median(self.cpu_s)


def run_way(
    stations: SceneStations, recipes: list[LoadedRecipe], way: Way, plans: bool, repeat: int
) -> WayFigures:
    """``repeat`` runs of ``way``: the first on the simulator, the others on its frames."""
    items = with_search(recipes, way.search)
    options = procedure_options(way, plans)
    notes: list[str] = []
    with tempfile.TemporaryDirectory(prefix="bench-tray-") as tmp:
        log = FrameLog(Path(tmp)) if repeat > 1 else None
        first = run_once(stations.fresh(log=log), items, options, stations.path)
        cpu = [first.procedure_cpu_s]
        for _ in range(repeat - 1):
            assert log is not None
            try:
                again = run_once(
                    stations.fresh(log=log, replay=True), items, options, stations.path
                )
            except Diverged as exc:
                notes.append(f"a repeat asked for other frames ({exc}); run on the simulator")
                again = run_once(stations.fresh(), items, options, stations.path)
            if counts(again) != counts(first):
                notes.append(
                    f"a repeat differs from the first run: {counts(again)[:7]} "
                    f"against {counts(first)[:7]}"
                )
            cpu.append(again.procedure_cpu_s)
    return WayFigures(way, first, cpu, notes)


# -- printing ----------------------------------------------------------------------------


def machine_lines() -> list[str]:
    """The machine and its load, as the other benches print them."""
    load = ", ".join(f"{x:.2f}" for x in os.getloadavg())
    return [
        f"machine: {platform.platform()}, {os.cpu_count()} cores, Python "
        f"{platform.python_version()}, numpy {np.__version__}, OpenCV {cv2.__version__}",
        f"load average (1, 5, 15 min) at the start: {load}",
    ]


HEADER = (
    f"{'way':<14} {'chips':>5} {'frames':>7} {'light':>6} {'LED':>5} {'diff.':>5} "
    f"{'moves':>6} {'mm':>6} {'station s':>9} {'x exh.':>6} {'CPU s':>7} {'x exh.':>6}"
    "  (per chip)"
)


def figures_line(f: WayFigures, base: WayFigures | None, goal: float | None) -> str:
    """One row of the table: the way's figures per chip and its ratios to ``base``."""
    n = f.chips
    t = f.run.tally
    grabs = per_chip(report_grabs(f.run.report), n)
    station = per_chip(f.station_s, n)
    cpu = per_chip(f.cpu_median_s, n)
    st_ratio = ratio(f.station_s, base.station_s) if base else float("nan")
    cpu_ratio = ratio(f.cpu_median_s, base.cpu_median_s) if base else float("nan")
    line = (
        f"{f.way.label:<14} {n:>5} {grabs:>7.2f} {per_chip(t.light_changes, n):>6.2f} "
        f"{per_chip(t.led_changes, n):>5.2f} {per_chip(t.diffuser_changes, n):>5.2f} "
        f"{per_chip(t.moves, n):>6.2f} {per_chip(t.move_mm, n):>6.2f} {station:>9.3f} "
        f"{st_ratio:>6.2f} {cpu:>7.3f} {cpu_ratio:>6.2f}"
    )
    if goal is not None:
        line += f"  goal <= {goal:g} frames/chip: {'met' if grabs <= goal else 'NOT met'}"
    return line


def bench_scene(path: Path, recipes: list[LoadedRecipe], plans: bool, repeat: int) -> None:
    """The table of one scene, every way, and the parts whose verdicts differ."""
    t0 = time.perf_counter()
    stations = SceneStations(path)
    parts = truth_parts(stations.truth)
    w, h = stations.scene.camera.image_size
    print(f"\n== {path.stem}: {len(parts)} parts, {w} x {h} px")
    ways = [way for way in WAYS if plans or way.plan == "chip"]
    print(HEADER)
    done: list[WayFigures] = []
    for way in ways:
        f = run_way(stations, recipes, way, plans, repeat)
        done.append(f)
        # the goal is the tray plan's; before it, the best way there is
        goal = GOALS.get(path.stem) if way is ways[-1] else None
        print(figures_line(f, done[0], goal), flush=True)
        for note in f.notes:
            print(f"   note ({way.label}): {note}")
    if not plans:
        print("tray           (the procedure has no plan yet: it would run as superposition)")
    print(
        "CPU s of each run: "
        + "; ".join(f"{f.way.label} " + " ".join(f"{c:.2f}" for c in f.cpu_s) for f in done)
    )
    first = done[0].run
    if first.tally.grabs != report_grabs(first.report):
        print(
            f"   (the station counts {first.tally.grabs - report_grabs(first.report)} frame(s) "
            "more than the report: the segmentation frame is in no chip)"
        )
    verdicts = {f.way.label: verdicts_by_part(f.run.report, parts) for f in done}
    diffs = verdict_differences(verdicts)
    same = len(parts) - len(diffs)
    print(
        f"verdicts: the same in every way on {same}/{len(parts)} parts"
        + ("" if not diffs else "; differences:")
    )
    failures = {f.way.label: failures_by_part(f.run.report, parts) for f in done}
    for pid, line in diffs.items():
        print(f"   {pid}: {line}")
        for label, why in failures.items():
            if pid in why:
                print(f"      {label}: {why[pid]}")
    found = [str(v) for v in verdicts[done[0].way.label].values()]
    spread = ", ".join(f"{v} {found.count(v)}" for v in sorted(set(found)))
    print(f"   ({done[0].way.label}: {spread})")
    sim = sum(f.run.station_cpu_s for f in done)
    print(
        f"({time.perf_counter() - t0:.0f} s wall for the scene; the simulator's CPU in the "
        f"first runs {sim:.0f} s)"
    )


def bench_starts(recipes: list[LoadedRecipe], plans: bool, n: int) -> None:
    """Family matching on the shallow scene from ``n`` start heights."""
    t0 = time.perf_counter()
    stations = SceneStations(SHALLOW)
    parts = truth_parts(stations.truth)
    travel = stations.scene.stage.travel_mm
    ways = [way for way in WAYS if way.label == "tray"] if plans else [WAYS[1]]
    print(
        f"\n== family matching from spread starts: {SHALLOW.stem} ({len(parts)} parts; "
        f"travel {travel[0]:g} .. {travel[1]:g} mm; {n} starts)"
    )
    for way in ways:
        label = way.label if plans else "today's procedure (each chip alone)"
        items = with_search(recipes, way.search)
        matched = total = 0
        for z in start_zs(travel, n):
            run = run_once(
                stations.fresh(start_z_mm=z), items, procedure_options(way, plans), SHALLOW
            )
            families = families_by_part(run.report, parts)
            ok = [p for p in parts if families[p.id] == p.family]
            matched += len(ok)
            total += len(parts)
            wrong = [f"{p.id} as {families[p.id] or 'no recipe'}" for p in parts if p not in ok]
            print(
                f"   {label}: start z {z:+7.3f} mm: {len(ok)}/{len(parts)}"
                + (f" ({', '.join(wrong)})" if wrong else ""),
                flush=True,
            )
        pct = 100.0 * matched / total if total else float("nan")
        print(f"{label}: family matched on {matched}/{total} ({pct:.1f} %) (goal 100 %)")
    print(f"({time.perf_counter() - t0:.0f} s wall)")


def warm_up(recipes: list[LoadedRecipe], plans: bool) -> None:
    """One untimed run of every way on a small scene: the first calls of a process
    (imports, caches, allocations) cost as much CPU as a whole run of the paper scene's
    procedure, and would fall on whichever way runs first."""
    stations = SceneStations(WARM_UP)
    for way in WAYS:
        if plans or way.plan == "chip":
            run_once(stations.fresh(), with_search(recipes, way.search),
                     procedure_options(way, plans), WARM_UP)  # fmt: skip


def scene_path(name: str) -> Path:
    """A scene by its name in fixtures/scenes (``tray-16``) or its path."""
    path = Path(name)
    return path if path.suffix in (".yaml", ".yml") else SCENES / f"{name}.yaml"


def main() -> None:
    parser = argparse.ArgumentParser(description=(__doc__ or "").split("\n")[0])
    parser.add_argument("--scene", action="append", help="a scene name or path (repeatable)")
    parser.add_argument("--all", action="store_true", help="paper-fig11, tray-16 and tray-36")
    parser.add_argument("--repeat", type=int, default=3, help="runs per way (CPU median)")
    parser.add_argument("--starts", type=int, default=8, help="start heights on shallow-dof")
    parser.add_argument("--quick", action="store_true", help="one run per way, 4 starts")
    parser.add_argument("--no-starts", action="store_true", help="skip the family matching")
    parser.add_argument("--no-runs", action="store_true", help="only the family matching")
    args = parser.parse_args()
    repeat = 1 if args.quick else max(1, args.repeat)
    starts = min(args.starts, 4) if args.quick else args.starts
    names = args.scene or (ALL_SCENES if args.all else DEFAULT_SCENES)
    t0 = time.perf_counter()
    print("flexinspect tray benchmark: whole runs three ways, and family matching")
    for line in machine_lines():
        print(line)
    plans = has_plans()
    m = COST_MODEL
    print(
        f"cost model: a grab {1000 * m.grab_s:g} ms, an LED change {1000 * m.led_change_s:g} ms, "
        f"a diffuser change {1000 * m.diffuser_change_s:g} ms, a move {1000 * m.move_s:g} ms "
        f"+ {1000 * m.move_per_mm_s:g} ms/mm"
    )
    print(
        f"procedure plans: {'chip and tray' if plans else 'none yet (each chip alone)'}; "
        f"CPU: median of {repeat} run(s), less the simulator's; simulated station, "
        "noise on; recipes: " + ", ".join(p.stem for p in RECIPES)
    )
    print(
        "columns per chip: frames, light changes (of which LED levels / diffusers), moves, "
        "mm travelled, station s on the cost model, CPU s of the procedure; x exh.: "
        "ratio to exhaustive"
    )
    recipes = load_recipes(RECIPES)
    warm_up(recipes, plans)
    if not args.no_runs:
        for name in names:
            bench_scene(scene_path(name), recipes, plans, repeat)
        if "tray-36" not in names:
            print("\n(tray-36 not run: --scene tray-36 or --all; its runs are minutes each)")
    if not args.no_starts:
        bench_starts(recipes, plans, starts)
    print(f"\ntotal {time.perf_counter() - t0:.0f} s wall")


if __name__ == "__main__":
    main()
