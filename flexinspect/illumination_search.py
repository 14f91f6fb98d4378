"""Step 3 of Fig. 10, the light state of one window: exhaustive or by superposition.

:func:`search_illumination` runs the step over a ``grab(state) -> frame`` callable (the
caller applies the lights and grabs at the focused z; nothing here knows a backend) and
returns an :class:`IlluminationOutcome`. Both searches rate the candidates by eq. 17
(:func:`flexinspect.vision.illumination.rate_images`) on the window, or on where the
leads should be (``mask``), and verify them in order of quality with the caller's lead
measurement until one shows every lead:

* ``exhaustive`` (today's behaviour): grab every candidate, rate, verify.
* ``superposition`` (the default): grab one frame per source the candidates light, at
  100 % first (the same grabs for every window at a z), again at a lower level where it
  saturates in the rated region, plus a dark frame when the black level is not known
  (:func:`flexinspect.lighting.grab_basis`); synthesise every candidate
  (:func:`flexinspect.lighting.compose`, clipped as the camera clips, rounded as it
  rounds) and rate it on the synthesis; then :func:`decide` chooses as the exhaustive
  search would on real grabs, grabbing the contenders whose real frame could change the
  choice (a lead at the edge of detection, a synthesis that a real grab contradicts, a
  real Q below another candidate's prediction), at most ``max_confirm`` real grabs. The
  chosen state's real grab is rated (``measured_quality``) and its lead measurement is
  the outcome's (reused by the inspection).
* ``levels: continuous`` (with ``superposition``): from the chosen state, each layer's
  intensity and diffuser level (0-100 %) are optimised on the synthesised images by
  Powell's method within the bounds (``scipy.optimize.minimize``), rounded to 0.1 %,
  verified on the synthesis and confirmed by a real grab; the optimised state is kept
  when the real grab rates at least the chosen on/off state and shows as many leads.

Grabs of one window: exhaustive ``len(candidates)``; superposition ``sources (+ regrabs)
+ dark + confirm`` (7 for three layers with a known black level when the first real grab
confirms), continuous one more.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Generic, Literal, Protocol, TypeVar

import numpy as np

from flexinspect.lighting import (
    DEFAULT_MAX_REGRABS,
    Basis,
    candidate_sources,
    compose,
    grab_basis,
    quantise,
)
from flexinspect.lightstate import LightState
from flexinspect.recipe import Illumination
from flexinspect.vision.illumination import (
    BinarizationQuality,
    best_first,
    quality_of_values,
    rate_images,
)

Window = tuple[int, int, int, int]
Grab = Callable[[LightState], np.ndarray]


class LeadCount(Protocol):
    """What a verification returns: at least the number of leads it found."""

    @property
    def count(self) -> int: ...


M = TypeVar("M", bound=LeadCount)

#: Most real grabs that decide between the synthesised candidates (:func:`decide`).
DEFAULT_MAX_CONFIRM = 4
#: Most evaluations of eq. 17 of the continuous optimisation.
DEFAULT_MAX_EVALUATIONS = 400


@dataclass
class Candidate:
    """One candidate light state and how it rated: ``quality`` on its grab
    (exhaustive) or on its synthesis (``predicted``); ``leads_found`` when verified
    (on that grab or synthesis); ``measured`` and ``real_leads`` on a real grab when
    the superposition search grabbed it to decide."""

    state: LightState
    quality: BinarizationQuality
    predicted: bool
    leads_found: int | None = None
    crop: np.ndarray | None = field(default=None, repr=False)
    #: superposition: eq. 17 and the leads found on a real grab, when it was grabbed
    measured: BinarizationQuality | None = None
    real_leads: int | None = None


@dataclass
class ContinuousOutcome:
    """The continuous optimisation: the optimised state, its predicted Q and the real
    grab's Q, against the chosen on/off state (``baseline``), predicted and measured
    the same way; ``kept`` when the optimised state replaced the on/off one."""

    state: LightState
    predicted_quality: float
    measured_quality: float
    baseline_predicted: float
    baseline_measured: float
    evaluations: int
    kept: bool
    leads_found: int | None = None

    @property
    def gain_predicted(self) -> float:
        return self.predicted_quality - self.baseline_predicted

    @property
    def gain_measured(self) -> float:
        return self.measured_quality - self.baseline_measured


@dataclass
class IlluminationOutcome(Generic[M]):
    """What the illumination step found for one window.

    ``crop`` is a real grab of ``chosen`` on the window, ``quality`` its eq. 17;
    ``measurement`` the caller's lead measurement of that real crop (``None`` without
    ``verify``), so the inspection need not measure it again. ``predicted_quality`` is
    the Q the synthesis predicted for the chosen state (``None`` for ``exhaustive``),
    ``measured_quality`` the real grab's. ``grabs``: frames this step took.
    """

    search: Literal["exhaustive", "superposition"]
    levels: Literal["candidates", "continuous"]
    chosen: LightState
    crop: np.ndarray
    quality: BinarizationQuality
    candidates: list[Candidate]
    predicted_quality: float | None
    measured_quality: float
    grabs: int
    measurement: M | None = None
    basis_levels: dict[str, list[float]] = field(default_factory=dict)
    black: float | None = None
    saturated_sources: tuple[str, ...] = ()
    confirmations: int = 0
    continuous: ContinuousOutcome | None = None
    #: superposition: the candidates grabbed to decide, in the order grabbed
    confirmed: list[LightState] = field(default_factory=list)


def crop_of(frame: np.ndarray, window: Window) -> np.ndarray:
    """The window (x, y, w, h) of a frame, as its own array."""
    x, y, w, h = window
    return np.array(frame[y : y + h, x : x + w])


def search_illumination(
    grab: Grab,
    n_layers: int,
    window: Window,
    mask: np.ndarray | None,
    config: Illumination,
    verify: Callable[[np.ndarray], M] | None = None,
    *,
    expected_leads: int = 0,
    saturation: float = 255.0,
    black: float | None = None,
    max_regrabs: int = DEFAULT_MAX_REGRABS,
    max_confirm: int = DEFAULT_MAX_CONFIRM,
    max_evaluations: int = DEFAULT_MAX_EVALUATIONS,
) -> IlluminationOutcome[M]:
    """Choose the light state of one window (see the module docstring).

    Parameters
    ----------
    grab : callable
        ``grab(state)`` applies ``state`` and returns a frame at the current z.
    n_layers : int
        The station's LED layers (the ``{on_off: all}`` candidates).
    window : (x, y, w, h)
        The part's window; only it is kept of each frame.
    mask : bool array of the window's shape, optional
        The pixels rated (where the leads should be); ``None``: the whole window.
    config : Illumination
        The recipe's step: candidates, ``w``, ``verify``, ``search``, ``levels``.
    verify : callable, optional
        ``verify(crop)`` measures the leads on a window crop (real or synthesised) and
        returns something with ``count``; used when ``config.verify``.
    expected_leads : int
        The leads the recipe expects: verification stops at the first candidate that
        shows them.
    saturation, black : float
        The camera's largest value; its black level (``None``: a dark frame is grabbed).
    """
    states = config.states(n_layers)
    checker = verify if config.verify else None
    if config.search == "exhaustive":
        return _exhaustive(grab, states, window, mask, config, checker, expected_leads, saturation)
    return _superposition(
        grab,
        states,
        window,
        mask,
        config,
        checker,
        expected_leads=expected_leads,
        saturation=saturation,
        black=black,
        max_regrabs=max_regrabs,
        max_confirm=max_confirm,
        max_evaluations=max_evaluations,
    )


def _verify_in_order(
    candidates: list[Candidate],
    verify: Callable[[np.ndarray], M],
    expected: int,
) -> tuple[int, M]:
    """Verify in order of quality until one shows ``expected`` leads; the index of the
    one with the most leads (the first of equals) and its measurement."""
    order = best_first([c.quality for c in candidates])
    best: tuple[int, M] | None = None
    for i in order:
        crop = candidates[i].crop
        assert crop is not None
        m = verify(crop)
        candidates[i].leads_found = m.count
        if best is None or m.count > best[1].count:
            best = (i, m)
        if m.count >= expected:
            break
    assert best is not None
    return best


#: One real grab of a candidate: the crop, its eq. 17, its lead measurement.
Look = tuple[np.ndarray, BinarizationQuality, M | None]


@dataclass
class Decision(Generic[M]):
    """What :func:`decide` settled: the chosen candidate, the real grab of it that
    stands for it (``look``), and every real grab taken (candidate index: its grabs, in
    order; ``grabbed``: the indices in the order grabbed)."""

    chosen: int
    look: Look[M]
    real: dict[int, list[Look[M]]]
    grabbed: list[int]


def decide(
    candidates: list[Candidate],
    grab_crop: Callable[[LightState], np.ndarray],
    rate: Callable[[np.ndarray], BinarizationQuality],
    verify: Callable[[np.ndarray], M] | None,
    expected: int,
    budget: int,
) -> Decision[M]:
    """Choose among synthesised candidates as the exhaustive search would on real
    grabs, grabbing the contenders whose real frame could change the choice.

    The exhaustive search takes, in order of measured Q, the first candidate whose
    grab shows every lead (else the first of those that show the most). Here the
    evidence of a candidate is its real grab once it has one (measured Q, leads found
    on it), else its synthesis (predicted Q, leads found on the synthesis, measured
    lazily in that order); the decision on that evidence is grabbed, and:

    * a candidate ranked above it whose synthesis showed one lead short of every lead
      (a lead at the edge of detection: a synthesis carries the noise of several
      frames and loses such a lead more often than a real grab does) is grabbed
      first, the best-ranked first, until one such grab shows the synthesis right (no
      more leads): then the edge is closed;
    * a real grab that shows fewer leads than a synthesis that showed every lead is
      one look against another: a second real grab decides (two looks of three). A
      lead found on only some grabs of a state is one the exhaustive search finds by
      chance; the majority is what it most often sees;
    * a real grab that shows fewer leads, or rates below another candidate's
      prediction (a tie within the noise, or eq. 17's threshold on another fixed
      point), moves the decision on: the next decision is grabbed in turn.

    At most ``budget`` grabs; when they run out, the same rule picks among the
    candidates grabbed. Grabs are of whole candidate states, so a caller that caches
    frames by light state shares them between windows.
    """
    real: dict[int, list[Look[M]]] = {}
    grabbed: list[int] = []

    def synth_count(i: int) -> int:
        c = candidates[i]
        if c.leads_found is None:
            assert verify is not None and c.crop is not None
            c.leads_found = verify(c.crop).count
        return c.leads_found

    def look_count(look: Look[M]) -> int:
        return look[2].count if look[2] is not None else 0

    def standing(i: int) -> Look[M]:
        # one look: it; two (a synthesis with every lead, a grab without): the second
        # when it shows every lead (two of three), else the one with more leads
        looks = real[i]
        if len(looks) > 1 and look_count(looks[-1]) >= expected:
            return looks[-1]
        return max(looks, key=look_count)

    def key(i: int) -> float:
        return standing(i)[1].q if i in real else candidates[i].quality.q

    def count(i: int) -> int:
        return look_count(standing(i)) if i in real else synth_count(i)

    def ranked() -> list[int]:
        return sorted(range(len(candidates)), key=lambda i: -key(i))

    def decision(pool: list[int]) -> int:
        if verify is None:
            return pool[0]
        best = pool[0]
        for i in pool:
            n = count(i)
            if n > count(best):
                best = i
            if n >= expected:
                return i
        return best

    def disputed(i: int) -> bool:
        return (
            verify is not None
            and len(real.get(i, ())) == 1
            and synth_count(i) >= expected
            and count(i) < expected
        )

    edge_open = verify is not None
    while len(grabbed) < budget:
        order = ranked()
        d = decision(order)
        edge = edge_open and count(d) >= expected
        todo = next(
            (
                i
                for i in order[: order.index(d)]
                if disputed(i) or (edge and i not in real and 1 <= count(i) == expected - 1)
            ),
            None,
        )
        if todo is None:
            if d in real:
                break
            todo = d
        crop = grab_crop(candidates[todo].state)
        m = verify(crop) if verify is not None else None
        real.setdefault(todo, []).append((crop, rate(crop), m))
        grabbed.append(todo)
        look = standing(todo)
        candidates[todo].measured = look[1]
        candidates[todo].real_leads = look_count(look) if m is not None else None
        if todo != d and synth_count(todo) < expected and count(todo) < expected:
            edge_open = False  # the synthesis' shortfall was right: the edge is closed
    chosen = decision([i for i in ranked() if i in real])
    return Decision(chosen, standing(chosen), real, grabbed)


def _exhaustive(
    grab: Grab,
    states: Sequence[LightState],
    window: Window,
    mask: np.ndarray | None,
    config: Illumination,
    verify: Callable[[np.ndarray], M] | None,
    expected: int,
    saturation: float,
) -> IlluminationOutcome[M]:
    crops = [crop_of(grab(state), window) for state in states]
    qualities = rate_images(crops, mask, w=config.w, full_scale=saturation)
    candidates = [
        Candidate(s, q, False, crop=c) for s, q, c in zip(states, qualities, crops, strict=True)
    ]
    measurement: M | None = None
    chosen = best_first(qualities)[0]
    if verify is not None:
        chosen, measurement = _verify_in_order(candidates, verify, expected)
    pick = candidates[chosen]
    assert pick.crop is not None
    return IlluminationOutcome(
        search="exhaustive",
        levels=config.levels,
        chosen=pick.state,
        crop=pick.crop,
        quality=pick.quality,
        candidates=candidates,
        predicted_quality=None,
        measured_quality=pick.quality.q,
        grabs=len(states),
        measurement=measurement,
    )


def _superposition(
    grab: Grab,
    states: Sequence[LightState],
    window: Window,
    mask: np.ndarray | None,
    config: Illumination,
    verify: Callable[[np.ndarray], M] | None,
    *,
    expected_leads: int,
    saturation: float,
    black: float | None,
    max_regrabs: int,
    max_confirm: int,
    max_evaluations: int,
) -> IlluminationOutcome[M]:
    def grab_crop(state: LightState) -> np.ndarray:
        return crop_of(grab(state), window)

    def region(crop: np.ndarray) -> np.ndarray:
        return crop[mask] if mask is not None else crop

    basis = grab_basis(
        grab_crop,
        candidate_sources(states),
        saturation=saturation,
        black=black,
        region=region,
        max_regrabs=max_regrabs,
    )
    grabs = basis.grabs
    dtype = basis.dtype

    def synthesise(state: LightState) -> np.ndarray:
        return quantise(compose(basis, state), dtype)

    def rate(image: np.ndarray) -> BinarizationQuality:
        return rate_images([image], mask, w=config.w, full_scale=saturation)[0]

    synths = [synthesise(s) for s in states]
    qualities = rate_images(synths, mask, w=config.w, full_scale=saturation)
    candidates = [
        Candidate(s, q, True, crop=c) for s, q, c in zip(states, qualities, synths, strict=True)
    ]
    decided = decide(candidates, grab_crop, rate, verify, expected_leads, max(1, max_confirm))
    grabs += len(decided.grabbed)
    index = decided.chosen
    real, q_real, measurement = decided.look
    outcome: IlluminationOutcome[M] = IlluminationOutcome(
        search="superposition",
        levels=config.levels,
        chosen=candidates[index].state,
        crop=real,
        quality=q_real,
        candidates=candidates,
        predicted_quality=candidates[index].quality.q,
        measured_quality=q_real.q,
        grabs=grabs,
        measurement=measurement,
        basis_levels=basis.levels(),
        black=basis.black,
        saturated_sources=basis.saturated,
        confirmations=len(decided.grabbed),
        confirmed=[candidates[i].state for i in decided.grabbed],
    )
    if config.levels == "continuous":
        _continuous(outcome, basis, grab_crop, mask, config, verify, saturation, max_evaluations)
    return outcome


# -- continuous levels ----------------------------------------------------------------


@dataclass(frozen=True)
class _Levels:
    """Which levels of which layers are free: per layer (intensity free, diffuser
    free, the diffuser when fixed)."""

    layers: tuple[tuple[int, bool, float], ...]

    @classmethod
    def of(cls, basis: Basis, n_layers: int) -> _Levels:
        out = []
        for k in range(1, n_layers + 1):
            clear = f"led{k}.clear" in basis.frames
            diffused = f"led{k}.diffused" in basis.frames
            if clear or diffused:
                out.append((k, clear and diffused, 0.0 if clear else 100.0))
        return cls(tuple(out))

    def size(self) -> int:
        return sum(1 + int(free) for _, free, _ in self.layers)

    def state(self, x: np.ndarray, base: LightState) -> LightState:
        n = max([k for k, _, _ in self.layers], default=0)
        leds = [0.0] * n
        diff = [0.0] * n
        j = 0
        for k, free, fixed in self.layers:
            leds[k - 1] = round(float(np.clip(x[j], 0.0, 100.0)), 1)
            j += 1
            if free:
                diff[k - 1] = round(float(np.clip(x[j], 0.0, 100.0)), 1)
                j += 1
            else:
                diff[k - 1] = fixed
        return LightState(backlight=base.backlight, leds=tuple(leds), diffusers=tuple(diff),
                          projector=base.projector)  # fmt: skip

    def vector(self, state: LightState) -> np.ndarray:
        x = []
        for k, free, _ in self.layers:
            x.append(state.led(k))
            if free:
                x.append(state.diffuser(k) if state.led(k) > 0 else 0.0)
        return np.array(x, np.float64)


def optimise_levels(
    basis: Basis,
    start: LightState,
    *,
    n_layers: int,
    mask: np.ndarray | None = None,
    w: float = 100.0,
    max_evaluations: int = DEFAULT_MAX_EVALUATIONS,
) -> tuple[LightState, int]:
    """The light state that maximises eq. 17 of the synthesised image, from ``start``.

    The variables are each layer's intensity and diffuser level (0-100 %, the diffuser
    only where the basis has both frames of its layer); Powell's method within the
    bounds (``scipy.optimize.minimize``), at most ``max_evaluations`` evaluations,
    rated on the pixels of ``mask`` (the basis is composed there only). Returns the
    optimised state (levels rounded to 0.1 %) and the evaluations made; the caller
    compares it with ``start`` on the same footing.
    """
    from scipy.optimize import minimize  # about 0.3 s to import: only when optimising

    levels = _Levels.of(basis, n_layers)
    if levels.size() == 0:
        return start, 0
    pixels = basis.select(mask) if mask is not None else basis
    evaluations = 0
    best: tuple[float, LightState] = (np.inf, start)

    def objective(x: np.ndarray) -> float:
        nonlocal evaluations, best
        evaluations += 1
        state = levels.state(x, start)
        if state.is_off():
            return 0.0
        values = compose(pixels, state)
        f = -quality_of_values(values, w=w, full_scale=basis.saturation).q
        if f < best[0]:
            best = (f, state)
        return f

    x0 = levels.vector(start)
    objective(x0)
    minimize(
        objective,
        x0,
        method="Powell",
        bounds=[(0.0, 100.0)] * levels.size(),
        options={"maxfev": max_evaluations, "xtol": 0.5, "ftol": 1e-4},
    )
    # the best state evaluated (Powell's last point need not be it within bounds)
    return best[1], evaluations


def _continuous(
    outcome: IlluminationOutcome[M],
    basis: Basis,
    grab_crop: Callable[[LightState], np.ndarray],
    mask: np.ndarray | None,
    config: Illumination,
    verify: Callable[[np.ndarray], M] | None,
    saturation: float,
    max_evaluations: int,
) -> None:
    start = outcome.chosen
    n_layers = max((int(s[3:].split(".")[0]) for s in basis.frames if s.startswith("led")),
                   default=0)  # fmt: skip
    state, evaluations = optimise_levels(
        basis, start, n_layers=n_layers, mask=mask, w=config.w, max_evaluations=max_evaluations
    )

    def rate(image: np.ndarray) -> BinarizationQuality:
        return rate_images([image], mask, w=config.w, full_scale=saturation)[0]

    baseline = rate(quantise(compose(basis, start), basis.dtype))
    synth = quantise(compose(basis, state), basis.dtype)
    predicted = rate(synth)
    leads_synth = verify(synth).count if verify is not None else None
    before = outcome.measurement.count if outcome.measurement is not None else None
    worse_leads = leads_synth is not None and before is not None and leads_synth < before
    if state == start or predicted.q <= baseline.q or worse_leads:
        outcome.continuous = ContinuousOutcome(
            state=start,
            predicted_quality=baseline.q,
            measured_quality=outcome.measured_quality,
            baseline_predicted=baseline.q,
            baseline_measured=outcome.measured_quality,
            evaluations=evaluations,
            kept=False,
            leads_found=before,
        )
        return
    real = grab_crop(state)
    outcome.grabs += 1
    q_real = rate(real)
    m = verify(real) if verify is not None else None
    kept = q_real.q >= outcome.measured_quality and (
        m is None or before is None or m.count >= before
    )
    outcome.continuous = ContinuousOutcome(
        state=state,
        predicted_quality=predicted.q,
        measured_quality=q_real.q,
        baseline_predicted=baseline.q,
        baseline_measured=outcome.measured_quality,
        evaluations=evaluations,
        kept=kept,
        leads_found=m.count if m is not None else None,
    )
    if kept:
        outcome.chosen = state
        outcome.crop = real
        outcome.quality = q_real
        outcome.predicted_quality = predicted.q
        outcome.measured_quality = q_real.q
        outcome.measurement = m
