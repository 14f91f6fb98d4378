"""Image files: their headers, checked before anything is decoded, and their decoding.

A frame of a stack is read in two steps:

1. :func:`read_header` reads the PNG ``IHDR``, the JPEG ``SOF`` or the first TIFF
   image file directory: the size, the bit depth and the channels, from a few hundred
   bytes, so that a file declaring 100000 x 100000 pixels is refused before OpenCV is
   asked to allocate them (:func:`check_header`: at most ``max_pixels``, by default
   :data:`DEFAULT_MAX_IMAGE_PIXELS`; a station file raises it with
   ``limits: {max_image_pixels: N}``), and frames of one stack can be compared
   before they are decoded.
2. :func:`read_image` decodes with ``cv2.imdecode`` and refuses what it would otherwise
   return silently: no image (a truncated or corrupt file), a JPEG that libjpeg
   decoded with a warning (``Corrupt JPEG data``, ``Premature end of JPEG file``: part
   of the picture is grey), a picture whose decoded size or depth is not what its
   header declared. What libpng, libjpeg and libtiff print while decoding is captured
   (never on the terminal) and named in the error.

Colour frames (and JPEG) are converted to grayscale with the ITU-R BT.601 weights, as
OpenCV does. Every error is an :class:`~flexinspect.errors.InputError` (exit status 2)
naming the file and what was expected.
"""

from __future__ import annotations

import contextlib
import math
import os
import struct
import sys
import tempfile
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import BinaryIO, Literal

import cv2
import numpy as np

from flexinspect.errors import InputError

#: The largest image (width x height) read when nothing raises the limit: 64 megapixels
#: (8000 x 8000), four times a 16 MPx machine-vision sensor.
DEFAULT_MAX_IMAGE_PIXELS = 64_000_000
#: The largest limit a station file may set: OpenCV's own decoding limit (2**30 pixels).
MAX_IMAGE_PIXELS_LIMIT = 1 << 30
#: Bytes of a file beyond what its pixels could need, uncompressed (metadata, ICC
#: profiles, thumbnails): a larger file is refused before it is read into memory.
FILE_SLACK_BYTES = 1 << 20

Format = Literal["PNG", "JPEG", "TIFF"]
_PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
_PNG_CHANNELS = {0: 1, 2: 3, 3: 1, 4: 2, 6: 4}  # colour type -> samples per pixel
_PNG_DEPTHS = {0: (1, 2, 4, 8, 16), 2: (8, 16), 3: (1, 2, 4, 8), 4: (8, 16), 6: (8, 16)}
# JPEG start-of-frame markers: every SOFn except DHT (C4), JPG (C8) and DAC (CC)
_JPEG_SOF = {0xC0, 0xC1, 0xC2, 0xC3, 0xC5, 0xC6, 0xC7, 0xC9, 0xCA, 0xCB, 0xCD, 0xCE, 0xCF}
_TIFF_TYPES = {1: 1, 2: 1, 3: 2, 4: 4, 5: 8, 6: 1, 7: 1, 8: 2, 9: 4, 10: 8, 11: 4, 12: 8}
_TIFF_TYPES.update({13: 4, 16: 8, 17: 8, 18: 8})
_TIFF_UNSIGNED = {1: "B", 3: "H", 4: "I", 16: "Q", 13: "I", 18: "Q"}
_TIFF_SAMPLE_FORMATS = {1: "uint", 2: "int", 3: "float", 4: "void"}
_TIFF_MAX_ENTRIES = 4096
# libjpeg's warnings after which it still returns a picture, partly grey
_JPEG_DECODER_TROUBLE = ("corrupt jpeg data", "premature end of jpeg file")


