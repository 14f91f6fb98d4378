"""Benchmark of the autofocus searches on synthetic focus stacks with known truth.

Each trial renders a seeded textured image (1/f amplitude spectrum, like natural scenes)
defocused by a Gaussian blur whose sigma grows with the distance from the true focus z0,
``sigma = s0 + k |z - z0|`` (linear: a cusp at the focus) or ``sqrt(s0^2 + (k (z -
z0))^2)`` (quadrature: a smooth top); ``--blur both`` (default) runs both. It adds
Gaussian noise of 1, 2 and 5 % of full scale drawn fresh for every acquisition, and
quantizes to 8 bits. The true focus and the start are
random (the start anywhere in the travel). The depth of field (DOF) is the z range over
which sigma < 1 px. The fine step is DOF / 2 and the coarse step 2 DOF.

For each search (the paper's ``hill_climb``, our ``bracket``, and an exhaustive ``scan``
at the fine step with parabolic refinement) it prints the median and 95th percentile of
``|z* - z0|`` in fine steps, mean acquisitions, travel and reversals, the share of
results flagged focused, for all starts and for starts within 10 DOF of the focus, then
the ratios against hill_climb and whether the goals are met. It also runs a null scene
(no texture, noise only) to show how often a search wrongly claims focus.

The group section compares one ``autofocus_windows`` search for k windows with one
``bracket`` per window on the same frames: k patches of their own 1/f texture side by
side in one frame, each in focus at its own z (nearly one height: within +-0.25 DOF of
the group's z; spread: within +-2 DOF), with or without height estimates (the truth plus
Gaussian error of 1 DOF), optionally one patch without texture. It prints the grabs of
the group, of the k searches and their ratio, the errors in fine steps (against the
truth and against the window's own bracket), and the share focused.

It prints, never asserts, and exits 0. Usage::

    .venv/bin/python bench/autofocus.py            # 200 trials per setting
    .venv/bin/python bench/autofocus.py --quick    # 40 trials, 2 % noise, linear blur
    .venv/bin/python bench/autofocus.py --trials 500 --blur quadrature
    .venv/bin/python bench/autofocus.py --group-only --trials 100
"""

from __future__ import annotations

import argparse
import math
import os
import platform
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import cv2
import numpy as np

from flexinspect.vision import autofocus as af

TRAVEL = (0.0, 10.0)  # mm
DOF = 0.25  # mm: the z range over which sigma < 1 px
FINE = DOF / 2  # mm
COARSE = 2 * DOF  # mm
S0 = 0.5  # px: blur at best focus
SIZE = 128  # px
FULL_SCALE = 255.0
NOISES = (0.01, 0.02, 0.05)
NEAR_DOF = 10.0  # "starts within 10 depths of field"
SEARCH_BUDGET = 40
SEARCHES = ("hill_climb", "bracket", "scan")
#: The scan's own curve refined with a Gaussian (log-parabola) instead of a parabola:
#: computed from the same acquisitions, to show what the interpolation alone is worth.
SCAN_GAUSS = "scan+gauss"
#: For the time estimate: one acquisition (settle, expose, read) and the stage speed.
T_ACQ_S = 0.05
SPEED_MM_S = 10.0

# Goals at 2 % noise, for starts within 10 DOF.
GOAL_NOISE = 0.02
GOAL_MEDIAN = 0.10  # fine steps
GOAL_P95 = 0.25  # fine steps
GOAL_ACQ = 12.0


def blur_slope(model: str) -> float:
    """k (px per mm) such that sigma < 1 px exactly over one DOF."""
    if model == "linear":
        return 2 * (1 - S0) / DOF
    return 2 * math.sqrt(1 - S0**2) / DOF


def texture(rng: np.random.Generator, size: int) -> np.ndarray:
    """A seeded texture with a 1/f amplitude spectrum, scaled into [0.1, 0.9] * full
    scale (clipped at the 1st and 99th percentiles)."""
    white = rng.standard_normal((size, size))
    fy = np.fft.fftfreq(size)[:, None]
    fx = np.fft.rfftfreq(size)[None, :]
    f = np.hypot(fx, fy)
    f[0, 0] = 1.0
    img = np.fft.irfft2(np.fft.rfft2(white) / f, s=(size, size))
    lo, hi = np.percentile(img, [1, 99])
    return np.clip(0.1 + 0.8 * (img - lo) / (hi - lo), 0.0, 1.0) * FULL_SCALE


