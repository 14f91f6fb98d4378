from __future__ import annotations

import os
from pathlib import Path

import cv2
import numpy as np
import pytest
import yaml
from hypothesis import given, settings
from hypothesis import strategies as st

from flexinspect.errors import InputError, ReplayError, TravelError
from flexinspect.lightstate import LightState
from flexinspect.stack import (
    FORMAT,
    Answer,
    StackWriter,
    open_stack,
    read_image,
    stack_json_schema,
    write_image,
    write_stack,
)
from flexinspect.station.base import ReplayCounts, fixed_z_mm
from flexinspect.station.replay import replay_station

ALL_ON = LightState.all_leds(3)
BACK = LightState(backlight=100)


def img(value: int, shape: tuple[int, int] = (8, 10), dtype: type = np.uint8) -> np.ndarray:
    return np.full(shape, value, dtype)


def make_stack(tmp_path: Path, frames: list[dict], **header: object) -> Path:
    """A stack directory from frame dicts {image: ndarray|name, z_mm, lights}."""
    d = tmp_path / "stack"
    (d / "frames").mkdir(parents=True, exist_ok=True)
    entries = []
    for i, f in enumerate(frames):
        name = f"frames/{i:04d}.png"
        image = f.get("image")
        if isinstance(image, np.ndarray):
            write_image(d / name, image)
        elif isinstance(image, str):
            name = image
        entries.append(
            {"image": name, "z_mm": f["z_mm"], "lights": f.get("lights", ALL_ON).to_dict()}
        )
    data = {"format": FORMAT, "pixel_size_mm": 0.05, **header, "frames": entries}
    (d / "stack.yaml").write_text(yaml.safe_dump(data, sort_keys=False))
    return d


# -- lookup ---------------------------------------------------------------------------


def test_exact_state_nearest_z_within_half_spacing(tmp_path: Path) -> None:
    d = make_stack(tmp_path, [{"image": img(10 * i), "z_mm": 0.5 * i} for i in range(5)])
    stack = open_stack(d)
    assert stack.render(ALL_ON, 1.0)[0, 0] == 20
    assert stack.render(ALL_ON, 1.2)[0, 0] == 20
    assert stack.render(ALL_ON, 1.3)[0, 0] == 30
    assert stack.render(ALL_ON, 2.2)[0, 0] == 40  # within half a step beyond the end
    msg = r"nearest recorded z of that state is 2 mm, 0.3 mm away; tolerance 0.25 mm: half"
    with pytest.raises(ReplayError, match=msg):
        stack.render(ALL_ON, 2.3)


def test_equal_light_states_match(tmp_path: Path) -> None:
    d = make_stack(tmp_path, [{"image": img(7), "z_mm": 0.0, "lights": ALL_ON}])
    stack = open_stack(d)
    same = LightState(leds=(100, 100, 100, 0), diffusers=(0, 0, 0, 100))
    assert stack.render(same, 0.0)[0, 0] == 7


def test_z_tolerance_from_stack_yaml(tmp_path: Path) -> None:
    frames = [{"image": img(i), "z_mm": float(i)} for i in range(3)]
    stack = open_stack(make_stack(tmp_path, frames, z_tolerance_mm=0.1))
    assert stack.render(ALL_ON, 1.05)[0, 0] == 1
    with pytest.raises(ReplayError):
        stack.render(ALL_ON, 1.2)


def test_single_z_state_tolerance_is_one_micrometre(tmp_path: Path) -> None:
    stack = open_stack(make_stack(tmp_path, [{"image": img(3), "z_mm": 1.0}]))
    assert stack.render(ALL_ON, 1.0005)[0, 0] == 3
    with pytest.raises(ReplayError):
        stack.render(ALL_ON, 1.002)


def test_unknown_state_error_lists_what_the_stack_holds(tmp_path: Path) -> None:
    stack = open_stack(make_stack(tmp_path, [{"image": img(3), "z_mm": float(z)} for z in (0, 1)]))
    with pytest.raises(ReplayError) as info:
        stack.render(BACK, 0.0)
    msg = str(info.value)
    assert "no frame for backlight=100 at z = 0 mm" in msg
    assert "leds=[100,100,100] at 2 z from 0 to 1 mm" in msg


# -- superposition --------------------------------------------------------------------