@dataclass(frozen=True)
class ImageHeader:
    """What an image file declares about its picture, before any decoding."""

    format: Format
    width: int
    height: int
    bit_depth: int = 8
    channels: int = 1
    sample_format: str = "uint"
    data_end: int | None = None  # TIFF: the end of the last strip or tile, in bytes

    @property
    def pixels(self) -> int:
        return self.width * self.height

    @property
    def depth_class(self) -> int | None:
        """8 or 16: the bits of the decoded samples (1-, 2- and 4-bit PNG decode to 8,
        12-bit JPEG to 16); None for what is not read (float, signed, 32-bit)."""
        if self.sample_format != "uint" or not 1 <= self.bit_depth <= 16:
            return None
        return 8 if self.bit_depth <= 8 else 16

    @property
    def raw_bytes(self) -> int:
        """The size of the pixels uncompressed."""
        return self.pixels * self.channels * max(1, math.ceil(self.bit_depth / 8))

    def describe(self) -> str:
        """``640 x 480 px, 8-bit`` (and ``colour`` or ``float`` where it applies)."""
        kind = "float" if self.sample_format == "float" else f"{self.bit_depth}-bit"
        if self.sample_format == "int":
            kind = f"signed {kind}"
        colour = ", colour" if self.channels >= 3 else ""
        return f"{self.width} x {self.height} px, {kind}{colour}"


# -- headers --------------------------------------------------------------------------


class _Bad(Exception):
    """A header that cannot be read (becomes an InputError naming the file)."""


def read_header(path: str | Path) -> ImageHeader:
    """The header of a PNG, JPEG or TIFF file (nothing is decoded).

    Raises
    ------
    InputError
        When the file is missing, not one of these formats, or its header is truncated
        or inconsistent.
    """
    path = Path(path)
    try:
        with path.open("rb") as fh:
            size = os.fstat(fh.fileno()).st_size
            head = fh.read(16)
            try:
                if head.startswith(_PNG_SIGNATURE):
                    return _png_header(fh)
                if head.startswith(b"\xff\xd8"):
                    return _jpeg_header(fh)
                if head[:4] in (b"II*\x00", b"MM\x00*", b"II+\x00", b"MM\x00+"):
                    return _tiff_header(fh, size)
            except _Bad as exc:
                raise InputError(f"{path}: {exc}") from None
            except (struct.error, ValueError, OverflowError):
                raise InputError(f"{path}: the image header is truncated or corrupt") from None
    except FileNotFoundError:
        raise InputError(f"{path}: no such image file") from None
    except IsADirectoryError:
        raise InputError(f"{path}: is a directory; expected an image file") from None
    except OSError as exc:
        raise InputError(f"{path}: cannot read the image ({exc.strerror or exc})") from None
    what = "an empty file" if size == 0 else "not a PNG, TIFF or JPEG file"
    raise InputError(f"{path}: {what}; expected a PNG, TIFF or JPEG image")


def _read(fh: BinaryIO, n: int, what: str) -> bytes:
    data = fh.read(n)
    if len(data) < n:
        raise _Bad(f"truncated: the file ends inside the {what}")
    return data


def _png_header(fh: BinaryIO) -> ImageHeader:
    fh.seek(8)
    length, kind = struct.unpack(">I4s", _read(fh, 8, "PNG header"))
    if kind != b"IHDR" or length != 13:
        raise _Bad("corrupt PNG: the first chunk is not a 13-byte IHDR")
    width, height, depth, colour, _comp, _filt, _lace = struct.unpack(
        ">IIBBBBB", _read(fh, 13, "PNG header")
    )
    if colour not in _PNG_CHANNELS or depth not in _PNG_DEPTHS[colour]:
        raise _Bad(f"corrupt PNG: colour type {colour} with bit depth {depth} does not exist")
    if not (0 < width < 2**31 and 0 < height < 2**31):
        raise _Bad(f"corrupt PNG: the header declares {width} x {height} px")
    channels = 3 if colour == 3 else _PNG_CHANNELS[colour]  # a palette decodes to BGR
    return ImageHeader("PNG", width, height, depth, channels)


