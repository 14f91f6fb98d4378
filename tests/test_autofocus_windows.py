"""Tests of the group search (autofocus_windows), relative_sharpness and group_by_focus.

Synthetic frames with known truth: k patches of seeded textures side by side, patch i
blurred at sigma = s0 + k |z - z0_i| (the ``blurred`` scene of test_autofocus), and
analytic curves written directly into FocusResults for the clustering.
"""

from __future__ import annotations

import itertools
import json
import math
import re
from collections.abc import Callable, Sequence

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from flexinspect.vision import autofocus as af
from flexinspect.vision.autofocus import (
    FocusResult,
    GroupFocus,
    autofocus_windows,
    group_by_focus,
    relative_sharpness,
    sharpness_interval,
)
from tests.test_autofocus import COARSE, FINE, TRAVEL, FakeCamera, FakeStage, blurred

PROPS = settings(deadline=None, max_examples=40)
SIDE = 40  # px: each patch
TEXTURES = [np.random.default_rng(100 + i).uniform(0, 255, (SIDE, SIDE)) for i in range(8)]
FLAT = np.full((SIDE, SIDE), 128.0)


def patches(
    z0s: Sequence[float | None], *, noise: Callable[[], np.ndarray] | None = None
) -> Callable[[float], np.ndarray]:
    """z -> the patches side by side; patch i is sharpest at z0s[i] (None: uniform grey,
    or ``noise()`` when given: a window without texture)."""
    makers: list[Callable[[float], np.ndarray]] = []
    for i, z0 in enumerate(z0s):
        if z0 is None:
            makers.append(lambda z: FLAT if noise is None else noise())
        else:
            makers.append(blurred(z0, texture=TEXTURES[i]))
    return lambda z: np.hstack([m(z) for m in makers])


def windows(k: int) -> list[tuple[int, int, int, int]]:
    return [(SIDE * i, 0, SIDE, SIDE) for i in range(k)]


def group(source: object, k: int, **kw: object) -> GroupFocus:
    params: dict[str, object] = {
        "coarse_step_mm": COARSE,
        "fine_step_mm": FINE,
        "travel_mm": TRAVEL,
        "windows": windows(k),
    }
    params.update(kw)
    return autofocus_windows(source, **params)  # type: ignore[arg-type]


def single(source: object, window: tuple[int, int, int, int], **kw: object) -> FocusResult:
    return af.bracket(
        source,
        coarse_step_mm=COARSE,
        fine_step_mm=FINE,
        travel_mm=TRAVEL,
        window=window,
        **kw,  # type: ignore[arg-type]
    )


# ------------------------------------------------------------------------ accuracy


@given(
    centre=st.floats(-2.0, 2.0),
    offsets=st.lists(st.floats(-0.4, 0.4), min_size=1, max_size=5),
    start=st.floats(*TRAVEL),
    hinted=st.booleans(),
    hint_error=st.floats(-0.3, 0.3),
)
@PROPS
def test_each_window_is_found_as_its_own_bracket_finds_it(
    centre: float, offsets: list[float], start: float, hinted: bool, hint_error: float
) -> None:
    z0s = [centre + o for o in offsets]
    k = len(z0s)
    hints = [z + hint_error for z in z0s] if hinted else None
    g = group(patches(z0s), k, start_mm=start, hints_mm=hints)
    assert len(g.results) == k
    for i, r in enumerate(g.results):
        assert r.focused, (i, r.reason)
        assert abs(r.z_mm - z0s[i]) <= 0.25 * FINE
        alone = single(patches(z0s), windows(k)[i], start_mm=start)
        assert alone.focused
        assert abs(r.z_mm - alone.z_mm) <= 0.4 * FINE
        assert r.search == "group" and r.bracketed and r.reason is None
        assert r.params["window"] == list(windows(k)[i])
    assert g.grabs <= 40