class DefocusScene:
    """z -> 8-bit image: the texture blurred by a Gaussian of sigma(z), plus fresh noise.

    The blur is applied in the Fourier domain (exact Gaussian, periodic borders), which
    renders any z on demand in a fraction of a millisecond at 128 x 128.
    """

    def __init__(
        self,
        image: np.ndarray,
        z0: float,
        *,
        model: str,
        noise: float,
        rng: np.random.Generator,
    ) -> None:
        self.size = image.shape[0]
        self.spectrum = np.fft.rfft2(image)
        fy = np.fft.fftfreq(self.size)[:, None]
        fx = np.fft.rfftfreq(self.size)[None, :]
        self.f2 = fx**2 + fy**2
        self.z0 = z0
        self.k = blur_slope(model)
        self.model = model
        self.noise_dn = noise * FULL_SCALE
        self.rng = rng
        self.calls = 0

    def sigma(self, z: float) -> float:
        dz = abs(z - self.z0)
        if self.model == "linear":
            return S0 + self.k * dz
        return math.hypot(S0, self.k * dz)

    def __call__(self, z: float) -> np.ndarray:
        self.calls += 1
        s = self.sigma(z)
        img = np.fft.irfft2(
            self.spectrum * np.exp(-2 * np.pi**2 * s * s * self.f2), s=(self.size, self.size)
        )
        if self.noise_dn > 0:
            img = img + self.rng.standard_normal(img.shape) * self.noise_dn
        return np.clip(np.rint(img), 0, FULL_SCALE).astype(np.uint8)


@dataclass
class Trial:
    search: str
    z0: float
    start: float
    z: float
    acquisitions: int
    travel: float
    reversals: int
    focused: bool
    confidence: float

    @property
    def error_fine(self) -> float:
        return abs(self.z - self.z0) / FINE

    @property
    def near(self) -> bool:
        return abs(self.start - self.z0) <= NEAR_DOF * DOF


def run_search(name: str, scene: Callable[[float], np.ndarray], start: float, measure: str) -> Any:
    budget = 200 if name == "scan" else SEARCH_BUDGET
    return af.autofocus(
        scene,
        search=name,
        start_mm=start,
        coarse_step_mm=COARSE,
        fine_step_mm=FINE,
        travel_mm=TRAVEL,
        max_acquisitions=budget,
        measure=measure,
    )


def run_setting(
    *,
    noise: float,
    trials: int,
    seed: int,
    model: str,
    measure: str,
    searches: Sequence[str],
    textured: bool = True,
) -> list[Trial]:
    out: list[Trial] = []
    for i in range(trials):
        rng = np.random.default_rng([seed, round(noise * 1000), i, int(textured)])
        z0 = float(rng.uniform(TRAVEL[0] + 1.0, TRAVEL[1] - 1.0))
        start = float(rng.uniform(*TRAVEL))
        image = texture(rng, SIZE) if textured else np.full((SIZE, SIZE), 0.5 * FULL_SCALE)
        for j, name in enumerate(searches):
            noise_rng = np.random.default_rng([seed, round(noise * 1000), i, int(textured), j])
            scene = DefocusScene(image, z0, model=model, noise=noise, rng=noise_rng)
            r = run_search(name, scene, start, measure)
            books = (r.acquisitions, r.travel_mm, r.reversals, r.focused, r.confidence)
            out.append(Trial(name, z0, start, r.z_mm, *books))
            if name == "scan":
                out.append(Trial(SCAN_GAUSS, z0, start, gaussian_peak(r.curve), *books))
    return out


