"""Tests of flexinspect.vision.autofocus: the searches, the probe and the peak estimate.

Synthetic focus curves with known truth: a seeded texture blurred with cv2.GaussianBlur
at sigma = k |z - z0| + s0, and analytic curves through a 1 x 1 "image" that carries z,
measured by a callable.
"""

from __future__ import annotations

import ast
import doctest
import itertools
import json
import math
import re
from collections.abc import Callable
from pathlib import Path

import cv2
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from flexinspect.vision import autofocus as af
from flexinspect.vision.autofocus import FocusProbe, FocusResult, autofocus, parabolic_peak
from flexinspect.vision.focus import sobel_variance

TRAVEL = (-3.0, 3.0)
COARSE = 0.5
FINE = 0.1
SEARCHES = ("hill_climb", "bracket")
PROPS = settings(deadline=None, max_examples=60)

TEXTURE = np.random.default_rng(12345).uniform(0, 255, (40, 40))


def blurred(
    z0: float, *, k: float = 2.0, s0: float = 0.4, texture: np.ndarray = TEXTURE
) -> Callable[[float], np.ndarray]:
    """z -> the texture blurred at sigma = s0 + k |z - z0| (sharpest at z0)."""

    def image_at(z: float) -> np.ndarray:
        return cv2.GaussianBlur(texture, (0, 0), s0 + k * abs(z - z0))

    return image_at


def carrier(z: float) -> np.ndarray:
    """A 1 x 1 "image" holding z, for analytic curves measured by a callable."""
    return np.array([[z]], dtype=float)


def analytic(curve: Callable[[float], float]) -> Callable[[np.ndarray], float]:
    def measure(image: np.ndarray) -> float:
        return curve(float(image[0, 0]))

    return measure


class OutOfTravel(Exception):
    """The fake stage was asked to leave its travel (the probe must refuse first)."""


class FakeStage:
    """A z stage that records every move and raises if asked to leave its travel."""

    def __init__(self, travel: tuple[float, float] = TRAVEL, z: float = 0.0) -> None:
        self.travel_mm = travel
        self.z_mm = z
        self.moves: list[float] = []

    def move_z(self, z_mm: float) -> float:
        lo, hi = self.travel_mm
        if not lo <= z_mm <= hi:
            raise OutOfTravel(f"asked for z = {z_mm} outside {self.travel_mm}")
        self.moves.append(z_mm)
        self.z_mm = z_mm
        return z_mm


class FakeCamera:
    """Grabs image_at(stage.z_mm) and counts the grabs."""

    def __init__(self, stage: FakeStage, image_at: Callable[[float], np.ndarray]) -> None:
        self.stage = stage
        self.image_at = image_at
        self.grabs = 0

    def grab(self) -> np.ndarray:
        self.grabs += 1
        return self.image_at(self.stage.z_mm)


def run(search: str, source: object, **kw: object) -> FocusResult:
    params: dict[str, object] = {
        "coarse_step_mm": COARSE,
        "fine_step_mm": FINE,
        "travel_mm": TRAVEL,
    }
    params.update(kw)
    return autofocus(source, search=search, **params)


z_inside = st.floats(-2.0, 2.0)
z_travel = st.floats(*TRAVEL)
search_names = st.sampled_from(SEARCHES)


# ------------------------------------------------------------------- parabolic_peak


@given(
    z=st.floats(-100, 100),
    dz=st.floats(1e-3, 10),
    f=st.floats(-1e3, 1e3),
    drop=st.floats(1e-3, 1e3),
)
@PROPS
def test_parabolic_peak_of_a_symmetric_triple_is_the_middle(
    z: float, dz: float, f: float, drop: float
) -> None:
    assert parabolic_peak(z - dz, f - drop, z, f, z + dz, f - drop) == pytest.approx(
        z, abs=1e-9 * (1 + abs(z))
    )