def test_far_apart_windows_are_each_found() -> None:
    z0s = [-2.0, 0.3, 2.2]
    g = group(patches(z0s), 3, start_mm=0.0)
    for z0, r in zip(z0s, g.results, strict=True):
        assert r.focused and abs(r.z_mm - z0) <= 0.25 * FINE


# ----------------------------------------------------------------------- the cost


@pytest.mark.parametrize("hinted", [False, True])
def test_k_windows_at_one_height_cost_about_one_search(hinted: bool) -> None:
    rng = np.random.default_rng(5)
    z0s = [float(1.1 + rng.uniform(-0.03, 0.03)) for _ in range(6)]
    hints = [z + 0.1 for z in z0s] if hinted else None
    g = group(patches(z0s), 6, start_mm=-1.5, hints_mm=hints)
    singles = [single(patches(z0s), w, start_mm=-1.5) for w in windows(6)]
    k_searches = sum(r.acquisitions for r in singles)
    assert all(r.focused for r in g.results)
    assert g.grabs <= max(r.acquisitions for r in singles) + 4
    assert 3 * g.grabs <= k_searches  # six windows for less than two searches
    assert all(r.acquisitions == g.grabs for r in g.results)


def test_hints_save_grabs_for_a_group_far_from_the_start() -> None:
    z0s = [2.0, 2.05, 1.95]
    blind = group(patches(z0s), 3, start_mm=-2.8)
    hinted = group(patches(z0s), 3, start_mm=-2.8, hints_mm=[2.1, 1.9, None])
    assert all(r.focused for r in (*blind.results, *hinted.results))
    assert hinted.grabs < blind.grabs
    assert hinted.z_samples[0] >= 1.0  # it went to the estimates first


# ---------------------------------------------------------- books: one grab a sample


@given(
    z0s=st.lists(st.floats(-4.0, 4.0), min_size=1, max_size=4),
    start=st.floats(-1.0, 1.5),
    approach=st.sampled_from([1, -1]),
    budget=st.integers(3, 40),
    backlash=st.none() | st.floats(0.0, 1.0),
)
@PROPS
def test_one_grab_per_sample_within_travel_and_budget(
    z0s: list[float], start: float, approach: int, budget: int, backlash: float | None
) -> None:
    travel = (-1.0, 1.5)
    stage = FakeStage(travel=travel, z=start)  # raises if asked to leave its travel
    camera = FakeCamera(stage, patches(z0s))
    g = autofocus_windows(
        stage,
        camera,
        windows=windows(len(z0s)),
        coarse_step_mm=COARSE,
        fine_step_mm=FINE,
        max_acquisitions=budget,
        approach=approach,
        backlash_mm=backlash,
    )
    assert camera.grabs == g.grabs == len(g.z_samples) <= budget
    assert len(set(g.z_samples)) == len(g.z_samples)  # no z grabbed twice
    for r in g.results:
        assert r.acquisitions == g.grabs
        assert [z for z, _ in r.curve] == list(g.z_samples)  # every frame, in order
        assert r.travel_mm == g.travel_mm and r.reversals == g.reversals
        assert travel[0] <= r.z_mm <= travel[1]
        if r.reason is not None and "acquisition budget exhausted" in r.reason:
            assert not r.focused and g.grabs == budget
    assert all(travel[0] <= z <= travel[1] for z in stage.moves)
    assert stage.z_mm == g.z_samples[-1]  # the stage is left at the last sample
    # Travel and reversals count every move (backlash moves too).
    path = [start, *stage.moves]
    steps = [b - a for a, b in itertools.pairwise(path) if abs(b - a) > 1e-9]
    assert g.travel_mm == pytest.approx(sum(abs(s) for s in steps))
    assert g.reversals == sum(a != b for a, b in itertools.pairwise([s > 0 for s in steps]))


