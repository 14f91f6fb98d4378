"""Light by superposition: compose() against the simulator, saturation, diffusers."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from flexinspect.lighting import (
    Basis,
    BasisFrame,
    basis_states,
    candidate_sources,
    compose,
    grab_basis,
    level_rung,
    quantise,
    source_state,
    superpose,
)
from flexinspect.lightstate import LightState, basis_sources
from flexinspect.sim.scene import parse_scene
from flexinspect.station.base import Station
from flexinspect.station.simulated import SimulatedStation

SCENE = """
camera: {image_size: [96, 72], pixel_size_mm: 0.1, blur_floor_px: 0.5}
sensor: {gain: 1.0, black_level: 4, read_noise: 1.0, shot_noise: 0.05, bit_depth: 8, seed: 11}
stage: {travel_mm: [-2.0, 4.0], start_z_mm: 0.0}
parts:
  - {family: soic-8, x_mm: 0.0, y_mm: 0.0, rotation_deg: 3}
"""

LED_SOURCES = [s for s in basis_sources(3) if s.startswith("led")]


def station(noise: bool) -> Station:
    scene, _ = parse_scene(SCENE)
    st_ = SimulatedStation.from_scene(scene, noise=noise)
    st_.stage.move_z(0.3)
    return st_


def grabber(station: Station):  # type: ignore[no-untyped-def]
    def grab(state: LightState) -> np.ndarray:
        station.lights.apply(state)
        return station.camera.grab()

    return grab


@pytest.fixture(scope="module")
def noisy() -> tuple[Station, Basis]:
    s = station(noise=True)
    return s, grab_basis(grabber(s), LED_SOURCES, saturation=s.saturation, black=4.0)


@pytest.fixture(scope="module")
def clean() -> tuple[Station, Basis]:
    s = station(noise=False)
    return s, grab_basis(grabber(s), LED_SOURCES, saturation=s.saturation, black=4.0)


levels = st.sampled_from([0.0, 25.0, 50.0, 100.0]) | st.floats(0, 100)
states = st.builds(
    lambda a, d: LightState(leds=tuple(a), diffusers=tuple(d)),
    st.lists(levels, min_size=3, max_size=3),
    st.lists(levels, min_size=3, max_size=3),
).filter(lambda s: not s.is_off())


@settings(max_examples=20, deadline=None)
@given(states)
def test_compose_is_the_noise_free_grab_within_rounding(
    clean: tuple[Station, Basis], state: LightState
) -> None:
    s, basis = clean
    real = grabber(s)(state).astype(np.float64)
    synth = compose(basis, state)
    k = len(state.source_weights())
    # each basis frame and the real grab were rounded once: 0.5 DN each, scaled by gain
    assert np.abs(synth - real).max() <= 0.5 * (k + 1) + 1e-3


@settings(max_examples=12, deadline=None)
@given(states)
def test_compose_equals_a_real_grab_within_noise(
    noisy: tuple[Station, Basis], state: LightState
) -> None:
    s, basis = noisy
    grab = grabber(s)
    real1, real2 = grab(state).astype(np.float64), grab(state).astype(np.float64)
    synth = compose(basis, state).astype(np.float64)
    k = len(state.source_weights())
    unclipped = (real1 < s.saturation) & (real2 < s.saturation)
    diff = (synth - real1)[unclipped]
    # the synthesis carries the noise of k frames, the real grab of one: at most
    # (k + 1) times the variance of one grab, which two grabs measure (var(r1 - r2) / 2)
    noise = float(np.std((real1 - real2)[unclipped])) / np.sqrt(2.0)
    assert abs(float(diff.mean())) < 0.3 + 0.1 * noise
    assert float(diff.std()) <= 1.2 * np.sqrt(k + 1) * noise + 0.3


def synthetic_basis(black: float = 10.0, saturation: float = 255.0) -> Basis:
    rng = np.random.default_rng(1)
    frames = {
        name: BasisFrame(name, rng.uniform(black, 150, (6, 5)).astype(np.float32), level)
        for name, level in (("led1.clear", 1.0), ("led1.diffused", 0.5), ("led2.clear", 1.0))
    }
    return Basis(frames, black, saturation)


def test_partial_diffuser_blends_clear_and_diffused_linearly() -> None:
    basis = synthetic_basis()
    c, d = basis.frames["led1.clear"].image, basis.frames["led1.diffused"].image
    state = LightState(leds=(80,), diffusers=(30,))
    expected = 10 + 0.8 * 0.7 * (c - 10) + 0.8 * 0.3 / 0.5 * (d - 10)
    np.testing.assert_allclose(compose(basis, state), np.clip(expected, 0, 255), rtol=1e-5)


def test_saturation_is_modelled_as_the_camera_clips() -> None:
    basis = synthetic_basis(saturation=200.0)
    state = LightState(leds=(100, 100))
    c, l2 = basis.frames["led1.clear"].image, basis.frames["led2.clear"].image
    out = compose(basis, state)
    assert out.max() <= 200.0
    raw = 10 + (c - 10) + (l2 - 10)
    np.testing.assert_allclose(out, np.clip(raw, 0, 200), rtol=1e-5)
    assert (raw > 200).any()  # the case is exercised
    assert quantise(out, np.uint8).dtype == np.uint8


def test_unlit_state_is_black_and_missing_sources_are_named() -> None:
    basis = synthetic_basis()
    assert np.all(compose(basis, LightState()) == 10.0)
    with pytest.raises(ValueError, match=r"no frame of led3\.clear"):
        compose(basis, LightState(leds=(0, 0, 100)))
    with pytest.raises(ValueError, match="at least one frame"):
        superpose([], 0, 255)


def test_sources_and_their_states() -> None:
    cands = LightState.on_off_combinations(2)
    assert candidate_sources(cands) == LED_SOURCES[:4]
    assert candidate_sources([LightState(backlight=50, leds=(0, 10))]) == [
        "backlight",
        "led2.clear",
    ]
    for name in basis_sources(3):
        state = source_state(name)
        assert state.single_source() == (name, 1.0)
    assert [s.single_source() for s in basis_states(["led2.diffused"])] == [("led2.diffused", 1.0)]
    assert source_state("led1.clear", 0.25).single_source() == ("led1.clear", 0.25)
    with pytest.raises(ValueError, match="unknown source"):
        source_state("led1.sideways")


class LinearCamera:
    """A linear camera that clips at saturation: frames of single sources, counted."""

    def __init__(self, radiance: dict[str, np.ndarray], black: float, saturation: float) -> None:
        self.radiance = radiance
        self.black = black
        self.saturation = saturation
        self.grabs = 0

    def __call__(self, state: LightState) -> np.ndarray:
        self.grabs += 1
        acc = np.full(next(iter(self.radiance.values())).shape, self.black)
        for name, w in state.source_weights().items():
            acc = acc + w * self.radiance[name]
        return np.clip(np.rint(acc), 0, self.saturation).astype(np.uint8)


@settings(max_examples=30, deadline=None)
@given(st.floats(1.0, 6.0), st.integers(0, 4), st.floats(0.05, 1.0))
def test_basis_levels_avoid_saturation_within_bounded_grabs(
    peak: float, max_regrabs: int, dim: float
) -> None:
    rng = np.random.default_rng(3)
    radiance = {
        "led1.clear": rng.uniform(0, 255 * peak, (8, 8)),
        "led2.clear": rng.uniform(0, 80, (8, 8)),
    }
    camera = LinearCamera(radiance, black=5.0, saturation=255.0)
    basis = grab_basis(camera, list(radiance), saturation=255.0, max_regrabs=max_regrabs)
    assert basis.grabs == camera.grabs <= len(radiance) * (1 + max_regrabs) + 1  # + dark frame
    assert basis.black == pytest.approx(5.0)
    assert basis.levels()["led2.clear"] == [100.0]
    lowest = basis.levels()["led1.clear"][-1] / 100
    assert len(basis.levels()["led1.clear"]) <= 1 + max_regrabs
    dimmest = camera(source_state("led1.clear", lowest))
    camera.grabs -= 1
    saturated = "led1.clear" in basis.saturated
    assert saturated == bool((dimmest >= 255).any())
    if not saturated:  # a dimmed state is predicted as the camera sees it
        state = LightState(leds=(100 * dim, 100))
        real = camera(state).astype(np.float64)
        assert np.abs(compose(basis, state) - real).max() <= 0.5 / lowest + 1.0
    if max_regrabs >= 3 and peak <= 6.0:
        assert not saturated  # three regrabs at least reach 1/8


def test_basis_regrab_only_counts_the_region() -> None:
    radiance = {"led1.clear": np.full((4, 4), 100.0)}
    radiance["led1.clear"][0, 0] = 1000.0  # saturates outside the region
    camera = LinearCamera(radiance, black=0.0, saturation=255.0)
    basis = grab_basis(camera, ["led1.clear"], saturation=255.0, black=0.0,
                       region=lambda img: img[1:, 1:])  # fmt: skip
    assert basis.grabs == 1 and basis.levels() == {"led1.clear": [100.0]}
    whole = grab_basis(camera, ["led1.clear"], saturation=255.0, black=0.0)
    assert whole.grabs > 1 and whole.levels()["led1.clear"][-1] < 100.0
    # merged: the saturated pixel from the dimmer frame, the others from the 100 % one
    merged = whole.frames["led1.clear"].image
    assert merged[0, 0] > 255 and np.all(merged.ravel()[1:] == 100.0)


def test_crop_and_select_keep_the_rule() -> None:
    basis = synthetic_basis()
    state = LightState(leds=(60, 40), diffusers=(50,))
    full = compose(basis, state)
    np.testing.assert_array_equal(compose(basis.crop((1, 2, 3, 2)), state), full[2:4, 1:4])
    mask = np.zeros(full.shape, bool)
    mask[::2, 1::2] = True
    np.testing.assert_array_equal(compose(basis.select(mask), state), full[mask])
    with pytest.raises(ValueError, match="level must be in"):
        BasisFrame("led1.clear", np.zeros(2), 0.0)


class NoisyCamera(LinearCamera):
    """:class:`LinearCamera` with Gaussian read noise, seeded."""

    def __init__(self, radiance: dict[str, np.ndarray], black: float, saturation: float,
                 sigma: float, seed: int = 0) -> None:  # fmt: skip
        super().__init__(radiance, black, saturation)
        self.sigma = sigma
        self.rng = np.random.default_rng(seed)

    def __call__(self, state: LightState) -> np.ndarray:
        self.grabs += 1
        acc = np.full(next(iter(self.radiance.values())).shape, self.black)
        for name, w in state.source_weights().items():
            acc = acc + w * self.radiance[name]
        acc = acc + self.rng.normal(0.0, self.sigma, acc.shape)
        return np.clip(np.rint(acc), 0, self.saturation).astype(np.uint8)


def test_a_source_at_full_power_saturates_where_its_frame_did() -> None:
    # Leads just at the saturation: the 100 % frame clips them, the dimmer frame
    # estimates them with its noise times 1/level, often below the saturation. A state
    # lighting the source at full power is predicted saturated there, as the camera
    # delivers it: the synthesis of the single-source state is its 100 % frame.
    rng = np.random.default_rng(5)
    radiance = {"led1.clear": rng.uniform(245.0, 262.0, (30, 30)),
                "led2.clear": rng.uniform(0.0, 40.0, (30, 30))}  # fmt: skip
    camera = NoisyCamera(radiance, black=2.0, saturation=255.0, sigma=3.0)
    grabbed: list[LightState] = []

    def grab(state: LightState) -> np.ndarray:
        grabbed.append(state)
        return camera(state)

    basis = grab_basis(grab, list(radiance), saturation=255.0, black=2.0)
    frame = basis.frames["led1.clear"]
    assert frame.clipped is not None and frame.clipped.any()
    assert basis.frames["led2.clear"].clipped is None  # never saturated
    assert (frame.image[frame.clipped] < 255.0).any()  # the dimmer frame's estimate
    # the first grabs are every source at 100 %, in order: the same for every window
    assert grabbed[:2] == [source_state("led1.clear"), source_state("led2.clear")]
    assert basis.levels()["led1.clear"][0] == 100.0 and len(basis.levels()["led1.clear"]) > 1
    full = compose(basis, source_state("led1.clear"))
    assert np.all(full[frame.clipped] == 255.0)
    both = compose(basis, LightState(leds=(100, 100)))
    assert np.all(both[frame.clipped] == 255.0)
    # dimmed, the source is predicted from the dimmer frame (no clip imposed)
    dim = compose(basis, LightState(leds=(50,)))
    np.testing.assert_allclose(dim, np.clip(2.0 + 0.5 * (frame.image - 2.0), 0, 255), rtol=1e-6)
    # crop and select keep the mask
    sub = basis.crop((3, 4, 10, 8)).frames["led1.clear"].clipped
    assert sub is not None and np.array_equal(sub, frame.clipped[4:12, 3:13])
    sel = basis.select(frame.clipped).frames["led1.clear"].clipped
    assert sel is not None and sel.all()
    with pytest.raises(ValueError, match="clipped has shape"):
        BasisFrame("led1.clear", np.zeros((2, 2)), 1.0, np.zeros((3, 3), bool))


@settings(max_examples=200, deadline=None)
@given(st.floats(1e-4, 1.0), st.sampled_from([0.01, 0.05]))
def test_level_rungs_are_one_ladder(target: float, min_level: float) -> None:
    rung = level_rung(target, min_level)
    assert min_level <= rung <= 1.0
    if target > min_level:
        # the brightest rung at or below the target: the next one up is above it
        assert rung <= target + 6e-4
        k = round(-2.0 * np.log2(rung))
        assert rung == pytest.approx(2.0 ** (-k / 2.0), abs=6e-4) or rung == min_level
        assert rung == min_level or 2.0 ** (-(k - 1) / 2.0) > target - 6e-4
    else:
        assert rung == min_level
