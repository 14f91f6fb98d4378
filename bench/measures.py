"""Benchmark the focus measures of flexinspect.vision.focus; prints ratios, never asserts.

Each measure is timed on a synthetic 2448 x 2048 uint8 frame and on a 256 x 256
window of it (through the measure's ``window`` argument), against, in the same
interleaved run:

* ``plain``: the straightforward float implementation of the same formula
  (float32/float64 cv2 filters and numpy on the whole array or crop), and
* ``cv2.spatialGradient`` on the same frame or crop: the cost of a 3 x 3
  gradient alone, both as usually called (``sG``: it allocates its two int16
  outputs, whose cost depends on the allocator's state: about 1 ms warm, 3-4 ms
  when the pages are fresh) and into preallocated outputs (``sG(pre)``).

Per call the median over the repeats is reported (time.perf_counter). The goals
are sobel_variance <= 3 x spatialGradient and weighted_median_variance <= 3 x
sobel_variance. The machine is shared and noisy: compare ratios, not times.

Usage: ``python bench/measures.py [--quick] [--repeats N]``.
"""

from __future__ import annotations

import argparse
import dataclasses
import functools
import gc
import os
import platform
import statistics
import sys
import time
from collections.abc import Callable

import cv2
import numpy as np

from flexinspect.vision import focus
from flexinspect.vision.focus import Window

FRAME_COLS = 2448
FRAME_ROWS = 2048
WINDOW_SIZE = 256
GOAL_SOBEL_VS_GRADIENT = 3.0
GOAL_WM_VS_SOBEL = 3.0


# --------------------------------------------------------------------------- plain versions
# The obvious float code for each formula, on the same "valid" region as ours.


def plain_sobel_variance(img: np.ndarray) -> float:
    gx = cv2.Sobel(img, cv2.CV_32F, 1, 0, ksize=3)
    gy = cv2.Sobel(img, cv2.CV_32F, 0, 1, ksize=3)
    s = gx * gx + gy * gy
    _, std = cv2.meanStdDev(s[1:-1, 1:-1])
    return float(std[0, 0]) ** 2


def plain_tenengrad(img: np.ndarray) -> float:
    gx = cv2.Sobel(img, cv2.CV_32F, 1, 0, ksize=3)
    gy = cv2.Sobel(img, cv2.CV_32F, 0, 1, ksize=3)
    s = gx * gx + gy * gy
    return float(s[1:-1, 1:-1].mean(dtype=np.float64))


def plain_laplacian_variance(img: np.ndarray) -> float:
    return float(cv2.Laplacian(img, cv2.CV_64F, ksize=1)[1:-1, 1:-1].var())


def plain_weighted_median_variance(img: np.ndarray) -> float:
    # float64 numpy; median of three by min/max (np.median over stacked taps is
    # about 1 s per axis on the frame, too slow to repeat).
    f = img.astype(np.float64)

    def med3(a: np.ndarray, b: np.ndarray, c: np.ndarray) -> np.ndarray:
        return np.maximum(np.minimum(a, b), np.minimum(np.maximum(a, b), c))

    mx = med3(f[:, :-2], f[:, 1:-1], f[:, 2:])  # centred on columns 1 .. N-2
    my = med3(f[:-2], f[1:-1], f[2:])  # centred on rows 1 .. M-2
    fx = -0.25 * mx[3:-3, :-4] + 0.5 * mx[3:-3, 2:-2] - 0.25 * mx[3:-3, 4:]
    fy = -0.25 * my[:-4, 3:-3] + 0.5 * my[2:-2, 3:-3] - 0.25 * my[4:, 3:-3]
    return float((fx * fx + fy * fy).var())


def plain_normalized_variance(img: np.ndarray) -> float:
    f = img.astype(np.float64)
    mean = float(f.mean())
    return float(f.var()) / mean if mean else 0.0


def plain_brenner(img: np.ndarray) -> float:
    f = img.astype(np.float64)
    return float(((f[:, 2:] - f[:, :-2]) ** 2).mean() + ((f[2:] - f[:-2]) ** 2).mean())


PLAIN: dict[str, Callable[[np.ndarray], float]] = {
    "sobel_variance": plain_sobel_variance,
    "weighted_median_variance": plain_weighted_median_variance,
    "laplacian_variance": plain_laplacian_variance,
    "tenengrad": plain_tenengrad,
    "normalized_variance": plain_normalized_variance,
    "brenner": plain_brenner,
}


# --------------------------------------------------------------------------- timing


def synthetic_frame(seed: int = 0) -> np.ndarray:
    """A 2448 x 2048 uint8 frame: blurred noise texture plus a lead-like bar pattern."""
    rng = np.random.default_rng(seed)
    noise = rng.random((FRAME_ROWS, FRAME_COLS), dtype=np.float32) * 255.0
    texture = cv2.GaussianBlur(noise, (0, 0), 1.5)
    cols = np.arange(FRAME_COLS, dtype=np.float32)
    bars = 40.0 * (np.sin(cols / 6.0) > 0)
    frame = np.clip(0.6 * texture + bars[None, :] + 30.0, 0, 255)
    return frame.astype(np.uint8)


