"""The decision of the superposition search on its evidence (syntheses, real grabs).

``decide`` is driven here by tables: each candidate's predicted and real Q, the leads
its synthesis and its real grabs show. A crop is ``[[index, look]]`` (look 0: the
synthesis, k: the k-th real grab of the candidate), so the fake rating and lead
measurement read which candidate and which image they were given.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from flexinspect.illumination_search import Candidate, decide
from flexinspect.lightstate import LightState
from flexinspect.vision.illumination import BinarizationQuality


@dataclass(frozen=True)
class Count:
    count: int


def bq(q: float) -> BinarizationQuality:
    return BinarizationQuality(q, 0.0, 0.0, 0.0, 0.0, 0.0, 0, 0)


@dataclass
class Table:
    """The truth of a fake chip: per candidate, Q and leads of synthesis and real grab."""

    predicted: list[float]
    measured: list[float]
    synth_leads: list[int]
    real_leads: list[int]
    expected: int
    #: leads shown by successive real grabs of a candidate (else ``real_leads`` each time)
    looks: dict[int, list[int]] = field(default_factory=dict)

    def states(self) -> list[LightState]:
        # distinct states, so a grab says which candidate it was
        return [LightState(leds=(float(i + 1),)) for i in range(len(self.predicted))]

    def candidates(self) -> list[Candidate]:
        return [
            Candidate(s, bq(q), True, crop=np.array([[i, 0]]))
            for i, (s, q) in enumerate(zip(self.states(), self.predicted, strict=True))
        ]

    def grab(self, grabbed: list[int]):  # type: ignore[no-untyped-def]
        index = {s: i for i, s in enumerate(self.states())}

        def grab_crop(state: LightState) -> np.ndarray:
            i = index[state]
            grabbed.append(i)
            return np.array([[i, grabbed.count(i)]])

        return grab_crop

    def rate(self, crop: np.ndarray) -> BinarizationQuality:
        i, real = int(crop[0, 0]), bool(crop[0, 1])
        return bq(self.measured[i] if real else self.predicted[i])

    def verify(self, crop: np.ndarray) -> Count:
        i, look = int(crop[0, 0]), int(crop[0, 1])
        if look == 0:
            return Count(self.synth_leads[i])
        seq = self.looks.get(i)
        return Count(seq[look - 1] if seq else self.real_leads[i])

    def exhaustive(self) -> int:
        """The exhaustive search's choice on the real grabs: in order of measured Q
        (ties in the order given), the first that shows every lead, else the first of
        those that show the most."""
        order = sorted(range(len(self.measured)), key=lambda i: -self.measured[i])
        best = order[0]
        for i in order:
            if self.real_leads[i] > self.real_leads[best]:
                best = i
            if self.real_leads[i] >= self.expected:
                return i
        return best


@st.composite
def tables(draw: st.DrawFn, *, same_q: bool, real_at_most_synth: bool) -> Table:
    n = draw(st.integers(1, 8))
    expected = draw(st.integers(1, 4))
    qs = st.floats(0.0, 300.0, allow_nan=False, width=32)
    predicted = draw(st.lists(qs, min_size=n, max_size=n, unique=True))
    measured = predicted if same_q else draw(st.lists(qs, min_size=n, max_size=n, unique=True))
    synth = draw(st.lists(st.integers(0, expected), min_size=n, max_size=n))
    if real_at_most_synth:
        real = [draw(st.integers(0, s)) for s in synth]
    else:
        real = draw(st.lists(st.integers(0, expected), min_size=n, max_size=n))
    return Table(predicted, list(measured), synth, real, expected)


@settings(max_examples=200, deadline=None)
@given(tables(same_q=True, real_at_most_synth=False))
def test_a_faithful_synthesis_is_confirmed_by_one_grab(table: Table) -> None:
    # every synthesis shows what its real grab shows: the exhaustive choice, one grab
    table.real_leads = list(table.synth_leads)
    grabbed: list[int] = []
    out = decide(table.candidates(), table.grab(grabbed), table.rate, table.verify,
                 table.expected, 3)  # fmt: skip
    assert out.chosen == table.exhaustive() and out.look is out.real[out.chosen][0]
    assert grabbed == [out.chosen] or (
        # an edge candidate (one lead short) ranked above is grabbed first, once
        len(grabbed) == 2 and table.synth_leads[grabbed[0]] == table.expected - 1
    )


@settings(max_examples=300, deadline=None)
@given(tables(same_q=True, real_at_most_synth=True))
def test_real_grabs_that_show_fewer_leads_lead_to_the_exhaustive_choice(table: Table) -> None:
    # Q predicted right, a real grab never showing more leads than its synthesis (it
    # may show fewer): with the budget to grab them all twice, the exhaustive choice
    grabbed: list[int] = []
    n = len(table.predicted)
    out = decide(table.candidates(), table.grab(grabbed), table.rate, table.verify,
                 table.expected, 2 * n)  # fmt: skip
    assert out.chosen == table.exhaustive()
    assert out.grabbed == grabbed and set(grabbed) == set(out.real) and out.chosen in out.real
    for i in set(grabbed):
        # a second grab only where a synthesis with every lead met a grab without
        twice = table.synth_leads[i] >= table.expected > table.real_leads[i]
        assert grabbed.count(i) == (2 if twice and grabbed.count(i) > 1 else 1)


@settings(max_examples=300, deadline=None)
@given(tables(same_q=False, real_at_most_synth=False), st.integers(1, 4))
def test_the_choice_is_a_real_grab_within_the_budget(table: Table, budget: int) -> None:
    grabbed: list[int] = []
    cands = table.candidates()
    out = decide(cands, table.grab(grabbed), table.rate, table.verify, table.expected, budget)
    assert 1 <= len(grabbed) <= budget and out.grabbed == grabbed
    assert set(out.real) == set(grabbed) and out.chosen in out.real
    assert all(grabbed.count(i) <= 2 for i in grabbed)
    _crop, q, m = out.look
    assert q.q == table.measured[out.chosen] and m is not None
    assert m.count == table.real_leads[out.chosen]
    for i in grabbed:  # what the real grabs showed is kept on the candidates
        assert cands[i].measured is not None and cands[i].measured.q == table.measured[i]
        assert cands[i].real_leads == table.real_leads[i]
    # among the grabbed candidates, the exhaustive rule on their real grabs
    pool = sorted(set(grabbed), key=lambda i: (-table.measured[i], i))
    best = max(table.real_leads[i] for i in pool)
    full = [i for i in pool if table.real_leads[i] >= table.expected]
    assert out.chosen == (full[0] if full else next(i for i in pool if table.real_leads[i] == best))


def test_without_verification_a_real_grab_below_the_next_prediction_grabs_that_one() -> None:
    # a tie within the noise: the best-predicted state measures below the second's
    # prediction; the second is grabbed and the measured Qs decide, as exhaustively
    table = Table([100.0, 99.5, 80.0], [99.0, 99.8, 80.0], [0, 0, 0], [0, 0, 0], 2)
    grabbed: list[int] = []
    out = decide(table.candidates(), table.grab(grabbed), table.rate, None, 2, 3)
    assert grabbed == [0, 1] and out.chosen == 1
    table.measured = [99.6, 99.8, 80.0]  # measured above the second's prediction: one grab
    grabbed.clear()
    out = decide(table.candidates(), table.grab(grabbed), table.rate, None, 2, 3)
    assert grabbed == [0] and out.chosen == 0


def test_the_edge_closes_when_a_real_grab_shows_the_synthesis_right() -> None:
    # Three candidates above the one that synthesised every lead each show one lead
    # short (a capacitor whose one terminal never shows): the first real grab agrees
    # with its synthesis, the others are not grabbed.
    table = Table([200.0, 190.0, 180.0, 150.0], [200.0, 190.0, 180.0, 150.0],
                  [1, 1, 1, 2], [1, 1, 2, 2], 2)  # fmt: skip
    grabbed: list[int] = []
    out = decide(table.candidates(), table.grab(grabbed), table.rate, table.verify, 2, 3)
    assert grabbed == [0, 3] and out.chosen == 3
    # a first edge grab that shows every lead is chosen at once
    table.real_leads = [2, 1, 1, 2]
    grabbed.clear()
    out = decide(table.candidates(), table.grab(grabbed), table.rate, table.verify, 2, 3)
    assert grabbed == [0] and out.chosen == 0


def test_a_refuted_synthesis_moves_on_to_candidates_not_yet_measured() -> None:
    # The best-rated synthesis shows every lead, its real grabs one short (twice); the
    # next one was never measured on its synthesis (the verification had stopped): it
    # is now, and grabbed.
    table = Table([200.0, 150.0, 100.0], [200.0, 150.0, 100.0], [2, 2, 2], [1, 2, 2], 2)
    cands = table.candidates()
    grabbed: list[int] = []
    out = decide(cands, table.grab(grabbed), table.rate, table.verify, 2, 3)
    assert grabbed == [0, 0, 1] and out.chosen == 1 == table.exhaustive()
    assert cands[2].leads_found is None  # measured lazily: never needed


def test_no_candidate_shows_every_lead_the_best_rated_of_the_most_is_chosen() -> None:
    # Only one synthesis shows a lead (noise); its real grab shows none: as the
    # exhaustive search, the best-rated of those that show the most (none) is chosen.
    table = Table([210.0, 180.0, 170.0], [210.0, 180.0, 170.0], [0, 1, 0], [0, 0, 0], 2)
    grabbed: list[int] = []
    out = decide(table.candidates(), table.grab(grabbed), table.rate, table.verify, 2, 3)
    assert grabbed == [1, 0] and out.chosen == 0 == table.exhaustive()


def test_a_grab_that_contradicts_its_synthesis_is_decided_by_a_second_grab() -> None:
    # The best-rated synthesis shows both leads, its first real grab one: a second real
    # grab decides (two looks of three). Both leads on it: it is chosen, on that grab.
    table = Table([200.0, 150.0], [200.0, 150.0], [2, 2], [1, 2], 2, looks={0: [1, 2]})
    grabbed: list[int] = []
    out = decide(table.candidates(), table.grab(grabbed), table.rate, table.verify, 2, 4)
    assert grabbed == [0, 0] and out.chosen == 0
    assert out.look is out.real[0][1] and out.look[2] == Count(2)
    # one lead again: the next candidate
    table.looks = {0: [1, 1]}
    grabbed.clear()
    out = decide(table.candidates(), table.grab(grabbed), table.rate, table.verify, 2, 4)
    assert grabbed == [0, 0, 1] and out.chosen == 1
    # an edge candidate's real grab showing every lead is not second-guessed
    table = Table([200.0, 150.0], [200.0, 150.0], [1, 2], [2, 2], 2)
    grabbed.clear()
    out = decide(table.candidates(), table.grab(grabbed), table.rate, table.verify, 2, 4)
    assert grabbed == [0] and out.chosen == 0
