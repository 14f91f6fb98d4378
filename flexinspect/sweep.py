"""Focusing on a recorded stack: the search (``flexinspect focus``) and the exhaustive
focus curve (``flexinspect curve``).

These are the replay-side entry points the CLI calls; the search itself lives in
:mod:`flexinspect.vision.autofocus` and the measures in :mod:`flexinspect.vision.focus`.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from flexinspect.errors import InputError, ReplayError
from flexinspect.lightstate import LightState
from flexinspect.stack import Stack
from flexinspect.station.replay import replay_station
from flexinspect.vision import autofocus as af
from flexinspect.vision import focus as fm

Window = tuple[int, int, int, int]


def parse_roi(text: str | None, shape: tuple[int, int] | None = None) -> Window | None:
    """``X,Y,W,H`` (column, row, width, height in pixels) as a window.

    Raises :class:`InputError` naming ``--roi`` when the text is malformed or the window
    does not lie inside an image of ``shape`` (rows, columns).
    """
    if text is None:
        return None
    parts = [p.strip() for p in text.split(",")]
    try:
        x, y, w, h = (int(p) for p in parts)
    except ValueError:
        raise InputError(
            f"--roi: expected X,Y,W,H as four whole numbers of pixels (got {text!r})"
        ) from None
    if w <= 0 or h <= 0 or x < 0 or y < 0:
        raise InputError(f"--roi: expected x, y >= 0 and w, h > 0 (got {text!r})")
    if shape is not None:
        rows, cols = shape
        if x + w > cols or y + h > rows:
            raise InputError(
                f"--roi: window {x},{y},{w},{h} does not fit in the {cols} x {rows} px frames"
            )
    return (x, y, w, h)


def default_lights(stack: Stack) -> LightState:
    """The stack's only light state when it has one, else all LED layers on."""
    states = stack.states
    if len(states) == 1:
        return states[0]
    return LightState.all_leds(max(3, stack.n_layers))


def curve_z(stack: Stack, lights: LightState) -> list[float]:
    """Every z at which ``lights`` can be answered (directly or by superposition)."""
    zs = stack.z_values(lights)
    if zs:
        return zs
    candidates = sorted({f.z_mm for f in stack.frames})
    zs = [z for z in candidates if stack.superposition_plan(lights, z) is not None]
    if not zs:
        raise ReplayError(
            f"{stack.path}: no frame for {lights.describe()} at any z, and superposition "
            "cannot compose it; the stack holds "
            + "; ".join(s.describe() for s in stack.states[:8])
        )
    return zs


@dataclass(frozen=True)
class Curve:
    """An exhaustive focus curve: every measure at every recorded z."""

    z_mm: list[float]
    raw: dict[str, list[float]]
    lights: LightState
    window: Window | None

    def normalized(self, name: str) -> list[float]:
        values = np.asarray(self.raw[name], float)
        top = float(values.max()) if values.size else 0.0
        return (values / top).tolist() if top > 0 else [0.0] * len(values)

    def best_z(self, name: str) -> float:
        return self.z_mm[int(np.argmax(self.raw[name]))]

    def to_dict(self) -> dict[str, Any]:
        return {
            "lights": self.lights.to_dict(),
            "roi": list(self.window) if self.window else None,
            "z_mm": self.z_mm,
            "measures": {
                name: {
                    "raw": values,
                    "normalized": self.normalized(name),
                    "best_z_mm": self.best_z(name),
                }
                for name, values in self.raw.items()
            },
        }


def focus_curve(
    stack: Stack,
    measures: Sequence[str] = (fm.DEFAULT_MEASURE,),
    *,
    window: Window | None = None,
    lights: LightState | None = None,
) -> Curve:
    """Each measure at every z the stack can answer for ``lights``."""
    funcs = {name: _measure(name) for name in measures}
    lights = lights if lights is not None else default_lights(stack)
    zs = curve_z(stack, lights)
    raw: dict[str, list[float]] = {name: [] for name in funcs}
    for z in zs:
        image = stack.render(lights, z)
        _check_window(window, image.shape)
        for name, func in funcs.items():
            raw[name].append(float(func(image, window)))
    return Curve(z_mm=zs, raw=raw, lights=lights, window=window)


