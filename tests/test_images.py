"""Image files: headers read and checked before decoding, and decoding that refuses a
truncated, corrupt or oversized file with one line naming it."""

from __future__ import annotations

import struct
import zlib
from pathlib import Path

import cv2
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from flexinspect.errors import InputError
from flexinspect.images import (
    DEFAULT_MAX_IMAGE_PIXELS,
    check_header,
    read_header,
    read_image,
    write_image,
)


def _chunk(kind: bytes, data: bytes) -> bytes:
    return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data))


def png_declaring(width: int, height: int, depth: int = 8, colour: int = 0) -> bytes:
    """A tiny PNG whose header declares ``width`` x ``height`` (its data is empty)."""
    ihdr = struct.pack(">IIBBBBB", width, height, depth, colour, 0, 0, 0)
    return (
        b"\x89PNG\r\n\x1a\n"
        + _chunk(b"IHDR", ihdr)
        + _chunk(b"IDAT", zlib.compress(b""))
        + _chunk(b"IEND", b"")
    )


def noise(shape: tuple[int, ...], dtype: type = np.uint8, seed: int = 0) -> np.ndarray:
    top = 255 if dtype is np.uint8 else 65535
    return np.random.default_rng(seed).integers(0, top, shape).astype(dtype)


# -- headers --------------------------------------------------------------------------


@settings(
    max_examples=40, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture]
)
@given(
    rows=st.integers(1, 70),
    cols=st.integers(1, 70),
    channels=st.sampled_from([1, 3, 4]),
    sixteen=st.booleans(),
    suffix=st.sampled_from([".png", ".tif", ".jpg"]),
)
def test_header_is_what_opencv_decodes(
    tmp_path: Path, rows: int, cols: int, channels: int, sixteen: bool, suffix: str
) -> None:
    dtype = np.uint16 if sixteen and suffix != ".jpg" else np.uint8
    shape = (rows, cols) if channels == 1 else (rows, cols, channels)
    path = tmp_path / f"h{suffix}"
    assert cv2.imwrite(str(path), noise(shape, dtype))
    header = read_header(path)
    decoded = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    assert (header.height, header.width) == decoded.shape[:2]
    assert header.depth_class == 8 * decoded.dtype.itemsize
    assert header.channels == (1 if decoded.ndim == 2 else decoded.shape[2])
    image = read_image(path)
    assert image.shape == (rows, cols) and image.dtype == dtype


def test_header_agrees_with_pillow(tmp_path: Path) -> None:
    """A second, independent reader of the same headers (Pillow comes with scikit-image)."""
    image_module = pytest.importorskip("PIL.Image")
    cases = [
        ("g8.png", noise((13, 21))),
        ("g16.tif", noise((13, 21), np.uint16)),
        ("c8.jpg", noise((13, 21, 3))),
        ("c16.png", noise((13, 21, 3), np.uint16)),
    ]
    for name, array in cases:
        cv2.imwrite(str(tmp_path / name), array)
        with image_module.open(tmp_path / name) as im:
            expected = im.size
        header = read_header(tmp_path / name)
        assert (header.width, header.height) == expected, name
    progressive = tmp_path / "p.jpg"
    cv2.imwrite(str(progressive), noise((40, 30)), [cv2.IMWRITE_JPEG_PROGRESSIVE, 1])
    assert (read_header(progressive).width, read_header(progressive).height) == (30, 40)


def test_a_tiny_png_declaring_a_huge_image_is_refused_before_decoding(tmp_path: Path) -> None:
    path = tmp_path / "bomb.png"
    path.write_bytes(png_declaring(100_000, 100_000))
    assert path.stat().st_size < 80
    with pytest.raises(InputError) as err:
        read_image(path)
    assert str(err.value) == (
        f"{path}: the PNG header declares 100000 x 100000 px (10000 megapixels), more than "
        "the limit of 64 megapixels; expected a smaller image (a station file raises the "
        "limit with limits: {max_image_pixels: N})"
    )


def test_the_pixel_limit_can_be_raised_and_lowered(tmp_path: Path) -> None:
    path = tmp_path / "a.png"
    write_image(path, noise((30, 40)))
    assert read_image(path, max_pixels=1200).shape == (30, 40)  # exactly at the limit
    with pytest.raises(InputError, match=r"30 px \(0.0012 megapixels\), more than the limit"):
        read_image(path, max_pixels=1199)
    header = read_header(path)
    check_header(path, header, max_pixels=DEFAULT_MAX_IMAGE_PIXELS)