def gaussian_peak(curve: list[tuple[float, float]]) -> float:
    """The vertex of the parabola through log F at the largest value and its neighbours."""
    pts = sorted(curve)
    i = max(range(len(pts)), key=lambda k: pts[k][1])
    if i == 0 or i == len(pts) - 1 or min(v for _, v in pts[i - 1 : i + 2]) <= 0:
        return pts[i][0]
    (za, fa), (zb, fb), (zc, fc) = pts[i - 1 : i + 2]
    return af.parabolic_peak(za, math.log(fa), zb, math.log(fb), zc, math.log(fc))


@dataclass
class Summary:
    n: int
    median: float
    p95: float
    acq: float
    acq_max: int
    travel: float
    reversals: float
    focused: float


def summarize(rows: list[Trial]) -> Summary:
    err = np.array([t.error_fine for t in rows])
    return Summary(
        n=len(rows),
        median=float(np.median(err)),
        p95=float(np.percentile(err, 95)),
        acq=float(np.mean([t.acquisitions for t in rows])),
        acq_max=int(max(t.acquisitions for t in rows)),
        travel=float(np.mean([t.travel for t in rows])),
        reversals=float(np.mean([t.reversals for t in rows])),
        focused=float(np.mean([t.focused for t in rows])),
    )


HEADER = (
    f"{'search':<11} {'n':>4} {'med err':>8} {'p95 err':>8} {'acq':>6} {'acq max':>7} "
    f"{'travel mm':>9} {'revs':>5} {'focused':>7} {'t est s':>7}"
)


def row(name: str, s: Summary) -> str:
    t = s.acq * T_ACQ_S + s.travel / SPEED_MM_S
    return (
        f"{name:<11} {s.n:>4} {s.median:>8.3f} {s.p95:>8.3f} {s.acq:>6.1f} {s.acq_max:>7} "
        f"{s.travel:>9.2f} {s.reversals:>5.1f} {s.focused:>7.0%} {t:>7.2f}"
    )


def report_setting(
    title: str, trials: list[Trial], searches: Sequence[str]
) -> dict[tuple[str, str], Summary]:
    print(f"\n== {title}")
    table: dict[tuple[str, str], Summary] = {}
    for subset, keep in (("all starts", lambda t: True), ("within 10 DOF", lambda t: t.near)):
        print(f"-- {subset} (errors in fine steps of {FINE:g} mm)")
        print(HEADER)
        for name in names(searches):
            rows = [t for t in trials if t.search == name and keep(t)]
            if not rows:
                continue
            s = summarize(rows)
            table[(name, subset)] = s
            print(row(name, s))
        base = table.get(("hill_climb", subset))
        if base is not None:
            for name in names(searches):
                other = table.get((name, subset))
                if other is None or name == "hill_climb":
                    continue
                print(
                    f"   {name}/hill_climb: acquisitions x{other.acq / base.acq:.2f}, "
                    f"travel x{other.travel / base.travel:.2f}, "
                    f"median error x{_ratio(other.median, base.median)}, "
                    f"p95 error x{_ratio(other.p95, base.p95)}"
                )
    return table


def names(searches: Sequence[str]) -> list[str]:
    out = list(searches)
    if "scan" in out:
        out.insert(out.index("scan") + 1, SCAN_GAUSS)
    return out


def _ratio(a: float, b: float) -> str:
    return f"{a / b:.2f}" if b > 0 else "inf"


def goals(table: dict[tuple[str, str], Summary], name: str, blur: str) -> None:
    near = table.get((name, "within 10 DOF"))
    hc = table.get(("hill_climb", "within 10 DOF"))
    if near is None:
        return
    print(
        f"\nGoals at {GOAL_NOISE:.0%} noise, {blur} blur, starts within {NEAR_DOF:g} DOF, "
        f"search {name}:"
    )
    checks = [
        (f"median error <= {GOAL_MEDIAN} fine step", near.median <= GOAL_MEDIAN, near.median),
        (f"p95 error <= {GOAL_P95} fine step", near.p95 <= GOAL_P95, near.p95),
        (f"mean acquisitions <= {GOAL_ACQ:g}", near.acq <= GOAL_ACQ, near.acq),
    ]
    for label, ok, value in checks:
        print(f"  [{'met' if ok else 'NOT met'}] {label}: {value:.3f}")
    if hc is not None:
        ok = near.acq < hc.acq and near.median <= hc.median and near.p95 <= hc.p95
        print(
            f"  [{'met' if ok else 'NOT met'}] fewer acquisitions than hill_climb at equal or"
            f" better accuracy: acq {near.acq:.1f} vs {hc.acq:.1f}, median {near.median:.3f}"
            f" vs {hc.median:.3f}, p95 {near.p95:.3f} vs {hc.p95:.3f}"
        )
    print(f"  (largest acquisition count within 10 DOF: {near.acq_max})")