@given(
    vertex=st.floats(-10, 10),
    curvature=st.floats(1e-2, 1e2),
    top=st.floats(-1e3, 1e3),
    left=st.floats(0.05, 5),
    right=st.floats(0.05, 5),
    where=st.floats(0, 1),
)
@PROPS
def test_parabolic_peak_is_exact_for_any_parabola(
    vertex: float, curvature: float, top: float, left: float, right: float, where: float
) -> None:
    # Three points (unequally spaced) with the vertex anywhere between the outer two.
    za = vertex - where * (left + right)
    zb, zc = za + left, za + left + right

    def f(z: float) -> float:
        return top - curvature * (z - vertex) ** 2

    got = parabolic_peak(za, f(za), zb, f(zb), zc, f(zc))
    assert got == pytest.approx(vertex, abs=1e-6 * (1 + abs(vertex)))


@given(
    zs=st.lists(st.floats(-1e3, 1e3), min_size=3, max_size=3, unique=True),
    fs=st.lists(st.floats(-1e6, 1e6), min_size=3, max_size=3),
)
@PROPS
def test_parabolic_peak_stays_within_the_outer_points(zs: list[float], fs: list[float]) -> None:
    got = parabolic_peak(zs[0], fs[0], zs[1], fs[1], zs[2], fs[2])
    assert min(zs) <= got <= max(zs)
    # The order in which the neighbours are given does not matter.
    assert parabolic_peak(zs[2], fs[2], zs[1], fs[1], zs[0], fs[0]) == got


@given(
    z=st.floats(-10, 10),
    dz=st.floats(0.01, 2) | st.floats(-2, -0.01),
    f=st.floats(1, 100),
    db=st.floats(0, 50),
    df=st.floats(0.01, 50),
)
@PROPS
def test_parabolic_peak_matches_eq16_with_the_vertex_sign(
    z: float, dz: float, f: float, db: float, df: float
) -> None:
    # z_{T-1} = z - dz (the side the search came from), z_{T+1} = z + dz.
    got = parabolic_peak(z - dz, f - db, z, f, z + dz, f - df)
    expected = z + dz / 2 * (db - df) / (db + df)
    assert got == pytest.approx(expected, abs=1e-9 * (1 + abs(z)))
    # It moves toward the higher neighbour, by at most half a step.
    if db > df:  # the forward neighbour z + dz is higher
        assert (got - z) * dz >= 0
    assert abs(got - z) <= abs(dz) / 2 + 1e-12


def test_parabolic_peak_without_a_maximum_returns_the_best_point() -> None:
    assert parabolic_peak(0.0, 1.0, 1.0, 2.0, 2.0, 3.0) == 2.0  # rising: not bracketed
    assert parabolic_peak(0.0, 3.0, 1.0, 1.0, 2.0, 2.0) == 0.0  # a valley
    assert parabolic_peak(0.0, 1.0, 1.0, 1.0, 2.0, 1.0) == 1.0  # flat
    assert parabolic_peak(0.0, 1.0, 0.0, 2.0, 1.0, 1.0) == 0.0  # repeated z


# ------------------------------------------------------------------------ accuracy


@given(search=search_names, z0=z_inside, start=z_travel)
@PROPS
def test_search_ends_within_one_fine_step_of_the_truth(
    search: str, z0: float, start: float
) -> None:
    r = run(search, blurred(z0), start_mm=start)
    assert r.focused, r.reason
    assert abs(r.z_mm - z0) <= FINE
    assert 0.5 <= r.confidence <= 1.0


@given(
    search=search_names,
    z0=z_inside,
    start=z_travel,
    width=st.floats(0.05, 1.5),  # mm; the Gaussian adds 0.15 (no underflow to 0)
    shape=st.sampled_from(["lorentzian", "gaussian", "cusp"]),
)
@PROPS
def test_search_finds_analytic_peaks(
    search: str, z0: float, start: float, width: float, shape: str
) -> None:
    curves: dict[str, Callable[[float], float]] = {
        "lorentzian": lambda z: 1.0 / (1.0 + ((z - z0) / width) ** 2),
        "gaussian": lambda z: math.exp(-0.5 * ((z - z0) / (width + 0.15)) ** 2),
        "cusp": lambda z: 1.0 / (0.2 + abs(z - z0) / width),
    }
    r = run(search, carrier, start_mm=start, measure=analytic(curves[shape]))
    assert abs(r.z_mm - z0) <= FINE, r.curve
    if search == "bracket" or width <= 0.3:
        # hill_climb stops at the first fall: on a peak wider than its hopping distance
        # the values it saw may differ by only a few per cent, too little to be sure.
        assert r.focused, r.reason


