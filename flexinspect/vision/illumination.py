"""Binarization quality of an image: the illumination criterion of Roh et al. 2002.

The paper adjusts the LED layers and diffusers so that the leads binarize well, rating a
light state by (eq. 17)

    Q = (h_w - h_b) + w / (sigma_w * sigma_b)

where the threshold is Ridler and Calvard's iterative selection (ISODATA,
``skimage.filters.threshold_isodata``), ``h_w`` and ``sigma_w`` are the mean and standard
deviation of the pixels above it, ``h_b`` and ``sigma_b`` those of the pixels at or below
it, and ``w = 100``. Q is high when the two classes are far apart and each is uniform.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from dataclasses import asdict, dataclass

import numpy as np
from skimage.filters import threshold_isodata

from flexinspect.vision.scale import full_scale_of

#: The paper's scale factor w.
DEFAULT_W = 100.0
#: Smallest standard deviation used in the denominator (8-bit DN). A class of perfectly
#: uniform pixels would make Q infinite; quantisation alone gives sigma = 1/sqrt(12).
SIGMA_FLOOR = 1.0 / np.sqrt(12.0)


@dataclass(frozen=True)
class BinarizationQuality:
    """Q of eq. 17 with its terms, intensities on the 8-bit scale."""

    q: float
    h_w: float
    h_b: float
    sigma_w: float
    sigma_b: float
    threshold: float
    n_w: int
    n_b: int

    def to_dict(self) -> dict[str, float | int]:
        return asdict(self)


def binarization_quality(
    image: np.ndarray,
    mask: np.ndarray | None = None,
    *,
    w: float = DEFAULT_W,
    full_scale: float | None = None,
) -> BinarizationQuality:
    """Rate how well ``image`` binarizes (Roh et al. 2002, eq. 17).

    Parameters
    ----------
    image : ndarray of shape (M, N)
        Grayscale image (the window of one part).
    mask : ndarray of bool, shape (M, N), optional
        Only these pixels count (e.g. where the leads should be).
    w : float
        The scale factor of the uniformity term (the paper's 100).
    full_scale : float, optional
        The image's largest value (the sensor's saturation). Intensities are rescaled to
        0..255 so that Q is comparable between 8- and 16-bit cameras. Default: 255 for
        uint8, 65535 for uint16, 1.0 for float images with values <= 1, else 255.

    Returns
    -------
    BinarizationQuality
        ``q`` and its terms. An image with a single grey level has no two classes: its Q
        is 0 with an empty class.

    References
    ----------
    Roh, Lee, Kim, Cho, "A Visual Inspection System with Flexible Illumination and
    Auto-focusing", Proc. SPIE 4902 (2002), eq. 17. Ridler and Calvard, IEEE Trans. SMC
    8 (1978): the threshold.
    """
    img = np.asarray(image)
    if img.ndim != 2:
        raise ValueError(f"image: expected a 2-D grayscale array, got shape {img.shape}")
    full_scale = full_scale_of(img, full_scale)
    if mask is not None and mask.shape != img.shape:
        raise ValueError(f"mask: shape {mask.shape} differs from image shape {img.shape}")
    values = img[mask] if mask is not None else img.ravel()
    return quality_of_values(values, w=w, full_scale=full_scale)


def quality_of_values(
    values: np.ndarray, *, w: float = DEFAULT_W, full_scale: float = 255.0
) -> BinarizationQuality:
    """Q of eq. 17 of a set of pixel values (any shape, all count), on ``full_scale``.

    What :func:`binarization_quality` computes once the pixels are picked; for callers
    that keep the rated pixels only (a continuous search rates hundreds of states).
    """
    values = np.asarray(values).ravel().astype(np.float64) * (255.0 / full_scale)
    if values.size == 0:
        raise ValueError("mask: selects no pixel")
    lo, hi = float(values.min()), float(values.max())
    if hi <= lo:
        return BinarizationQuality(0.0, lo, lo, 0.0, 0.0, lo, 0, int(values.size))
    threshold = float(threshold_isodata(values, nbins=256))
    above = values > threshold
    white, black = values[above], values[~above]
    if white.size == 0 or black.size == 0:  # pragma: no cover - isodata splits two levels
        return BinarizationQuality(0.0, hi, lo, 0.0, 0.0, threshold, int(white.size), 0)
    h_w, h_b = float(white.mean()), float(black.mean())
    s_w, s_b = float(white.std()), float(black.std())
    q = (h_w - h_b) + w / (max(s_w, SIGMA_FLOOR) * max(s_b, SIGMA_FLOOR))
    return BinarizationQuality(
        q=float(q),
        h_w=h_w,
        h_b=h_b,
        sigma_w=s_w,
        sigma_b=s_b,
        threshold=threshold,
        n_w=int(white.size),
        n_b=int(black.size),
    )


def rate_images(
    images: Iterable[np.ndarray],
    mask: np.ndarray | None = None,
    *,
    w: float = DEFAULT_W,
    full_scale: float | None = None,
) -> list[BinarizationQuality]:
    """Eq. 17 of each image (the candidates of the illumination step, grabbed or
    synthesised), on ``mask`` when given, in the order given."""
    return [binarization_quality(img, mask, w=w, full_scale=full_scale) for img in images]


def best_first(qualities: Sequence[BinarizationQuality]) -> list[int]:
    """The indices of ``qualities`` from the highest Q down (ties keep their order):
    the order in which the candidates are verified."""
    return sorted(range(len(qualities)), key=lambda i: -qualities[i].q)
