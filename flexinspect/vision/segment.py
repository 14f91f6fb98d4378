"""Segmentation of the backlight image into parts (Roh et al. 2002, Fig. 10, step 1).

Under the backlight the stage glows and the parts are opaque silhouettes. The image is
binarized (Ridler-Calvard / ISODATA by default, via scikit-image), cleaned with optional
morphology, and split into blobs by ``cv2.connectedComponentsWithStats``; each blob gets a
window (its bounding box plus a margin) and the rotated rectangle of its silhouette
(``cv2.minAreaRect``), which identifies the family and the part's orientation.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import cv2
import numpy as np
from skimage.filters import threshold_isodata, threshold_otsu
from skimage.measure import find_contours

from flexinspect.vision.scale import full_scale_of

Window = tuple[int, int, int, int]
ThresholdMethod = Literal["isodata", "otsu"]
Polarity = Literal["dark", "bright"]


@dataclass(frozen=True)
class Blob:
    """One segmented object.

    ``bbox_px`` and ``window_px`` are ``(x, y, w, h)``: column and row of the top-left
    corner, width and height. ``centroid_px`` is ``(x, y)``, weighted by the pixels'
    coverage (sub-pixel). ``rect_px`` is the silhouette's
    minimum-area rotated rectangle: its long side ``length_px``, short side
    ``width_px``, and ``angle_deg`` of the long side against the image x axis, in
    (-90, 90].
    """

    label: int
    bbox_px: Window
    window_px: Window
    centroid_px: tuple[float, float]
    area_px: int
    length_px: float
    width_px: float
    angle_deg: float
    touches_border: bool


@dataclass(frozen=True)
class Segmentation:
    """The blobs, the threshold used and the binary mask (True = object)."""

    blobs: list[Blob]
    threshold: float
    mask: np.ndarray
    rejected: list[tuple[Window, int, str]]


def threshold_level(image: np.ndarray, method: ThresholdMethod | float = "isodata") -> float:
    """The binarization threshold of ``image``: ISODATA (Ridler-Calvard), Otsu, or a
    fixed level given as a number."""
    if isinstance(method, int | float) and not isinstance(method, bool):
        return float(method)
    if image.size == 0 or image.min() == image.max():
        return float(image.flat[0]) if image.size else 0.0
    if method == "isodata":
        return float(threshold_isodata(image))
    if method == "otsu":
        return float(threshold_otsu(image))
    raise ValueError(f"method: unknown threshold {method!r}; expected isodata, otsu or a number")


def segment(
    image: np.ndarray,
    method: ThresholdMethod | float = "isodata",
    *,
    polarity: Polarity = "dark",
    min_area_px: int = 1,
    max_area_px: int | None = None,
    margin_px: int = 0,
    open_px: int = 0,
    close_px: int = 0,
    min_contrast: float = 0.1,
    full_scale: float | None = None,
) -> Segmentation:
    """Segment the parts of a backlight image.

    Parameters
    ----------
    image : ndarray of shape (M, N)
        The backlight image.
    method : {"isodata", "otsu"} or float
        The threshold: Ridler-Calvard (ISODATA), Otsu, or a fixed grey level.
    polarity : {"dark", "bright"}
        Whether the objects are darker (silhouettes on the backlight) or brighter than
        the threshold.
    min_area_px, max_area_px : int
        Blobs outside this area range are rejected (listed in ``rejected``).
    margin_px : int
        Added on every side of the bounding box to make the window (clipped to the
        image).
    open_px, close_px : int
        Radius of a morphological opening (removes specks) and closing (fills gaps)
        applied to the mask, 0 for none.
    min_contrast : float
        The two classes must differ in mean by at least this fraction of
        ``full_scale``; otherwise the image holds no object (an empty stage, whose noise
        any threshold would otherwise split).
    full_scale : float, optional
        The camera's full scale (the station's saturation; default
        :func:`flexinspect.vision.scale.full_scale_of`).

    Returns
    -------
    Segmentation
        Blobs in order of their label (top to bottom, then left to right, as
        ``cv2.connectedComponentsWithStats`` scans).
    """
    img = np.asarray(image)
    if img.ndim != 2:
        raise ValueError(f"image: expected a 2-D grayscale array, got shape {img.shape}")
    if margin_px < 0 or open_px < 0 or close_px < 0:
        raise ValueError("margin_px, open_px and close_px must be >= 0")
    level = threshold_level(img, method)
    mask = img <= level if polarity == "dark" else img > level
    full_scale = full_scale_of(img, full_scale)
    if (
        mask.all()
        or not mask.any()
        or float(img[img > level].mean()) - float(img[img <= level].mean())
        < (min_contrast * full_scale)
    ):
        mask[:] = False
    binary: np.ndarray = mask.astype(np.uint8)
    if open_px:
        kernel = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * open_px + 1,) * 2)
        binary = cv2.morphologyEx(binary, cv2.MORPH_OPEN, kernel)
    if close_px:
        kernel = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * close_px + 1,) * 2)
        binary = cv2.morphologyEx(binary, cv2.MORPH_CLOSE, kernel)
    n, labels, stats, _ = cv2.connectedComponentsWithStats(binary, connectivity=8)
    background = float(img[~binary.astype(bool)].mean()) if n > 1 else level
    foreground = float(img[binary.astype(bool)].mean()) if n > 1 else level
    rows, cols = img.shape
    blobs: list[Blob] = []
    rejected: list[tuple[Window, int, str]] = []
    for label in range(1, n):
        x, y, w, h, area = (int(v) for v in stats[label])
        bbox = (x, y, w, h)
        if area < min_area_px:
            rejected.append((bbox, area, f"area {area} px < {min_area_px} px"))
            continue
        if max_area_px is not None and area > max_area_px:
            rejected.append((bbox, area, f"area {area} px > {max_area_px} px"))
            continue
        (rw, rh), angle = _silhouette_rect(img, labels, label, bbox, level, background)
        centroid = _coverage_centroid(img, labels, label, bbox, background, foreground)
        length, width = (rw, rh) if rw >= rh else (rh, rw)
        angle = float(angle) if rw >= rh else float(angle) + 90.0
        angle = (angle + 90.0) % 180.0 - 90.0
        if angle == -90.0:
            angle = 90.0
        x0, y0 = max(x - margin_px, 0), max(y - margin_px, 0)
        x1, y1 = min(x + w + margin_px, cols), min(y + h + margin_px, rows)
        blobs.append(
            Blob(
                label=label,
                bbox_px=bbox,
                window_px=(x0, y0, x1 - x0, y1 - y0),
                centroid_px=centroid,
                area_px=area,
                length_px=float(length),
                width_px=float(width),
                angle_deg=angle,
                touches_border=x == 0 or y == 0 or x + w == cols or y + h == rows,
            )
        )
    return Segmentation(blobs=blobs, threshold=level, mask=binary.astype(bool), rejected=rejected)


def _coverage_centroid(
    img: np.ndarray,
    labels: np.ndarray,
    label: int,
    bbox: Window,
    background: float,
    foreground: float,
) -> tuple[float, float]:
    """The blob's centroid weighted by how much of each pixel it covers.

    A pixel's coverage is where its grey level lies between the background and the
    object's mean (0 to 1), over the blob and a 2-pixel ring around it (other blobs
    blanked): exact for a uniform silhouette, where the binary mask's centroid is off by
    up to half a pixel along a slightly tilted edge.
    """
    x, y, w, h = bbox
    rows, cols = img.shape
    x0, y0, x1, y1 = max(x - 2, 0), max(y - 2, 0), min(x + w + 2, cols), min(y + h + 2, rows)
    sub = img[y0:y1, x0:x1].astype(np.float64)
    lab = labels[y0:y1, x0:x1]
    span = background - foreground
    if span == 0:
        return (x + (w - 1) / 2, y + (h - 1) / 2)
    cover = np.clip((background - sub) / span, 0.0, 1.0)
    cover[(lab != label) & (lab != 0)] = 0.0
    m = cv2.moments(cover.astype(np.float32))
    if m["m00"] <= 0:
        return (x + (w - 1) / 2, y + (h - 1) / 2)
    return (x0 + m["m10"] / m["m00"], y0 + m["m01"] / m["m00"])


def _silhouette_rect(
    img: np.ndarray,
    labels: np.ndarray,
    label: int,
    bbox: Window,
    level: float,
    background: float,
) -> tuple[tuple[float, float], float]:
    """Size and angle of the minimum-area rectangle around the blob's iso-contour.

    The contour is traced at the threshold level with sub-pixel interpolation
    (``skimage.measure.find_contours``, marching squares) on the grey levels, so a
    slightly rotated edge is not a staircase; other blobs are blanked to the background.
    """
    x, y, w, h = bbox
    rows, cols = img.shape
    x0, y0, x1, y1 = max(x - 2, 0), max(y - 2, 0), min(x + w + 2, cols), min(y + h + 2, rows)
    sub = img[y0:y1, x0:x1].astype(np.float64)
    lab = labels[y0:y1, x0:x1]
    sub[(lab != label) & (lab != 0)] = background
    sub = np.pad(sub, 1, mode="constant", constant_values=background)
    contours = find_contours(sub, level)
    if not contours:
        return (float(w), float(h)), 0.0
    pts = np.concatenate(contours)[:, ::-1] + np.array([x0 - 1, y0 - 1])
    (_, _), (rw, rh), angle = cv2.minAreaRect(pts.astype(np.float32))
    return (float(rw), float(rh)), float(angle)