def test_hill_climb_reverses_when_the_start_is_beyond_the_peak() -> None:
    r = run("hill_climb", blurred(-1.0), start_mm=0.0)
    (z_start, f_start), (z_second, f_second) = r.curve[:2]
    assert z_second == pytest.approx(z_start + COARSE)  # the first step, toward +z
    assert f_second < f_start  # went down: beyond the peak
    assert r.curve[2][0] < z_start  # ... so it climbs the other way
    assert r.reversals >= 1
    assert abs(r.z_mm + 1.0) <= FINE and r.focused


@pytest.mark.parametrize("search", SEARCHES)
def test_start_beyond_the_peak_on_either_side(search: str) -> None:
    for z0, start in ((-1.0, 1.5), (1.0, -1.5), (-2.5, 2.9), (2.5, -2.9)):
        r = run(search, blurred(z0), start_mm=start)
        assert r.focused and abs(r.z_mm - z0) <= FINE, (z0, start, r.z_mm)


# -------------------------------------------------------------------- edge cases


@pytest.mark.parametrize("search", [*SEARCHES, "scan"])
@pytest.mark.parametrize("z0", [3.0, 3.7, -3.0, -4.2])
def test_peak_at_a_travel_limit_is_not_focused(search: str, z0: float) -> None:
    limit = TRAVEL[1] if z0 > 0 else TRAVEL[0]
    r = run(search, blurred(z0), start_mm=0.0, max_acquisitions=80)
    assert not r.focused
    assert r.reason is not None and "peak at travel limit" in r.reason
    assert r.z_mm == pytest.approx(limit)


@given(search=st.sampled_from([*SEARCHES, "scan"]), start=z_travel, budget=st.integers(3, 40))
@settings(deadline=None, max_examples=30)
def test_flat_curve_is_reported_and_terminates(search: str, start: float, budget: int) -> None:
    def constant(z: float) -> np.ndarray:
        return np.full((16, 16), 128, np.uint8)

    r = run(search, constant, start_mm=start, max_acquisitions=budget)
    assert not r.focused
    assert r.reason is not None and r.reason.startswith("flat focus curve")
    assert r.acquisitions <= budget
    assert r.confidence == 0.0


def test_plateau_of_equal_values() -> None:
    def plateau(z: float) -> float:  # F = 1 on [0.2 - 1, 0.2 + 1], falling outside
        return min(1.0, max(0.0, 2.0 - abs(z - 0.2)))

    hc = run("hill_climb", carrier, start_mm=-2.5, measure=analytic(plateau))
    assert abs(hc.z_mm - 0.2) <= FINE  # the middle of the plateau
    br = run("bracket", carrier, start_mm=-2.5, measure=analytic(plateau))
    assert abs(br.z_mm - 0.2) <= 1.0  # somewhere on the plateau
    for r in (hc, br):
        assert r.acquisitions <= 40 and r.reason is None


@pytest.mark.parametrize("seed", range(4))
def test_noise_only_is_not_focused(seed: int) -> None:
    rng = np.random.default_rng(seed)

    def noise(z: float) -> np.ndarray:
        return rng.normal(128, 5, (96, 96))

    for search in SEARCHES:
        r = run(search, noise, start_mm=0.0)
        assert not r.focused
        assert r.reason is not None
        assert r.reason.startswith("peak not significant") or "travel limit" in r.reason


def test_min_confidence_is_the_threshold() -> None:
    r = run("bracket", blurred(0.5), min_confidence=0.0)
    assert r.focused and r.confidence < 1.0
    strict = run("bracket", blurred(0.5), min_confidence=1.0)
    assert not strict.focused and strict.z_mm == r.z_mm
    assert strict.reason == (
        f"peak not significant: confidence {strict.confidence:.3f} < min_confidence 1"
    )


# ----------------------------------------------------------- stage, travel, budget


