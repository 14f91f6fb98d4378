"""Golden reports: is a replayed report the one a CI pipeline expects?

A golden is a report (``flexinspect-report/1``) kept next to the recordings; a replay is
compared with it chip by chip. Chips are matched by position, not by id: a change in the
segmentation may renumber them, and a renumbering is not a regression. Each golden chip
takes the nearest replayed chip (``centroid_mm``) within half the smaller side of its
silhouette, nearest pairs first, each chip once.

What must be equal: the family, the verdict, the failure categories (the ``check`` of
every finding that fails a chip or makes it an error; notes do not count), the lead count
and the leads per side. What must agree within a tolerance: the focus z, the pitch,
width and length of the leads (mean, min and max), the body's length and width, and the
eq. 17 quality of the chosen light state. Everything else, above all what changes from
run to run without meaning anything (durations, the profile, ``started_at``, the
version, paths), never counts.

The tolerances default to a fraction of what the recipe allows: 10 % of the recipe's
tolerance band for a dimension, half its fine focus step for z, 5 % (relative) for Q. A
``tolerances.yaml`` in the golden directory sets any of them, per characteristic; it is
validated by :class:`Tolerances` (unknown keys are refused, with their place).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

from pydantic import BaseModel, ConfigDict, Field, PositiveFloat

from flexinspect.recipe import Recipe, Tolerance
from flexinspect.report import ChipReport, Report

TOLERANCES_FILE = "tolerances.yaml"
#: A dimension whose recipe gives no band (no body in the recipe): an absolute default.
FALLBACK_MM = 0.02


class Tolerances(BaseModel):
    """``tolerances.yaml``: how far a replay may drift from its golden.

    The absolute values (mm) replace the defaults for one characteristic; the fractions
    set the defaults themselves.
    """

    model_config = ConfigDict(extra="forbid")

    band_fraction: PositiveFloat = Field(
        0.1, description="A dimension: this fraction of its recipe band (max - min)."
    )
    z_fine_steps: PositiveFloat = Field(
        0.5, description="The focus z: this many of the recipe's autofocus fine steps."
    )
    quality: PositiveFloat = Field(
        0.05, description="Eq. 17 Q: relative to the larger of the two values."
    )
    z_mm: PositiveFloat | None = Field(None, description="The focus z, absolute (mm).")
    pitch_mm: PositiveFloat | None = None
    width_mm: PositiveFloat | None = None
    length_mm: PositiveFloat | None = None
    body_length_mm: PositiveFloat | None = None
    body_width_mm: PositiveFloat | None = None


def load_tolerances(golden_dir: str | Path) -> Tolerances:
    """The golden directory's ``tolerances.yaml``, or the defaults when it has none.

    Raises :class:`flexinspect.yamlio.DocumentError` (exit status 2) naming the file,
    the place and what was expected.
    """
    from flexinspect.yamlio import load_model

    path = Path(golden_dir) / TOLERANCES_FILE
    if not path.exists():
        return Tolerances()
    model, _ = load_model(path, Tolerances, what="tolerances file")
    return model


@dataclass(frozen=True)
class Difference:
    """One way a replayed report differs from its golden."""

    chip: str  # "3" (the replayed chip's id), "golden 2" (a golden chip not found), "-"
    characteristic: str
    golden: str
    now: str
    tolerance: str = ""

    def line(self) -> str:
        within = f" (tolerance {self.tolerance})" if self.tolerance else ""
        return (
            f"chip {self.chip}: {self.characteristic}: golden {self.golden}, now {self.now}{within}"
        )

    def to_dict(self) -> dict[str, str]:
        return asdict(self)


def _fmt(value: Any) -> str:
    if value is None:
        return "none"
    if isinstance(value, float):
        return f"{value:.6g}"
    if isinstance(value, list | tuple | set | frozenset):
        return "[" + ", ".join(str(v) for v in value) + "]"
    return str(value)


def match_chips(
    golden: Sequence[ChipReport], now: Sequence[ChipReport]
) -> tuple[list[tuple[ChipReport, ChipReport]], list[ChipReport], list[ChipReport]]:
    """Pairs (golden, replayed) by position, and the chips of each left unmatched.

    A pair is within half the smaller silhouette side of the golden chip; nearest pairs
    are taken first, each chip once (a chip that moved less than the gap between two
    parts keeps its partner).
    """
    options: list[tuple[float, int, int]] = []
    for i, g in enumerate(golden):
        if g.centroid_mm is None:
            continue
        reach = min(g.silhouette_mm) / 2
        for j, c in enumerate(now):
            if c.centroid_mm is None:
                continue
            d = math.dist(g.centroid_mm, c.centroid_mm)
            if d <= reach:
                options.append((d, i, j))
    options.sort()
    used_g: set[int] = set()
    used_c: set[int] = set()
    pairs: list[tuple[int, int]] = []
    for _d, i, j in options:
        if i in used_g or j in used_c:
            continue
        used_g.add(i)
        used_c.add(j)
        pairs.append((i, j))
    pairs.sort()
    return (
        [(golden[i], now[j]) for i, j in pairs],
        [g for i, g in enumerate(golden) if i not in used_g],
        [c for j, c in enumerate(now) if j not in used_c],
    )


def _categories(chip: ChipReport) -> list[str]:
    return sorted({f.check for f in chip.findings if f.severity != "note"})


def _band(tol: Tolerance | None) -> float | None:
    return None if tol is None else tol.hi - tol.lo


class _Compare:
    """The comparison of one pair of chips, collecting differences."""

    def __init__(self, label: str, recipe: Recipe | None, tolerances: Tolerances) -> None:
        self.label = label
        self.recipe = recipe
        self.tol = tolerances
        self.found: list[Difference] = []

    def equal(self, what: str, golden: Any, now: Any) -> None:
        if golden != now:
            self.found.append(Difference(self.label, what, _fmt(golden), _fmt(now)))

    def near(self, what: str, golden: float | None, now: float | None, tol: float) -> None:
        if golden is None and now is None:
            return
        if golden is None or now is None or abs(golden - now) > tol:
            self.found.append(Difference(self.label, what, _fmt(golden), _fmt(now), f"{tol:.6g}"))

    def relative(self, what: str, golden: float | None, now: float | None, frac: float) -> None:
        if golden is None and now is None:
            return
        scale = max(abs(golden or 0.0), abs(now or 0.0))
        if golden is None or now is None or abs(golden - now) > frac * scale:
            self.found.append(
                Difference(self.label, what, _fmt(golden), _fmt(now), f"{frac:.0%} relative")
            )

    def dimension(self, key: str, band: float | None) -> float:
        """The tolerance of a dimension: its absolute setting, else a fraction of the
        recipe's band, else :data:`FALLBACK_MM`."""
        absolute = getattr(self.tol, key)
        if absolute is not None:
            return float(absolute)
        return self.tol.band_fraction * band if band is not None else FALLBACK_MM