# ------------------------------------------------------------------ group section

GROUP_PATCH = 64  # px: the side of each window
GROUP_HINT_SIGMA = DOF  # mm: the error of the height estimates


class GroupScene:
    """z -> one 8-bit frame of k patches side by side, patch i in focus at ``z0s[i]``
    (None: a patch without texture), each with fresh noise at every call."""

    def __init__(
        self,
        patches: list[np.ndarray],
        z0s: list[float],
        *,
        model: str,
        noise: float,
        rng: np.random.Generator,
    ) -> None:
        self.scenes = [
            DefocusScene(p, z0, model=model, noise=noise, rng=rng)
            for p, z0 in zip(patches, z0s, strict=True)
        ]

    def __call__(self, z: float) -> np.ndarray:
        return np.hstack([scene(z) for scene in self.scenes])

    @property
    def windows(self) -> list[tuple[int, int, int, int]]:
        return [(i * GROUP_PATCH, 0, GROUP_PATCH, GROUP_PATCH) for i in range(len(self.scenes))]


@dataclass
class GroupTrial:
    k: int
    grabs_group: int
    grabs_single: int
    err_group: list[float]  # fine steps, textured windows
    err_single: list[float]
    gap: list[float]  # |group - bracket| per textured window, fine steps
    focused_group: float
    focused_single: float
    null_focused: int  # the textureless window claimed focused (0 or 1)
    travel_group: float
    travel_single: float
    clusters: int


def group_trial(
    *,
    k: int,
    spread_dof: float,
    hints: bool,
    null: bool,
    i: int,
    seed: int,
    model: str,
    measure: str,
) -> GroupTrial:
    rng = np.random.default_rng([seed, 77, k, round(spread_dof * 100), int(hints), int(null), i])
    centre = float(rng.uniform(TRAVEL[0] + 1.0, TRAVEL[1] - 1.0))
    z0s = [centre + float(rng.uniform(-spread_dof, spread_dof)) * DOF for _ in range(k)]
    start = float(rng.uniform(*TRAVEL))
    patches = [texture(rng, GROUP_PATCH) for _ in range(k)]
    if null:
        patches[-1] = np.full((GROUP_PATCH, GROUP_PATCH), 0.5 * FULL_SCALE)
    estimates: list[float | None] | None = None
    if hints:
        estimates = [z + float(rng.normal(0, GROUP_HINT_SIGMA)) for z in z0s]
    common: dict[str, Any] = {
        "coarse_step_mm": COARSE,
        "fine_step_mm": FINE,
        "travel_mm": TRAVEL,
        "measure": measure,
    }
    scene = GroupScene(
        patches, z0s, model=model, noise=GOAL_NOISE, rng=np.random.default_rng([seed, i, 1])
    )
    g = af.autofocus_windows(
        scene,
        windows=scene.windows,
        start_mm=start,
        hints_mm=estimates,
        max_acquisitions=max(SEARCH_BUDGET, 10 * k),
        **common,
    )
    singles = []
    for j, window in enumerate(scene.windows):
        solo = GroupScene(
            patches, z0s, model=model, noise=GOAL_NOISE, rng=np.random.default_rng([seed, i, 2, j])
        )
        # A single search starts at its window's estimate when there is one.
        s0 = start if estimates is None else min(max(estimates[j] or start, TRAVEL[0]), TRAVEL[1])
        singles.append(
            af.bracket(solo, start_mm=s0, window=window, max_acquisitions=SEARCH_BUDGET, **common)
        )
    textured = range(k - 1) if null else range(k)
    return GroupTrial(
        k=k,
        grabs_group=g.grabs,
        grabs_single=sum(r.acquisitions for r in singles),
        err_group=[abs(g.results[j].z_mm - z0s[j]) / FINE for j in textured],
        err_single=[abs(singles[j].z_mm - z0s[j]) / FINE for j in textured],
        gap=[abs(g.results[j].z_mm - singles[j].z_mm) / FINE for j in textured],
        focused_group=float(np.mean([g.results[j].focused for j in textured])),
        focused_single=float(np.mean([singles[j].focused for j in textured])),
        null_focused=int(null and g.results[-1].focused),
        travel_group=g.travel_mm,
        travel_single=sum(r.travel_mm for r in singles),
        clusters=len(g.clusters()),
    )