def _jpeg_header(fh: BinaryIO) -> ImageHeader:
    fh.seek(2)
    while True:
        byte = _read(fh, 1, "JPEG markers")
        if byte != b"\xff":
            raise _Bad("corrupt JPEG: expected a marker before the frame header")
        marker = _read(fh, 1, "JPEG markers")[0]
        while marker == 0xFF:  # fill bytes
            marker = _read(fh, 1, "JPEG markers")[0]
        if marker == 0x01 or 0xD0 <= marker <= 0xD7:  # TEM, RSTn: no length
            continue
        if marker in (0xD9, 0xDA):
            raise _Bad("corrupt JPEG: no frame header (SOF) before the image data")
        (length,) = struct.unpack(">H", _read(fh, 2, "JPEG segment"))
        if length < 2:
            raise _Bad(f"corrupt JPEG: a segment of length {length}")
        if marker in _JPEG_SOF:
            precision, height, width, components = struct.unpack(
                ">BHHB", _read(fh, 6, "JPEG frame header")
            )
            if width == 0 or height == 0:
                raise _Bad(f"unsupported JPEG: the frame header declares {width} x {height} px")
            return ImageHeader("JPEG", width, height, precision, components)
        fh.seek(length - 2, os.SEEK_CUR)


def _tiff_header(fh: BinaryIO, size: int) -> ImageHeader:
    fh.seek(0)
    order = "<" if _read(fh, 2, "TIFF header") == b"II" else ">"
    (magic,) = struct.unpack(order + "H", _read(fh, 2, "TIFF header"))
    big = magic == 43
    if big:
        bytesize, _zero, ifd = struct.unpack(order + "HHQ", _read(fh, 12, "TIFF header"))
        if bytesize != 8:
            raise _Bad(f"corrupt BigTIFF: offsets of {bytesize} bytes")
    else:
        (ifd,) = struct.unpack(order + "I", _read(fh, 4, "TIFF header"))
    if not 8 <= ifd < size:
        raise _Bad(
            f"truncated or corrupt TIFF: its image directory at byte {ifd} lies outside "
            f"the file ({size} bytes)"
        )
    fh.seek(ifd)
    count_fmt, entry_size, value_size = ("Q", 20, 8) if big else ("H", 12, 4)
    (n,) = struct.unpack(order + count_fmt, _read(fh, 8 if big else 2, "TIFF directory"))
    if not 0 < n <= _TIFF_MAX_ENTRIES:
        raise _Bad(f"corrupt TIFF: an image directory of {n} entries")
    raw = _read(fh, n * entry_size, "TIFF directory")
    tags: dict[int, tuple[int, int, bytes]] = {}
    for k in range(n):
        entry = raw[k * entry_size : (k + 1) * entry_size]
        tag, kind = struct.unpack(order + "HH", entry[:4])
        (count,) = struct.unpack(order + ("Q" if big else "I"), entry[4 : 4 + value_size])
        tags[tag] = (kind, count, entry[4 + value_size :])

    def values(tag: int, default: list[int] | None = None) -> list[int]:
        if tag not in tags:
            if default is None:
                raise _Bad(f"corrupt TIFF: the image directory lacks tag {tag}")
            return default
        kind, count, field = tags[tag]
        if kind not in _TIFF_UNSIGNED:
            raise _Bad(f"corrupt TIFF: tag {tag} has type {kind}, expected an integer")
        nbytes = count * _TIFF_TYPES[kind]
        if nbytes <= value_size:
            data = field[:nbytes]
        else:
            (offset,) = struct.unpack(order + ("Q" if big else "I"), field)
            if offset + nbytes > size:
                raise _Bad(
                    f"truncated TIFF: the values of tag {tag} (bytes {offset}..{offset + nbytes})"
                    f" lie beyond the end of the file ({size} bytes)"
                )
            fh.seek(offset)
            data = _read(fh, nbytes, "TIFF values")
        dtype = np.dtype(order + _TIFF_UNSIGNED[kind])
        return [int(v) for v in np.frombuffer(data, dtype)] if count else []

    width, height = values(256)[:1], values(257)[:1]
    if not width or not height or width[0] == 0 or height[0] == 0:
        raise _Bad("corrupt TIFF: the image directory declares no size")
    samples = values(277, [1])[0]
    bits = values(258, [1] * samples)
    sample_format = _TIFF_SAMPLE_FORMATS.get(values(339, [1])[0], "void")
    if len(set(bits)) > 1:
        raise _Bad(f"unsupported TIFF: samples of different bit depths {bits}")
    end = None
    for offsets_tag, counts_tag in ((273, 279), (324, 325)):
        if offsets_tag in tags and counts_tag in tags:
            offsets, counts = values(offsets_tag), values(counts_tag)
            if offsets and len(offsets) == len(counts):
                end = max(o + c for o, c in zip(offsets, counts, strict=True))
    header = ImageHeader("TIFF", width[0], height[0], bits[0], samples, sample_format, end)
    if end is not None and end > size:
        raise _Bad(
            f"truncated TIFF: its image data runs to byte {end} but the file has {size} bytes"
        )
    return header


