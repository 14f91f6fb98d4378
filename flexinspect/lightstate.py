"""The light state of the station (DESIGN.md, "Light state").

A light state sets every source of the station: the backlight, each LED ring layer
(layer 1 = top, coaxial-like), the controllable diffuser in front of each layer, and the
pattern projector, all in percent. Omitted fields are 0 (off).

Two light states are the same when they agree on every source; the diffuser of an unlit
layer does not count, and trailing unlit layers do not count either, so
``{leds: [100]}`` equals ``{leds: [100, 0, 0], diffusers: [0, 0, 100]}``.

Light transport is linear: an image under a light state is the sum of the images of its
sources, each scaled by its level. :meth:`LightState.source_weights` gives the weight of
each *basis source* (backlight, layer ``k`` clear, layer ``k`` diffused, projector) that
superposition (``flexinspect.stack``) and the simulator compose with. A partial diffuser
level blends the clear and the diffused source of its layer linearly.
"""

from __future__ import annotations

import itertools
import json
import math
from collections.abc import Mapping
from typing import Annotated, Any

from pydantic import BaseModel, ConfigDict, Field, ValidationError

from flexinspect.yamlio import describe_errors, format_loc, non_finite_texts

Percent = Annotated[float, Field(ge=0, le=100)]

BACKLIGHT = "backlight"
PROJECTOR = "projector"


def led_source(layer: int, diffused: bool) -> str:
    """Name of the basis source of LED layer ``layer`` (1-based), clear or diffused."""
    return f"led{layer}.{'diffused' if diffused else 'clear'}"


def basis_sources(n_layers: int) -> list[str]:
    """All basis sources of a station with ``n_layers`` ring layers, in a fixed order."""
    names = [BACKLIGHT]
    for k in range(1, n_layers + 1):
        names += [led_source(k, False), led_source(k, True)]
    names.append(PROJECTOR)
    return names