def superposition_stack(tmp_path: Path, black: float = 10, saturation: float = 255) -> Path:
    frames = [
        {"image": img(110), "z_mm": 0.0, "lights": BACK},  # 100 above black at 100 %
        {"image": img(60), "z_mm": 0.0, "lights": LightState(leds=(50,))},  # 50 at 50 %
        {"image": img(40), "z_mm": 0.0, "lights": LightState(leds=(100,), diffusers=(100,))},
        {"image": img(30), "z_mm": 0.0, "lights": LightState(leds=(0, 100))},
    ]
    return make_stack(tmp_path, frames, black_level=black, saturation=saturation)


def test_superposition_sums_sources_above_black(tmp_path: Path) -> None:
    stack = open_stack(superposition_stack(tmp_path))
    # backlight 50 % -> 50; layer 1 clear 100 % -> 100; layer 2 100 % -> 20.
    out = stack.render(LightState(backlight=50, leds=(100, 100)), 0.0)
    assert out.dtype == np.uint8
    assert out[0, 0] == 10 + 50 + 100 + 20


def test_superposition_blends_partial_diffuser(tmp_path: Path) -> None:
    stack = open_stack(superposition_stack(tmp_path))
    # layer 1 at 100 %, diffuser 25 %: 0.75 * 100 (clear) + 0.25 * 30 (diffused)
    out = stack.render(LightState(leds=(100,), diffusers=(25,)), 0.0)
    assert out[0, 0] == round(10 + 75 + 7.5)


def test_superposition_clips_to_saturation(tmp_path: Path) -> None:
    stack = open_stack(superposition_stack(tmp_path, saturation=200))
    out = stack.render(LightState(backlight=100, leds=(100, 100)), 0.0)  # 230 unclipped
    assert out[0, 0] == 200


def test_superposition_needs_every_source(tmp_path: Path) -> None:
    stack = open_stack(superposition_stack(tmp_path))
    with pytest.raises(ReplayError, match="superposition lacks single-source frames of led3.clear"):
        stack.render(LightState(leds=(0, 0, 100)), 0.0)


@settings(max_examples=30, deadline=None)
@given(
    st.floats(0, 100), st.floats(0, 100), st.floats(0, 100), st.floats(0, 100), st.integers(0, 40)
)
def test_superposition_is_linear(
    tmp_path_factory: pytest.TempPathFactory,
    back: float,
    led1: float,
    diff1: float,
    led2: float,
    black: float,
) -> None:
    rng = np.random.default_rng(1)
    shape = (6, 7)
    basis = {
        "backlight": rng.integers(60, 120, shape),
        "c1": rng.integers(40, 90, shape),
        "d1": rng.integers(20, 50, shape),
        "c2": rng.integers(20, 50, shape),
    }
    frames = [
        {"image": (basis["backlight"] + black).astype(np.uint16), "z_mm": 0.0, "lights": BACK},
        {"image": (basis["c1"] + black).astype(np.uint16), "z_mm": 0.0,
         "lights": LightState(leds=(100,))},
        {"image": (basis["d1"] + black).astype(np.uint16), "z_mm": 0.0,
         "lights": LightState(leds=(100,), diffusers=(100,))},
        {"image": (basis["c2"] + black).astype(np.uint16), "z_mm": 0.0,
         "lights": LightState(leds=(0, 100))},
    ]  # fmt: skip
    d = make_stack(tmp_path_factory.mktemp("s"), frames, black_level=black, saturation=1000)
    stack = open_stack(d)
    state = LightState(backlight=back, leds=(led1, led2), diffusers=(diff1,))
    want = (
        black
        + back / 100 * basis["backlight"]
        + led1 / 100 * (1 - diff1 / 100) * basis["c1"]
        + led1 / 100 * diff1 / 100 * basis["d1"]
        + led2 / 100 * basis["c2"]
    )
    if state.is_off():
        with pytest.raises(ReplayError):
            stack.render(state, 0.0)
        return
    out = stack.render(state, 0.0)
    assert out.dtype == np.uint16
    assert np.abs(out.astype(float) - want).max() <= 0.5 + 1e-3


# -- image formats --------------------------------------------------------------------


@pytest.mark.parametrize("suffix", [".png", ".tif"])
@pytest.mark.parametrize("dtype", [np.uint8, np.uint16])
def test_png_and_tiff_at_8_and_16_bits(tmp_path: Path, suffix: str, dtype: type) -> None:
    a = (np.arange(48).reshape(6, 8) * (1000 if dtype is np.uint16 else 5)).astype(dtype)
    p = tmp_path / f"a{suffix}"
    write_image(p, a)
    b = read_image(p)
    assert b.dtype == dtype
    np.testing.assert_array_equal(a, b)