def check_header(
    path: str | Path, header: ImageHeader, *, max_pixels: int = DEFAULT_MAX_IMAGE_PIXELS
) -> None:
    """Refuse a header before decoding: more than ``max_pixels``, or samples that are
    not 8- or 16-bit unsigned integers."""
    if header.pixels > max_pixels:
        raise InputError(
            f"{path}: the {header.format} header declares {header.width} x {header.height} "
            f"px ({header.pixels / 1e6:.6g} megapixels), more than the limit of "
            f"{max_pixels / 1e6:.6g} megapixels; expected a smaller image (a station file "
            "raises the limit with limits: {max_image_pixels: N})"
        )
    if header.depth_class is None:
        raise InputError(
            f"{path}: {header.describe()} {header.format}; expected 8- or 16-bit unsigned samples"
        )


# -- decoding -------------------------------------------------------------------------


@contextlib.contextmanager
def _stderr_captured() -> Iterator[list[str]]:
    """Capture what C libraries write to file descriptor 2 (libpng, libjpeg, libtiff
    and OpenCV's log print there): the lines land in the yielded list."""
    lines: list[str] = []
    try:
        sys.stderr.flush()
        saved = os.dup(2)
    except (OSError, ValueError, AttributeError):  # no descriptor 2: nothing to capture
        yield lines
        return
    try:
        with tempfile.TemporaryFile() as tmp:
            os.dup2(tmp.fileno(), 2)
            try:
                yield lines
            finally:
                os.dup2(saved, 2)
                tmp.seek(0)
                text = tmp.read().decode("utf-8", "replace")
                lines.extend(line.strip() for line in text.splitlines() if line.strip())
    finally:
        os.close(saved)


def _decoder_said(lines: list[str]) -> str:
    """The decoder's last message, without OpenCV's log prefix."""
    if not lines:
        return ""
    line = lines[-1]
    if "TIFF_Error" in line or "TIFF_Warning" in line:
        line = line.split("TIFF_Error", 1)[-1].split("TIFF_Warning", 1)[-1].strip()
    return line


