"""Benchmark of whole inspection runs: chips per second and where the time goes.

Runs the three shipped recipes on a simulated scene (the renderer answers every grab)
and on a recording of the same run (replay answers every grab from the stack), several
times each, and prints for the median run: chips per second, the share of the run in
each step (segment, focus, illumination, inspect, images/report I/O), and the
procedure's own overhead (the run minus its image kernels and minus the time spent
waiting for the station: grabs, moves, light changes) as a ratio of the image kernels'
time. Goal: overhead < 20 % of the kernels.

Usage: ``python bench/run.py [--repeats N] [--scene SCENE]``. Prints, never asserts.
"""

from __future__ import annotations

import argparse
import os
import platform
import statistics
import tempfile
import time
from pathlib import Path

import cv2
import numpy as np

from flexinspect.job import run_job
from flexinspect.report import Report, Source
from flexinspect.station.open import open_replay, open_simulated

ROOT = Path(__file__).resolve().parent.parent
RECIPES: list[str | Path] = sorted((ROOT / "recipes").glob("*.yaml"))
STEPS = ("segment", "focus", "illumination", "inspect")


def one_run(kind: str, path: Path, out: Path, record: Path | None = None) -> tuple[Report, float]:
    opener = (lambda: open_simulated(path)) if kind == "simulate" else (lambda: open_replay(path))
    t = time.perf_counter()
    result = run_job(
        RECIPES,
        opener,
        Source(kind="simulate" if kind == "simulate" else "replay", path=str(path)),
        out,
        record=record,
    )
    return result.report, time.perf_counter() - t


def summarise(label: str, runs: list[tuple[Report, float]]) -> dict[str, float]:
    walls = [w for _, w in runs]
    k = walls.index(statistics.median_low(walls))
    report, wall = runs[k]
    chips = len(report.chips)
    d = report.durations_s
    kernels = sum(report.profile_s.get("kernels", {}).values())
    station = sum(report.profile_s.get("station", {}).values())
    procedure = d.get("procedure", wall)
    overhead = procedure - kernels - station
    io = wall - procedure
    print(f"\n== {label}: {chips} chips, median of {len(runs)} runs")
    print(
        f"   wall {wall:.3f} s  ({min(walls):.3f} .. {max(walls):.3f}); {chips / wall:.2f} chips/s"
    )
    print("   share of the run:  " + "  ".join(
        f"{s} {100 * d.get(s, 0.0) / wall:4.1f}%" for s in STEPS
    ) + f"  I/O {100 * io / wall:4.1f}%")  # fmt: skip
    print("   image kernels:     " + "  ".join(
        f"{s} {v * 1e3:.1f} ms" for s, v in report.profile_s.get("kernels", {}).items()
    ))  # fmt: skip
    print("   station:           " + "  ".join(
        f"{s} {v * 1e3:.1f} ms" for s, v in report.profile_s.get("station", {}).items()
    ))  # fmt: skip
    ratio = overhead / kernels if kernels else float("nan")
    verdict = "met" if ratio < 0.20 else "NOT met"
    print(
        f"   procedure overhead {overhead * 1e3:.1f} ms = {ratio:.3f} x the kernels "
        f"({kernels * 1e3:.1f} ms) [goal < 0.20: {verdict}]"
    )
    return {"chips_per_s": chips / wall, "overhead_ratio": ratio}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--scene", type=Path, default=ROOT / "fixtures/scenes/inspect-good.yaml")
    args = parser.parse_args()
    print("flexinspect run benchmark")
    print(
        f"machine: {os.cpu_count()} cpus, {platform.platform()}, python "
        f"{platform.python_version()}, numpy {np.__version__}, opencv {cv2.__version__}"
    )
    families = ", ".join(Path(r).stem for r in RECIPES)
    print(f"scene: {args.scene.relative_to(ROOT)}; recipes: {families}")
    with tempfile.TemporaryDirectory() as tmp:
        tmpdir = Path(tmp)
        stack = tmpdir / "recording"
        one_run("simulate", args.scene, tmpdir / "rec.json", record=stack)
        sim = [
            one_run("simulate", args.scene, tmpdir / f"sim{i}.json") for i in range(args.repeats)
        ]
        rep = [one_run("replay", stack, tmpdir / f"rep{i}.json") for i in range(args.repeats)]
        a = summarise("simulated station (renderer answers each grab)", sim)
        b = summarise("replay of a recording of the same run", rep)
    print(f"\nreplay / simulated chips per second: {b['chips_per_s'] / a['chips_per_s']:.2f}")


if __name__ == "__main__":
    main()