def test_colour_and_jpeg_are_read_as_grayscale(tmp_path: Path) -> None:
    bgr = np.zeros((8, 8, 3), np.uint8)
    bgr[..., 1] = 200
    cv2.imwrite(str(tmp_path / "c.png"), bgr)
    cv2.imwrite(str(tmp_path / "c.jpg"), bgr)
    g = read_image(tmp_path / "c.png")
    assert g.shape == (8, 8)
    assert abs(int(g[0, 0]) - round(0.587 * 200)) <= 1
    assert read_image(tmp_path / "c.jpg").shape == (8, 8)


# -- bad input ------------------------------------------------------------------------


def test_missing_image(tmp_path: Path) -> None:
    d = make_stack(tmp_path, [{"image": "frames/nope.png", "z_mm": 0.0}])
    with pytest.raises(InputError, match=r"stack.yaml:\d+:\d+: frames\[0\].image: "
                       r"'frames/nope.png' does not exist"):  # fmt: skip
        open_stack(d)


def test_undecodable_image(tmp_path: Path) -> None:
    d = make_stack(tmp_path, [{"image": "frames/bad.png", "z_mm": 0.0}])
    (d / "frames" / "bad.png").write_bytes(b"not a png")
    stack = open_stack(d)
    with pytest.raises(
        InputError, match=r"bad.png: not a PNG, TIFF or JPEG file; .*frames\[0\] of"
    ):
        stack.render(ALL_ON, 0.0)


@pytest.mark.parametrize("image", ["/etc/passwd", "../outside.png", "frames/../../outside.png"])
def test_image_path_must_stay_inside(tmp_path: Path, image: str) -> None:
    write_image(tmp_path / "outside.png", img(1))
    d = make_stack(tmp_path, [{"image": image, "z_mm": 0.0}])
    with pytest.raises(InputError, match=r"frames\[0\].image: .*(absolute|'\.\.')"):
        open_stack(d)


def test_symlink_pointing_out_is_refused(tmp_path: Path) -> None:
    write_image(tmp_path / "outside.png", img(1))
    d = make_stack(tmp_path, [{"image": "frames/link.png", "z_mm": 0.0}])
    os.symlink(tmp_path / "outside.png", d / "frames" / "link.png")
    with pytest.raises(InputError, match="is a link to .*outside the stack directory"):
        open_stack(d)


def test_frames_of_different_sizes(tmp_path: Path) -> None:
    d = make_stack(
        tmp_path,
        [{"image": img(1, (8, 10)), "z_mm": 0.0}, {"image": img(1, (8, 12)), "z_mm": 1.0}],
    )
    stack = open_stack(d)
    with pytest.raises(InputError, match=r"frames\[1\] is 12 x 8 px but frames\[0\] is 10 x 8"):
        stack.verify()


def test_unknown_format_version(tmp_path: Path) -> None:
    d = make_stack(tmp_path, [{"image": img(1), "z_mm": 0.0}])
    text = (d / "stack.yaml").read_text().replace(FORMAT, "flexinspect-stack/2")
    (d / "stack.yaml").write_text(text)
    with pytest.raises(InputError, match=r"stack.yaml:1:1: format: unknown stack format "
                       r"'flexinspect-stack/2'; expected 'flexinspect-stack/1'"):  # fmt: skip
        open_stack(d)


def test_two_frames_for_the_same_state_and_z(tmp_path: Path) -> None:
    d = make_stack(tmp_path, [{"image": img(1), "z_mm": 0.0}, {"image": img(2), "z_mm": 0.0}])
    with pytest.raises(InputError, match=r"frames\[1\] repeats frames\[0\]: both are "
                       r"leds=\[100,100,100\] at z = 0 mm"):  # fmt: skip
        open_stack(d)


def test_not_yaml_and_not_a_stack(tmp_path: Path) -> None:
    d = tmp_path / "s"
    d.mkdir()
    with pytest.raises(InputError, match="not a stack: stack.yaml is missing"):
        open_stack(d)
    (d / "stack.yaml").write_text("frames: [unclosed\n")
    with pytest.raises(InputError, match=r"stack.yaml:2:1: the stack file is not valid YAML"):
        open_stack(d)
    with pytest.raises(InputError, match="no such stack directory"):
        open_stack(tmp_path / "missing")


