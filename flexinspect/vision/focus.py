"""Focus measures: pure functions of a grayscale image (Roh et al. 2002, section 4.1).

Every measure takes the image first and an optional window second,
``measure(image, window=None) -> float``, and returns a raw Python float that is
larger for a sharper image. The values are not normalised: a caller that compares
or plots curves normalises them itself.

Conventions shared by all measures
----------------------------------
Window
    ``window = (x, y, w, h)`` in pixels: ``x`` is the column of the left edge, ``y``
    the row of the top edge, ``w`` the number of columns and ``h`` the number of rows
    (the CLI's ``--roi X,Y,W,H``). The window is cropped first, as a view without a
    copy, and nothing outside it is ever read or filtered, so
    ``measure(image, window) == measure(crop_window(image, window))`` exactly.
Borders ("valid" convention)
    A filter response is used only where the filter's whole footprint lies inside
    the window: a 1-pixel frame is dropped for the 3 x 3 kernels (Sobel,
    Laplacian) and a 3-pixel frame for the 7-tap weighted median; Brenner's
    differences use only pixel pairs that both lie inside the window. No border
    extrapolation enters any value. A window (or image) needs at least 3 x 3 pixels
    (7 x 7 for the weighted median; normalized_variance, which has no kernel,
    takes any size).
Dtypes
    Any real numeric 2-D array: unsigned or signed integers or floats. ``bool``,
    complex and object arrays are refused. ``uint8`` takes an exact integer fast
    path (int16 gradients, squares exact in float32, float64 sums); every other dtype is
    computed in float64. The result depends on the data only through its values:
    ``a`` as uint8 and ``a.astype(float)`` give the same number (to rounding) and
    scaling the intensities by ``c`` scales a measure by ``c**k``, where ``k`` is
    its homogeneity degree, given in each docstring. A constant image gives
    exactly ``0.0``. Float images containing NaN or infinity are refused.
Precision
    Variances are accumulated in float64 in one pass per band of rows
    (``cv2.meanStdDev``) and the bands merged with Chan et al.'s formula: the
    relative error is about ``1e-16 * mean(X)**2 / var(X)`` of the filtered values
    ``X``, so a filter response that is constant but not zero may give a tiny
    positive value instead of 0.
Speed
    Large inputs are processed in bands of rows, so temporaries stay in cache and
    no frame-sized temporary is allocated; the band buffers are kept per thread
    and reused across calls.
"""

from __future__ import annotations

import math
import operator
import threading
from collections.abc import Callable, Iterator, Sequence
from typing import Final

import cv2
import numpy as np

__all__ = [
    "DEFAULT_MEASURE",
    "MEASURES",
    "FocusMeasure",
    "Window",
    "brenner",
    "crop_window",
    "get_measure",
    "laplacian_variance",
    "normalized_variance",
    "sobel_variance",
    "tenengrad",
    "weighted_median_variance",
]

Window = tuple[int, int, int, int]
"""``(x, y, w, h)``: left column, top row, width in columns, height in rows."""

FocusMeasure = Callable[[np.ndarray, Window | None], float]
"""A focus measure: ``measure(image, window) -> float``, higher is sharper."""

# Pixels per band of rows: the band's temporaries (about 12 bytes a pixel for
# sobel_variance on uint8) then stay within a 2-4 MiB L2 cache.
_BAND_PIXELS: Final = 1 << 17

# Frames dropped by the valid convention: 3 x 3 kernels and the 7-tap weighted median.
_SOBEL_MARGIN: Final = 1
_WM_MARGIN: Final = 3


# --------------------------------------------------------------------------- input checks


def _as_image(image: np.ndarray) -> np.ndarray:
    """Return ``image`` as an ndarray after checking that it is a 2-D real numeric array."""
    arr = np.asarray(image)
    if arr.ndim != 2:
        raise ValueError(
            f"image must be a 2-D grayscale array of shape (rows, columns); "
            f"got an array of shape {arr.shape}"
        )
    if arr.dtype.kind not in "uif":
        raise ValueError(
            f"image must hold real numbers (unsigned or signed integers or floats); "
            f"got dtype {arr.dtype}"
        )
    if arr.size == 0:
        raise ValueError(f"image must not be empty; got shape {arr.shape}")
    return arr