@given(
    search=search_names,
    z0=z_inside,
    start=z_travel,
    approach=st.sampled_from([1, -1]),
    backlash=st.none() | st.floats(0.05, 1.0),
)
@PROPS
def test_final_approach_direction_and_books(
    search: str, z0: float, start: float, approach: int, backlash: float | None
) -> None:
    stage = FakeStage(z=1.0)
    camera = FakeCamera(stage, blurred(z0))
    r = autofocus(
        stage,
        camera,
        search=search,
        start_mm=start,
        coarse_step_mm=COARSE,
        fine_step_mm=FINE,
        approach=approach,
        backlash_mm=backlash,
    )
    moves = stage.moves
    assert moves[-1] == r.z_mm == stage.z_mm
    assert (moves[-1] - moves[-2]) * approach > 0  # arrived moving in `approach`
    # Travel and reversals count every move, from the stage's z before the search.
    path = [1.0, *moves]
    steps = [b - a for a, b in itertools.pairwise(path) if abs(b - a) > 1e-9]
    assert r.travel_mm == pytest.approx(sum(abs(s) for s in steps))
    signs = [s > 0 for s in steps]
    assert r.reversals == sum(a != b for a, b in itertools.pairwise(signs))
    assert camera.grabs == r.acquisitions == len(r.curve)  # a cached z is not grabbed again


@given(
    search=st.sampled_from([*SEARCHES, "scan"]),
    z0=st.floats(-5.0, 5.0),
    start=st.floats(-1.0, 1.5),
    coarse=st.floats(0.1, 2.0),
    ratio=st.floats(0.05, 1.0),
)
@PROPS
def test_travel_limits_are_never_exceeded(
    search: str, z0: float, start: float, coarse: float, ratio: float
) -> None:
    stage = FakeStage(travel=(-1.0, 1.5), z=start)
    camera = FakeCamera(stage, blurred(z0))
    r = autofocus(
        stage,
        camera,
        search=search,
        coarse_step_mm=coarse,
        fine_step_mm=coarse * ratio,
        max_acquisitions=60,
    )
    assert all(-1.0 <= z <= 1.5 for z in stage.moves)
    assert -1.0 <= r.z_mm <= 1.5


def test_probe_refuses_to_leave_the_travel() -> None:
    stage = FakeStage(travel=(-1.0, 1.0))
    probe = FocusProbe(stage, FakeCamera(stage, blurred(0.0)), travel_mm=(-1.0, 1.0))
    with pytest.raises(
        ValueError,
        match=re.escape("refusing to move to z = 1.5 mm: outside the travel limits [-1, 1] mm"),
    ):
        probe.move(1.5)
    assert stage.moves == []


def test_probe_counts_travel_and_reversals() -> None:
    stage = FakeStage(z=0.0)
    probe = FocusProbe(stage, FakeCamera(stage, blurred(0.0)), travel_mm=TRAVEL)
    for z in (1.0, 0.5, 2.0, 2.0):
        probe.move(z)
    assert probe.travel_mm == pytest.approx(3.0)
    assert probe.reversals == 2
    # A z -> image source: travel counts from the first z.
    fn_probe = FocusProbe(image_at=blurred(0.0), travel_mm=TRAVEL)
    for z in (1.0, 0.5):
        fn_probe.sample(z)
    assert fn_probe.travel_mm == pytest.approx(0.5)
    assert fn_probe.sample(1.0) == fn_probe.curve[0]  # cached, no move, no acquisition
    assert fn_probe.acquisitions == 2 and fn_probe.travel_mm == pytest.approx(0.5)


@given(
    search=st.sampled_from([*SEARCHES, "scan"]),
    z0=st.floats(-4.0, 4.0),
    start=z_travel,
    budget=st.integers(3, 15),
)
@PROPS
def test_the_budget_is_never_exceeded(search: str, z0: float, start: float, budget: int) -> None:
    stage = FakeStage(z=start)
    camera = FakeCamera(stage, blurred(z0))
    r = autofocus(
        stage,
        camera,
        search=search,
        coarse_step_mm=COARSE,
        fine_step_mm=FINE,
        max_acquisitions=budget,
    )
    assert r.acquisitions <= budget
    assert camera.grabs == r.acquisitions == len(r.curve)
    if r.reason is not None and "acquisition budget exhausted" in r.reason:
        assert not r.focused and r.acquisitions == budget