def test_schema_errors_name_the_field(tmp_path: Path) -> None:
    d = make_stack(tmp_path, [{"image": img(1), "z_mm": 0.0}], pixel_size_mm=-1, extra=3)
    with pytest.raises(InputError) as info:
        open_stack(d)
    messages = info.value.messages  # type: ignore[attr-defined]
    assert any(": pixel_size_mm: Input should be greater than 0 (got -1)" in m for m in messages)
    assert any(": extra: unknown key" in m for m in messages)


# -- cache, writer, schema ------------------------------------------------------------


def test_frames_are_decoded_lazily_and_cached_with_a_bound(tmp_path: Path) -> None:
    frames = [{"image": img(i, (100, 100)), "z_mm": float(i)} for i in range(6)]
    d = make_stack(tmp_path, frames)
    stack = open_stack(d, cache_bytes=3 * 100 * 100)
    assert stack.decodes == 0
    for z in (0, 1, 2, 0):
        stack.render(ALL_ON, z)
    assert stack.decodes == 3  # the second z = 0 came from the cache
    for z in (3, 4, 5, 0):
        stack.render(ALL_ON, z)
    assert stack.decodes == 7  # frame 0 had been evicted
    assert stack._cache.nbytes <= 3 * 100 * 100


def test_writer_roundtrip_and_refuses_to_overwrite(tmp_path: Path) -> None:
    d = tmp_path / "w"
    truth = {"parts": [{"family": "soic-8", "bbox_px": [1, 2, 3, 4], "focus_z_mm": np.float64(1)}]}
    write_stack(
        d,
        [(img(5, dtype=np.uint16), 0.0, BACK), (img(6, dtype=np.uint16), 0.5, ALL_ON)],
        pixel_size_mm=0.02,
        saturation=4095,
        truth=truth,
    )
    stack = open_stack(d / "stack.yaml")
    assert stack.saturation == 4095
    assert stack.truth is not None and stack.truth["parts"][0]["focus_z_mm"] == 1.0
    assert stack.render(ALL_ON, 0.5).dtype == np.uint16
    with pytest.raises(InputError, match="a stack is already there"):
        StackWriter(d, pixel_size_mm=0.02)
    with StackWriter(d, pixel_size_mm=0.02, overwrite=True) as w:
        w.add(img(1), 0.0, BACK)
        with pytest.raises(ValueError, match="already in"):
            w.add(img(1), 0.0, BACK)


def test_schema_is_generated() -> None:
    schema = stack_json_schema()
    assert schema["title"] == FORMAT
    assert {"format", "pixel_size_mm", "frames"} <= set(schema["required"])


# -- replay station -------------------------------------------------------------------


def test_replay_station_travel_start_and_grab(tmp_path: Path) -> None:
    frames = [{"image": img(i), "z_mm": 1.0 + 0.5 * i} for i in range(5)]
    station = replay_station(make_stack(tmp_path, frames))
    assert station.stage.travel_mm == (1.0, 3.0)
    assert station.stage.z_mm == 1.0
    station.lights.apply(ALL_ON)
    assert station.stage.move_z(2.0) == 2.0
    assert station.camera.grab()[0, 0] == 2
    refused = "replay stage: move to z = 3.5 mm refused: the travel is 1 "
    with pytest.raises(TravelError, match=refused):
        station.stage.move_z(3.5)
    assert station.stage.z_mm == 2.0  # refused before anything moved
    with pytest.raises(InputError, match="lights layer 4, but the replay station has 3 LED layers"):
        station.lights.apply(LightState(leds=(0, 0, 0, 100)))


def test_replay_stage_starts_at_start_z(tmp_path: Path) -> None:
    frames = [{"image": img(i), "z_mm": float(i)} for i in range(3)]
    station = replay_station(make_stack(tmp_path, frames, start_z_mm=2.0))
    assert station.stage.z_mm == 2.0
    with pytest.raises(InputError, match="start_z_mm: 7 mm is outside the recorded z range"):
        replay_station(make_stack(tmp_path, frames, start_z_mm=7.0))


# -- headers before decoding ----------------------------------------------------------


