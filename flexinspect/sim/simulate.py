"""``flexinspect simulate``: render a scene into a ``flexinspect-stack/1`` stack."""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from pathlib import Path

from flexinspect.errors import InputError
from flexinspect.lightstate import BACKLIGHT, PROJECTOR, LightState, basis_sources
from flexinspect.sim.scene import Scene, load_scene

MAX_FRAMES = 100_000


def parse_z_range(text: str, *, option: str = "--z") -> list[float]:
    """``FROM:TO:STEP`` (TO included when it falls on a step) or a single ``Z``, in mm."""
    parts = text.split(":")
    try:
        values = [float(p) for p in parts]
    except ValueError:
        raise InputError(f"{option}: expected FROM:TO:STEP or Z in mm (got {text!r})") from None
    if not all(math.isfinite(v) for v in values):
        raise InputError(f"{option}: values must be finite (got {text!r})")
    if len(values) == 1:
        return [values[0]]
    if len(values) != 3:
        raise InputError(f"{option}: expected FROM:TO:STEP or Z in mm (got {text!r})")
    lo, hi, step = values
    if step <= 0:
        raise InputError(f"{option}: STEP must be > 0 (got {step:g})")
    if hi < lo:
        raise InputError(f"{option}: TO must not be below FROM (got {text!r})")
    n = math.floor((hi - lo) / step + 1e-9) + 1
    if n > MAX_FRAMES:
        raise InputError(f"{option}: {n} positions is too many (at most {MAX_FRAMES})")
    return [round(lo + i * step, 9) for i in range(n)]


def basis_state(source: str) -> LightState:
    """The light state that lights only basis source ``source`` at 100 %."""
    if source == BACKLIGHT:
        return LightState(backlight=100)
    if source == PROJECTOR:
        return LightState(projector=100)
    k = int(source.split(".")[0].removeprefix("led"))
    leds = tuple(100.0 if j == k else 0.0 for j in range(1, k + 1))
    if source.endswith(".diffused"):
        return LightState(leds=leds, diffusers=leds)
    return LightState(leds=leds)


def parse_states(values: Sequence[str], n_layers: int) -> list[LightState]:
    """The states of ``--states``: ``basis``, ``on-off`` or JSON light states, in order.

    ``basis``: one state per basis source (backlight, each layer clear and diffused,
    projector). ``on-off``: the backlight alone, every on/off combination of the layers
    and their diffusers (the paper's Table 1 candidates) and the projector alone.
    Duplicates are dropped.
    """
    states: list[LightState] = []
    for value in values or ("basis",):
        text = value.strip()
        if text == "basis":
            new = [basis_state(s) for s in basis_sources(n_layers)]
        elif text == "on-off":
            new = [
                LightState.backlight_only(),
                *LightState.on_off_combinations(n_layers),
                LightState(projector=100),
            ]
        else:
            try:
                state = LightState.parse(text)
            except ValueError as exc:
                raise InputError(
                    f"--states: expected basis, on-off or a JSON light state ({exc})"
                ) from None
            if state.n_layers_used > n_layers:
                raise InputError(
                    f"--states: {state.describe()} lights layer {state.n_layers_used}, "
                    f"but the scene has {n_layers} LED layers"
                )
            new = [state]
        states.extend(s for s in new if s not in states)
    return states


def check_z_values(scene: Scene, z_values: Sequence[float]) -> None:
    """Every z within the scene's stage travel, else :class:`InputError`."""
    lo, hi = scene.stage.travel_mm
    for z in z_values:
        if not lo <= z <= hi:
            raise InputError(f"--z: {z:g} mm is beyond the stage travel {lo:g}..{hi:g} mm")


def simulate_stack(
    scene: Scene | str | Path,
    out: str | Path,
    *,
    z_values: Sequence[float] | None = None,
    states: Sequence[LightState] | None = None,
    noise: bool = True,
    overwrite: bool = False,
    progress: Callable[[int], None] | None = None,
) -> Path:
    """Render ``scene`` at each z under each state into the stack directory ``out``.

    ``z_values`` defaults to the scene's ``stage.start_z_mm``; ``states`` to the basis
    states. The stack carries the scene's truth. ``progress(n)`` is called after each
    frame with the number of frames just written (1). Returns the ``stack.yaml`` path.
    """
    from flexinspect.sim.render import SceneRenderer
    from flexinspect.sim.sensor import Sensor
    from flexinspect.sim.truth import scene_truth
    from flexinspect.stack import StackWriter

    if not isinstance(scene, Scene):
        scene, _ = load_scene(scene)
    zs = list(z_values) if z_values is not None else [scene.stage.start_z_mm]
    check_z_values(scene, zs)
    n_layers = len(scene.illumination.layers)
    todo = list(states) if states is not None else parse_states(["basis"], n_layers)
    renderer = SceneRenderer(scene)
    sensor = Sensor(scene.sensor, noise=noise)
    start = scene.stage.start_z_mm if min(zs) <= scene.stage.start_z_mm <= max(zs) else None
    with StackWriter(
        out,
        pixel_size_mm=scene.camera.pixel_size_mm,
        black_level=scene.sensor.black_level,
        saturation=scene.sensor.saturation_value,
        start_z_mm=start,
        overwrite=overwrite,
    ) as writer:
        for z in zs:
            for state in todo:
                writer.add(sensor.expose(renderer.compose(state, z)), z, state)
                if progress is not None:
                    progress(1)
        writer.set_truth(scene_truth(renderer))
    return Path(out) / "stack.yaml"