@pytest.mark.parametrize("approach", [1, -1])
def test_fine_samples_are_taken_moving_in_the_approach_direction(approach: int) -> None:
    z0s = [0.52, 0.61, 0.47]
    stage = FakeStage(z=-2.0)
    camera = FakeCamera(stage, patches(z0s))
    g = autofocus_windows(
        stage,
        camera,
        windows=windows(3),
        coarse_step_mm=COARSE,
        fine_step_mm=FINE,
        approach=approach,
    )
    assert all(r.focused for r in g.results)
    # The samples within a fine step of a result were all reached moving in `approach`.
    path = [-2.0, *stage.moves]
    arrivals = {b: b - a for a, b in itertools.pairwise(path) if abs(b - a) > 1e-9}
    near = [z for z in g.z_samples if min(abs(z - r.z_mm) for r in g.results) <= FINE]
    assert len(near) >= 3
    assert all(arrivals[z] * approach > 0 for z in near)


class MicronStage(FakeStage):
    """A stage that stops 1 um short of the target, moving up or down (and says so)."""

    def move_z(self, z_mm: float) -> float:
        super().move_z(z_mm)
        self.z_mm = round(z_mm - 0.0006, 3)
        return self.z_mm


def test_a_stage_that_rounds_its_positions() -> None:
    z0s = [0.73, 0.81, -0.4]
    stage = MicronStage(z=-2.0)
    camera = FakeCamera(stage, patches(z0s))
    g = autofocus_windows(
        stage, camera, windows=windows(3), coarse_step_mm=COARSE, fine_step_mm=FINE
    )
    ideal = group(patches(z0s), 3, start_mm=-2.0)
    assert camera.grabs == g.grabs == ideal.grabs
    for z0, r, r_ideal in zip(z0s, g.results, ideal.results, strict=True):
        assert r.focused and r.bracketed, r.reason
        assert abs(r.z_mm - z0) <= 0.25 * FINE
        assert abs(r.z_mm - r_ideal.z_mm) <= 0.01


# ----------------------------------------------------- windows that cannot be focused


@pytest.mark.parametrize("hinted", [False, True])
def test_flat_and_noise_windows_are_not_focused(hinted: bool) -> None:
    rng = np.random.default_rng(11)
    flat = patches([0.8, None])
    noisy = patches([0.8, None], noise=lambda: rng.normal(128, 5, (SIDE, SIDE)))
    hints = [0.8, 0.8] if hinted else None
    for source, reason in ((flat, "flat focus curve"), (noisy, "peak not significant")):
        g = group(source, 2, start_mm=-1.0, hints_mm=hints)
        textured, blank = g.results
        assert textured.focused and abs(textured.z_mm - 0.8) <= 0.25 * FINE
        assert not blank.focused
        assert blank.reason is not None
        assert blank.reason.startswith(reason) or "travel limit" in blank.reason
        if hinted:
            # The estimate bounds the walk for the blank window: it does not drag the
            # group to the travel limits.
            assert TRAVEL[0] < min(g.z_samples) and max(g.z_samples) < TRAVEL[1]


@pytest.mark.parametrize("stage_kind", ["function", "micron stage"])
def test_peak_beyond_the_travel_is_at_the_limit(stage_kind: str) -> None:
    source: object = patches([3.6, 1.0])
    if stage_kind == "micron stage":
        stage = MicronStage(z=0.0)
        source = (stage, FakeCamera(stage, patches([3.6, 1.0])))
    g = group(source, 2, start_mm=0.0, max_acquisitions=60)
    beyond, inside = g.results
    assert not beyond.focused
    assert beyond.reason is not None and beyond.reason.startswith("peak at travel limit")
    assert beyond.z_mm == pytest.approx(TRAVEL[1], abs=0.002)
    assert inside.focused and abs(inside.z_mm - 1.0) <= 0.25 * FINE


