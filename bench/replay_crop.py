"""Replay of a ``record --crop windows`` stack against the same recording as full frames.

Records a scene (default ``fixtures/scenes/tray-16.yaml``, 16 parts, 2448 x 2048 px at
0.03 mm per pixel) once with ``crop="windows"`` (or takes ``--stack``), then writes the
same recording as full PNG frames: every grab kept as crops is pasted into a frame of
the full size (zero elsewhere, exactly what a replay of the crops answers) and written
as one PNG at OpenCV's default compression, the backlight frames copied. Both stacks
answer every grab with the same pixels, so both replays give the same report (checked).

Then, ``--repeat`` times in turn, each stack is opened afresh (nothing cached) and
replayed with the shipped recipes by :func:`flexinspect.job.run_job`, as ``run
--replay`` does. Printed per stack: the bytes per chip, the median wall time of the
replay per chip and the median time of its grabs per chip (the camera answering:
finding, decoding and pasting the frames), and the ratios full / crop of both, measured
in the same run. It prints, never asserts.

Usage: ``python bench/replay_crop.py [--scene SCENE] [--stack CROPPED] [--repeat 3]``.
"""

from __future__ import annotations

import argparse
import os
import shutil
import statistics
import sys
import tempfile
import time
from pathlib import Path

import yaml

from flexinspect.job import run_job
from flexinspect.report import Report, Source
from flexinspect.stack import STACK_FILE, StackWriter, open_stack
from flexinspect.station import open as stations
from flexinspect.station.base import Station
from flexinspect.station.replay import replay_station

ROOT = Path(__file__).resolve().parent.parent
RECIPES: list[str | Path] = sorted((ROOT / "recipes").glob("*.yaml"))


def record_cropped(scene: Path, out: Path) -> Path:
    """Record ``scene`` with ``crop="windows"`` into ``out``."""
    run_job(
        RECIPES,
        lambda: stations.open_simulated(str(scene)),
        Source(kind="simulate", path=str(scene)),
        out / "report.json",
        record=out,
        crop="windows",
    )
    return out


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
    parser.add_argument("--stack", type=Path, help="a cropped recording to use")
    parser.add_argument("--repeat", type=int, default=3)
    args = parser.parse_args()
    with tempfile.TemporaryDirectory(prefix="replay-crop-") as tmp:
        work = Path(tmp)
        t = time.perf_counter()
        cropped = args.stack or record_cropped(args.scene, work / "crop")
        recorded = time.perf_counter() - t
        full = as_full_frames(cropped, work / "full")
        chips = len(Report.model_validate_json((cropped / "report.json").read_text()).chips)
        print(f"scene {args.scene if args.stack is None else cropped}: {chips} chips")
        if args.stack is None:
            print(f"recording with --crop windows: {recorded:.1f} s")
        runs: dict[str, list[tuple[float, float]]] = {"crop": [], "full": []}
        reports: dict[str, Report] = {}
        for k in range(args.repeat):
            for name, directory in (("crop", cropped), ("full", full)):
                wall, grabs, report = replay_once(directory, work / f"{name}-{k}.json")
                runs[name].append((wall, grabs))
                reports[name] = report
        same = same_report(reports["crop"], reports["full"])
        print(f"same report (families, verdicts, failures, focus z, lead counts): {same}")
        med: dict[str, tuple[float, float]] = {}
        for name, directory in (("crop", cropped), ("full", full)):
            wall = statistics.median(w for w, _ in runs[name])
            grabs = statistics.median(g for _, g in runs[name])
            med[name] = (wall, grabs)
            print(
                f"{name:5s}: {stack_bytes(directory) / chips / 1e6:6.2f} MB per chip; replay "
                f"{wall / chips:6.3f} s per chip, of which grabs {grabs / chips:6.3f} s "
                f"(medians of {args.repeat})"
            )
        print(
            f"full / crop: replay per chip {med['full'][0] / med['crop'][0]:.2f}x, grabs "
            f"per chip {med['full'][1] / med['crop'][1]:.2f}x; size "
            f"{stack_bytes(full) / stack_bytes(cropped):.2f}x"
        )
        print(f"machine: {os.cpu_count()} cores, load {os.getloadavg()[0]:.2f} (1 min)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