def _as_window(window: Sequence[int]) -> Window:
    try:
        if len(window) != 4:
            raise TypeError
        x, y, w, h = (operator.index(v) for v in window)
    except TypeError:
        raise ValueError(f"window must be four integers (x, y, w, h); got {window!r}") from None
    return (x, y, w, h)


def crop_window(image: np.ndarray, window: Window | None) -> np.ndarray:
    """Return the part of ``image`` inside ``window``, as a view (no copy).

    Parameters
    ----------
    image : ndarray of shape (M, N)
        Grayscale image of M rows and N columns.
    window : tuple of int (x, y, w, h) or None
        ``x`` is the column of the left edge, ``y`` the row of the top edge, ``w``
        the number of columns and ``h`` the number of rows. ``None`` selects the
        whole image.

    Returns
    -------
    crop : ndarray of shape (h, w)
        ``image[y:y + h, x:x + w]``, a view sharing memory with ``image``.

    Raises
    ------
    ValueError
        If ``image`` is not a non-empty 2-D real numeric array, or if ``window`` is
        not four integers, has a non-positive size, or does not lie entirely inside
        the image.
    """
    arr = _as_image(image)
    if window is None:
        return arr
    x, y, w, h = _as_window(window)
    rows, cols = arr.shape
    if w <= 0 or h <= 0:
        raise ValueError(
            f"window (x, y, w, h) = {(x, y, w, h)} must have a positive size; got w={w}, h={h}"
        )
    if x < 0 or y < 0 or x + w > cols or y + h > rows:
        raise ValueError(
            f"window (x, y, w, h) = {(x, y, w, h)} does not lie inside the image of "
            f"{cols} columns x {rows} rows (needs 0 <= x, x + w <= {cols}, "
            f"0 <= y, y + h <= {rows})"
        )
    return arr[y : y + h, x : x + w]


def _prepare(
    image: np.ndarray, window: Window | None, min_size: int, name: str
) -> np.ndarray | None:
    """Validate and crop; return None when the (finite) crop is constant, i.e. the
    measure is exactly 0 (checked for non-uint8 crops, whose float arithmetic need
    not cancel exactly; the uint8 path is exact integer arithmetic)."""
    crop = crop_window(image, window)
    rows, cols = crop.shape
    if rows < min_size or cols < min_size:
        what = "window" if window is not None else "image"
        got = f"window {tuple(window)}" if window is not None else f"image of shape {crop.shape}"
        raise ValueError(
            f"{what} is too small for {name}: it needs at least {min_size} x {min_size} "
            f"pixels; got {got} ({cols} columns x {rows} rows)"
        )
    if crop.dtype != np.uint8:
        lo = crop.min()
        hi = crop.max()
        if crop.dtype.kind == "f" and not (np.isfinite(lo) and np.isfinite(hi)):
            where = " inside the window" if window is not None else ""
            raise ValueError(f"image contains NaN or infinite values{where}")
        if lo == hi:
            return None
    return crop


def _finite(value: float, name: str) -> float:
    if not math.isfinite(value):
        raise ValueError(f"{name} overflowed: image values are too large for float64 arithmetic")
    return value


# --------------------------------------------------------------------------- banding