def test_frames_of_mixed_bit_depth_are_refused_naming_the_file(tmp_path: Path) -> None:
    d = make_stack(
        tmp_path,
        [{"image": img(1), "z_mm": 0.0}, {"image": img(1, dtype=np.uint16), "z_mm": 1.0}],
    )
    stack = open_stack(d)
    assert stack.render(ALL_ON, 0.0).dtype == np.uint8
    with pytest.raises(InputError) as err:
        stack.render(ALL_ON, 1.0)
    assert str(err.value) == (
        f"{d / 'frames' / '0001.png'}: frames[1] is 16-bit but frames[0] is 8-bit; expected "
        f"every frame of {d / 'stack.yaml'} to have the same bit depth"
    )
    assert stack.decodes == 1  # frame 1 was refused from its header
    with pytest.raises(InputError, match=r"frames\[1\] is 16-bit but frames\[0\] is 8-bit"):
        open_stack(d).check_headers()  # reads the headers only


def test_a_bad_frame_is_refused_when_the_replay_station_opens(tmp_path: Path) -> None:
    d = make_stack(
        tmp_path,
        [{"image": img(1), "z_mm": 0.0}, {"image": img(1, (8, 12)), "z_mm": 1.0}],
    )
    with pytest.raises(InputError, match=r"frames\[1\] is 12 x 8 px but frames\[0\] is 10 x 8"):
        replay_station(d)


def test_the_pixel_limit_of_a_stack(tmp_path: Path) -> None:
    d = make_stack(tmp_path, [{"image": img(1, (30, 40)), "z_mm": 0.0}])
    assert open_stack(d, max_image_pixels=1200).render(ALL_ON, 0.0).shape == (30, 40)
    with pytest.raises(InputError, match=r"0001?.png: the PNG header declares 40 x 30 px"):
        open_stack(d, max_image_pixels=1000).render(ALL_ON, 0.0)


def test_a_colour_frame_among_gray_ones_is_converted(tmp_path: Path) -> None:
    d = make_stack(tmp_path, [{"image": img(7), "z_mm": 0.0}, {"image": "frames/c.jpg", "z_mm": 1}])
    cv2.imwrite(str(d / "frames" / "c.jpg"), np.full((8, 10, 3), 200, np.uint8))
    stack = open_stack(d)
    stack.verify()
    assert stack.render(ALL_ON, 1.0).shape == (8, 10)


# -- one z ----------------------------------------------------------------------------


def test_a_stack_at_one_z_replays_on_a_stage_that_cannot_move(tmp_path: Path) -> None:
    frames = [{"image": img(3), "z_mm": 0.3, "lights": BACK}, {"image": img(4), "z_mm": 0.3}]
    d = make_stack(tmp_path, frames, travel_mm=[-2.0, 8.0], start_z_mm=1.0)
    stack = open_stack(d)
    assert stack.single_z_mm == 0.3
    station = replay_station(stack)
    assert station.stage.travel_mm == (0.3, 0.3)
    assert station.stage.z_mm == 0.3
    assert fixed_z_mm(station.stage) == 0.3
    station.lights.apply(ALL_ON)
    assert station.camera.grab()[0, 0] == 4
    assert station.stage.move_z(0.3) == 0.3
    with pytest.raises(TravelError, match="the travel is 0.3 .. 0.3 mm"):
        station.stage.move_z(0.5)
    two = make_stack(tmp_path, [{"image": img(1), "z_mm": 0.0}, {"image": img(2), "z_mm": 1.0}])
    assert fixed_z_mm(replay_station(two).stage) is None


# -- how grabs are answered; --strict -------------------------------------------------


def test_replay_counts_exact_nearest_and_superposed(tmp_path: Path) -> None:
    frames = [{"image": img(10 * i), "z_mm": 0.5 * i} for i in range(3)]
    frames += [
        {"image": img(5), "z_mm": 2.0, "lights": LightState(leds=(100,))},
        {"image": img(6), "z_mm": 2.0, "lights": LightState(leds=(0, 100))},
    ]
    station = replay_station(make_stack(tmp_path, frames, travel_mm=[0.0, 2.0]))
    assert station.replay_counts is not None
    before = station.replay_counts()
    station.lights.apply(ALL_ON)
    for z in (0.0, 0.5, 0.6, 0.9):
        station.stage.move_z(z)
        station.camera.grab()
    station.lights.apply(LightState(leds=(100, 100)))
    station.stage.move_z(2.0)
    assert station.camera.grab()[0, 0] == 11
    counts = station.replay_counts() - before
    assert counts == ReplayCounts(exact=2, nearest=2, superposed=1)
    assert counts.total == 5