def plot_curve(curve: Curve, out: str | Path, *, title: str = "") -> Path:
    """Draw the normalised curves as a PNG."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out = Path(out)
    fig, ax = plt.subplots(figsize=(6.4, 4.0), dpi=100)
    for name in curve.raw:
        ax.plot(curve.z_mm, curve.normalized(name), marker="o", ms=3, label=name)
    ax.set_xlabel("camera z (mm)")
    ax.set_ylabel("focus measure / maximum")
    ax.set_ylim(0, 1.05)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    if title:
        ax.set_title(title, fontsize=9)
    fig.tight_layout()
    try:
        fig.savefig(out)
    except OSError as exc:
        raise InputError(f"--plot: cannot write {out} ({exc.strerror or exc})") from None
    finally:
        plt.close(fig)
    return out


def default_steps(stack: Stack, lights: LightState) -> tuple[float, float]:
    """(coarse, fine) hopping distances for a recorded stack: both the recorded z
    spacing. A finer step would replay the same frames; a coarser one can step over a
    peak narrower than the spacing (the real PCB sweep's peaks are one frame wide)."""
    spacing = stack.z_spacing(lights)
    if spacing is None or spacing <= 0:
        zs = sorted({f.z_mm for f in stack.frames})
        spacing = float(np.median(np.diff(zs))) if len(zs) > 1 else 1.0
    return spacing, spacing


def focus_stack(
    stack: Stack,
    *,
    window: Window | None = None,
    measure: str = fm.DEFAULT_MEASURE,
    search: str | None = None,
    lights: LightState | None = None,
    start_mm: float | None = None,
    coarse_step_mm: float | None = None,
    fine_step_mm: float | None = None,
    max_acquisitions: int | None = None,
) -> af.FocusResult:
    """Run an autofocus search on a replayed stack and return its result.

    A stack with frames at one z only has no focus to search: :class:`InputError`
    (its focus curve, one point, is :func:`focus_curve`'s).
    """
    _measure(measure)
    search = search or af.DEFAULT_SEARCH
    if search not in af.SEARCHES:
        raise InputError(
            f"--search: unknown search {search!r}; expected one of: {', '.join(af.SEARCHES)}"
        )
    single = stack.single_z_mm
    if single is not None:
        raise InputError(
            f"{stack.path}: the stack has frames at one z only (z = {single:g} mm): there "
            "is no focus to search; expected frames at two z or more (flexinspect curve "
            "gives the focus measure at that z)"
        )
    station = replay_station(stack)
    lights = lights if lights is not None else default_lights(stack)
    station.lights.apply(lights)
    lo, hi = station.stage.travel_mm
    if start_mm is not None and not lo <= start_mm <= hi:
        raise InputError(
            f"--start: {start_mm:g} mm is outside the recorded z range {lo:g} .. {hi:g} mm"
        )
    coarse_default, fine_default = default_steps(stack, lights)
    coarse = (
        coarse_step_mm if coarse_step_mm is not None else max(coarse_default, fine_step_mm or 0)
    )
    fine = fine_step_mm if fine_step_mm is not None else min(fine_default, coarse)
    for flag, value in (("--coarse-step", coarse), ("--fine-step", fine)):
        if value <= 0:
            raise InputError(f"{flag}: must be > 0 (got {value:g})")
    if fine > coarse:
        raise InputError(f"--fine-step: must not exceed the coarse step {coarse:g} (got {fine:g})")
    _check_window(window, stack.shape)
    if start_mm is not None:
        station.stage.move_z(start_mm)
    params: dict[str, Any] = {
        "measure": measure,
        "window": window,
        "start_mm": station.stage.z_mm,
        "coarse_step_mm": coarse,
        "fine_step_mm": fine,
        "travel_mm": (lo, hi),
    }
    if max_acquisitions is not None:
        params["max_acquisitions"] = max_acquisitions
    try:
        return af.autofocus(station.stage, station.camera, search=search, **params)
    except ValueError as exc:
        raise InputError(f"focus: {exc}") from None


def _measure(name: str) -> Any:
    try:
        return fm.get_measure(name)
    except ValueError as exc:
        raise InputError(f"--measure: {exc}") from None


def _check_window(window: Window | None, shape: tuple[int, ...]) -> None:
    if window is None:
        return
    x, y, w, h = window
    rows, cols = shape[0], shape[1]
    if x + w > cols or y + h > rows:
        raise InputError(
            f"--roi: window {x},{y},{w},{h} does not fit in the {cols} x {rows} px frames"
        )