def compare_chip(
    golden: ChipReport, now: ChipReport, recipe: Recipe | None, tolerances: Tolerances
) -> list[Difference]:
    """The differences of one matched pair (see the module docstring)."""
    cmp = _Compare(str(now.id), recipe, tolerances)
    cmp.equal("family", golden.family, now.family)
    cmp.equal("verdict", golden.verdict, now.verdict)
    cmp.equal("failure categories", _categories(golden), _categories(now))
    g_leads, n_leads = golden.leads, now.leads
    cmp.equal("lead count", g_leads.count if g_leads else None, n_leads.count if n_leads else None)
    if g_leads is not None and n_leads is not None:
        cmp.equal("leads per side", dict(g_leads.per_side), dict(n_leads.per_side))
    z_tol = tolerances.z_mm or tolerances.z_fine_steps * (
        recipe.autofocus.fine_step_mm if recipe is not None else 0.1
    )
    cmp.near(
        "focus z_mm",
        golden.focus.z_mm if golden.focus else None,
        now.focus.z_mm if now.focus else None,
        z_tol,
    )
    spec = recipe.inspection if recipe is not None else None
    if g_leads is not None and n_leads is not None:
        for key in ("pitch_mm", "width_mm", "length_mm"):
            tol = getattr(spec.leads, key) if spec is not None else None
            limit = cmp.dimension(key, _band(tol))
            g_stats, n_stats = getattr(g_leads, key), getattr(n_leads, key)
            for stat in ("mean", "min", "max"):
                cmp.near(
                    f"{key.removesuffix('_mm')} {stat} (mm)",
                    getattr(g_stats, stat),
                    getattr(n_stats, stat),
                    limit,
                )
    body = spec.body if spec is not None else None
    for key, attr in (("body_length_mm", "length_mm"), ("body_width_mm", "width_mm")):
        band = _band(getattr(body, attr)) if body is not None else None
        cmp.near(
            f"{key.removesuffix('_mm').replace('_', ' ')} (mm)",
            getattr(golden.body, attr) if golden.body else None,
            getattr(now.body, attr) if now.body else None,
            cmp.dimension(key, band),
        )
    cmp.relative(
        "quality Q",
        golden.illumination.quality if golden.illumination else None,
        now.illumination.quality if now.illumination else None,
        tolerances.quality,
    )
    return cmp.found


def compare_reports(
    golden: Report,
    now: Report,
    recipes: Mapping[str, Recipe],
    tolerances: Tolerances | None = None,
) -> list[Difference]:
    """Every difference of ``now`` from ``golden``; ``recipes`` by family give the bands
    the default tolerances are fractions of. An empty list: as expected."""
    tolerances = tolerances or Tolerances()
    found: list[Difference] = []
    if golden.interrupted != now.interrupted:
        found.append(
            Difference(
                "-",
                "interrupted",
                _fmt(golden.error if golden.interrupted else False),
                _fmt(now.error if now.interrupted else False),
            )
        )
    pairs, lost, extra = match_chips(golden.chips, now.chips)
    for g in lost:
        where = _fmt(list(g.centroid_mm or ()))
        found.append(
            Difference(f"golden {g.id}", "chip", f"{g.family} {g.verdict} at {where} mm", "none")
        )
    for c in extra:
        where = _fmt(list(c.centroid_mm or ()))
        found.append(Difference(str(c.id), "chip", "none", f"{c.family} {c.verdict} at {where} mm"))
    for g, c in pairs:
        recipe = recipes.get(g.family or "") or recipes.get(c.family or "")
        found.extend(compare_chip(g, c, recipe, tolerances))
    return found
