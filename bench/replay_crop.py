"""Recordings with ``record --crop windows``: their size, their replay against full
frames, reading ``stack.yaml``, and the recorder's memory.

1. ``stack.yaml`` of 1110 frames (the issue's recording): the median time of
   :func:`flexinspect.stack.open_stack` (libyaml, the positioned loader only for error
   messages) against the positioned loader and validation it used before
   (:func:`flexinspect.yamlio.load_yaml`, :func:`~flexinspect.yamlio.validate`).
2. The recorder's memory: the peak (tracemalloc) of recording ``N`` synthetic
   2448 x 2048 frames, for two ``N``: flat when frames are not kept.
3. A scene (default ``fixtures/scenes/tray-16.yaml``, 16 parts, 2448 x 2048 px at 0.03
   mm per pixel) recorded with ``crop="windows"`` (or ``--stack``) and as full frames
   (or ``--full``, a plain ``record`` of the same scene: the simulation is seeded, the
   grabs are the same); a third stack, ``pasted``, is the cropped recording with every
   grab pasted into one full PNG frame (zero elsewhere: the same pixels as the crops).
   ``--repeat`` times in turn, each stack is opened afresh (nothing cached) and
   replayed with the shipped recipes by :func:`flexinspect.job.run_job`, as ``run
   --replay`` does. Printed per stack: MB per chip, the median wall time of the replay
   per chip and of its grabs (the camera answering: finding, decoding and pasting
   frames), whether the report is the cropped one's (families, verdicts, failures,
   focus z, lead counts), and the ratios against the cropped stack, all measured in the
   same run.

It prints, never asserts. Usage: ``python bench/replay_crop.py [--scene SCENE]
[--stack CROPPED] [--full FULL] [--repeat 3] [--skip-replay]``.
"""

from __future__ import annotations

import argparse
import os
import shutil
import statistics
import sys
import tempfile
import time
import tracemalloc
from pathlib import Path

import numpy as np
import yaml

from flexinspect.job import run_job
from flexinspect.lightstate import LightState
from flexinspect.record import CropMode, RecordingCamera
from flexinspect.report import Report, Source
from flexinspect.stack import STACK_FILE, StackSpec, StackWriter, _load_fast, open_stack
from flexinspect.station import open as stations
from flexinspect.station.base import MemoryLights, MemoryStage, Station
from flexinspect.station.replay import replay_station
from flexinspect.yamlio import load_yaml, validate

ROOT = Path(__file__).resolve().parent.parent
RECIPES: list[str | Path] = sorted((ROOT / "recipes").glob("*.yaml"))


def record(scene: Path, out: Path, crop: CropMode) -> Path:
    """Record ``scene`` into ``out``."""
    run_job(
        RECIPES,
        lambda: stations.open_simulated(str(scene)),
        Source(kind="simulate", path=str(scene)),
        out / "report.json",
        record=out,
        crop=crop,
    )
    return out


def bench_yaml(work: Path, repeat: int, n_frames: int = 1110) -> None:
    """Section 1: reading a ``stack.yaml`` of ``n_frames`` frames both ways."""
    directory = work / "yaml"
    tiny = np.zeros((4, 6), np.uint8)
    with StackWriter(directory, pixel_size_mm=0.03, z_tolerance_mm=1e-6) as writer:
        for k in range(n_frames):
            state = LightState(leds=(100.0, float(k % 7) * 10, 0.0), diffusers=(0.0, 0.0, 50.0))
            writer.add(tiny, -2.0 + k * 0.001, state)
    path = directory / STACK_FILE
    fast, slow, whole = [], [], []
    for _ in range(repeat):
        t = time.perf_counter()
        loaded = _load_fast(path)
        fast.append(time.perf_counter() - t)
        t = time.perf_counter()
        spec = validate(load_yaml(path, what="stack file"), StackSpec)
        slow.append(time.perf_counter() - t)
        t = time.perf_counter()
        open_stack(directory)
        whole.append(time.perf_counter() - t)
        assert loaded is not None and spec == loaded[0]
    f, s_, w = (statistics.median(x) for x in (fast, slow, whole))
    print(
        f"stack.yaml of {n_frames} frames ({path.stat().st_size / 1e3:.0f} kB), read and "
        f"validated: libyaml {f * 1e3:.0f} ms, positioned loader {s_ * 1e3:.0f} ms: "
        f"{s_ / f:.1f}x; open_stack (also every image path checked) {w * 1e3:.0f} ms, "
        f"before about {(w - f + s_) * 1e3:.0f} ms (medians of {repeat})"
    )


def bench_memory(work: Path, counts: tuple[int, ...] = (10, 40)) -> None:
    """Section 2: the recorder's peak memory for ``counts`` frames of 2448 x 2048."""
    rng = np.random.default_rng(0)
    noise = rng.integers(0, 255, (2048, 2448), dtype=np.uint8)

    class Camera:
        def __init__(self) -> None:
            self.k = 0

        def grab(self) -> np.ndarray:
            self.k += 1
            return np.roll(noise, self.k, axis=1)  # a fresh array per grab

    peaks = []
    for n in counts:
        lights, stage = MemoryLights(3), MemoryStage((0.0, 10.0), 0.0)
        writer = StackWriter(work / f"mem{n}", pixel_size_mm=0.03)
        recorder = RecordingCamera(Camera(), lights, stage, writer)
        tracemalloc.start()
        for k in range(n):
            stage.move_z(k * 0.01)
            recorder.grab()
        peaks.append(tracemalloc.get_traced_memory()[1])
        tracemalloc.stop()
        shutil.rmtree(work / f"mem{n}")
    frame = noise.nbytes
    print(
        "recorder peak memory: "
        + ", ".join(f"{n} frames {p / 2**20:.1f} MiB" for n, p in zip(counts, peaks, strict=True))
        + f" (one frame {frame / 2**20:.1f} MiB; before: +{frame / 2**20:.1f} MiB per frame)"
    )