GROUP_HEADER = (
    f"{'k':>2} {'spread':>6} {'hints':>5} {'null':>4} {'n':>4} {'grabs':>6} {'max':>4} "
    f"{'k brk':>6} {'ratio':>6} {'med g':>6} {'p95 g':>6} {'med b':>6} {'p95 b':>6} "
    f"{'g-b p95':>7} {'foc g':>6} {'foc b':>6} {'travel':>7} {'clust':>5}"
)


def group_section(*, trials: int, seed: int, model: str, measure: str) -> None:
    """The group search against one bracket per window (see the module docstring)."""
    print(
        f"\n== group search (autofocus_windows) vs one bracket per window: {model} blur, "
        f"{GOAL_NOISE:.0%} noise, {GROUP_PATCH} px windows side by side, start uniform over"
        f" the travel, {trials} trials per row"
    )
    print(
        "   grabs = frames of the group search (mean), k brk = acquisitions of the k"
        " brackets (mean), ratio = median over trials of grabs / k brk; errors |z* - z0| in"
        " fine steps (g group, b bracket; med/p95 over windows); g-b = |group - bracket|;"
        " travel = group / k brackets (mean mm); clust = mean clusters at 0.9"
    )
    print(GROUP_HEADER)
    settings = [
        (1, 0.25, False, False),
        (4, 0.25, False, False),
        (8, 0.25, False, False),
        (8, 0.25, True, False),
        (4, 2.0, False, False),
        (4, 2.0, True, False),
        (4, 0.25, False, True),
        (4, 0.25, True, True),
    ]
    for k, spread, hints, null in settings:
        rows = [
            group_trial(
                k=k,
                spread_dof=spread,
                hints=hints,
                null=null,
                i=i,
                seed=seed,
                model=model,
                measure=measure,
            )
            for i in range(trials)
        ]
        eg = np.concatenate([r.err_group for r in rows])
        eb = np.concatenate([r.err_single for r in rows])
        gap = np.concatenate([r.gap for r in rows])
        ratio = float(np.median([r.grabs_group / r.grabs_single for r in rows]))
        tg = float(np.mean([r.travel_group for r in rows]))
        ts = float(np.mean([r.travel_single for r in rows]))
        print(
            f"{k:>2} {spread:>5g}D {'yes' if hints else 'no':>5} {'yes' if null else 'no':>4} "
            f"{len(rows):>4} {np.mean([r.grabs_group for r in rows]):>6.1f} "
            f"{max(r.grabs_group for r in rows):>4} "
            f"{np.mean([r.grabs_single for r in rows]):>6.1f} {ratio:>6.2f} "
            f"{np.median(eg):>6.3f} {np.percentile(eg, 95):>6.3f} "
            f"{np.median(eb):>6.3f} {np.percentile(eb, 95):>6.3f} "
            f"{np.percentile(gap, 95):>7.3f} "
            f"{np.mean([r.focused_group for r in rows]):>6.0%} "
            f"{np.mean([r.focused_single for r in rows]):>6.0%} "
            f"{tg / ts:>7.2f} {np.mean([r.clusters for r in rows]):>5.1f}"
        )
        if null:
            wrong = sum(r.null_focused for r in rows)
            print(f"   the textureless window was claimed focused in {wrong} of {len(rows)}")


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--trials", type=int, default=200, help="trials per setting")
    parser.add_argument(
        "--quick", action="store_true", help="40 trials, 2 %% noise, linear blur only"
    )
    parser.add_argument("--seed", type=int, default=2002)
    parser.add_argument("--blur", choices=("linear", "quadrature", "both"), default="both")
    parser.add_argument("--measure", default="sobel_variance")
    parser.add_argument(
        "--searches", default=",".join(SEARCHES), help="comma-separated search names"
    )
    parser.add_argument(
        "--group-only", action="store_true", help="only the group section (autofocus_windows)"
    )
    args = parser.parse_args(argv)
    trials = 40 if args.quick else args.trials
    noises = (GOAL_NOISE,) if args.quick else NOISES
    blurs = ["linear", "quadrature"] if args.blur == "both" else [args.blur]
    if args.quick:
        blurs = blurs[:1]
    searches = [s.strip() for s in args.searches.split(",") if s.strip()]

    print("flexinspect autofocus benchmark")
    print(
        f"machine: {os.cpu_count()} cpus, {platform.platform()}, python "
        f"{platform.python_version()}, numpy {np.__version__}, opencv {cv2.__version__}"
    )
    print(
        f"scene: {SIZE}x{SIZE} px 1/f texture, 8-bit, blur sigma = {S0} px + k |z - z0| "
        f"(linear) or hypot({S0} px, k (z - z0)) (quadrature), k such that DOF (sigma < 1 px)"
        f" = {DOF} mm; travel {TRAVEL} mm; true focus uniform in "
        f"[{TRAVEL[0] + 1}, {TRAVEL[1] - 1}] mm; start uniform over the travel"
    )
    print(
        f"search: coarse {COARSE} mm, fine {FINE} mm, budget {SEARCH_BUDGET} (scan 200), "
        f"measure {args.measure}, default search {af.DEFAULT_SEARCH!r}; "
        f"{trials} trials per setting, seed {args.seed}"
    )
    print(
        f"errors |z* - z0| in fine steps; 't est' = acquisitions x {T_ACQ_S} s + travel / "
        f"{SPEED_MM_S:g} mm/s; {SCAN_GAUSS} = the scan's acquisitions, Gaussian refinement"
    )
    t_start = time.perf_counter()
    if args.group_only:
        group_section(trials=trials, seed=args.seed, model=blurs[0], measure=args.measure)
        print(f"\ntotal runtime {time.perf_counter() - t_start:.1f} s")
        return 0
    tables: dict[tuple[str, float], dict[tuple[str, str], Summary]] = {}
    for blur in blurs:
        for noise in noises:
            t0 = time.perf_counter()
            rows = run_setting(
                noise=noise,
                trials=trials,
                seed=args.seed,
                model=blur,
                measure=args.measure,
                searches=searches,
            )
            title = (
                f"{blur} blur (k = {blur_slope(blur):.3g} px/mm), noise {noise:.0%} of full "
                f"scale ({time.perf_counter() - t0:.1f} s)"
            )
            tables[(blur, noise)] = report_setting(title, rows, searches)

    null_trials = max(20, trials // 4)
    null = run_setting(
        noise=GOAL_NOISE,
        trials=null_trials,
        seed=args.seed,
        model=blurs[0],
        measure=args.measure,
        searches=[s for s in searches if s != "scan"],
        textured=False,
    )
    print(f"\n== null scene: no texture, {GOAL_NOISE:.0%} noise, {null_trials} trials")
    for name in searches:
        rows = [t for t in null if t.search == name]
        if rows:
            rate = np.mean([t.focused for t in rows])
            conf = np.median([t.confidence for t in rows])
            print(
                f"   {name:<11} wrongly focused {rate:.0%}, median confidence {conf:.3f}, "
                f"mean acquisitions {np.mean([t.acquisitions for t in rows]):.1f}"
            )

    for blur in blurs:
        table = tables.get((blur, GOAL_NOISE))
        if table is not None:
            for name in searches:
                if name not in ("hill_climb", "scan"):
                    goals(table, name, blur)
    group_section(trials=max(20, trials // 4), seed=args.seed, model=blurs[0], measure=args.measure)
    print(f"\ntotal runtime {time.perf_counter() - t_start:.1f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