def _bands(rows: int, margin: int, cols: int) -> Iterator[tuple[int, int]]:
    """Split the valid output rows ``[margin, rows - margin)`` into bands ``(r0, r1)``."""
    step = max(8, _BAND_PIXELS // max(cols, 1))
    for r0 in range(margin, rows - margin, step):
        yield r0, min(r0 + step, rows - margin)


def _band_height(rows: int, margin: int, cols: int) -> int:
    return min(max(8, _BAND_PIXELS // max(cols, 1)), rows - 2 * margin)


class _Moments:
    """Running count, mean and sum of squared deviations (Chan et al. 1979 merge)."""

    __slots__ = ("m2", "mean", "n")

    def __init__(self) -> None:
        self.n = 0
        self.mean = 0.0
        self.m2 = 0.0

    def add_stats(self, values: np.ndarray, count: int | None = None) -> None:
        """Merge the count, mean and variance of ``values`` (any cv2 depth).

        With ``count``, only ``count`` of the entries are data and all the others
        are exactly 0 (zeroed frame columns): reducing a C-contiguous block of full
        rows is several times faster in cv2 than reducing a strided sub-view.
        """
        mean, std = cv2.meanStdDev(values)
        size = values.shape[0] * values.shape[1]
        mu_all = float(mean[0, 0])
        var_all = float(std[0, 0]) ** 2
        if count is None or count == size:
            nb, mu, m2b = size, mu_all, var_all * size
        else:
            nb = count
            total = mu_all * size
            mu = total / nb
            m2b = max((var_all + mu_all * mu_all) * size - total * mu, 0.0)
        if nb == 0:
            return
        total_n = self.n + nb
        delta = mu - self.mean
        self.mean += delta * nb / total_n
        self.m2 += m2b + delta * delta * self.n * nb / total_n
        self.n = total_n

    @property
    def variance(self) -> float:
        return self.m2 / self.n if self.n else 0.0


def _work(src: np.ndarray, buf: np.ndarray | None) -> np.ndarray:
    """``src`` itself on the fast uint8 path and for float64, else a float64 copy in ``buf``."""
    if buf is None:
        return src
    out = buf[: src.shape[0], : src.shape[1]]
    np.copyto(out, src, casting="unsafe")
    return out


def _float_buffer(crop: np.ndarray, rows: int) -> np.ndarray | None:
    if crop.dtype in (np.uint8, np.float64):
        return None
    return _workspace("float64", (rows, crop.shape[1]), np.float64)


_local = threading.local()


def _workspace(slot: str, shape: tuple[int, int], dtype: type[np.generic]) -> np.ndarray:
    """A C-contiguous scratch array of ``shape``, reused across calls in this thread.

    Band buffers are a few hundred KiB: freshly allocated they would be mmap'd and
    page-faulted on every call, which costs more than the arithmetic on a small
    window. Each thread keeps one growing flat buffer per ``(slot, dtype)``, a few
    MiB in all; callers never return views of it.
    """
    cache: dict[tuple[str, np.dtype], np.ndarray] | None = getattr(_local, "buffers", None)
    if cache is None:
        cache = _local.buffers = {}
    need = shape[0] * shape[1]
    key = (slot, np.dtype(dtype))
    buf = cache.get(key)
    if buf is None or buf.size < need:
        buf = np.empty(need, dtype)
        cache[key] = buf
    return buf[:need].reshape(shape)


# --------------------------------------------------------------------------- measures


def _sobel_bands(crop: np.ndarray) -> Iterator[tuple[np.ndarray, np.ndarray, int]]:
    """Yield ``(gx, gy, k)``: Sobel responses of a band with a 1-row halo (k valid rows).

    uint8 gives exact int16 responses; every other dtype gives float64.
    """
    rows, cols = crop.shape
    nb = _band_height(rows, _SOBEL_MARGIN, cols)
    fast = crop.dtype == np.uint8
    depth = cv2.CV_16S if fast else cv2.CV_64F
    gdtype = np.int16 if fast else np.float64
    gx = _workspace("gx", (nb + 2, cols), gdtype)
    gy = _workspace("gy", (nb + 2, cols), gdtype)
    fbuf = _float_buffer(crop, nb + 2)
    for r0, r1 in _bands(rows, _SOBEL_MARGIN, cols):
        k = r1 - r0
        src = _work(crop[r0 - 1 : r1 + 1], fbuf)
        gxv = gx[: k + 2]
        gyv = gy[: k + 2]
        cv2.Sobel(src, depth, 1, 0, dst=gxv, ksize=3)
        cv2.Sobel(src, depth, 0, 1, dst=gyv, ksize=3)
        yield gxv, gyv, k


def sobel_variance(image: np.ndarray, window: Window | None = None) -> float:
    """Variance of the squared Sobel gradient magnitude (Roh et al. 2002, eq. 11-12).

    With the Sobel kernels ``Sx = [[-1, 0, 1], [-2, 0, 2], [-1, 0, 1]]`` and
    ``Sy = Sx.T`` (sign flips do not matter), the gradient strength of eq. 11 is
    ``S = (I * Sx)**2 + (I * Sy)**2``, the *squared* gradient magnitude, as the
    paper's text reads, and the measure of eq. 12 is the population variance of
    ``S`` over the window, ``F = mean((S - mean(S))**2)``. This is the "Tenengrad
    variance" (TENV) of Pertuz et al. (2013).

    Parameters
    ----------
    image : ndarray of shape (M, N)
        Grayscale image of M rows and N columns, any real numeric dtype except bool.
    window : tuple of int (x, y, w, h), optional
        Region to measure: left column ``x``, top row ``y``, ``w`` columns, ``h``
        rows. Default: the whole image.

    Returns
    -------
    float
        The measure, ``>= 0``; ``0.0`` for a constant image. Homogeneous of degree 4
        in the intensities (``F(c * I) = c**4 * F(I)``).

    Raises
    ------
    ValueError
        If ``image`` is not a 2-D real numeric array or contains NaN/inf, or if
        ``window`` is malformed, outside the image or smaller than 3 x 3 pixels.

    Notes
    -----
    Valid convention: ``S`` is evaluated where the 3 x 3 kernel lies inside the
    window, i.e. on the window minus a 1-pixel frame, so ``(h - 2) * (w - 2)``
    values enter the variance; no pixel outside the window is read.

    uint8 images are computed exactly: int16 gradients and ``S`` in float32,
    which holds every ``S <= 2 * 1020**2`` exactly; the moments are accumulated
    in float64. Other dtypes are computed in float64.

    References
    ----------
    .. [1] Y. J. Roh, D. Y. Lee, M. Y. Kim and H. S. Cho, "A visual inspection
       system with flexible illumination and auto-focusing", Proc. SPIE 4902,
       pp. 463-475, 2002, section 4.1, eq. 11-12.
    .. [2] S. Pertuz, D. Puig and M. A. Garcia, "Analysis of focus measure operators
       for shape-from-focus", Pattern Recognition 46(5), pp. 1415-1432, 2013
       (operator TENV).
    """
    crop = _prepare(image, window, 2 * _SOBEL_MARGIN + 1, "sobel_variance")
    if crop is None:
        return 0.0
    rows, cols = crop.shape
    nb = _band_height(rows, _SOBEL_MARGIN, cols)
    # uint8: S <= 2 * 1020**2 < 2**24, so float32 holds it exactly (and cv2's
    # 16S -> 32F multiply is faster than 16S -> 32S); the sums are float64.
    sdtype = np.float32 if crop.dtype == np.uint8 else np.float64
    s = _workspace("s", (nb + 2, cols), sdtype)
    t = _workspace("t", (nb + 2, cols), sdtype)
    sdepth = cv2.CV_32F if sdtype is np.float32 else cv2.CV_64F
    moments = _Moments()
    for gx, gy, k in _sobel_bands(crop):
        sv = s[: k + 2]
        tv = t[: k + 2]
        cv2.multiply(gx, gx, dst=sv, dtype=sdepth)
        cv2.multiply(gy, gy, dst=tv, dtype=sdepth)
        cv2.add(sv, tv, dst=sv)
        # Drop the 1-pixel frame: halo rows by slicing, edge columns by zeroing.
        sv[:, 0] = 0
        sv[:, cols - 1] = 0
        moments.add_stats(sv[1 : k + 1], k * (cols - 2))
    return _finite(moments.variance, "sobel_variance")


def tenengrad(image: np.ndarray, window: Window | None = None) -> float:
    """Tenengrad: mean squared Sobel gradient magnitude (Krotkov 1987, Tenenbaum 1970).

    ``F = mean((I * Sx)**2 + (I * Sy)**2)`` with the 3 x 3 Sobel kernels of
    :func:`sobel_variance`; no threshold is applied (operator TENG of Pertuz et al.
    2013). It is the mean of the gradient strength ``S`` of Roh et al. eq. 11,
    whose variance is :func:`sobel_variance`.

    Parameters
    ----------
    image : ndarray of shape (M, N)
        Grayscale image of M rows and N columns, any real numeric dtype except bool.
    window : tuple of int (x, y, w, h), optional
        Region to measure: left column ``x``, top row ``y``, ``w`` columns, ``h``
        rows. Default: the whole image.

    Returns
    -------
    float
        The measure, ``>= 0``; ``0.0`` for a constant image. Homogeneous of degree 2.

    Raises
    ------
    ValueError
        If ``image`` is not a 2-D real numeric array or contains NaN/inf, or if
        ``window`` is malformed, outside the image or smaller than 3 x 3 pixels.

    Notes
    -----
    Valid convention: the window minus a 1-pixel frame, as for
    :func:`sobel_variance`.

    References
    ----------
    .. [1] E. Krotkov, "Focusing", Int. J. Computer Vision 1(3), pp. 223-237, 1987.
    .. [2] J. M. Tenenbaum, "Accommodation in computer vision", PhD thesis,
       Stanford University, 1970.
    .. [3] Y. J. Roh et al., Proc. SPIE 4902, 2002, section 4.1, eq. 11.
    """
    crop = _prepare(image, window, 2 * _SOBEL_MARGIN + 1, "tenengrad")
    if crop is None:
        return 0.0
    rows, cols = crop.shape
    total = 0.0
    for gx, gy, k in _sobel_bands(crop):
        for g in (gx, gy):
            g[:, 0] = 0  # drop the edge columns (see sobel_variance)
            g[:, cols - 1] = 0
            total += cv2.norm(g[1 : k + 1], cv2.NORM_L2SQR)
    return _finite(total / ((rows - 2) * (cols - 2)), "tenengrad")


def laplacian_variance(image: np.ndarray, window: Window | None = None) -> float:
    """Variance of the Laplacian (Pech-Pacheco et al. 2000).

    ``F = var(I * L)`` with the 3 x 3 Laplacian ``L = [[0, 1, 0], [1, -4, 1],
    [0, 1, 0]]`` (``cv2.Laplacian`` with ``ksize=1``), the measure Roh et al. 2002
    compare against in Fig. 7 (operator LAPV of Pertuz et al. 2013).

    Parameters
    ----------
    image : ndarray of shape (M, N)
        Grayscale image of M rows and N columns, any real numeric dtype except bool.
    window : tuple of int (x, y, w, h), optional
        Region to measure: left column ``x``, top row ``y``, ``w`` columns, ``h``
        rows. Default: the whole image.

    Returns
    -------
    float
        The measure, ``>= 0``; ``0.0`` for a constant image. Homogeneous of degree 2.

    Raises
    ------
    ValueError
        If ``image`` is not a 2-D real numeric array or contains NaN/inf, or if
        ``window`` is malformed, outside the image or smaller than 3 x 3 pixels.

    Notes
    -----
    Valid convention: the window minus a 1-pixel frame. uint8 images are computed
    exactly in int16.

    References
    ----------
    .. [1] J. L. Pech-Pacheco, G. Cristobal, J. Chamorro-Martinez and
       J. Fernandez-Valdivia, "Diatom autofocusing in brightfield microscopy: a
       comparative study", Proc. ICPR 2000, vol. 3, pp. 314-317.
    .. [2] Y. J. Roh et al., Proc. SPIE 4902, 2002, section 4.1 (ref. 13, Fig. 7).
    """
    crop = _prepare(image, window, 2 * _SOBEL_MARGIN + 1, "laplacian_variance")
    if crop is None:
        return 0.0
    rows, cols = crop.shape
    nb = _band_height(rows, _SOBEL_MARGIN, cols)
    fast = crop.dtype == np.uint8
    depth = cv2.CV_16S if fast else cv2.CV_64F
    lap = _workspace("lap", (nb + 2, cols), np.int16 if fast else np.float64)
    fbuf = _float_buffer(crop, nb + 2)
    moments = _Moments()
    for r0, r1 in _bands(rows, _SOBEL_MARGIN, cols):
        k = r1 - r0
        src = _work(crop[r0 - 1 : r1 + 1], fbuf)
        lv = lap[: k + 2]
        cv2.Laplacian(src, depth, dst=lv, ksize=1)
        lv[:, 0] = 0  # drop the edge columns (see sobel_variance)
        lv[:, cols - 1] = 0
        moments.add_stats(lv[1 : k + 1], k * (cols - 2))
    return _finite(moments.variance, "laplacian_variance")


def _median3(
    a: np.ndarray, b: np.ndarray, c: np.ndarray, out: np.ndarray, tmp: np.ndarray
) -> np.ndarray:
    """Elementwise exact median of three: ``max(min(a, b), min(max(a, b), c))``."""
    cv2.min(a, b, dst=out)
    cv2.max(a, b, dst=tmp)
    cv2.min(tmp, c, dst=tmp)
    cv2.max(out, tmp, dst=out)
    return out


def _wm_response(
    med: np.ndarray, axis: int, out: np.ndarray, tmp: np.ndarray, depth: int
) -> np.ndarray:
    """``4 * F = 2 * med[i] - med[i - 2] - med[i + 2]`` along ``axis`` into ``out``.

    ``med`` holds medians of three consecutive pixels, so ``med[i - 2]`` and
    ``med[i + 2]`` are ``Med{I[m-3], I[m-2], I[m-1]}`` and
    ``Med{I[m+1], I[m+2], I[m+3]}`` of Choi's filter (Roh et al. eq. 13).
    """
    n = med.shape[axis]
    if axis == 1:
        left, centre, right = med[:, : n - 4], med[:, 2 : n - 2], med[:, 4:]
    else:
        left, centre, right = med[: n - 4], med[2 : n - 2], med[4:]
    cv2.add(centre, centre, dst=out, dtype=depth)
    cv2.add(left, right, dst=tmp, dtype=depth)
    cv2.subtract(out, tmp, dst=out)
    return out


def weighted_median_variance(image: np.ndarray, window: Window | None = None) -> float:
    """Variance of Choi's weighted-median high-pass response (Roh et al. 2002, eq. 13-14).

    Along the columns (x), with ``Med`` the median of three pixels,

    ``Fx = -1/4 Med{I[m-3], I[m-2], I[m-1]} + 1/2 Med{I[m-1], I[m], I[m+1]}
    - 1/4 Med{I[m+1], I[m+2], I[m+3]}``,

    ``Fy`` is the same along the rows (y), ``W = Fx**2 + Fy**2`` (eq. 13) and the
    measure is the population variance of ``W`` over the window (eq. 14). The
    filter is the frequency-selective weighted median filter of Choi et al. (1999).

    Parameters
    ----------
    image : ndarray of shape (M, N)
        Grayscale image of M rows and N columns, any real numeric dtype except bool.
    window : tuple of int (x, y, w, h), optional
        Region to measure: left column ``x``, top row ``y``, ``w`` columns, ``h``
        rows. Default: the whole image.

    Returns
    -------
    float
        The measure, ``>= 0``; ``0.0`` for a constant image. Homogeneous of degree 4.

    Raises
    ------
    ValueError
        If ``image`` is not a 2-D real numeric array or contains NaN/inf, or if
        ``window`` is malformed, outside the image or smaller than 7 x 7 pixels.

    Notes
    -----
    Valid convention: ``W`` is evaluated only where all seven taps of both
    ``Fx`` and ``Fy`` lie inside the window, i.e. on the window minus a 3-pixel
    frame, so ``(h - 6) * (w - 6)`` values enter the variance.

    The medians of three are computed once per axis with elementwise min/max
    (exact for every dtype) and shifted by two pixels to form the outer taps.
    uint8 images are computed exactly in integers (``4 * Fx`` in int16,
    ``16 * W`` exactly in float32, sums in float64); other dtypes in float64.

    References
    ----------
    .. [1] Y. J. Roh, D. Y. Lee, M. Y. Kim and H. S. Cho, "A visual inspection
       system with flexible illumination and auto-focusing", Proc. SPIE 4902,
       pp. 463-475, 2002, section 4.1, eq. 13-14.
    .. [2] K. Choi, J. Lee and S. Ko, "New autofocusing technique using the
       frequency selective weighted median filter for video cameras", IEEE Trans.
       Consumer Electronics 45(3), pp. 820-827, 1999.
    """
    crop = _prepare(image, window, 2 * _WM_MARGIN + 1, "weighted_median_variance")
    if crop is None:
        return 0.0
    rows, cols = crop.shape
    m = _WM_MARGIN
    nb = _band_height(rows, m, cols)
    fast = crop.dtype == np.uint8
    depth = cv2.CV_16S if fast else cv2.CV_64F
    fdtype = np.int16 if fast else np.float64
    # uint8: 16 * W <= 2 * 510**2 is exact in float32.
    wdepth = cv2.CV_32F if fast else cv2.CV_64F
    wdtype = np.float32 if fast else np.float64
    vcols = cols - 2 * m
    mdtype = np.uint8 if fast else np.float64
    med = _workspace("med", (nb + 2 * m, cols), mdtype)
    mtmp = _workspace("mtmp", (nb + 2 * m, cols), mdtype)
    fx = _workspace("fx", (nb, vcols), fdtype)
    fy = _workspace("fy", (nb, vcols), fdtype)
    ftmp = _workspace("ftmp", (nb, vcols), fdtype)
    w = _workspace("w", (nb, vcols), wdtype)
    wtmp = _workspace("wtmp", (nb, vcols), wdtype)
    fbuf = _float_buffer(crop, nb + 2 * m)
    moments = _Moments()
    for r0, r1 in _bands(rows, m, cols):
        k = r1 - r0
        # Band with a 3-row halo, converted to float64 off the uint8 path.
        band = _work(crop[r0 - m : r1 + m], fbuf)
        # Fx on the k valid rows: medians along x over all columns.
        core = band[m : m + k]
        mx = _median3(
            core[:, : cols - 2], core[:, 1 : cols - 1], core[:, 2:],
            med[:k, : cols - 2], mtmp[:k, : cols - 2],
        )  # fmt: skip
        _wm_response(mx, 1, fx[:k], ftmp[:k], depth)
        # Fy on the valid columns: medians along y over the k + 4 rows needed.
        cband = band[:, m : cols - m]
        my = _median3(
            cband[: k + 4], cband[1 : k + 5], cband[2 : k + 6],
            med[: k + 4, :vcols], mtmp[: k + 4, :vcols],
        )  # fmt: skip
        _wm_response(my, 0, fy[:k], ftmp[:k], depth)
        wv = w[:k]
        cv2.multiply(fx[:k], fx[:k], dst=wv, dtype=wdepth)
        cv2.multiply(fy[:k], fy[:k], dst=wtmp[:k], dtype=wdepth)
        cv2.add(wv, wtmp[:k], dst=wv)
        moments.add_stats(wv)
    # The bands hold 16 * W, since 4 * Fx and 4 * Fy were computed.
    return _finite(moments.variance / 256.0, "weighted_median_variance")


def normalized_variance(image: np.ndarray, window: Window | None = None) -> float:
    """Normalised grey-level variance (Groen et al. 1985).

    ``F = var(I) / mean(I)`` over the window: the population variance of the
    intensities divided by their mean. Best overall of the measures compared by
    Sun et al. (2004). ``0.0`` when the mean is 0 (an all-zero image).

    Parameters
    ----------
    image : ndarray of shape (M, N)
        Grayscale image of M rows and N columns, any real numeric dtype except bool.
    window : tuple of int (x, y, w, h), optional
        Region to measure: left column ``x``, top row ``y``, ``w`` columns, ``h``
        rows. Default: the whole image.

    Returns
    -------
    float
        The measure, ``>= 0``; ``0.0`` for a constant image. Homogeneous of degree 1.

    Raises
    ------
    ValueError
        If ``image`` is not a 2-D real numeric array or contains NaN/inf, or if
        ``window`` is malformed or outside the image.

    Notes
    -----
    No kernel is involved: every pixel of the window counts. Intensities are
    expected to be non-negative (camera images); for signed data the variance is
    divided by ``abs(mean)`` so that the value stays non-negative.

    References
    ----------
    .. [1] F. C. A. Groen, I. T. Young and G. Ligthart, "A comparison of different
       focus functions for use in autofocus algorithms", Cytometry 6(2),
       pp. 81-91, 1985.
    .. [2] Y. Sun, S. Duthaler and B. J. Nelson, "Autofocusing in computer
       microscopy: selecting the optimal focus algorithm", Microscopy Research and
       Technique 65(3), pp. 139-149, 2004.
    """
    crop = _prepare(image, window, 1, "normalized_variance")
    if crop is None:
        return 0.0
    n = crop.shape[0] * crop.shape[1]
    if crop.dtype == np.uint8:
        # Exact: both sums are integers (cv2 returns them as float64, L2SQR to a
        # relative 1e-16, so rounding recovers them below ~2**50, i.e. for up to
        # 1e10 pixels), and var / mean = (n * sum(I**2) - sum(I)**2) / (n * sum(I))
        # is evaluated in Python ints with one final rounding.
        total = round(cv2.sumElems(crop)[0])
        total_sq = round(cv2.norm(crop, cv2.NORM_L2SQR))
        if total == 0:
            return 0.0
        return (n * total_sq - total * total) / (n * total)
    # Two-pass in float64: no cancellation for data far from zero. Overflow (values
    # near 1e308) is reported by _finite below, not as a numpy warning.
    with np.errstate(all="ignore"):
        f = crop.astype(np.float64)
        mean = float(f.mean())
        f -= mean
        var = float(np.einsum("ij,ij->", f, f)) / n
    if mean == 0.0:
        return 0.0
    return _finite(var / abs(mean), "normalized_variance")


def brenner(image: np.ndarray, window: Window | None = None) -> float:
    """Brenner's gradient, in both directions (Brenner et al. 1971).

    ``F = mean((I[:, n+2] - I[:, n])**2) + mean((I[m+2, :] - I[m, :])**2)``: the
    mean squared difference of pixels two columns apart plus that of pixels two
    rows apart. Brenner's original is the first (horizontal) term alone; the
    vertical term makes the measure respond to horizontal structure too (e.g.
    leads running along x). No threshold is applied.

    Parameters
    ----------
    image : ndarray of shape (M, N)
        Grayscale image of M rows and N columns, any real numeric dtype except bool.
    window : tuple of int (x, y, w, h), optional
        Region to measure: left column ``x``, top row ``y``, ``w`` columns, ``h``
        rows. Default: the whole image.

    Returns
    -------
    float
        The measure, ``>= 0``; ``0.0`` for a constant image. Homogeneous of degree 2.

    Raises
    ------
    ValueError
        If ``image`` is not a 2-D real numeric array or contains NaN/inf, or if
        ``window`` is malformed, outside the image or smaller than 3 x 3 pixels.

    Notes
    -----
    Valid convention: only pairs with both pixels inside the window, i.e.
    ``h * (w - 2)`` horizontal and ``(h - 2) * w`` vertical pairs.

    References
    ----------
    .. [1] J. F. Brenner, B. S. Dew, J. B. Horton, T. King, P. W. Neurath and
       W. D. Selles, "An automated microscope for cytologic research: a preliminary
       evaluation", J. Histochemistry & Cytochemistry 24(1), pp. 100-111, 1976
       (first described 1971).
    .. [2] S. Pertuz, D. Puig and M. A. Garcia, Pattern Recognition 46(5), 2013
       (operator BREN).
    """
    crop = _prepare(image, window, 2 * _SOBEL_MARGIN + 1, "brenner")
    if crop is None:
        return 0.0
    rows, cols = crop.shape
    if crop.dtype not in (np.uint8, np.float64):
        crop = crop.astype(np.float64)
    # cv2.norm(a, b, NORM_L2SQR) = sum((a - b)**2) without a temporary.
    horizontal = cv2.norm(crop[:, 2:], crop[:, : cols - 2], cv2.NORM_L2SQR)
    vertical = cv2.norm(crop[2:], crop[: rows - 2], cv2.NORM_L2SQR)
    value = horizontal / (rows * (cols - 2)) + vertical / ((rows - 2) * cols)
    return _finite(value, "brenner")


# --------------------------------------------------------------------------- registry

MEASURES: Final[dict[str, FocusMeasure]] = {
    "sobel_variance": sobel_variance,
    "weighted_median_variance": weighted_median_variance,
    "laplacian_variance": laplacian_variance,
    "tenengrad": tenengrad,
    "normalized_variance": normalized_variance,
    "brenner": brenner,
}
"""Focus measures by name; every one is ``measure(image, window) -> float``."""

DEFAULT_MEASURE: Final = "sobel_variance"
"""The measure used unless a recipe names another (Roh et al. 2002, eq. 11-12)."""


def get_measure(name: str) -> FocusMeasure:
    """Return the focus measure registered under ``name`` in :data:`MEASURES`.

    Parameters
    ----------
    name : str
        One of the keys of :data:`MEASURES`, e.g. ``"sobel_variance"``.

    Returns
    -------
    callable
        ``measure(image, window=None) -> float``.

    Raises
    ------
    ValueError
        If ``name`` is not registered; the message lists the known names.
    """
    try:
        return MEASURES[name]
    except (KeyError, TypeError):
        raise ValueError(
            f"unknown focus measure {name!r}; expected one of: {', '.join(MEASURES)}"
        ) from None
