"""Property tests of flexinspect.vision.focus (Roh et al. 2002, section 4.1, eq. 11-14).

Border convention under test: every measure reads only the window and uses a filter
response only where the whole kernel lies inside the window ("valid"), so
``measure(image, window) == measure(image[y:y + h, x:x + w])`` exactly.
"""

from __future__ import annotations

import itertools
import math
import re
import warnings
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor

import cv2
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from flexinspect.vision import focus
from flexinspect.vision.focus import (
    DEFAULT_MEASURE,
    MEASURES,
    crop_window,
    get_measure,
    sobel_variance,
    weighted_median_variance,
)

NAMES = [
    "sobel_variance",
    "weighted_median_variance",
    "laplacian_variance",
    "tenengrad",
    "normalized_variance",
    "brenner",
]
# Homogeneity degree k: measure(c * I) == c**k * measure(I).
DEGREE = {
    "sobel_variance": 4,
    "weighted_median_variance": 4,
    "laplacian_variance": 2,
    "tenengrad": 2,
    "normalized_variance": 1,
    "brenner": 2,
}
# Smallest window side each measure accepts.
MIN_SIDE = {name: 3 for name in NAMES} | {"weighted_median_variance": 7, "normalized_variance": 1}

FAST = settings(max_examples=8, deadline=None, suppress_health_check=[HealthCheck.too_slow])


def random_image(seed: int, shape: tuple[int, int] = (48, 56)) -> np.ndarray:
    return np.random.default_rng(seed).integers(0, 256, shape, dtype=np.uint8)


