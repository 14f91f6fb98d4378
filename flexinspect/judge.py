"""Judgement of one chip against its recipe: findings, and the verdict they call for.

Every comparison of a measurement with the recipe lives here, so that one rule has one
home: the pitch is the distance *along the row* between the centres of neighbouring
leads (:attr:`flexinspect.vision.leads.LeadMeasurement.pitches`, the definition that
``bench/leads.py`` measures), and for a two-terminal part the distance between its two
terminals' centres (their spacing).

A chip passes only when everything its recipe checks was measured and it was in focus:

* a check the recipe asks for that could not be measured is a finding ``unmeasured``
  (a failure of its category, which makes the verdict ``error``), unless the recipe
  marks that characteristic ``optional: true`` (then it is a note);
* the verdict is ``error`` when the chip could not be judged (not in focus, touching
  the border, no recipe, a required characteristic unmeasured), ``fail`` when a finding
  the recipe's ``fail_on`` lists failed, else ``pass``. A definite failure outranks an
  unmeasured characteristic: a chip with a missing lead is ``fail`` even when its body
  could not be measured; but an unfocused chip is ``error`` whatever it measured.
"""

from __future__ import annotations

from collections.abc import Iterable
from typing import Any

from flexinspect.recipe import Recipe, Tolerance
from flexinspect.report import Finding, LeadRef, Severity, Verdict

#: Checks whose failure means the chip could not be judged at all (verdict error,
#: whatever else was found).
BLOCKING = ("focus", "border", "recipe_match", "segmentation", "interrupted")


def _in_fail_on(check: str, fail_on: Iterable[str]) -> bool:
    names = set(fail_on)
    if check in names:
        return True
    # ``body`` in fail_on (the first recipe format) stands for both body checks.
    return check in ("body_length", "body_width") and "body" in names


def _tolerance_finding(
    check: str,
    label: str,
    value: float,
    tol: Tolerance,
    *,
    severity: Severity,
    lead: LeadRef | None = None,
) -> Finding:
    return Finding(
        check=check,
        severity=severity,
        lead=lead,
        measured=value,
        min=tol.lo,
        max=tol.hi,
        unit="mm",
        message=f"{label} {value:.3f} mm outside {tol.describe()}",
    )


def _unmeasured(check: str, what: str, tol: Tolerance, *, severity: Severity) -> Finding:
    kind = "optional" if tol.optional else "required"
    return Finding(
        check="unmeasured",
        severity=severity,
        min=tol.lo,
        max=tol.hi,
        unit="mm",
        message=f"{what} not measured ({kind} by the recipe: {check})",
    )


def judge_leads(recipe: Recipe, m: Any) -> list[Finding]:
    """Compare a lead measurement (:class:`~flexinspect.vision.leads.LeadMeasurement`)
    with the recipe: every finding, failures and notes, in a stable order."""
    spec = recipe.inspection
    leads = spec.leads
    fail_on = spec.fail_on

    def severity(check: str) -> Severity:
        return "failure" if _in_fail_on(check, fail_on) else "note"

    out: list[Finding] = []
    for side, index in m.missing:
        out.append(
            Finding(
                check="missing_lead",
                severity=severity("missing_lead"),
                lead=LeadRef(side=side, index=index),
                message=f"lead {side}{index} missing",
            )
        )
    for extra in m.extra:
        u, v = extra.center_mm
        out.append(
            Finding(
                check="extra_lead",
                severity=severity("extra_lead"),
                message=f"extra lead on side {extra.side} at ({u:.2f}, {v:.2f}) mm",
            )
        )
    for lead in m.leads:
        ref = LeadRef(side=lead.side, index=lead.index or 0)
        name = f"lead {lead.side}{lead.index}"
        for check, value, tol in (
            ("width", lead.width_mm, leads.width_mm),
            ("length", lead.length_mm, leads.length_mm),
        ):
            if not tol.contains(value):
                out.append(
                    _tolerance_finding(
                        check, f"{name} {check}", value, tol, severity=severity(check), lead=ref
                    )
                )
        worst = max(abs(lead.offset_mm), abs(lead.row_offset_mm))
        if worst > leads.max_offset_mm:
            out.append(
                Finding(
                    check="bent_lead",
                    severity=severity("bent_lead"),
                    lead=ref,
                    measured=worst,
                    max=leads.max_offset_mm,
                    unit="mm",
                    message=f"{name} bent: {worst:.3f} mm off its nominal place (max "
                    f"{leads.max_offset_mm:g} mm)",
                )
            )
    if leads.pitch_mm is not None:
        tol = leads.pitch_mm
        pitches = list(m.pitches)
        for pitch in pitches:
            if not tol.contains(pitch.mm):
                what = (
                    f"pitch {pitch.mm:.3f} mm between leads {pitch.side}{pitch.a} and "
                    f"{pitch.side}{pitch.b}"
                    if pitch.side
                    else f"terminal spacing {pitch.mm:.3f} mm"
                )
                out.append(
                    Finding(
                        check="pitch",
                        severity=severity("pitch"),
                        lead=LeadRef(side=pitch.side or "-u", index=pitch.b),
                        measured=pitch.mm,
                        min=tol.lo,
                        max=tol.hi,
                        unit="mm",
                        message=f"{what} outside {tol.describe()}",
                    )
                )
        if not pitches and not m.missing:
            sev: Severity = "note" if tol.optional or severity("pitch") == "note" else "error"
            out.append(_unmeasured("pitch", "lead pitch", tol, severity=sev))
    if spec.body is not None:
        for check, label, value, tol in (
            ("body_length", "body length", m.body_length_mm, spec.body.length_mm),
            ("body_width", "body width", m.body_width_mm, spec.body.width_mm),
        ):
            if value is None:
                sev2: Severity = "note" if tol.optional or severity(check) == "note" else "error"
                out.append(_unmeasured(check, label, tol, severity=sev2))
            elif not tol.contains(value):
                out.append(_tolerance_finding(check, label, value, tol, severity=severity(check)))
    for text in m.notes:
        out.append(Finding(check="measurement", severity="note", message=text))
    return out


def focus_finding(reason: str | None) -> Finding:
    """The finding of a window that is not in focus (verdict error)."""
    return Finding(
        check="focus",
        severity="error",
        message=f"not in focus: {reason or 'no significant peak'}",
    )


def verdict_of(findings: Iterable[Finding]) -> Verdict:
    """``error`` when the chip could not be judged, ``fail`` on a failure, else ``pass``.

    A blocking error (focus, border, no recipe) outranks a failure; a failure outranks
    an unmeasured required characteristic.
    """
    items = list(findings)
    if any(f.severity == "error" and f.check in BLOCKING for f in items):
        return "error"
    if any(f.severity == "failure" for f in items):
        return "fail"
    if any(f.severity == "error" for f in items):
        return "error"
    return "pass"


def split(findings: Iterable[Finding]) -> tuple[list[str], list[str]]:
    """The sentences of ``failures`` (failures and errors) and of ``notes``."""
    items = list(findings)
    failures = [f.message for f in items if f.severity != "note"]
    notes = [f.message for f in items if f.severity == "note"]
    return failures, notes


__all__ = ["BLOCKING", "focus_finding", "judge_leads", "split", "verdict_of"]