def test_budget_exhausted_marks_only_the_unfinished_windows() -> None:
    source = patches([-1.0, 1.0])
    full = group(source, 2, start_mm=-1.0)
    assert all(r.focused for r in full.results)
    # The fine sweep (moving up) finishes the lower window first: a budget that ends
    # right after its fine neighbours leaves the upper one unfinished.
    near = full.results[0]
    lower = max(i for i, z in enumerate(full.z_samples) if abs(z - near.z_mm) <= 1.05 * FINE)
    budget = lower + 1
    assert budget < full.grabs
    g = group(source, 2, start_mm=-1.0, max_acquisitions=budget)
    assert g.grabs == budget and g.z_samples == full.z_samples[:budget]
    done, cut = g.results
    assert done.focused and done.z_mm == near.z_mm
    assert cut.reason == f"acquisition budget exhausted ({budget} of {budget})"
    assert not cut.focused
    assert cut.z_mm == max(cut.curve, key=lambda p: p[1])[0]  # the best seen


# -------------------------------------------------------------- results and checks


def test_results_are_json_ready() -> None:
    g = group(patches([0.2, 0.3]), 2, hints_mm=[0.25, None])
    d = json.loads(json.dumps(g.to_dict()))
    assert d["search"] == "group" and d["grabs"] == g.grabs
    assert d["z_samples"] == list(g.z_samples)
    assert d["params"]["windows"] == [list(w) for w in windows(2)]
    assert d["params"]["hints_mm"] == [0.25, None]
    assert [r["params"]["hint_mm"] for r in d["results"]] == [0.25, None]
    assert len(d["results"]) == 2 and d["results"][0]["acquisitions"] == g.grabs
    with pytest.raises(AttributeError):
        g.grabs = 0  # type: ignore[misc]


def test_single_window_group_agrees_with_bracket_under_noise() -> None:
    rng = np.random.default_rng(2)
    base = blurred(-0.7, texture=np.random.default_rng(9).uniform(0, 255, (96, 96)))

    def noisy(z: float) -> np.ndarray:
        return np.clip(base(z) + rng.normal(0, 4, (96, 96)), 0, 255)

    g = autofocus_windows(
        noisy,
        windows=[(0, 0, 96, 96)],
        start_mm=1.0,
        coarse_step_mm=COARSE,
        fine_step_mm=FINE,
        travel_mm=TRAVEL,
    )
    b = af.bracket(noisy, start_mm=1.0, coarse_step_mm=COARSE, fine_step_mm=FINE, travel_mm=TRAVEL)
    (r,) = g.results
    assert r.focused and b.focused
    assert abs(r.z_mm - b.z_mm) <= 0.5 * FINE and abs(r.z_mm + 0.7) <= 0.5 * FINE
    assert r.snr is not None and r.snr >= af.DEFAULT_MIN_SNR


@pytest.mark.parametrize(
    ("kw", "message"),
    [
        ({"windows": []}, "windows: expected a non-empty sequence of (x, y, w, h) (got [])"),
        (
            {"windows": [(0, 0, 4, 4), (0, 0, 0, 4)]},
            "windows[1]: expected x, y >= 0 and w, h > 0 (got (0, 0, 0, 4))",
        ),
        ({"windows": [(0, 0, 4)]}, "windows[0]: expected (x, y, w, h) (got (0, 0, 4))"),
        ({"hints_mm": [0.1]}, "hints_mm: expected one per window (2), got 1"),
        ({"hints_mm": [0.1, math.nan]}, "hints_mm[1]: must be finite (got nan)"),
        ({"hint_tolerance_mm": -1.0}, "hint_tolerance_mm: must be >= 0 (got -1.0)"),
        ({"fine_step_mm": 0.6}, "fine_step_mm: must be <= coarse_step_mm 0.5 (got 0.6)"),
        ({"max_acquisitions": 2}, "max_acquisitions: must be an integer >= 3 (got 2)"),
    ],
)
def test_arguments_are_validated_first(kw: dict[str, object], message: str) -> None:
    calls: list[float] = []

    def image_at(z: float) -> np.ndarray:
        calls.append(z)
        return patches([0.0, 0.0])(z)

    with pytest.raises(ValueError, match=f"^{re.escape(message)}$"):
        group(image_at, 2, **kw)
    assert calls == []