class LightState(BaseModel):
    """One setting of every light source of the station, in percent.

    Examples
    --------
    >>> LightState(leds=[100, 100, 100]) == LightState(leds=[100, 100, 100, 0])
    True
    >>> LightState(leds=[100, 0], diffusers=[0, 100]) == LightState(leds=[100])
    True
    >>> LightState.all_leds(3).describe()
    'leds=[100,100,100]'
    """

    model_config = ConfigDict(extra="forbid", frozen=True)

    backlight: Percent = 0.0
    leds: tuple[Percent, ...] = ()
    diffusers: tuple[Percent, ...] = ()
    projector: Percent = 0.0

    # -- construction -----------------------------------------------------------------

    @classmethod
    def all_leds(cls, n_layers: int = 3, level: float = 100.0) -> LightState:
        """Every LED layer on at ``level``, diffusers clear (the paper's focusing state)."""
        return cls(leds=tuple([level] * n_layers))

    @classmethod
    def backlight_only(cls, level: float = 100.0) -> LightState:
        """Only the backlight on (the paper's segmentation state)."""
        return cls(backlight=level)

    @classmethod
    def parse(cls, value: str | Mapping[str, Any] | LightState) -> LightState:
        """A light state from a JSON text, a mapping or a light state.

        Raises ``ValueError`` with one sentence saying what is wrong and where, e.g.
        ``light state: leds[1]: expected a finite number (got NaN)`` or ``light state:
        difusers: unknown key (did you mean 'diffusers'?)``.
        """
        if isinstance(value, LightState):
            return value
        if isinstance(value, str):
            try:
                # NaN, Infinity and numbers beyond the float range are kept as their
                # text so that they are refused below, not read as non-finite floats.
                value = json.loads(value, parse_constant=_NonFinite, parse_float=_float)
            except json.JSONDecodeError as exc:
                msg = f"light state is not JSON ({exc.msg} at column {exc.colno})"
                raise ValueError(msg) from None
        if not isinstance(value, Mapping):
            raise ValueError(
                "light state must be a mapping like "
                '{"backlight": 0-100, "leds": [..], "diffusers": [..], "projector": 0-100}'
            )
        data = dict(value)
        bad = _non_finite(data, ()) or non_finite_texts(cls, data)
        if bad:
            loc = bad[0]
            got = _at(data, loc)
            raise ValueError(
                f"light state: {format_loc(loc)}: expected a finite number (got {got})"
            )
        try:
            return cls.model_validate(data)
        except ValidationError as exc:
            loc, msg = describe_errors(exc, cls, data)[0]
            raise ValueError(f"light state: {format_loc(loc) or '(top level)'}: {msg}") from None

    @classmethod
    def on_off_combinations(cls, n_layers: int = 3) -> list[LightState]:
        """Every on/off combination of the LED layers and their diffusers.

        A diffuser of an unlit layer does not count, so each layer has three settings
        (off, on clear, on diffused): ``3**n_layers - 1`` states with at least one layer
        lit, in a fixed order. This is the candidate set of the paper's Table 1.
        """
        states = []
        for combo in itertools.product((0, 1, 2), repeat=n_layers):
            if not any(combo):
                continue
            leds = tuple(100.0 if c else 0.0 for c in combo)
            diff = tuple(100.0 if c == 2 else 0.0 for c in combo)
            states.append(cls(leds=leds, diffusers=diff))
        return states

    # -- identity ---------------------------------------------------------------------

    @property
    def n_layers_used(self) -> int:
        """The number of the highest lit layer (0 when no layer is lit)."""
        lit = [k for k, a in enumerate(self.leds, start=1) if a > 0]
        return lit[-1] if lit else 0

    def diffuser(self, layer: int) -> float:
        """Diffuser level of ``layer`` (1-based); 0 when not given."""
        return self.diffusers[layer - 1] if layer <= len(self.diffusers) else 0.0

    def led(self, layer: int) -> float:
        """LED level of ``layer`` (1-based); 0 when not given."""
        return self.leds[layer - 1] if layer <= len(self.leds) else 0.0

    def canonical(self) -> tuple[float, tuple[tuple[float, float], ...], float]:
        """The comparison key: (backlight, ((led_k, diffuser_k) up to the last lit
        layer, with the diffuser of an unlit layer as 0), projector)."""
        n = self.n_layers_used
        layers = tuple(
            (float(self.led(k)), float(self.diffuser(k)) if self.led(k) > 0 else 0.0)
            for k in range(1, n + 1)
        )
        return (float(self.backlight), layers, float(self.projector))

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, LightState):
            return NotImplemented
        return self.canonical() == other.canonical()

    def __hash__(self) -> int:
        return hash(self.canonical())

    def is_off(self) -> bool:
        """True when no source is lit."""
        return not self.source_weights()

    # -- superposition ----------------------------------------------------------------

    def source_weights(self) -> dict[str, float]:
        """Weight of each basis source lit in this state (level / 100, blended).

        Layer ``k`` at level ``a`` with diffuser ``d`` contributes
        ``a/100 * (1 - d/100)`` of ``led{k}.clear`` and ``a/100 * d/100`` of
        ``led{k}.diffused``; sources at weight 0 are left out.
        """
        weights: dict[str, float] = {}
        if self.backlight > 0:
            weights[BACKLIGHT] = self.backlight / 100.0
        for k in range(1, self.n_layers_used + 1):
            a = self.led(k) / 100.0
            d = self.diffuser(k) / 100.0
            if a <= 0:
                continue
            if d < 1:
                weights[led_source(k, False)] = a * (1 - d)
            if d > 0:
                weights[led_source(k, True)] = a * d
        if self.projector > 0:
            weights[PROJECTOR] = self.projector / 100.0
        return weights

    def single_source(self) -> tuple[str, float] | None:
        """``(source, weight)`` when exactly one basis source is lit, else ``None``.

        Such a frame can serve as a basis frame for superposition.
        """
        weights = self.source_weights()
        if len(weights) != 1:
            return None
        ((name, w),) = weights.items()
        return name, w

    # -- text -------------------------------------------------------------------------

    def to_dict(self) -> dict[str, Any]:
        """The compact mapping form: fields at 0 and trailing unlit layers left out."""
        out: dict[str, Any] = {}
        if self.backlight:
            out["backlight"] = _num(self.backlight)
        n = self.n_layers_used
        if n:
            out["leds"] = [_num(self.led(k)) for k in range(1, n + 1)]
            diff = [_num(self.diffuser(k)) if self.led(k) > 0 else 0 for k in range(1, n + 1)]
            if any(diff):
                out["diffusers"] = diff
        if self.projector:
            out["projector"] = _num(self.projector)
        return out

    def describe(self) -> str:
        """One short human-readable line, e.g. ``leds=[100,100,0] diffusers=[0,100,0]``."""
        d = self.to_dict()
        if not d:
            return "all off"
        parts = []
        for key, value in d.items():
            if isinstance(value, list):
                parts.append(f"{key}=[{','.join(str(v) for v in value)}]")
            else:
                parts.append(f"{key}={value}")
        return " ".join(parts)


class _NonFinite(str):
    """A number of a JSON text that is not finite (``NaN``, ``Infinity``, ``1e999``)."""


def _float(text: str) -> float | _NonFinite:
    x = float(text)
    return x if math.isfinite(x) else _NonFinite(text)


def _non_finite(value: Any, loc: tuple[str | int, ...]) -> list[tuple[str | int, ...]]:
    """Where a parsed JSON value holds a non-finite number (or a float NaN / inf)."""
    if isinstance(value, _NonFinite) or (isinstance(value, float) and not math.isfinite(value)):
        return [loc]
    out: list[tuple[str | int, ...]] = []
    if isinstance(value, Mapping):
        for k, v in value.items():
            out += _non_finite(v, (*loc, k))
    elif isinstance(value, list | tuple):
        for i, v in enumerate(value):
            out += _non_finite(v, (*loc, i))
    return out


def _at(value: Any, loc: tuple[str | int, ...]) -> Any:
    for part in loc:
        value = value[part]
    return str(value) if isinstance(value, _NonFinite) else repr(value)


def _num(x: float) -> float | int:
    return int(x) if float(x).is_integer() else float(x)