def texture(seed: int, kind: str, size: int = 64) -> np.ndarray:
    """A float64 textured image: seeded noise or a randomly sized, noisy checkerboard.

    Squares of 2 and 4 pixels are left out: see
    test_weighted_median_variance_is_blind_to_sharp_period_8_checkerboards.
    """
    rng = np.random.default_rng(seed)
    if kind == "noise":
        return rng.random((size, size)) * 255.0
    square = int(rng.choice([3, 5, 6, 7, 8]))
    yy, xx = np.indices((size, size)) + rng.integers(0, square, 2)[:, None, None]
    board = ((yy // square + xx // square) % 2) * 160.0 + 40.0
    return board + rng.normal(0.0, 8.0, board.shape)


def measure(name: str) -> Callable[..., float]:
    return MEASURES[name]


# --------------------------------------------------------------------------- registry


def test_registry_holds_exactly_the_six_measures() -> None:
    assert list(MEASURES) == NAMES
    assert DEFAULT_MEASURE == "sobel_variance"
    for name in NAMES:
        assert get_measure(name) is MEASURES[name]
        assert MEASURES[name].__name__ == name


def test_get_measure_unknown_name_lists_the_known_ones() -> None:
    expected = "unknown focus measure 'x'; expected one of: " + ", ".join(NAMES)
    with pytest.raises(ValueError, match=re.escape(expected)):
        get_measure("x")


# --------------------------------------------------------------------------- blur


@pytest.mark.parametrize("name", NAMES)
@FAST
@given(seed=st.integers(0, 2**32 - 1), kind=st.sampled_from(["noise", "checker"]))
def test_measure_falls_strictly_as_blur_grows(name: str, seed: int, kind: str) -> None:
    image = texture(seed, kind)
    values = [measure(name)(image)]
    for sigma in (0.5, 1.0, 1.5, 2.0, 3.0, 4.0):
        values.append(measure(name)(cv2.GaussianBlur(image, (0, 0), sigma)))
    assert all(a > b for a, b in itertools.pairwise(values)), values


# --------------------------------------------------------------------------- constants

INT_DTYPES = [np.uint8, np.uint16, np.uint32, np.uint64, np.int8, np.int16, np.int32, np.int64]
FLOAT_DTYPES = [np.float16, np.float32, np.float64]


@st.composite
def constant_images(draw: st.DrawFn) -> np.ndarray:
    dtype = draw(st.sampled_from(INT_DTYPES + FLOAT_DTYPES))
    shape = (draw(st.integers(7, 24)), draw(st.integers(7, 24)))
    if np.issubdtype(dtype, np.integer):
        info = np.iinfo(dtype)
        value: int | float = draw(st.integers(int(info.min), int(info.max)))
    else:
        width = np.finfo(dtype).bits
        value = draw(st.floats(allow_nan=False, allow_infinity=False, width=width))
    return np.full(shape, value, dtype=dtype)


@pytest.mark.parametrize("name", NAMES)
@settings(max_examples=40, deadline=None)
@given(image=constant_images())
def test_constant_image_gives_exactly_zero_without_warnings(name: str, image: np.ndarray) -> None:
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        value = measure(name)(image)
        windowed = measure(name)(image, (0, 0, 7, 7))
    assert type(value) is float
    assert value == 0.0
    assert windowed == 0.0


@pytest.mark.parametrize("name", NAMES)
def test_all_zero_image_gives_zero(name: str) -> None:
    assert measure(name)(np.zeros((9, 9), np.uint8)) == 0.0


# --------------------------------------------------------------------------- dtypes


@pytest.mark.parametrize("name", NAMES)
@FAST
@given(seed=st.integers(0, 2**32 - 1))
def test_value_depends_on_dtype_only_through_scale(name: str, seed: int) -> None:
    a = random_image(seed)
    m = measure(name)
    k = DEGREE[name]
    ref = m(a)
    assert ref > 0.0
    for dtype in (np.float32, np.float64, np.int16, np.int32, np.int64, np.uint32):
        assert m(a.astype(dtype)) == pytest.approx(ref, rel=1e-6), dtype
    assert m(a.astype(np.uint16) * 257) == pytest.approx(257.0**k * ref, rel=1e-6)
    assert m(a * 2.5) == pytest.approx(2.5**k * ref, rel=1e-6)


@pytest.mark.parametrize("name", NAMES)
def test_strided_and_transposed_inputs_match_contiguous_copies(name: str) -> None:
    a = random_image(3, (40, 60))
    m = measure(name)
    for view in (a.T, a[:, ::2], a[::-1, ::-1], a.astype(np.float64).T):
        assert m(view) == pytest.approx(m(np.ascontiguousarray(view)), rel=1e-12)


@pytest.mark.parametrize("name", NAMES)
def test_returns_python_float(name: str) -> None:
    assert type(measure(name)(random_image(0))) is float
    assert type(measure(name)(random_image(0).astype(np.float32))) is float


# --------------------------------------------------------------------------- window


@st.composite
def windows(draw: st.DrawFn, rows: int, cols: int, min_side: int) -> tuple[int, int, int, int]:
    w = draw(st.integers(min_side, cols))
    h = draw(st.integers(min_side, rows))
    x = draw(st.integers(0, cols - w))
    y = draw(st.integers(0, rows - h))
    return (x, y, w, h)


@pytest.mark.parametrize("name", NAMES)
@FAST
@given(data=st.data(), seed=st.integers(0, 2**32 - 1))
def test_window_equals_measure_of_the_crop(name: str, data: st.DataObject, seed: int) -> None:
    image = random_image(seed, (40, 52))
    x, y, w, h = data.draw(windows(40, 52, MIN_SIDE[name]))
    m = measure(name)
    crop = image[y : y + h, x : x + w]
    value = m(image, (x, y, w, h))
    assert value == m(crop)
    assert value == m(np.ascontiguousarray(crop))
    # Nothing outside the window is read.
    scribbled = image.copy()
    outside = np.ones(image.shape, bool)
    outside[y : y + h, x : x + w] = False
    scribbled[outside] = 255 - scribbled[outside]
    assert m(scribbled, (x, y, w, h)) == value


def test_crop_window_is_a_view_with_x_as_column_and_y_as_row() -> None:
    image = random_image(1, (30, 40))
    crop = crop_window(image, (5, 7, 11, 13))
    assert crop.shape == (13, 11)
    assert np.shares_memory(crop, image)
    assert crop[0, 0] == image[7, 5]
    assert crop_window(image, None) is image
    assert crop_window(image, (0, 0, 40, 30)).shape == (30, 40)


BAD_WINDOWS = [
    (-1, 0, 5, 5),
    (0, -1, 5, 5),
    (36, 0, 5, 5),
    (0, 26, 5, 5),
    (0, 0, 41, 5),
    (0, 0, 5, 31),
    (0, 0, 0, 5),
    (0, 0, 5, -2),
    (0, 0, 5),
    (0, 0, 5, 5, 5),
    (0.5, 0, 5, 5),
    "0,0,5,5",
]


@pytest.mark.parametrize("name", NAMES)
@pytest.mark.parametrize("window", BAD_WINDOWS, ids=repr)
def test_bad_window_raises_value_error_naming_window(name: str, window: object) -> None:
    image = random_image(1, (30, 40))
    with pytest.raises(ValueError, match="window"):
        measure(name)(image, window)
    with pytest.raises(ValueError, match="window"):
        crop_window(image, window)  # type: ignore[arg-type]


@pytest.mark.parametrize("name", [n for n in NAMES if MIN_SIDE[n] > 1])
def test_window_too_small_for_the_kernel_raises(name: str) -> None:
    image = random_image(1, (30, 40))
    side = MIN_SIDE[name]
    measure(name)(image, (0, 0, side, side))  # the smallest accepted window
    for window in [(0, 0, side - 1, side), (0, 0, side, side - 1)]:
        with pytest.raises(ValueError, match=rf"window .*at least {side} x {side}"):
            measure(name)(image, window)
    with pytest.raises(ValueError, match=r"image .*at least"):
        measure(name)(image[: side - 1, :])


def test_smallest_windows_give_exact_single_pixel_variances() -> None:
    image = random_image(5, (20, 20))
    # One valid pixel: the variance over it is 0.
    assert sobel_variance(image, (2, 3, 3, 3)) == 0.0
    assert weighted_median_variance(image, (4, 1, 7, 7)) == 0.0


BAD_IMAGES = [
    np.zeros((8, 8, 3), np.uint8),
    np.zeros((8,), np.uint8),
    np.zeros((2, 8, 8), np.float64),
    np.zeros((8, 8), bool),
    np.zeros((8, 8), np.complex128),
    np.zeros((8, 8), object),
    np.zeros((0, 8), np.uint8),
]


@pytest.mark.parametrize("name", NAMES)
@pytest.mark.parametrize("image", BAD_IMAGES, ids=lambda a: f"{a.dtype}{a.shape}")
def test_bad_image_raises_value_error_naming_image(name: str, image: np.ndarray) -> None:
    with pytest.raises(ValueError, match="image"):
        measure(name)(image)


@pytest.mark.parametrize("name", NAMES)
@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
def test_non_finite_values_raise(name: str, bad: float) -> None:
    image = random_image(2, (16, 16)).astype(np.float64)
    image[10, 6] = bad
    with pytest.raises(ValueError, match="image"):
        measure(name)(image)
    # ... but only inside the window.
    assert math.isfinite(measure(name)(image, (0, 0, 16, 8)))


@pytest.mark.parametrize("name", NAMES)
def test_float64_overflow_raises_instead_of_returning_inf(name: str) -> None:
    image = np.random.default_rng(0).random((16, 16)) * 1e300
    with pytest.raises(ValueError, match="too large"):
        measure(name)(image)


# --------------------------------------------------------------------------- references


def reference_weighted_median_variance(image: np.ndarray) -> float:
    """Eq. 13-14 term by term: np.median over the explicit taps, every interior pixel."""
    f = image.astype(np.float64)
    rows, cols = f.shape
    w = []
    for m in range(3, rows - 3):
        for n in range(3, cols - 3):
            fx = (
                -0.25 * np.median([f[m, n - 3], f[m, n - 2], f[m, n - 1]])
                + 0.5 * np.median([f[m, n - 1], f[m, n], f[m, n + 1]])
                - 0.25 * np.median([f[m, n + 1], f[m, n + 2], f[m, n + 3]])
            )
            fy = (
                -0.25 * np.median([f[m - 3, n], f[m - 2, n], f[m - 1, n]])
                + 0.5 * np.median([f[m - 1, n], f[m, n], f[m + 1, n]])
                - 0.25 * np.median([f[m + 1, n], f[m + 2, n], f[m + 3, n]])
            )
            w.append(fx * fx + fy * fy)
    return float(np.var(w))


def reference_sobel_terms(image: np.ndarray) -> np.ndarray:
    """Eq. 11: S = (I * Sx)**2 + (I * Sy)**2 in float64, on the interior."""
    f = image.astype(np.float64)
    gx = cv2.Sobel(f, cv2.CV_64F, 1, 0, ksize=3)
    gy = cv2.Sobel(f, cv2.CV_64F, 0, 1, ksize=3)
    return (gx * gx + gy * gy)[1:-1, 1:-1]


def reference(name: str, image: np.ndarray) -> float:
    f = image.astype(np.float64)
    if name == "sobel_variance":
        return float(np.var(reference_sobel_terms(image)))
    if name == "tenengrad":
        return float(np.mean(reference_sobel_terms(image)))
    if name == "weighted_median_variance":
        return reference_weighted_median_variance(image)
    if name == "laplacian_variance":
        kernel = np.array([[0, 1, 0], [1, -4, 1], [0, 1, 0]], np.float64)
        return float(np.var(cv2.filter2D(f, cv2.CV_64F, kernel)[1:-1, 1:-1]))
    if name == "normalized_variance":
        return float(np.var(f) / np.mean(f))
    if name == "brenner":
        return float(np.mean((f[:, 2:] - f[:, :-2]) ** 2) + np.mean((f[2:] - f[:-2]) ** 2))
    raise AssertionError(name)


@pytest.mark.parametrize("dtype", [np.uint8, np.uint16, np.float64])
@pytest.mark.parametrize("name", NAMES)
def test_measure_agrees_with_a_plain_float64_reference(name: str, dtype: type) -> None:
    image = random_image(11, (17, 23)).astype(dtype)
    assert measure(name)(image) == pytest.approx(reference(name, image), rel=1e-9)


def test_variance_measures_are_blind_to_perfectly_regular_checkerboards() -> None:
    # A property of eq. 12 and 14, not of this implementation: they take the
    # variance of a local energy, which is the same at every pixel of some sharp
    # checkerboards, so the measure is 0 there while the mean energy (tenengrad) is
    # not. With 4-pixel squares the medians of three keep the pattern and
    # I[m - 2], I[m + 2] are always opposite, so 4 * Fx = +-160 and W is uniform;
    # with 2-pixel squares S is uniform too. On the 4-pixel board slight blur
    # breaks the uniformity, so W's variance rises before it falls (texture()
    # therefore skips these square sizes).
    yy, xx = np.indices((64, 64))
    boards = {square: ((yy // square + xx // square) % 2) * 160.0 + 40.0 for square in (2, 4)}
    for board in boards.values():
        assert reference_weighted_median_variance(board) == 0.0
        # The one-pass float64 variance of a uniform W of 1600 leaves ~1e-8.
        assert weighted_median_variance(board) == pytest.approx(0.0, abs=1e-3)
        assert weighted_median_variance(board.astype(np.uint8)) == pytest.approx(0.0, abs=1e-3)
        assert focus.tenengrad(board) > 1e5
    assert sobel_variance(boards[2]) == pytest.approx(0.0, abs=1e-3)
    assert float(np.var(reference_sobel_terms(boards[2]))) == 0.0
    assert sobel_variance(boards[4]) > 1e9
    assert weighted_median_variance(cv2.GaussianBlur(boards[4], (0, 0), 0.5)) > 1e5


def test_weighted_median_medians_matter() -> None:
    # An impulse: the medians of three remove it, so W is 0 everywhere, whereas a
    # linear 3-tap filter would respond.
    image = np.full((15, 15), 50, np.uint8)
    image[7, 7] = 250
    assert weighted_median_variance(image) == 0.0
    assert reference_weighted_median_variance(image) == 0.0
    assert sobel_variance(image) > 0.0


@pytest.mark.parametrize("name", NAMES)
def test_banding_gives_the_same_value_as_one_band(
    name: str, monkeypatch: pytest.MonkeyPatch
) -> None:
    image = random_image(4, (61, 29))
    whole = measure(name)(image)
    monkeypatch.setattr(focus, "_BAND_PIXELS", 1)  # bands of the 8-row minimum
    assert measure(name)(image) == pytest.approx(whole, rel=1e-12)
    assert measure(name)(image.astype(np.uint16)) == pytest.approx(whole, rel=1e-12)
    assert measure(name)(image) == pytest.approx(reference(name, image), rel=1e-9)


def test_measures_are_thread_safe() -> None:
    images = [random_image(seed, (90, 70)) for seed in range(8)]
    expected = [[MEASURES[n](im) for n in NAMES] for im in images]
    with ThreadPoolExecutor(4) as pool:
        got = list(pool.map(lambda im: [MEASURES[n](im) for n in NAMES], images))
    assert got == expected