@pytest.mark.parametrize(
    ("content", "expected"),
    [
        (b"", "an empty file; expected a PNG, TIFF or JPEG image"),
        (b"GIF89a....", "not a PNG, TIFF or JPEG file; expected a PNG, TIFF or JPEG image"),
        (b"\x89PNG\r\n\x1a\n\x00\x00", "truncated: the file ends inside the PNG header"),
        (
            png_declaring(10, 10, depth=3),
            "corrupt PNG: colour type 0 with bit depth 3 does not exist",
        ),
        (png_declaring(0, 10), "corrupt PNG: the header declares 0 x 10 px"),
        (b"\xff\xd8\xff\xda\x00\x02", "corrupt JPEG: no frame header (SOF) before the image data"),
        (b"\xff\xd8\xff\xe0\x00", "truncated: the file ends inside the JPEG segment"),
        (b"II*\x00\x00\x10\x00\x00", "truncated or corrupt TIFF: its image directory at "),
    ],
)
def test_bad_headers(tmp_path: Path, content: bytes, expected: str) -> None:
    path = tmp_path / "x.img"
    path.write_bytes(content)
    with pytest.raises(InputError) as err:
        read_image(path)
    assert str(err.value).startswith(f"{path}: {expected}")


def test_float_tiff_is_refused_from_its_header(tmp_path: Path) -> None:
    path = tmp_path / "f.tif"
    cv2.imwrite(str(path), np.zeros((5, 7), np.float32))
    with pytest.raises(InputError) as err:
        read_image(path)
    assert str(err.value) == (
        f"{path}: 7 x 5 px, float TIFF; expected 8- or 16-bit unsigned samples"
    )


# -- decoding -------------------------------------------------------------------------


def encoded(suffix: str, image: np.ndarray) -> bytes:
    ok, buf = cv2.imencode(suffix, image)
    assert ok
    return buf.tobytes()


@pytest.mark.parametrize("fraction", [0.3, 0.9, 0.999])
def test_truncated_png_is_refused(
    tmp_path: Path, fraction: float, capfd: pytest.CaptureFixture[str]
) -> None:
    data = encoded(".png", noise((200, 300)))
    path = tmp_path / "t.png"
    path.write_bytes(data[: int(len(data) * fraction)])
    with pytest.raises(InputError) as err:
        read_image(path)
    assert str(err.value) == (
        f"{path}: cannot decode the PNG image (libpng error: PNG input buffer is incomplete); "
        "the file is truncated or corrupt"
    )
    assert capfd.readouterr().err == ""  # libpng's own complaint did not reach the terminal