def read_image(
    path: str | Path,
    *,
    max_pixels: int = DEFAULT_MAX_IMAGE_PIXELS,
    header: ImageHeader | None = None,
) -> np.ndarray:
    """Read an image file as a 2-D grayscale uint8 or uint16 array.

    The header is read (or ``header`` is taken as read) and checked first
    (:func:`check_header`); the file is then decoded and the picture must be what the
    header declared. PNG and TIFF at 8 or 16 bits are read as they are; JPEG and colour
    images are converted to grayscale (ITU-R BT.601 weights, as OpenCV does).

    Raises
    ------
    InputError
        When the file is missing, too large, truncated or corrupt, or not 8/16-bit.
    """
    path = Path(path)
    header = header or read_header(path)
    check_header(path, header, max_pixels=max_pixels)
    try:
        size = path.stat().st_size
        if size > 2 * header.raw_bytes + FILE_SLACK_BYTES:
            raise InputError(
                f"{path}: the file has {size} bytes, more than any encoding of its "
                f"{header.describe()} picture needs; expected a single image"
            )
        data = np.fromfile(path, dtype=np.uint8)
    except FileNotFoundError:
        raise InputError(f"{path}: no such image file") from None
    except OSError as exc:
        raise InputError(f"{path}: cannot read the image ({exc.strerror or exc})") from None
    with _stderr_captured() as said:
        try:
            image = cv2.imdecode(data, cv2.IMREAD_UNCHANGED)
        except cv2.error as exc:
            raise InputError(
                f"{path}: OpenCV cannot decode the {header.format} image "
                f"({str(exc).strip().splitlines()[-1]})"
            ) from None
    message = _decoder_said(said)
    if image is None:
        why = f" ({message})" if message else ""
        raise InputError(
            f"{path}: cannot decode the {header.format} image{why}; the file is truncated "
            "or corrupt"
        )
    if header.format == "JPEG" and any(
        trouble in line.lower() for line in said for trouble in _JPEG_DECODER_TROUBLE
    ):
        raise InputError(
            f"{path}: corrupt JPEG ({message}); part of the picture could not be decoded"
        )
    gray = to_gray(image)
    if gray.dtype not in (np.uint8, np.uint16):
        raise InputError(f"{path}: {gray.dtype} image, expected 8- or 16-bit grayscale")
    decoded = (int(gray.shape[1]), int(gray.shape[0]), 8 * gray.dtype.itemsize)
    if decoded != (header.width, header.height, header.depth_class):
        raise InputError(
            f"{path}: decoded as {decoded[0]} x {decoded[1]} px, {decoded[2]}-bit, but its "
            f"header declares {header.describe()}; the file is corrupt"
        )
    return gray


def to_gray(image: np.ndarray) -> np.ndarray:
    """A colour (BGR or BGRA, as OpenCV decodes and captures) or one-channel image as a
    contiguous 2-D grayscale array (ITU-R BT.601 weights)."""
    if image.ndim == 3:
        code = cv2.COLOR_BGRA2GRAY if image.shape[2] == 4 else cv2.COLOR_BGR2GRAY
        image = image[:, :, 0] if image.shape[2] <= 2 else cv2.cvtColor(image, code)
    return np.ascontiguousarray(image)


#: PNG encoder settings of :func:`write_image` with ``smallest``: zlib level 9 with the
#: filtered strategy, the smallest lossless PNG OpenCV writes (on simulated 8-bit
#: frames of tray-16: 0.41 bytes per pixel against 0.48 at level 1, at about ten times
#: the encoding time; decoding is as fast).
SMALLEST_PNG = (
    cv2.IMWRITE_PNG_COMPRESSION,
    9,
    cv2.IMWRITE_PNG_STRATEGY,
    cv2.IMWRITE_PNG_STRATEGY_FILTERED,
)


def write_image(path: str | Path, image: np.ndarray, *, smallest: bool = False) -> None:
    """Write a 2-D uint8/uint16 image as PNG or TIFF (by the suffix).

    ``smallest``: as small as the format allows, losslessly (PNG: :data:`SMALLEST_PNG`;
    TIFF: deflate), for recordings meant to be kept; slower to write, not to read.
    """
    path = Path(path)
    if image.ndim != 2 or image.dtype not in (np.uint8, np.uint16):
        raise ValueError(
            f"image must be 2-D uint8 or uint16, got {image.dtype} of shape {image.shape}"
        )
    suffix = (path.suffix or ".png").lower()
    params: list[int] = []
    if smallest:
        params = list(SMALLEST_PNG) if suffix == ".png" else []
        if suffix in (".tif", ".tiff"):
            params = [cv2.IMWRITE_TIFF_COMPRESSION, 8]  # 8: Adobe deflate
    ok, buf = cv2.imencode(suffix, image, params)
    if not ok:
        raise InputError(f"{path}: cannot encode the image as {path.suffix}")
    buf.tofile(path)
