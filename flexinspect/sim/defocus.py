"""Height-dependent defocus: each height layer blurs by its own distance from focus.

Thin lens, object side: a point at distance dz from the focal plane images as a blur
circle of diameter ``c = blur_per_mm * |dz|`` (``blur_per_mm = aperture / working
distance``). We blur with a Gaussian of the pillbox's standard deviation ``c / 4``, in
quadrature with the in-focus floor::

    sigma_px = sqrt((blur_per_mm * |dz| / 4 / pixel_size)^2 + floor_px^2)

The height map is cut into layers ``defocus_layer_mm`` thick; each layer's part of the
image (image times the layer's mask) is blurred with its own sigma and the results are
summed. That is linear in the image, so blurring a superposition of basis images equals
the superposition of the blurred basis images exactly. Layers whose sigmas agree within
``SIGMA_STEP_PX`` are blurred with one sigma.

A layer is held as *pieces*, one per owner (a part, or the bare stage): the pixels of
that layer on that part, in the part's own box. The blur is additive (nothing occludes
anything), so each piece can be blurred on its own, over its box padded by the kernel's
reach, and the results summed: the same image as blurring the whole layer at once, but a
tray of N parts costs about the stage plus N parts' boxes, not N times the field. Pieces
of one sigma whose padded boxes overlap enough (the union no larger than the two boxes)
are blurred together, in one buffer; :func:`_defocus_union` is the former way, every
sigma over the union box of its layers, kept as the reference.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

from flexinspect.sim.scene import CameraModel

SIGMA_STEP_PX = 0.1
_MIN_SIGMA_PX = 0.15
_SPARSE = 0.25  # a piece covering less of its box than this lists its pixels

Box = tuple[int, int, int, int]  # r0, r1, c0, c1 (half-open)


@dataclass(frozen=True)
class LayerPiece:
    """The part of one height layer on one owner (a part or the stage), in its box.

    With anti-aliased edge pixels, those pixels are 0 in ``mask``; the piece holds instead
    the ones its sub-samples reach (``edge_index`` into the edge pixels, at
    ``edge_rows``, ``edge_cols``) and each sub-sample's weight in this layer,
    ``edge_weight`` (n, k2): 1 / k2 where the sample lies in the layer, else 0.
    """

    mask: np.ndarray  # float32, (r1 - r0, c1 - c0)
    box: Box
    edge_index: np.ndarray | None = None
    edge_rows: np.ndarray | None = None
    edge_cols: np.ndarray | None = None
    edge_weight: np.ndarray | None = None
    owner: int = 0
    # A sparse piece (a ring, a row of lead tips) also lists its pixels, absolute
    # (rows, cols): copying them costs their number, not the box's area.
    pixels: tuple[np.ndarray, np.ndarray] | None = None


@dataclass(frozen=True)
class HeightLayer:
    """One slice of the height map: its mean height and its pieces (disjoint, one per owner)."""

    height_mm: float
    pieces: tuple[LayerPiece, ...]

    @property
    def box(self) -> Box:
        """The bounding box of all the pieces."""
        return _union([p.box for p in self.pieces])


def _union(boxes: list[Box]) -> Box:
    return (
        min(b[0] for b in boxes),
        max(b[1] for b in boxes),
        min(b[2] for b in boxes),
        max(b[3] for b in boxes),
    )


def _owner_boxes(owner: np.ndarray) -> dict[int, Box]:
    """Bounding box of the pixels of each owner value (non-negative; 0, the stage, too)."""
    rows, cols = owner.shape
    n = int(owner.max()) + 1
    in_row = np.zeros((n, rows), bool)
    in_col = np.zeros((n, cols), bool)
    r = np.broadcast_to(np.arange(rows)[:, None], owner.shape)
    c = np.broadcast_to(np.arange(cols)[None, :], owner.shape)
    in_row[owner, r] = True
    in_col[owner, c] = True
    boxes: dict[int, Box] = {}
    for v in np.flatnonzero(in_row.any(axis=1)):
        rs, cs = np.flatnonzero(in_row[v]), np.flatnonzero(in_col[v])
        boxes[int(v)] = (int(rs[0]), int(rs[-1]) + 1, int(cs[0]), int(cs[-1]) + 1)
    return boxes


def height_layers(
    height: np.ndarray,
    step_mm: float,
    edges: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None,
    *,
    owner: np.ndarray | None = None,
) -> list[HeightLayer]:
    """Cut the height map (mm) into layers ``step_mm`` thick (the stage plane is one).

    ``edges``, optional, is ``(rows, cols, heights)`` of the anti-aliased edge pixels,
    ``heights`` of shape (n, k2) the heights of each pixel's sub-samples: each sub-sample
    belongs to the layer of its own height (see :class:`LayerPiece`), so the light of
    an edge pixel is blurred by the defocus of the surface it comes from.

    ``owner``, optional, is a map of non-negative integers of the same shape as
    ``height`` (the renderer's part labels, 0 = the stage): each layer is split into one
    piece per owner value, and an edge pixel's sub-samples go to the piece of ``owner``
    at that pixel. Without it every layer is one piece.
    """
    bins = np.rint(height / step_mm).astype(np.int32)
    if owner is None:
        owner = np.zeros(bins.shape, np.int32)
    elif owner.shape != bins.shape or owner.min() < 0:
        raise ValueError("owner must be a map of non-negative integers, one per pixel")
    rr = cc = sub_h = sub_bins = None
    is_edge = None
    k2 = 1
    if edges is not None and len(edges[0]):
        rr, cc, sub_h = edges
        sub_bins = np.rint(sub_h / step_mm).astype(np.int32)
        k2 = sub_bins.shape[1]
        is_edge = np.zeros(bins.shape, bool)
        is_edge[rr, cc] = True
    # Per layer (bin): its pieces, and the sum and count of its heights for the mean.
    found: dict[int, list[LayerPiece]] = {}
    sums: dict[int, list[float]] = {}
    for o, (r0, r1, c0, c1) in sorted(_owner_boxes(owner).items()):
        own = owner[r0:r1, c0:c1] == o
        crop_bins = bins[r0:r1, c0:c1]
        crop_h = height[r0:r1, c0:c1]
        plain = own if is_edge is None else own & ~is_edge[r0:r1, c0:c1]
        values = np.unique(crop_bins[plain])
        e_idx = None
        if sub_bins is not None:
            assert rr is not None and cc is not None and sub_h is not None
            e_idx = np.flatnonzero(owner[rr, cc] == o)
            values = np.union1d(values, np.unique(sub_bins[e_idx]))
        for b in values:
            m = plain & (crop_bins == b)
            m_any = m if e_idx is None else m.copy()
            idx = inside = None
            if e_idx is not None:
                assert rr is not None and cc is not None and sub_bins is not None
                inside_all = sub_bins[e_idx] == b
                sel = inside_all.any(axis=1)
                idx = e_idx[sel]
                inside = inside_all[sel]
                m_any[rr[idx] - r0, cc[idx] - c0] = True
            prow = np.flatnonzero(m_any.any(axis=1))
            pcol = np.flatnonzero(m_any.any(axis=0))
            a0, a1 = int(prow[0]), int(prow[-1]) + 1
            b0, b1 = int(pcol[0]), int(pcol[-1]) + 1
            box = (r0 + a0, r0 + a1, c0 + b0, c0 + b1)
            crop = m[a0:a1, b0:b1].astype(np.float32)
            listed = None
            if np.count_nonzero(m) < _SPARSE * crop.size:
                pr, pc = np.nonzero(m)
                listed = (pr + r0, pc + c0)
            acc = sums.setdefault(int(b), [0.0, 0.0, 0.0, 0.0])
            hs = crop_h[m]
            acc[0] += float(hs.sum(dtype=np.float64))
            acc[1] += hs.size
            if idx is None or inside is None:
                found.setdefault(int(b), []).append(LayerPiece(crop, box, owner=o, pixels=listed))
                continue
            assert rr is not None and cc is not None and sub_h is not None
            sh = sub_h[idx][inside]
            acc[2] += float(sh.sum(dtype=np.float64))
            acc[3] += sh.size
            weight = inside.astype(np.float32) / np.float32(k2)
            piece = LayerPiece(crop, box, idx, rr[idx], cc[idx], weight, o, listed)
            found.setdefault(int(b), []).append(piece)
    layers = []
    for b in sorted(found):
        s, n, es, en = sums[b]
        h = s / n if n else es / en
        layers.append(HeightLayer(h, tuple(found[b])))
    return layers


def blur_sigma_px(camera: CameraModel, focal_height_mm: float, height_mm: float) -> float:
    """Gaussian sigma (pixels) of a surface at ``height_mm`` with focus at ``focal_height_mm``."""
    c = camera.blur_per_mm_value * abs(focal_height_mm - height_mm)
    s = c / 4 / camera.pixel_size_mm
    return math.hypot(s, camera.blur_floor_px)


def focal_height(camera: CameraModel, z_mm: float) -> float:
    """Height above the stage surface of the plane in focus with the z stage at ``z_mm``."""
    return z_mm + camera.focal_height_at_zero_mm


def _margin(sigma: float) -> int:
    """How far (pixels) the kernel of ``sigma`` reaches: OpenCV's radius is at most 4 sigma + 1."""
    return math.ceil(4 * sigma) + 1 if sigma >= _MIN_SIGMA_PX else 0


def _area(b: Box) -> int:
    return (b[1] - b[0]) * (b[3] - b[2])


def _pad(b: Box, margin: int, rows: int, cols: int) -> Box:
    return (
        max(b[0] - margin, 0),
        min(b[1] + margin, rows),
        max(b[2] - margin, 0),
        min(b[3] + margin, cols),
    )


Cluster = tuple[Box, list[int]]  # a padded box and the indices of the pieces in it


def _clusters_per_piece(
    pieces: list[LayerPiece], margin: int, rows: int, cols: int
) -> list[Cluster]:
    """Clusters of padded piece boxes of one sigma, each blurred in one buffer.

    A piece joins a cluster of its own owner when their union box is no larger than the
    two boxes (boxes that do not overlap never qualify); then every cluster that lies
    inside the largest one (the stage's, when the stage is in this sigma: the whole
    field) joins it. Returns (padded box, indices into ``pieces``), largest first.
    """
    padded = [_pad(p.box, margin, rows, cols) for p in pieces]
    per_owner: dict[int, list[Cluster]] = {}
    for k in sorted(range(len(pieces)), key=lambda k: -_area(padded[k])):
        box = padded[k]
        out = per_owner.setdefault(pieces[k].owner, [])
        a = _area(box)
        for c, (cbox, members) in enumerate(out):
            u = _union([cbox, box])
            if _area(u) <= _area(cbox) + a:
                members.append(k)
                out[c] = (u, members)
                break
        else:
            out.append((box, [k]))
    clusters = sorted((c for cs in per_owner.values() for c in cs), key=lambda c: -_area(c[0]))
    if len(clusters) < 2:
        return clusters
    (R0, R1, C0, C1), members = clusters[0]
    rest: list[Cluster] = [clusters[0]]
    for box, group in clusters[1:]:
        if box[0] >= R0 and box[1] <= R1 and box[2] >= C0 and box[3] <= C1:
            members.extend(group)
        else:
            rest.append((box, group))
    return rest


def _clusters_union(pieces: list[LayerPiece], margin: int, rows: int, cols: int) -> list[Cluster]:
    """One cluster: the union box of all the pieces, padded (the former way)."""
    return [(_pad(_union([p.box for p in pieces]), margin, rows, cols), list(range(len(pieces))))]


@dataclass(frozen=True)
class LayerLight:
    """What one image puts into each piece of the layers; the same at every focus.

    ``edge[i][j]``: the share of the edge pixels' light of ``layers[i].pieces[j]`` (None
    where it holds no edge pixels); ``dark[i][j]``: that piece gets no light at all (the
    backlight's image is 0 on every part), so blurring it can be skipped.
    """

    edge: list[list[np.ndarray | None]]
    dark: list[list[bool]]


def layer_light(
    images: np.ndarray, layers: list[HeightLayer], edge_samples: np.ndarray | None = None
) -> LayerLight:
    """The :class:`LayerLight` of ``images`` (and its edge sub-samples' radiance, (n, k2)).

    A renderer computes it once per source and hands it to every :func:`defocus` of it.
    """
    images = np.asarray(images, np.float32)
    edge = _edge_values(images, layers, edge_samples)
    dark = []
    for layer, values in zip(layers, edge, strict=True):
        flags = []
        for p, v in zip(layer.pieces, values, strict=True):
            a0, a1, b0, b1 = p.box
            crop = images[a0:a1, b0:b1]
            lit = np.any(crop * (p.mask[..., None] if crop.ndim == 3 else p.mask))
            flags.append(not lit and (v is None or not np.any(v)))
        dark.append(flags)
    return LayerLight(edge, dark)


def _edge_values(
    images: np.ndarray, layers: list[HeightLayer], edge_samples: np.ndarray | None
) -> list[list[np.ndarray | None]]:
    """Each piece's share of its edge pixels' light: from the sub-samples' radiance where
    given (a 2-D image), else the pixel's value shared by the sub-samples' coverage."""
    out: list[list[np.ndarray | None]] = []
    for layer in layers:
        values: list[np.ndarray | None] = []
        for p in layer.pieces:
            if p.edge_weight is None or p.edge_index is None:
                values.append(None)
            elif edge_samples is not None and images.ndim == 2:
                values.append((edge_samples[p.edge_index] * p.edge_weight).sum(axis=1))
            else:
                assert p.edge_rows is not None and p.edge_cols is not None
                cover = p.edge_weight.sum(axis=1)
                px = images[p.edge_rows, p.edge_cols]
                values.append(px * (cover[:, None] if images.ndim == 3 else cover))
        out.append(values)
    return out


def defocus(
    images: np.ndarray,
    layers: list[HeightLayer],
    sigmas: list[float],
    edge_samples: np.ndarray | None = None,
    *,
    light: LayerLight | None = None,
) -> np.ndarray:
    """Blur ``images`` (rows, cols) or (rows, cols, channels) layer by layer.

    ``sigmas[i]`` is the Gaussian sigma in pixels of ``layers[i]``. ``edge_samples``
    (n, k2), for a 2-D image, is the radiance of the sub-samples of the anti-aliased
    edge pixels the layers refer to; without it an edge pixel's value is shared among
    the layers by their coverage. ``light``, optional, is :func:`layer_light` of the same
    image and samples, computed once for many sigmas. Linear in ``images`` (and
    ``edge_samples``). Each layer's pieces blur over their own padded boxes (see the
    module's docstring).
    """
    return _defocus(images, layers, sigmas, edge_samples, light, per_piece=True)


def _defocus_union(
    images: np.ndarray,
    layers: list[HeightLayer],
    sigmas: list[float],
    edge_samples: np.ndarray | None = None,
    *,
    light: LayerLight | None = None,
) -> np.ndarray:
    """:func:`defocus` as it was: each sigma over the union box of its layers (the reference)."""
    return _defocus(images, layers, sigmas, edge_samples, light, per_piece=False)


def _defocus(
    images: np.ndarray,
    layers: list[HeightLayer],
    sigmas: list[float],
    edge_samples: np.ndarray | None,
    light: LayerLight | None,
    *,
    per_piece: bool,
) -> np.ndarray:
    if len(layers) != len(sigmas):
        raise ValueError("need one sigma per layer")
    images = np.asarray(images, np.float32)
    rows, cols = images.shape[:2]
    channels = images.shape[2:]
    edge = light.edge if light is not None else _edge_values(images, layers, edge_samples)
    dark = light.dark if light is not None and per_piece else None
    cluster = _clusters_per_piece if per_piece else _clusters_union
    out: np.ndarray | None = None
    scratch = np.empty(0, np.float32)  # reused buffers for the clusters' light
    groups: dict[int, list[int]] = {}
    for i, s in enumerate(sigmas):
        groups.setdefault(round(s / SIGMA_STEP_PX), []).append(i)
    for key, members in groups.items():
        sigma = key * SIGMA_STEP_PX
        where = [
            (i, j)
            for i in members
            for j in range(len(layers[i].pieces))
            if dark is None or not dark[i][j]
        ]
        if not where:
            continue
        pieces = [layers[i].pieces[j] for i, j in where]
        for box, group in cluster(pieces, _margin(sigma), rows, cols):
            R0, R1, C0, C1 = box
            shape = (R1 - R0, C1 - C0, *channels)
            whole = shape == images.shape
            first = pieces[group[0]]
            fills = first.box == box
            if whole:  # a fresh buffer: it becomes the output
                part = np.zeros(shape, np.float32) if not fills else np.empty(shape, np.float32)
            else:
                size = math.prod(shape)
                if scratch.size < size:
                    scratch = np.empty(size, np.float32)
                part = scratch[:size].reshape(shape)
                if not fills:
                    part.fill(0.0)
            for n, k in enumerate(group):
                p = pieces[k]
                if p.pixels is not None and not (n == 0 and fills):
                    pr, pc = p.pixels
                    part[pr - R0, pc - C0] += images[pr, pc]
                    continue
                a0, a1, b0, b1 = p.box
                crop = images[a0:a1, b0:b1]
                mask = p.mask[..., None] if crop.ndim == 3 else p.mask
                dst = part[a0 - R0 : a1 - R0, b0 - C0 : b1 - C0]
                if n == 0:  # onto zeros, or filling the buffer: no temporary
                    np.multiply(crop, mask, out=dst)
                else:
                    dst += crop * mask
            for k in group:
                p = pieces[k]
                i, j = where[k]
                value = edge[i][j]
                if value is None:
                    continue
                assert p.edge_rows is not None and p.edge_cols is not None
                part[p.edge_rows - R0, p.edge_cols - C0] += value
            if sigma >= _MIN_SIGMA_PX:
                part = cv2.GaussianBlur(
                    part, (0, 0), sigma, dst=part, borderType=cv2.BORDER_REFLECT
                ).astype(np.float32, copy=False)  # (float32 in, float32 out: no copy)
                if part.ndim != images.ndim:  # cv2 drops a single channel
                    part = part.reshape(shape)
            if out is None and whole:
                out = part  # the first buffer is the whole field: no zeros, no sum
            else:
                if out is None:
                    out = np.zeros(images.shape, np.float32)
                out[R0:R1, C0:C1] += part
    if out is None:
        out = np.zeros(images.shape, np.float32)
    return out