# -------------------------------------------------------------- relative sharpness


def result_of(curve: list[tuple[float, float]], *, focused: bool = True) -> FocusResult:
    """A FocusResult with this curve (what relative_sharpness and group_by_focus read)."""
    best = max(curve, key=lambda p: p[1])
    return FocusResult(
        z_mm=best[0],
        measure="analytic",
        search="group",
        acquisitions=len(curve),
        curve=curve,
        travel_mm=0.0,
        reversals=0,
        confidence=1.0,
        focused=focused,
        reason=None if focused else "peak not significant",
        peak_value=best[1],
    )


def lorentz_curve(z0: float, width: float, zs: Sequence[float]) -> list[tuple[float, float]]:
    return [(float(z), 1.0 / (1.0 + ((z - z0) / width) ** 2)) for z in zs]


LATTICE = [round(-3.0 + 0.1 * i, 10) for i in range(61)]


def test_relative_sharpness_is_one_at_the_result_and_falls_away() -> None:
    g = group(patches([0.43, 0.5]), 2, start_mm=-1.0)
    for r in g.results:
        assert relative_sharpness(r, r.z_mm) == 1.0
        zs = sorted(z for z, _ in r.curve)
        assert relative_sharpness(r, zs[0] - 0.01) == 0.0  # outside what was measured
        right = [relative_sharpness(r, r.z_mm + d) for d in np.linspace(0, 0.3, 31)]
        left = [relative_sharpness(r, r.z_mm - d) for d in np.linspace(0, 0.3, 31)]
        for side in (left, right):
            assert all(0.0 <= v <= 1.0 for v in side)
            assert all(b <= a + 1e-12 for a, b in itertools.pairwise(side))
    assert g.relative_sharpness(1, g.results[1].z_mm) == 1.0


@given(z0=st.floats(-2.0, 2.0), width=st.floats(0.15, 1.0), dz=st.floats(-0.15, 0.15))
@PROPS
def test_relative_sharpness_follows_a_gaussian_curve_near_its_peak(
    z0: float, width: float, dz: float
) -> None:
    # A Gaussian curve sampled on the lattice: the log-parabola model is exact.
    curve = [(z, math.exp(-0.5 * ((z - z0) / width) ** 2)) for z in LATTICE]
    r = result_of(curve)
    z = z0 + dz
    best = max(curve, key=lambda p: p[1])[0]
    if abs(z - best) <= 0.1:
        assert relative_sharpness(r, z) == pytest.approx(
            math.exp(-0.5 * (dz / width) ** 2), rel=1e-6
        )


@given(
    z0=st.floats(-2.0, 2.0),
    width=st.floats(0.05, 1.0),
    level=st.floats(0.3, 1.0),
)
@PROPS
def test_sharpness_interval_ends_where_the_sharpness_crosses(
    z0: float, width: float, level: float
) -> None:
    r = result_of(lorentz_curve(z0, width, LATTICE))
    lo, hi = sharpness_interval(r, level)
    assert lo <= hi
    for z in np.linspace(lo, hi, 25):
        assert relative_sharpness(r, float(z)) >= level
    for z, inside in ((lo, hi), (hi, lo)):
        outward = z + (1e-6 if z > inside else -1e-6)
        if LATTICE[0] < outward < LATTICE[-1]:
            assert relative_sharpness(r, outward) < level


# --------------------------------------------------------------- group_by_focus


def check_clusters(results: list[FocusResult], level: float) -> list[tuple[float, list[int]]]:
    clusters = group_by_focus(results, min_relative=level)
    members = sorted(i for _, ms in clusters for i in ms)
    assert members == list(range(len(results)))  # every window in exactly one cluster
    assert [z for z, _ in clusters] == sorted(z for z, _ in clusters)
    for z, ms in clusters:
        assert ms == sorted(ms)
        for i in ms:
            if results[i].focused:
                assert relative_sharpness(results[i], z) >= level
            else:
                assert ms == [i] and z == results[i].z_mm
    return clusters