def test_budget_exhausted_is_reported() -> None:
    r = run("hill_climb", blurred(2.5), start_mm=-3.0, max_acquisitions=4)
    assert not r.focused
    assert r.reason == "acquisition budget exhausted (4 of 4)"
    assert r.z_mm == max(r.curve, key=lambda p: p[1])[0]  # the best seen


# ----------------------------------------------------------------------- the window


def test_measure_is_computed_on_the_window_only() -> None:
    rng = np.random.default_rng(3)
    inside, outside = rng.uniform(0, 255, (2, 60, 60))
    window = (20, 10, 24, 30)  # x (column), y (row), w, h
    x, y, w, h = window

    def image_at(z: float) -> np.ndarray:
        # Outside the window a texture in focus at z = -1.5, inside one in focus at +1.
        img = blurred(-1.5, texture=outside)(z)
        img[y : y + h, x : x + w] = blurred(1.0, texture=inside)(z)[y : y + h, x : x + w]
        return img

    shapes: set[tuple[int, ...]] = set()

    def recording(image: np.ndarray) -> float:
        shapes.add(image.shape)
        return sobel_variance(image)

    for search in SEARCHES:
        r = run(search, image_at, start_mm=-2.5, window=window, measure=recording)
        assert abs(r.z_mm - 1.0) <= FINE and r.focused
        assert r.params["window"] == [20, 10, 24, 30]
    assert shapes == {(h, w)}
    whole = run("bracket", image_at, start_mm=-2.5)
    assert abs(whole.z_mm + 1.5) <= FINE  # without the window the outside dominates


def test_probe_crops_before_measuring() -> None:
    rng = np.random.default_rng(4)
    img = np.zeros((50, 70), np.uint8)
    img[5:25, 30:60] = rng.integers(0, 255, (20, 30))
    probe = FocusProbe(image_at=lambda z: img, travel_mm=TRAVEL, window=(30, 5, 30, 20))
    assert probe.measure_image(img) == sobel_variance(img[5:25, 30:60])
    assert probe.measure_image(img) == sobel_variance(img, (30, 5, 30, 20))


# -------------------------------------------------------------------- validation


@pytest.mark.parametrize(
    ("kw", "message"),
    [
        ({"coarse_step_mm": 0}, "coarse_step_mm: must be > 0 (got 0)"),
        ({"coarse_step_mm": -0.5}, "coarse_step_mm: must be > 0 (got -0.5)"),
        ({"fine_step_mm": 0.0}, "fine_step_mm: must be > 0 (got 0.0)"),
        ({"fine_step_mm": 0.6}, "fine_step_mm: must be <= coarse_step_mm 0.5 (got 0.6)"),
        ({"start_mm": 3.5}, "start_mm: must lie inside travel_mm [-3, 3] (got 3.5)"),
        ({"travel_mm": (1.0, 1.0)}, "travel_mm: min must be < max (got (1.0, 1.0))"),
        ({"travel_mm": (2.0, -2.0)}, "travel_mm: min must be < max (got (2.0, -2.0))"),
        ({"max_acquisitions": 2}, "max_acquisitions: must be an integer >= 3 (got 2)"),
        ({"max_acquisitions": 5.0}, "max_acquisitions: must be an integer >= 3 (got 5.0)"),
        ({"approach": 0}, "approach: must be +1 or -1 (got 0)"),
        ({"backlash_mm": -0.1}, "backlash_mm: must be >= 0 (got -0.1)"),
        ({"min_confidence": 1.5}, "min_confidence: must be in [0, 1] (got 1.5)"),
        ({"coarse_step_mm": math.nan}, "coarse_step_mm: must be finite (got nan)"),
        ({"window": (0, 0, 0, 5)}, "window: expected x, y >= 0 and w, h > 0 (got (0, 0, 0, 5))"),
    ],
)
@pytest.mark.parametrize("search", [*SEARCHES, "scan"])
def test_arguments_are_validated_first(search: str, kw: dict[str, object], message: str) -> None:
    calls: list[float] = []

    def image_at(z: float) -> np.ndarray:
        calls.append(z)
        return blurred(0.0)(z)

    with pytest.raises(ValueError, match=f"^{re.escape(message)}$"):
        run(search, image_at, **kw)
    assert calls == []  # nothing was measured (or moved)