def as_full_frames(cropped: Path, out: Path) -> Path:
    """The recording of ``cropped`` with every grab as one full PNG frame."""
    stack = open_stack(cropped)
    header = yaml.safe_load((cropped / STACK_FILE).read_text())
    keep = {k: header[k] for k in ("start_z_mm", "travel_mm", "z_tolerance_mm") if k in header}
    writer = StackWriter(
        out,
        pixel_size_mm=stack.pixel_size_mm,
        black_level=stack.black_level,
        saturation=stack.saturation,
        **keep,
    )
    for state in stack.states:
        for z in stack.z_values(state):
            index = stack.lookup(state, z)
            assert index is not None
            writer.add(stack.image(index), z, state)
    writer.set_truth(stack.truth)
    writer.close()
    shutil.copy(cropped / "report.json", out / "report.json")
    return out


def stack_bytes(directory: Path) -> int:
    return sum(p.stat().st_size for p in directory.rglob("*") if p.is_file())


def replay_once(stack_dir: Path, out: Path) -> tuple[float, float, Report]:
    """One replay: wall seconds, seconds in the camera's grabs, the report."""
    spent = [0.0]

    def opener() -> Station:
        station = replay_station(stack_dir)
        camera = station.camera
        grab = camera.grab

        def timed_grab() -> object:
            t = time.perf_counter()
            try:
                return grab()
            finally:
                spent[0] += time.perf_counter() - t

        camera.grab = timed_grab  # type: ignore[method-assign,assignment]
        return station

    t0 = time.perf_counter()
    result = run_job(RECIPES, opener, Source(kind="replay", path=str(stack_dir)), out)
    return time.perf_counter() - t0, spent[0], result.report


def same_report(a: Report, b: Report) -> bool:
    def key(r: Report) -> list[tuple[object, ...]]:
        return [
            (
                c.family,
                c.verdict,
                tuple(c.failures),
                c.focus.z_mm if c.focus else None,
                c.leads.count if c.leads else None,
            )
            for c in r.chips
        ]

    return key(a) == key(b)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scene", type=Path, default=ROOT / "fixtures/scenes/tray-16.yaml")
    parser.add_argument("--stack", type=Path, help="a recording with --crop windows")
    parser.add_argument("--full", type=Path, help="a full recording of the same scene")
    parser.add_argument("--repeat", type=int, default=3)
    parser.add_argument("--skip-replay", action="store_true", help="sections 1 and 2 only")
    args = parser.parse_args()
    print(f"machine: {os.cpu_count()} cores, load {os.getloadavg()[0]:.2f} (1 min) at start")
    with tempfile.TemporaryDirectory(prefix="replay-crop-") as tmp:
        work = Path(tmp)
        bench_yaml(work, max(args.repeat, 5))
        bench_memory(work)
        if not args.skip_replay:
            bench_replay(args, work)
    print(f"machine: {os.cpu_count()} cores, load {os.getloadavg()[0]:.2f} (1 min) at end")
    return 0


def bench_replay(args: argparse.Namespace, work: Path) -> None:
    """Section 3: the cropped recording, the full one and the pasted one, replayed."""
    timed: dict[str, float] = {}
    t = time.perf_counter()
    cropped = args.stack or record(args.scene, work / "crop", "windows")
    timed["crop"] = time.perf_counter() - t
    t = time.perf_counter()
    full = args.full or record(args.scene, work / "full", "none")
    timed["full"] = time.perf_counter() - t
    stacks = {"crop": cropped, "full": full, "pasted": as_full_frames(cropped, work / "pasted")}
    chips = len(Report.model_validate_json((cropped / "report.json").read_text()).chips)
    print(f"scene {args.scene}: {chips} chips")
    for name in ("crop", "full"):
        if getattr(args, "stack" if name == "crop" else "full") is None:
            print(f"recording ({name}): {timed[name]:.1f} s")
    runs: dict[str, list[tuple[float, float]]] = {name: [] for name in stacks}
    reports: dict[str, Report] = {}
    for k in range(args.repeat):
        for name, directory in stacks.items():
            wall, grabs, report = replay_once(directory, work / f"{name}-{k}.json")
            runs[name].append((wall, grabs))
            reports[name] = report
    med: dict[str, tuple[float, float]] = {}
    for name, directory in stacks.items():
        wall = statistics.median(w for w, _ in runs[name])
        grabs = statistics.median(g for _, g in runs[name])
        med[name] = (wall, grabs)
        print(
            f"{name:6s}: {stack_bytes(directory) / chips / 1e6:6.2f} MB per chip; replay "
            f"{wall / chips:6.3f} s per chip, of which grabs {grabs / chips:6.3f} s (medians "
            f"of {args.repeat}); same report as crop: "
            f"{same_report(reports[name], reports['crop'])}"
        )
    for name in ("full", "pasted"):
        print(
            f"{name} / crop: replay per chip {med[name][0] / med['crop'][0]:.2f}x, grabs per "
            f"chip {med[name][1] / med['crop'][1]:.2f}x, size "
            f"{stack_bytes(stacks[name]) / stack_bytes(cropped):.2f}x"
        )


if __name__ == "__main__":
    sys.exit(main())