def time_interleaved(funcs: dict[str, Callable[[], object]], repeats: int) -> dict[str, float]:
    """Median seconds per call of each function, calling them round-robin."""
    times: dict[str, list[float]] = {name: [] for name in funcs}
    for f in funcs.values():  # warm-up: imports, allocator, caches
        f()
    gc.collect()
    gc_was_enabled = gc.isenabled()
    gc.disable()
    try:
        for _ in range(repeats):
            for name, f in funcs.items():
                t0 = time.perf_counter()
                f()
                times[name].append(time.perf_counter() - t0)
    finally:
        if gc_was_enabled:
            gc.enable()
    return {name: statistics.median(ts) for name, ts in times.items()}


@dataclasses.dataclass(frozen=True)
class Row:
    """Median milliseconds per call of one measure on one target."""

    name: str
    target: str
    ours: float
    plain: float
    grad: float
    grad_pre: float


def machine_facts() -> list[str]:
    return [
        f"python {platform.python_version()} on {platform.platform()}",
        f"processor: {platform.processor() or platform.machine()}, "
        f"os.cpu_count() = {os.cpu_count()}",
        f"numpy {np.__version__}, cv2 {cv2.__version__}, "
        f"cv2.getNumThreads() = {cv2.getNumThreads()}",
    ]


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0] if __doc__ else None)
    parser.add_argument("--quick", action="store_true", help="fewer repeats (5 instead of 15)")
    parser.add_argument("--repeats", type=int, default=None, help="repeats per timing")
    args = parser.parse_args(argv)
    repeats = args.repeats or (5 if args.quick else 15)
    repeats = max(1, repeats)

    frame = synthetic_frame()
    x = (FRAME_COLS - WINDOW_SIZE) // 2
    y = (FRAME_ROWS - WINDOW_SIZE) // 2
    window: Window = (x, y, WINDOW_SIZE, WINDOW_SIZE)
    crop = frame[y : y + WINDOW_SIZE, x : x + WINDOW_SIZE]

    print("flexinspect focus-measure benchmark")
    for line in machine_facts():
        print("  " + line)
    print(
        f"  frame {FRAME_COLS} x {FRAME_ROWS} uint8; window {window} (x, y, w, h); "
        f"median of {repeats} interleaved calls"
    )
    print()

    targets: list[tuple[str, Window | None, np.ndarray]] = [
        ("frame", None, frame),
        ("window", window, crop),
    ]
    results: list[Row] = []
    for target, win, img in targets:
        dx = np.empty(img.shape, np.int16)
        dy = np.empty(img.shape, np.int16)
        for name, measure in focus.MEASURES.items():
            timings = time_interleaved(
                {
                    "ours": functools.partial(measure, frame, win),
                    "plain": functools.partial(PLAIN[name], img),
                    "grad": functools.partial(cv2.spatialGradient, img),
                    "grad_pre": functools.partial(cv2.spatialGradient, img, dx=dx, dy=dy),
                },
                repeats,
            )
            ms = {k: v * 1e3 for k, v in timings.items()}
            results.append(Row(name, target, ms["ours"], ms["plain"], ms["grad"], ms["grad_pre"]))

    header = (
        f"{'measure':<26} {'target':<7} {'ours ms':>9} {'plain ms':>9} {'ours/plain':>10} "
        f"{'ours/sG':>8} {'ours/sG(pre)':>12}"
    )
    print(header)
    print("-" * len(header))
    for r in results:
        print(
            f"{r.name:<26} {r.target:<7} {r.ours:9.3f} {r.plain:9.3f} "
            f"{r.ours / r.plain:10.2f} {r.ours / r.grad:8.2f} {r.ours / r.grad_pre:12.2f}"
        )
    print()
    print("sG = cv2.spatialGradient(img) as usually called (allocates its two int16 outputs);")
    print("sG(pre) = cv2.spatialGradient(img, dx=dx, dy=dy) into preallocated outputs.")
    for target, _, _ in targets:
        grad = statistics.median(r.grad for r in results if r.target == target)
        grad_pre = statistics.median(r.grad_pre for r in results if r.target == target)
        print(
            f"  on the {target:<6}: sG median {grad:.3f} ms, sG(pre) median {grad_pre:.3f} ms"
            f" (over the {len(focus.MEASURES)} runs above)"
        )
    print()

    def row(name: str, target: str) -> Row:
        return next(r for r in results if r.name == name and r.target == target)

    print(f"goals (on the {FRAME_COLS} x {FRAME_ROWS} frame; window lines for information):")
    for target, _, _ in targets:
        sobel = row("sobel_variance", target)
        wm = row("weighted_median_variance", target)
        checks = [
            (f"sobel_variance / {label:<8}", sobel.ours / ref, GOAL_SOBEL_VS_GRADIENT)
            for label, ref in (("sG", sobel.grad), ("sG(pre)", sobel.grad_pre))
        ]
        checks.append(
            ("weighted_median_variance / sobel_variance", wm.ours / sobel.ours, GOAL_WM_VS_SOBEL)
        )
        for label, ratio, goal in checks:
            state = verdict(ratio, goal) if target == "frame" else "(not a goal)"
            print(f"  {target:<7} {label} = {ratio:5.2f} (goal <= {goal:g}): {state}")
    return 0


def verdict(ratio: float, goal: float) -> str:
    return "met" if ratio <= goal else "NOT met"


if __name__ == "__main__":
    sys.exit(main())