def test_png_with_a_crc_error_is_refused(tmp_path: Path, capfd: pytest.CaptureFixture[str]) -> None:
    data = bytearray(encoded(".png", noise((200, 300))))
    data[len(data) // 2 : len(data) // 2 + 40] = bytes(40)
    path = tmp_path / "c.png"
    path.write_bytes(bytes(data))
    with pytest.raises(InputError, match=r"c.png: cannot decode the PNG image \(libpng error: "):
        read_image(path)
    assert capfd.readouterr().err == ""


def test_corrupt_jpeg_that_opencv_decodes_with_a_warning_is_refused(
    tmp_path: Path, capfd: pytest.CaptureFixture[str]
) -> None:
    data = bytearray(encoded(".jpg", noise((200, 300))))
    data[len(data) // 2 : len(data) // 2 + 50] = bytes(50)
    path = tmp_path / "c.jpg"
    path.write_bytes(bytes(data))
    assert cv2.imdecode(np.frombuffer(bytes(data), np.uint8), cv2.IMREAD_UNCHANGED) is not None
    capfd.readouterr()
    with pytest.raises(InputError) as err:
        read_image(path)
    assert str(err.value).startswith(f"{path}: corrupt JPEG (Corrupt JPEG data: ")
    assert str(err.value).endswith("); part of the picture could not be decoded")
    assert capfd.readouterr().err == ""


def test_truncated_jpeg_and_tiff_are_refused(tmp_path: Path) -> None:
    jpeg = encoded(".jpg", noise((200, 300)))
    (tmp_path / "t.jpg").write_bytes(jpeg[: len(jpeg) * 3 // 4])
    with pytest.raises(InputError, match=r"t.jpg: cannot decode the JPEG image; the file is"):
        read_image(tmp_path / "t.jpg")
    tiff = encoded(".tif", noise((200, 300)))
    (tmp_path / "t.tif").write_bytes(tiff[: len(tiff) // 2])
    with pytest.raises(InputError, match=r"t.tif: truncated or corrupt TIFF: its image directory"):
        read_image(tmp_path / "t.tif")


def test_tiff_whose_strips_run_past_the_end_is_refused(tmp_path: Path) -> None:
    """A TIFF that keeps its directory first (as libtiff's writers may) and lost its tail."""
    rows, cols = 20, 30
    pixels = noise((rows, cols)).tobytes()
    entries = [  # tag, type SHORT/LONG, count, value
        (256, 3, 1, cols),
        (257, 3, 1, rows),
        (258, 3, 1, 8),
        (259, 3, 1, 1),
        (262, 3, 1, 1),
        (273, 4, 1, 0),  # strip offset, patched below
        (277, 3, 1, 1),
        (278, 3, 1, rows),
        (279, 4, 1, len(pixels)),
    ]
    ifd_size = 2 + 12 * len(entries) + 4
    data_offset = 8 + ifd_size
    ifd = struct.pack("<H", len(entries))
    for tag, kind, count, value in entries:
        value = data_offset if tag == 273 else value
        packed = struct.pack("<H", value) + b"\0\0" if kind == 3 else struct.pack("<I", value)
        ifd += struct.pack("<HHI", tag, kind, count) + packed
    ifd += struct.pack("<I", 0)
    whole = b"II*\x00" + struct.pack("<I", 8) + ifd + pixels
    (tmp_path / "whole.tif").write_bytes(whole)
    np.testing.assert_array_equal(read_image(tmp_path / "whole.tif"), noise((rows, cols)))
    (tmp_path / "cut.tif").write_bytes(whole[:-100])
    with pytest.raises(InputError) as err:
        read_image(tmp_path / "cut.tif")
    assert str(err.value) == (
        f"{tmp_path / 'cut.tif'}: truncated TIFF: its image data runs to byte {len(whole)} "
        f"but the file has {len(whole) - 100} bytes"
    )


def test_a_file_much_larger_than_its_picture_is_refused_before_reading(tmp_path: Path) -> None:
    path = tmp_path / "padded.png"
    path.write_bytes(encoded(".png", noise((4, 4))) + bytes(2 << 20))
    with pytest.raises(InputError, match=r"padded.png: the file has 2097\d+ bytes, more than "):
        read_image(path)


def test_colour_and_16_bit_frames_are_read(tmp_path: Path) -> None:
    bgr = np.zeros((8, 8, 3), np.uint16)
    bgr[..., 2] = 40000
    cv2.imwrite(str(tmp_path / "c16.png"), bgr)
    gray = read_image(tmp_path / "c16.png")
    assert gray.dtype == np.uint16 and gray.shape == (8, 8)
    assert abs(int(gray[0, 0]) - round(0.299 * 40000)) <= 1


# -- the station file's limit ---------------------------------------------------------


def test_a_station_file_raises_the_pixel_limit_for_its_replay_stack(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    import flexinspect.stack
    from flexinspect.station.config import load_station
    from flexinspect.station.modbus import modbus_station

    path = tmp_path / "station.yaml"
    path.write_text(
        "modbus: {host: 127.0.0.1, port: 1, map: default}\n"
        "camera: {replay: stack}\n"
        "limits: {max_image_pixels: 100000000}\n"
    )
    config, _ = load_station(path)
    assert config.limits.max_image_pixels == 100_000_000
    seen: dict[str, object] = {}

    class Opened(Exception):
        pass

    def fake_open_stack(where: Path, **options: object) -> None:
        seen.update(options, path=where)
        raise Opened

    monkeypatch.setattr(flexinspect.stack, "open_stack", fake_open_stack)
    with pytest.raises(Opened):
        modbus_station(config, tmp_path)
    assert seen == {"path": tmp_path / "stack", "max_image_pixels": 100_000_000}


@pytest.mark.parametrize(
    ("value", "message"),
    [
        ("0", "limits.max_image_pixels: Input should be greater than or equal to 1 (got 0)"),
        ("2000000000", "limits.max_image_pixels: Input should be less than or equal to "),
    ],
)
def test_the_station_limit_is_bounded(tmp_path: Path, value: str, message: str) -> None:
    from flexinspect.station.config import load_station

    path = tmp_path / "station.yaml"
    path.write_text(
        "modbus: {host: 127.0.0.1, port: 1, map: default}\n"
        "camera: {replay: stack}\n"
        f"limits: {{max_image_pixels: {value}}}\n"
    )
    with pytest.raises(InputError) as err:
        load_station(path)
    assert f"{path}:3:" in str(err.value)
    assert message in str(err.value)
    assert load_station_default_limit() == DEFAULT_MAX_IMAGE_PIXELS


def load_station_default_limit() -> int:
    from flexinspect.station.config import StationConfig

    config = StationConfig.model_validate(
        {"modbus": {"map": "default"}, "camera": {"replay": "stack"}}
    )
    return config.limits.max_image_pixels
