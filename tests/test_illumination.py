from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from flexinspect.vision.illumination import SIGMA_FLOOR, binarization_quality


def two_level(lo: float, hi: float, noise: float, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    img = np.full((40, 40), lo)
    img[:, 20:] = hi
    return np.clip(img + noise * rng.standard_normal(img.shape), 0, 255)


def test_terms_of_eq_17() -> None:
    img = two_level(40, 200, 3.0).astype(np.uint8)
    q = binarization_quality(img)
    assert 40 < q.threshold < 200
    assert q.h_w == pytest.approx(200, abs=1)
    assert q.h_b == pytest.approx(40, abs=1)
    assert q.sigma_w == pytest.approx(3, rel=0.15)
    assert q.q == pytest.approx((q.h_w - q.h_b) + 100 / (q.sigma_w * q.sigma_b))
    assert q.n_w == q.n_b == 800


@settings(max_examples=25, deadline=None)
@given(st.floats(0, 100), st.floats(125, 255), st.floats(1, 8))
def test_more_contrast_rates_higher(lo: float, hi: float, noise: float) -> None:
    low = binarization_quality(two_level(lo, (lo + hi) / 2 + 5, noise), full_scale=255)
    high = binarization_quality(two_level(lo, hi, noise), full_scale=255)
    assert high.q > low.q


@settings(max_examples=25, deadline=None)
@given(st.floats(1, 4), st.floats(1.5, 3))
def test_more_uniform_classes_rate_higher(noise: float, factor: float) -> None:
    calm = binarization_quality(two_level(50, 200, noise), full_scale=255)
    rough = binarization_quality(two_level(50, 200, noise * factor), full_scale=255)
    assert calm.q > rough.q


def test_scale_invariance_across_bit_depths() -> None:
    img8 = two_level(40, 200, 3.0).astype(np.uint8)
    q8 = binarization_quality(img8)
    q16 = binarization_quality(img8.astype(np.uint16) * 257)
    assert q16.q == pytest.approx(q8.q, rel=1e-6)


def test_constant_image_and_uniform_classes() -> None:
    q = binarization_quality(np.full((5, 5), 9, np.uint8))
    assert q.q == 0.0 and q.n_w == 0
    exact = binarization_quality(two_level(10, 250, 0.0).astype(np.uint8))
    assert exact.q == pytest.approx(240 + 100 / SIGMA_FLOOR**2)


def test_mask_restricts_the_pixels() -> None:
    img = two_level(40, 200, 3.0).astype(np.uint8)
    mask = np.zeros(img.shape, bool)
    mask[:, 10:30] = True
    assert binarization_quality(img, mask).n_w == 400
    with pytest.raises(ValueError, match="mask: selects no pixel"):
        binarization_quality(img, np.zeros(img.shape, bool))
    with pytest.raises(ValueError, match="image: expected a 2-D"):
        binarization_quality(np.zeros((2, 2, 3)))