def test_strict_refuses_a_z_between_frames_naming_the_z_and_the_state(tmp_path: Path) -> None:
    frames = [{"image": img(10 * i), "z_mm": 0.5 * i} for i in range(3)]
    d = make_stack(tmp_path, frames)
    assert open_stack(d).render(ALL_ON, 0.6)[0, 0] == 10  # lenient: the nearest frame
    stack = open_stack(d, strict=True)
    assert stack.render(ALL_ON, 0.5005)[0, 0] == 10  # within 0.001 mm
    with pytest.raises(ReplayError) as err:
        stack.render(ALL_ON, 0.6)
    assert str(err.value).startswith(
        f"{d / 'stack.yaml'}: --strict: no frame for leds=[100,100,100] at z = 0.6 mm (the "
        "nearest recorded z of that state is 0.5 mm, 0.1 mm away; tolerance 0.001 mm: "
        "--strict, the stack gives no z_tolerance_mm)"
    )


def test_strict_keeps_the_stacks_own_tolerance(tmp_path: Path) -> None:
    frames = [{"image": img(10 * i), "z_mm": 0.5 * i} for i in range(3)]
    stack = open_stack(make_stack(tmp_path, frames, z_tolerance_mm=0.02), strict=True)
    assert stack.answer(ALL_ON, 0.51)[1].kind == "nearest"
    with pytest.raises(ReplayError, match="0.03 mm away; tolerance 0.02 mm: the stack's z_tol"):
        stack.render(ALL_ON, 0.53)


def test_strict_superposition_needs_single_sources_at_that_z(tmp_path: Path) -> None:
    layer = [LightState(leds=(100,)), LightState(leds=(0, 100)), LightState(leds=(0, 0, 100))]
    frames = [{"image": img(10 + k), "z_mm": 1.0, "lights": s} for k, s in enumerate(layer)]
    frames.append({"image": img(1), "z_mm": 0.0})
    frames.append({"image": img(2), "z_mm": 3.0})
    d = make_stack(tmp_path, frames)
    stack = open_stack(d, strict=True)
    image, answer = stack.answer(ALL_ON, 1.0)  # all layers at z = 1 by superposition
    assert (answer.kind, answer.dz_mm, int(image[0, 0])) == ("superposed", 0.0, 33)
    with pytest.raises(ReplayError, match="superposition lacks single-source frames of led1"):
        stack.render(ALL_ON, 1.01)
    # lenient: the frame of that state recorded 1.01 mm away, within half the spacing
    assert open_stack(d).answer(ALL_ON, 1.01)[1] == Answer("nearest", 1.01, (3,))


@settings(max_examples=40, deadline=None)
@given(
    zs=st.lists(
        st.floats(-5, 5, allow_nan=False).map(lambda z: round(z, 3)),
        min_size=1,
        max_size=6,
        unique=True,
    ),
    asks=st.lists(st.floats(-6, 6, allow_nan=False), min_size=1, max_size=8),
    tolerance=st.none() | st.floats(0.001, 1.0),
)
def test_strict_answers_only_near_a_frame_and_as_lenient_does(
    tmp_path_factory: pytest.TempPathFactory,
    zs: list[float],
    asks: list[float],
    tolerance: float | None,
) -> None:
    frames = [{"image": img(i), "z_mm": z} for i, z in enumerate(zs)]
    header = {} if tolerance is None else {"z_tolerance_mm": tolerance}
    d = make_stack(tmp_path_factory.mktemp("s"), frames, **header)
    strict, lenient = open_stack(d, strict=True), open_stack(d)
    limit = tolerance if tolerance is not None else 0.001
    for z in asks + zs:
        try:
            image, answer = strict.answer(ALL_ON, z)
        except ReplayError as exc:
            assert str(exc).startswith(f"{d / 'stack.yaml'}: --strict: no frame for ")
            assert min(abs(f - z) for f in zs) > limit - 1e-9
            continue
        assert answer.dz_mm <= limit + 1e-9
        assert answer.kind == ("exact" if answer.dz_mm <= 1e-6 else "nearest")
        np.testing.assert_array_equal(image, lenient.render(ALL_ON, z))