def max_disjoint(intervals: list[tuple[float, float]]) -> int:
    """The most intervals no two of which share a point (brute force)."""
    for size in range(len(intervals), 0, -1):
        for subset in itertools.combinations(intervals, size):
            if all(a[1] < b[0] or b[1] < a[0] for a, b in itertools.combinations(subset, 2)):
                return size
    return 0


@given(
    peaks=st.lists(
        st.tuples(st.floats(-2.0, 2.0), st.floats(0.05, 0.6), st.booleans()),
        min_size=1,
        max_size=7,
    ),
    level=st.floats(0.5, 0.99),
)
@PROPS
def test_group_by_focus_invariants_and_minimality(
    peaks: list[tuple[float, float, bool]], level: float
) -> None:
    results = [result_of(lorentz_curve(z0, w, LATTICE), focused=f) for z0, w, f in peaks]
    clusters = check_clusters(results, level)
    focused = [i for i, r in enumerate(results) if r.focused]
    # Fewest clusters: as many as the most windows that pairwise cannot share a z.
    intervals = [sharpness_interval(results[i], level) for i in focused]
    n_focused_clusters = sum(1 for _, ms in clusters if results[ms[0]].focused)
    assert n_focused_clusters == max_disjoint(intervals)
    # Each z maximises its least member's sharpness (checked on a fine grid).
    for z, ms in clusters:
        if not results[ms[0]].focused:
            continue
        lo = max(sharpness_interval(results[i], level)[0] for i in ms)
        hi = min(sharpness_interval(results[i], level)[1] for i in ms)
        worst = min(relative_sharpness(results[i], z) for i in ms)
        for g in np.linspace(lo, hi, 101):
            assert worst >= min(relative_sharpness(results[i], float(g)) for i in ms) - 1e-6


def test_group_by_focus_on_an_interval_example() -> None:
    # Peaks at 0, 0.2, 0.35 and 0.55 mm of one width: at 0.9 each keeps its bar within
    # about 0.117 mm of its peak, so 0 and 0.2 can share a z, and 0.35 and 0.55, but the
    # windows at 0 and 0.35 cannot: two clusters are the fewest.
    width = 0.35
    results = [result_of(lorentz_curve(z0, width, LATTICE)) for z0 in (0.0, 0.2, 0.35, 0.55)]
    spans = [sharpness_interval(r, 0.9) for r in results]
    assert spans[0][1] < spans[2][0] and spans[1][1] < spans[3][0]
    clusters = check_clusters(results, 0.9)
    assert [ms for _, ms in clusters] == [[0, 1], [2, 3]]
    assert clusters[0][0] == pytest.approx(0.1, abs=1e-6)  # halfway: both at one level
    assert relative_sharpness(results[0], clusters[0][0]) == pytest.approx(
        1 / (1 + (0.1 / width) ** 2), abs=1e-6
    )
    assert clusters[1][0] == pytest.approx(0.45, abs=0.01)
    # A lower bar puts everything within reach of one z.
    assert [ms for _, ms in check_clusters(results, 0.4)] == [[0, 1, 2, 3]]


def test_group_by_focus_of_a_group_search() -> None:
    g = group(patches([0.4, 0.42, 1.6, None]), 4, start_mm=-1.0)
    clusters = g.clusters(min_relative=0.9)
    check_clusters(list(g.results), 0.9)
    assert [ms for _, ms in clusters if 3 not in ms] == [[0, 1], [2]]
    assert [3] in [ms for _, ms in clusters]  # the flat window alone
    with pytest.raises(ValueError, match=re.escape("min_relative: must be in (0, 1] (got 0)")):
        group_by_focus(g.results, min_relative=0)
