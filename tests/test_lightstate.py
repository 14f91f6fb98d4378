from __future__ import annotations

import pytest
from hypothesis import given
from hypothesis import strategies as st

from flexinspect.lightstate import BACKLIGHT, LightState, basis_sources, led_source

levels = st.sampled_from([0.0, 25.0, 50.0, 100.0])


@st.composite
def states(draw: st.DrawFn) -> LightState:
    n = draw(st.integers(0, 3))
    return LightState(
        backlight=draw(levels),
        leds=tuple(draw(levels) for _ in range(n)),
        diffusers=tuple(draw(levels) for _ in range(draw(st.integers(0, 3)))),
        projector=draw(levels),
    )


def test_omitted_fields_are_off() -> None:
    assert LightState() == LightState(backlight=0, leds=(0, 0, 0), diffusers=(0, 0, 0))
    assert LightState().is_off()


def test_diffuser_of_unlit_layer_does_not_count() -> None:
    assert LightState(leds=(100, 0), diffusers=(0, 100)) == LightState(leds=(100,))
    assert LightState(leds=(100,), diffusers=(100,)) != LightState(leds=(100,))


@given(states())
def test_equal_states_hash_alike_and_roundtrip(state: LightState) -> None:
    again = LightState.model_validate(state.to_dict())
    assert again == state
    assert hash(again) == hash(state)
    assert LightState.parse(state.to_dict()) == state


@given(states())
def test_source_weights_reconstruct_levels(state: LightState) -> None:
    w = state.source_weights()
    for k in range(1, 4):
        lit = w.get(led_source(k, False), 0) + w.get(led_source(k, True), 0)
        assert lit == pytest.approx(state.led(k) / 100)
    assert w.get(BACKLIGHT, 0) == pytest.approx(state.backlight / 100)
    assert all(v > 0 for v in w.values())
    assert set(w) <= set(basis_sources(3))


def test_partial_diffuser_blends_linearly() -> None:
    w = LightState(leds=(80,), diffusers=(25,)).source_weights()
    assert w == {"led1.clear": pytest.approx(0.6), "led1.diffused": pytest.approx(0.2)}


def test_single_source() -> None:
    assert LightState(backlight=50).single_source() == ("backlight", 0.5)
    assert LightState(leds=(0, 100), diffusers=(0, 100)).single_source() == ("led2.diffused", 1)
    assert LightState(leds=(100, 100)).single_source() is None


def test_on_off_combinations_are_distinct() -> None:
    combos = LightState.on_off_combinations(3)
    assert len(combos) == 26
    assert len(set(combos)) == 26


def test_parse_errors_say_what_is_wrong() -> None:
    with pytest.raises(ValueError, match="not JSON"):
        LightState.parse("{leds")
    with pytest.raises(
        ValueError, match=r"leds\[1\]: Input should be less than or equal to 100 \(got 200\)"
    ):
        LightState.parse('{"leds": [100, 200]}')
    with pytest.raises(ValueError, match="^light state: lamp: unknown key$"):
        LightState.parse('{"lamp": 1}')
    with pytest.raises(ValueError, match="must be a mapping"):
        LightState.parse("[1, 2]")


def test_describe() -> None:
    assert LightState().describe() == "all off"
    assert LightState(leds=(100, 0, 100), diffusers=(0, 0, 100)).describe() == (
        "leds=[100,0,100] diffusers=[0,0,100]"
    )


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ('{"leds": [NaN]}', "light state: leds[0]: expected a finite number (got NaN)"),
        ('{"leds": [100, -Infinity]}',
         "light state: leds[1]: expected a finite number (got -Infinity)"),
        ('{"backlight": 1e999}', "light state: backlight: expected a finite number (got 1e999)"),
        ('{"projector": "inf"}', "light state: projector: expected a finite number (got 'inf')"),
        ('{"difusers": [0, 100]}',
         "light state: difusers: unknown key (did you mean 'diffusers'?)"),
        ('{"led": [1]}', "light state: led: unknown key (did you mean 'leds'?)"),
    ],
)  # fmt: skip
def test_json_light_states_are_finite_and_spelled_right(text: str, message: str) -> None:
    with pytest.raises(ValueError) as info:
        LightState.parse(text)
    assert str(info.value) == message


def test_a_mapping_with_a_float_nan_is_refused() -> None:
    with pytest.raises(ValueError, match=r"^light state: leds\[0\]: expected a finite number"):
        LightState.parse({"leds": [float("nan")]})