def test_unknown_search_and_measure() -> None:
    with pytest.raises(
        ValueError,
        match=re.escape("search: unknown search 'golden'; choose one of bracket, hill_climb, scan"),
    ):
        run("golden", blurred(0.0))
    with pytest.raises(ValueError, match="unknown focus measure 'sharpness'"):
        run("bracket", blurred(0.0), measure="sharpness")


def test_travel_is_required_for_a_function_source() -> None:
    with pytest.raises(
        ValueError, match=re.escape("travel_mm: required when the stage does not give travel_mm")
    ):
        autofocus(blurred(0.0))


# ---------------------------------------------------------------- result and API


def test_result_to_dict_is_json_ready_and_records_the_arguments() -> None:
    stage = FakeStage(z=-2.0)
    r = autofocus((stage, FakeCamera(stage, blurred(0.7))), fine_step_mm=0.05)
    d = json.loads(json.dumps(r.to_dict()))
    assert {
        "z_mm",
        "measure",
        "search",
        "acquisitions",
        "curve",
        "travel_mm",
        "reversals",
        "confidence",
        "focused",
        "reason",
        "peak_value",
        "params",
    } <= set(d)
    assert d["curve"] == [[z, v] for z, v in r.curve]
    assert d["search"] == af.DEFAULT_SEARCH and d["measure"] == "sobel_variance"
    assert d["params"]["start_mm"] == -2.0  # the stage's z
    assert d["params"]["travel_mm"] == [-3.0, 3.0]  # the stage's travel
    assert d["params"]["backlash_mm"] == 0.5  # the coarse step
    assert d["peak_value"] == max(v for _, v in r.curve)
    assert r.focused and abs(r.z_mm - 0.7) <= 0.05
    with pytest.raises(AttributeError):
        r.z_mm = 0.0  # type: ignore[misc]


def test_sources_and_registry() -> None:
    assert set(af.SEARCHES) == {"hill_climb", "bracket", "scan"}
    assert af.DEFAULT_SEARCH in af.SEARCHES

    class Station(FakeStage):
        def grab(self) -> np.ndarray:
            return blurred(0.3)(self.z_mm)

    both = Station()
    r1 = autofocus(both, search="hill_climb")
    stage = FakeStage()
    r2 = af.hill_climb(stage, FakeCamera(stage, blurred(0.3)))
    r3 = af.hill_climb(blurred(0.3), travel_mm=TRAVEL, start_mm=0.0)
    assert r1.z_mm == r2.z_mm == r3.z_mm
    assert r1.params["source"] == "stage+camera" and r3.params["source"] == "function"
    r4 = af.bracket(blurred(0.3), travel_mm=TRAVEL)
    assert r4.params["start_mm"] == 0.0  # the middle of the travel
    with pytest.raises(TypeError, match="source"):
        autofocus(42, travel_mm=TRAVEL)


def test_confidence() -> None:
    peak = [(z, 1.0 / (1.0 + z * z)) for z in np.linspace(-3, 3, 13)]
    assert af.focus_confidence(peak) == pytest.approx(0.9, abs=0.1)
    assert af.focus_confidence(peak[:6]) == 0.0  # the best point is at the edge
    rng = np.random.default_rng(0)
    noise = [(float(z), float(1 + 0.01 * rng.standard_normal())) for z in range(12)]
    assert af.focus_confidence(noise) < 0.02
    assert af.focus_confidence([]) == 0.0


def test_docstring_examples_run() -> None:
    result = doctest.testmod(af, optionflags=doctest.ELLIPSIS)
    assert result.attempted > 0 and result.failed == 0


def test_vision_does_not_import_station_sim_or_cli() -> None:
    tree = ast.parse(Path(af.__file__).read_text(encoding="utf-8"))
    names = [a.name for n in ast.walk(tree) if isinstance(n, ast.Import) for a in n.names]
    names += [n.module or "" for n in ast.walk(tree) if isinstance(n, ast.ImportFrom)]
    banned = ("flexinspect.station", "flexinspect.sim", "flexinspect.cli")
    assert not [n for n in names if n.startswith(banned)]
