"""Segmentation of the backlight image into parts (Roh et al. 2002, Fig. 10, step 1).

Under the backlight the stage glows and the parts are opaque silhouettes. The image is
binarized (Ridler-Calvard / ISODATA by default, via scikit-image), cleaned with optional
morphology, and split into blobs by ``cv2.connectedComponentsWithStats``; each blob gets a
window (its bounding box plus a margin) and the rotated rectangle of its silhouette
(``cv2.minAreaRect``), which identifies the family and the part's orientation.

Blobs come in reading order (:func:`reading_order`): rows top to bottom, left to right
within a row, a new row starting where the next centroid down lies at least the row
tolerance (default half the median blob height) below the one before it. The order
depends on where the parts are, not on how their pixels happen to be scanned: a part
tilted so that its top corner rises above its left neighbour's top edge keeps its place.

Angles
------
``Blob.angle_deg`` is the angle of the silhouette's long side, in degrees, measured from
the image's +x axis (columns, to the right) towards its +y axis (rows, downwards): with
y down, a positive angle turns clockwise as seen on the screen. A side is a line, not a
direction, so the angle is taken in (-90, 90]; 0 is a horizontal long side, 90 a
vertical one. (For a silhouette whose sides are nearly equal it may jump by 90 degrees.)
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, replace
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
    coverage (sub-pixel), with pixel centres at integer coordinates (pixel (0, 0) covers
    -0.5 .. 0.5 on both axes). The silhouette's minimum-area rotated rectangle gives its
    long side ``length_px``, its short side ``width_px`` and ``angle_deg``, the angle of
    the long side from the image's +x axis towards +y (clockwise on the screen, as y
    points down), in (-90, 90]. ``label`` is the blob's label in the connected-component
    image (raster order of its first pixel); ``id`` its 1-based place in reading order.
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
    id: int = 0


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
    row_tolerance_px: float | None = None,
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
    row_tolerance_px : float, optional
        Centroids whose rows (y) differ by less than this belong to one row of the
        reading order (default: half the median height of the blobs' bounding boxes).

    Returns
    -------
    Segmentation
        Blobs in reading order (:func:`reading_order`), numbered 1, 2, ... in ``id``.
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
    if blobs:
        if row_tolerance_px is None:
            row_tolerance_px = 0.5 * float(np.median([b.bbox_px[3] for b in blobs]))
        order = reading_order([b.centroid_px for b in blobs], row_tolerance_px)
        blobs = [replace(blobs[i], id=k) for k, i in enumerate(order, start=1)]
    return Segmentation(blobs=blobs, threshold=level, mask=binary.astype(bool), rejected=rejected)


def reading_order(centroids: Sequence[tuple[float, float]], row_tolerance_px: float) -> list[int]:
    """The indices of ``centroids`` (x, y) in reading order: rows top to bottom, then
    left to right within a row.

    The centroids are sorted by y; a new row starts wherever the next one lies
    ``row_tolerance_px`` or more below the previous one (rows are told apart by the gaps
    between them, so a row may be slanted). Within a row they are sorted by x (then y).
    The result depends only on the positions, not on the order they are given in.
    Moving every centroid by less than ``d`` changes nothing when, before the move, the
    rows are at least the tolerance + 2 ``d`` apart, the steps in y within a row are
    below the tolerance - 2 ``d`` and neighbours in a row are more than 2 ``d`` apart
    in x. With the default tolerance (half the parts' height) and straight rows of
    parts that do not overlap in y, that is any ``d`` under a quarter of their height.

    Examples
    --------
    >>> reading_order([(50, 12), (10, 10), (30, 48), (90, 8)], row_tolerance_px=10)
    [1, 0, 3, 2]
    """
    tol = float(row_tolerance_px)
    if not (np.isfinite(tol) and tol >= 0):
        raise ValueError(f"row_tolerance_px: must be finite and >= 0 (got {row_tolerance_px!r})")
    pts = [(float(x), float(y)) for x, y in centroids]
    if not all(np.isfinite(v) for p in pts for v in p):
        raise ValueError("centroids: must be finite (x, y) pairs")
    by_y = sorted(range(len(pts)), key=lambda i: (pts[i][1], pts[i][0]))
    rows: list[list[int]] = []
    previous_y = -np.inf
    for i in by_y:
        if not rows or pts[i][1] - previous_y >= tol:
            rows.append([])
        rows[-1].append(i)
        previous_y = pts[i][1]
    return [i for row in rows for i in sorted(row, key=lambda i: (pts[i][0], pts[i][1]))]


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
