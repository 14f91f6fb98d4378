"""``flexinspect replay``: many recorded stacks, replayed strictly, for a CI pipeline.

Each argument is a stack (a directory with ``stack.yaml``, or the file itself) or a
directory searched recursively for stacks. Every stack is replayed with ``--strict``
(a grab the stack cannot answer within its z tolerance is an error of that stack) and
the plan it was recorded with, in worker processes (:class:`~concurrent.futures.
ProcessPoolExecutor`). The workers are forked from a ``forkserver`` that imported the
image libraries once, never from the calling process: OpenCV's thread pool does not
survive a fork, and the server never ran an image kernel. A worker gets paths and
returns the report as JSON text, never images.

The recipes: by default those the stack's ``report.json`` lists, each found by family
among the recorded path and the shipped ``recipes/`` and accepted only with the sha256
the recording had (a missing or changed recipe is an error of that stack, which then is
not replayed); ``--recipes`` gives the recipes for every stack instead (a recipe that
differs from the recording is a warning in the report, as with ``run --replay``).

Each report goes to ``OUT/<the stack's relative path>/report.json``, and
``OUT/summary.json`` lists every stack with its verdicts, its error or its differences
from the golden (:mod:`flexinspect.golden`). A stack that fails does not stop the
others. The JUnit XML and the long CSV for SPC tools are written from the same results.

Exit status (:attr:`BatchResult.exit_code`): 0 every stack as expected (every chip
passed, or with ``--expect`` every report equal to its golden); 1 some chip did not pass
(without ``--expect``), some report differs from its golden, or some stack could not be
replayed; 4 some stack met an internal error (a bug; the others are still done). Bad
input on the command line (no stack, a path that is not there, outputs that would
replace inputs) raises :class:`~flexinspect.errors.InputError` before anything runs (2).
"""

from __future__ import annotations

import concurrent.futures as cf
import csv
import io
import json
import multiprocessing
import os
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from flexinspect.errors import (
    EXIT_FAIL,
    EXIT_INTERNAL,
    EXIT_OK,
    FlexinspectError,
    InputError,
)
from flexinspect.fsio import InputPath, OutputPath, check_output_file, check_outputs, write_atomic
from flexinspect.golden import Difference, Tolerances, compare_reports, load_tolerances
from flexinspect.recipe import LoadedRecipe, Recipe, Tolerance, load_recipe, load_recipes
from flexinspect.report import ChipReport, Report
from flexinspect.stack import STACK_FILE

SUMMARY_SCHEMA = "flexinspect-replay-summary/1"
SUMMARY_FILE = "summary.json"
REPORT_FILE = "report.json"
#: The recipes that ship with flexinspect (a checkout's ``recipes/``).
SHIPPED_RECIPES = Path(__file__).resolve().parent.parent / "recipes"

Progress = Callable[[str], None]


# -- finding stacks and their recipes ------------------------------------------------------


@dataclass(frozen=True)
class StackRef:
    """A stack found on the command line: its directory and the relative path its
    outputs (report, golden) take."""

    path: Path
    rel: Path


def find_stacks(args: Sequence[str | Path]) -> list[StackRef]:
    """Every stack the arguments name, in a stable order.

    A stack (or its ``stack.yaml``) is itself, named by its directory's name; any other
    directory is searched recursively and each stack below it is named by its path
    relative to it. Raises :class:`InputError` for a path that is not there, a directory
    without a stack, or two stacks that would write to the same place.
    """
    found: list[StackRef] = []
    for arg in args:
        path = Path(arg)
        if path.is_file() and path.name == STACK_FILE:
            path = path.parent
        if not path.exists():
            raise InputError(f"{arg}: no such file or directory; expected a stack or a directory")
        if not path.is_dir():
            raise InputError(f"{arg}: not a directory; expected a stack or a directory of stacks")
        if (path / STACK_FILE).is_file():
            found.append(StackRef(path, Path(Path(os.path.abspath(path)).name)))
            continue
        below = sorted(p.parent for p in _walk_stack_files(path))
        if not below:
            raise InputError(f"{arg}: no {STACK_FILE} below it; expected a directory of stacks")
        found += [StackRef(p, p.relative_to(path)) for p in below]
    seen: dict[Path, StackRef] = {}
    unique: list[StackRef] = []
    for ref in found:
        real = ref.path.resolve()
        if real in {r.path.resolve() for r in unique}:
            continue  # named twice (a directory and a stack in it): replayed once
        other = seen.get(ref.rel)
        if other is not None:
            raise InputError(
                f"{ref.path}: its outputs would be named {ref.rel}, as those of {other.path}; "
                "give the directory above both instead"
            )
        seen[ref.rel] = ref
        unique.append(ref)
    return unique


def _walk_stack_files(root: Path) -> Iterator[Path]:
    for here, dirs, files in os.walk(root):
        dirs.sort()
        if STACK_FILE in files:
            dirs.clear()  # a stack's frames hold no stacks
            yield Path(here) / STACK_FILE


def recipe_files(args: Sequence[str | Path]) -> list[Path]:
    """``--recipes``: files, and the ``*.yaml`` of directories (not recursive)."""
    paths: list[Path] = []
    for arg in args:
        path = Path(arg)
        if path.is_dir():
            inside = sorted(path.glob("*.yaml"))
            if not inside:
                raise InputError(f"--recipes: {arg}: no *.yaml in it; expected recipe files")
            paths += inside
        elif path.exists():
            paths.append(path)
        else:
            raise InputError(f"--recipes: {arg}: no such file or directory")
    return paths


class StackError(Exception):
    """Why one stack cannot be replayed (an error of that stack, not of the batch)."""


class RecipePool:
    """Recipe files by family, loaded once (the shipped ones and those recordings name)."""

    def __init__(self, directories: Sequence[Path] = (SHIPPED_RECIPES,)) -> None:
        self._loaded: dict[Path, LoadedRecipe | str] = {}
        self._by_family: dict[str, list[Path]] = {}
        for directory in directories:
            for path in sorted(directory.glob("*.yaml")) if directory.is_dir() else []:
                item = self.load(path)
                if isinstance(item, LoadedRecipe):
                    self._by_family.setdefault(item.family, []).append(path.resolve())

    def load(self, path: Path) -> LoadedRecipe | str:
        """The recipe at ``path``, or why it does not load (cached)."""
        key = path.resolve()
        if key not in self._loaded:
            try:
                self._loaded[key] = load_recipe(path)
            except FlexinspectError as exc:
                self._loaded[key] = str(exc)
        return self._loaded[key]

    def find(self, family: str, sha256: str, recorded_path: str, report: Path) -> LoadedRecipe:
        """The recipe of ``family`` with that sha256: the recorded path first, then the
        shipped ones. Raises :class:`StackError` naming what was found instead."""
        candidates = [Path(recorded_path).resolve()] if Path(recorded_path).is_file() else []
        candidates += [p for p in self._by_family.get(family, []) if p not in candidates]
        seen: list[str] = []
        for path in candidates:
            item = self.load(path)
            if isinstance(item, str):
                seen.append(f"{path} does not load")
                continue
            if item.family != family:
                seen.append(f"{path} is recipe {item.family}")
                continue
            if item.sha256 == sha256:
                return item
            seen.append(f"{path} has sha256 {item.sha256[:12]}")
        if not seen:
            raise StackError(
                f"recipe {family} (recorded as {recorded_path}, sha256 {sha256[:12]}, in "
                f"{report}) not found; give it with --recipes"
            )
        raise StackError(
            f"recipe {family}: no file with the sha256 the stack was recorded with "
            f"({sha256[:12]}, {report}): {'; '.join(seen)}; give the recipes with --recipes "
            "to replay with others"
        )


def recorded_run(stack: Path) -> tuple[list[dict[str, str]], str]:
    """The recipes (family, path, sha256) and the plan of a stack's ``report.json``."""
    path = stack / REPORT_FILE
    if not path.is_file():
        raise StackError(
            f"{path}: not there, so the recipes the stack was recorded with are unknown; "
            "give them with --recipes"
        )
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
        refs = [
            {"family": str(r["family"]), "path": str(r["path"]), "sha256": str(r["sha256"])}
            for r in data["recipes"]
        ]
        plan = str(data.get("plan") or "tray")
    except (OSError, UnicodeDecodeError, ValueError, KeyError, TypeError) as exc:
        raise StackError(f"{path}: cannot read its recipes ({type(exc).__name__}: {exc})") from None
    if plan not in ("tray", "chip"):
        raise StackError(f"{path}: plan: expected tray or chip (got {plan!r})")
    return refs, plan


# -- one stack in a worker -----------------------------------------------------------------


@dataclass(frozen=True)
class Task:
    """What a worker needs (paths and text only: it is pickled to the worker)."""

    stack: str
    rel: str
    recipes: tuple[str, ...]
    plan: str
    out: str
    warnings: tuple[str, ...] = ()


@dataclass
class Outcome:
    """What came back for one stack (plain data: it is pickled back)."""

    stack: str
    rel: str
    report_json: str | None = None
    error: str | None = None
    internal: bool = False


def replay_task(task: Task) -> Outcome:
    """Replay one stack strictly and write its report (runs in a worker process)."""
    from flexinspect.job import run_job
    from flexinspect.report import Source
    from flexinspect.station.open import open_replay

    outcome = Outcome(task.stack, task.rel)
    try:
        result = run_job(
            list(task.recipes),
            lambda: open_replay(task.stack, strict=True),
            Source(kind="replay", path=task.stack),
            task.out,
            warnings=task.warnings,
            plan="chip" if task.plan == "chip" else "tray",
        )
        outcome.report_json = result.report.to_json()
    except FlexinspectError as exc:
        outcome.error = " ".join(str(exc).split())
    except Exception as exc:
        outcome.error = f"internal error: {type(exc).__name__}: {' '.join(str(exc).split())}"
        outcome.internal = True
    if outcome.report_json is None and Path(task.out).is_file():
        outcome.report_json = Path(task.out).read_text(encoding="utf-8")
    return outcome


# -- the batch -----------------------------------------------------------------------------


@dataclass
class StackResult:
    """One stack of the batch: its report (when there is one), its error, its
    differences from the golden."""

    ref: StackRef
    report_path: Path
    recipes: dict[str, Recipe] = field(default_factory=dict)
    report: Report | None = None
    error: str | None = None
    internal: bool = False
    differences: list[Difference] = field(default_factory=list)
    golden: Path | None = None
    updated: bool = False

    @property
    def status(self) -> str:
        """error, differs, fail (a chip did not pass) or pass."""
        if self.error is not None:
            return "error"
        if self.differences and not self.updated:
            return "differs"
        report = self.report
        if report is None or not report.chips or any(c.verdict != "pass" for c in report.chips):
            return "fail"
        return "pass"

    def differences_of(self, chip: ChipReport) -> list[Difference]:
        return [d for d in self.differences if d.chip == str(chip.id)]

    def to_dict(self) -> dict[str, Any]:
        report = self.report
        return {
            "stack": str(self.ref.path),
            "name": self.ref.rel.as_posix(),
            "status": self.status,
            "report": str(self.report_path) if report is not None else None,
            "summary": report.summary.model_dump(by_alias=True) if report else None,
            "error": self.error,
            "warnings": list(report.warnings) if report else [],
            "golden": str(self.golden) if self.golden is not None else None,
            "as_golden": None if self.golden is None else not self.differences,
            "golden_updated": self.updated,
            "differences": [d.to_dict() for d in self.differences],
        }


@dataclass
class BatchResult:
    stacks: list[StackResult]
    expect: Path | None
    update_golden: bool
    summary_path: Path

    @property
    def updated(self) -> int:
        return sum(s.updated for s in self.stacks)

    @property
    def exit_code(self) -> int:
        if any(s.internal for s in self.stacks):
            return EXIT_INTERNAL
        for s in self.stacks:
            if s.error is not None:
                return EXIT_FAIL
            if self.expect is not None:
                if s.differences and not self.update_golden:
                    return EXIT_FAIL
            elif s.status != "pass":
                return EXIT_FAIL
        return EXIT_OK

    def to_dict(self) -> dict[str, Any]:
        statuses = [s.status for s in self.stacks]
        return {
            "schema": SUMMARY_SCHEMA,
            "stacks": [s.to_dict() for s in self.stacks],
            "totals": {
                "stacks": len(self.stacks),
                **{k: statuses.count(k) for k in ("pass", "fail", "differs", "error")},
                "chips": sum(len(s.report.chips) for s in self.stacks if s.report is not None),
                "differences": sum(len(s.differences) for s in self.stacks),
            },
            "golden": None
            if self.expect is None
            else {"dir": str(self.expect), "update": self.update_golden, "updated": self.updated},
            "exit_code": self.exit_code,
        }


def _plan_stack(
    ref: StackRef, given: list[LoadedRecipe] | None, pool: RecipePool, out: Path
) -> tuple[Task | None, StackResult]:
    """The task of one stack, or its result already (an error) when its recipes are not
    to be had."""
    result = StackResult(ref=ref, report_path=out / ref.rel / REPORT_FILE)
    try:
        if given is not None:
            from flexinspect.record import recipe_drift

            recipes = given
            warnings = recipe_drift(ref.path, given)
            try:
                _, plan = recorded_run(ref.path)
            except StackError:
                plan = "tray"  # a simulated stack: no recording to follow
        else:
            refs, plan = recorded_run(ref.path)
            report = ref.path / REPORT_FILE
            recipes = [pool.find(r["family"], r["sha256"], r["path"], report) for r in refs]
            warnings = []
    except StackError as exc:
        result.error = str(exc)
        return None, result
    result.recipes = {r.family: r.recipe for r in recipes}
    task = Task(
        stack=str(ref.path),
        rel=ref.rel.as_posix(),
        recipes=tuple(str(r.path) for r in recipes),
        plan=plan,
        out=str(result.report_path),
        warnings=tuple(warnings),
    )
    return task, result


def check_batch_outputs(
    results: Sequence[StackResult],
    tasks: Sequence[Task],
    out: Path,
    *,
    junit: Path | None,
    csv_path: Path | None,
    expect: Path | None,
    update_golden: bool,
) -> None:
    """Refuse, before anything runs, outputs that would replace an input (a stack, a
    recipe, a golden that is only read) or each other (see :mod:`flexinspect.fsio`)."""
    inputs = [InputPath("stack", r.ref.path, True) for r in results]
    inputs += [InputPath("recipe", Path(p)) for t in tasks for p in t.recipes]
    outputs = [OutputPath("--out", Path(t.out)) for t in tasks]
    outputs.append(OutputPath("--out", out / SUMMARY_FILE))
    if junit is not None:
        outputs.append(OutputPath("--junit", junit))
    if csv_path is not None:
        outputs.append(OutputPath("--csv", csv_path))
    if expect is not None:
        for t in tasks:
            golden = expect / t.rel / REPORT_FILE
            if update_golden:
                outputs.append(OutputPath("--expect", golden))
            elif golden.exists():
                inputs.append(InputPath("golden report", golden))
    check_outputs(outputs, inputs)
    for item in outputs:
        check_output_file(item.path, item.option)


def _compare_golden(result: StackResult, expect: Path, tolerances: Tolerances) -> None:
    golden_path = expect / result.ref.rel / REPORT_FILE
    result.golden = golden_path
    if result.report is None:
        return
    if not golden_path.is_file():
        result.differences = [Difference("-", "golden", f"missing ({golden_path})", "a report")]
        return
    try:
        golden = Report.model_validate_json(golden_path.read_text(encoding="utf-8"))
    except (OSError, ValueError) as exc:
        text = " ".join(str(exc).split())[:200]
        result.differences = [Difference("-", "golden", f"unreadable ({golden_path}: {text})", "")]
        return
    result.differences = compare_reports(golden, result.report, result.recipes, tolerances)


#: Imported once by the fork server, so that each worker starts without importing them
#: (about 1.7 s of CPU each: OpenCV, scikit-image, SciPy).
PRELOAD = ("flexinspect.batch", "flexinspect.job", "flexinspect.station.replay")


def _worker_init() -> None:
    """One OpenCV thread per worker: the workers are the parallelism (as many as cores),
    and a thread pool in each would only make them contend for the same cores."""
    import cv2

    cv2.setNumThreads(1)


def _results(tasks: Sequence[Task], jobs: int) -> Iterator[Outcome]:
    """Each task's outcome as it finishes (in this process for one job)."""
    if jobs <= 1 or len(tasks) <= 1:
        for task in tasks:
            yield replay_task(task)
        return
    context = multiprocessing.get_context("forkserver")
    context.set_forkserver_preload(list(PRELOAD))
    with cf.ProcessPoolExecutor(
        max_workers=min(jobs, len(tasks)), mp_context=context, initializer=_worker_init
    ) as pool:
        futures = {pool.submit(replay_task, task): task for task in tasks}
        for future in cf.as_completed(futures):
            task = futures[future]
            try:
                yield future.result()
            except cf.process.BrokenProcessPool as exc:
                yield Outcome(
                    task.stack, task.rel, error=f"the worker process died ({exc})", internal=True
                )


def run_batch(
    stacks: Sequence[str | Path],
    out: str | Path,
    *,
    recipes: Sequence[str | Path] | None = None,
    jobs: int | None = None,
    expect: str | Path | None = None,
    update_golden: bool = False,
    junit: str | Path | None = None,
    csv_path: str | Path | None = None,
    progress: Progress | None = None,
) -> BatchResult:
    """Replay every stack and write the reports, the summary, the JUnit XML and the CSV.

    ``progress`` gets one line per stack as it finishes. Raises :class:`InputError` for
    bad input of the batch as a whole (before anything is replayed); a stack's own
    trouble is in its :class:`StackResult`.
    """
    out = Path(out)
    if update_golden and expect is None:
        raise InputError("--update-golden: needs --expect GOLDEN_DIR (where the goldens go)")
    expect_dir = Path(expect) if expect is not None else None
    if expect_dir is not None and not update_golden and not expect_dir.is_dir():
        raise InputError(f"--expect: {expect_dir}: not a directory; expected the golden reports")
    tolerances = load_tolerances(expect_dir) if expect_dir is not None else Tolerances()
    refs = find_stacks(stacks)
    given = load_recipes(recipe_files(recipes)) if recipes else None
    pool = RecipePool()
    planned = [_plan_stack(ref, given, pool, out) for ref in refs]
    tasks = [t for t, _ in planned if t is not None]
    by_rel = {r.ref.rel.as_posix(): r for _, r in planned}
    junit_path = Path(junit) if junit is not None else None
    csv_file = Path(csv_path) if csv_path is not None else None
    check_batch_outputs(
        list(by_rel.values()),
        tasks,
        out,
        junit=junit_path,
        csv_path=csv_file,
        expect=expect_dir,
        update_golden=update_golden,
    )
    say = progress or (lambda _line: None)
    total = len(refs)
    done = 0
    for _, result in planned:
        if result.error is not None:
            done += 1
            say(progress_line(done, total, result))
    for outcome in _results(tasks, jobs or os.cpu_count() or 1):
        result = by_rel[outcome.rel]
        result.error = outcome.error
        result.internal = outcome.internal
        if outcome.report_json is not None:
            result.report = Report.model_validate_json(outcome.report_json)
        if expect_dir is not None and result.error is None:
            _compare_golden(result, expect_dir, tolerances)
            if update_golden and result.differences and result.report is not None:
                write_atomic(
                    expect_dir / result.ref.rel / REPORT_FILE,
                    result.report.to_json(),
                    what="the golden report",
                )
                result.updated = True
        done += 1
        say(progress_line(done, total, result))
    batch = BatchResult(
        stacks=[r for _, r in planned],
        expect=expect_dir,
        update_golden=update_golden,
        summary_path=out / SUMMARY_FILE,
    )
    if junit_path is not None:
        write_atomic(junit_path, junit_xml(batch), what="the JUnit XML")
    if csv_file is not None:
        write_atomic(csv_file, csv_text(batch), what="the CSV")
    write_atomic(batch.summary_path, json.dumps(batch.to_dict(), indent=2) + "\n", what="summary")
    return batch


def progress_line(k: int, n: int, result: StackResult) -> str:
    """The line a finished stack is announced with."""
    head = f"[{k}/{n}] {result.ref.rel.as_posix()}: "
    if result.error is not None:
        return head + f"error: {result.error}"
    report = result.report
    s = report.summary if report is not None else None
    tally = f"{s.total} chip(s): {s.passed} pass, {s.failed} fail, {s.error} error" if s else ""
    if result.updated:
        return head + f"{tally}; golden updated ({len(result.differences)} difference(s))"
    if result.differences:
        return head + f"{tally}; differs from its golden ({len(result.differences)} difference(s))"
    return head + tally + ("; as its golden" if result.golden is not None else "")


# -- JUnit XML -----------------------------------------------------------------------------


def _chip_name(chip: ChipReport) -> str:
    return f"chip {chip.id} {chip.family or '(no recipe)'}"


def junit_xml(batch: BatchResult) -> str:
    """One testsuite per stack, one testcase per chip (one ``replay`` case for a stack
    that could not be replayed). Without goldens a chip that did not pass is a failure
    (verdict fail) or an error (verdict error), carrying its findings; with goldens a
    chip fails when it differs from its golden (its findings go along as text)."""
    from junitparser import Error, Failure, JUnitXml, TestCase, TestSuite

    xml = JUnitXml(name="flexinspect replay")
    for s in batch.stacks:
        name = s.ref.rel.as_posix()
        suite = TestSuite(name)
        suite.add_property("stack", str(s.ref.path))
        if s.error is not None:
            case = TestCase("replay", classname=name)
            case.result = [Error(s.error, "internal" if s.internal else "replay")]
            suite.add_testcase(case)
        report = s.report
        chips = report.chips if report is not None else []
        for chip in chips:
            case = TestCase(_chip_name(chip), classname=name)
            case.time = round(sum(chip.durations_s.values()), 3)
            findings = "\n".join(f"{f.severity}: {f.check}: {f.message}" for f in chip.findings)
            diffs = s.differences_of(chip)
            if batch.expect is not None:
                if diffs:
                    failure = Failure("; ".join(d.line() for d in diffs), "golden")
                    failure.text = "\n".join(d.line() for d in diffs) + (
                        f"\n\nfindings:\n{findings}" if findings else ""
                    )
                    case.result = [failure]
                elif findings:
                    case.system_out = findings
            elif chip.verdict != "pass":
                kind = Failure if chip.verdict == "fail" else Error
                message = "; ".join(chip.failures) or chip.verdict
                result = kind(message, chip.verdict)
                result.text = findings
                case.result = [result]
            suite.add_testcase(case)
        if batch.expect is not None:
            listed = {str(c.id) for c in chips}
            rest = [d for d in s.differences if d.chip not in listed]
            if rest:
                case = TestCase("golden", classname=name)
                failure = Failure("; ".join(d.line() for d in rest), "golden")
                failure.text = "\n".join(d.line() for d in rest)
                case.result = [failure]
                suite.add_testcase(case)
        suite.update_statistics()
        xml.add_testsuite(suite)
    xml.update_statistics()
    body = xml.tostring()
    text = body.decode("utf-8") if isinstance(body, bytes) else str(body)
    return '<?xml version="1.0" encoding="UTF-8"?>\n' + text + "\n"


# -- CSV for SPC tools ---------------------------------------------------------------------

CSV_COLUMNS = (
    "stack",
    "chip",
    "family",
    "characteristic",
    "side",
    "lead",
    "nominal",
    "lower_limit",
    "upper_limit",
    "measured",
    "deviation",
    "in_tolerance",
    "unit",
)


def _row(
    stack: str,
    chip: ChipReport,
    characteristic: str,
    measured: float | None,
    tol: Tolerance | None,
    *,
    side: str = "",
    lead: int | str = "",
    unit: str = "mm",
    limits: tuple[float, float, float] | None = None,
) -> dict[str, Any]:
    """One measured characteristic; limits from the recipe's tolerance (or given as
    nominal, lower, upper), blank where the recipe sets none."""
    if limits is None and tol is not None:
        limits = (tol.nom, tol.lo, tol.hi)
    nominal, lower, upper = limits if limits is not None else (None, None, None)
    row: dict[str, Any] = {
        "stack": stack,
        "chip": chip.id,
        "family": chip.family or "",
        "characteristic": characteristic,
        "side": side,
        "lead": lead,
        "nominal": _num(nominal),
        "lower_limit": _num(lower),
        "upper_limit": _num(upper),
        "measured": _num(measured),
        "deviation": _num(measured - nominal)
        if measured is not None and nominal is not None
        else "",
        "in_tolerance": ""
        if measured is None or lower is None or upper is None
        else str(lower <= measured <= upper).lower(),
        "unit": unit,
    }
    return row


def _num(value: float | None) -> str:
    return "" if value is None else f"{value:.6g}"


def chip_rows(stack: str, chip: ChipReport, recipe: Recipe | None) -> Iterator[dict[str, Any]]:
    """The characteristics of one chip, one row each: every lead's width, length and
    offset from its nominal place, the pitch (mean, min, max), the lead count and the
    body."""
    spec = recipe.inspection if recipe is not None else None
    leads = chip.leads
    if leads is not None:
        lead_spec = spec.leads if spec is not None else None
        yield _row(
            stack,
            chip,
            "lead_count",
            float(leads.count),
            None,
            unit="leads",
            limits=(float(leads.expected),) * 3,
        )
        for lead in leads.leads:
            side, index = lead.side, lead.index
            yield _row(
                stack,
                chip,
                "lead_width",
                lead.width_mm,
                _tol(lead_spec, "width_mm"),
                side=side,
                lead=index,
            )
            yield _row(
                stack,
                chip,
                "lead_length",
                lead.length_mm,
                _tol(lead_spec, "length_mm"),
                side=side,
                lead=index,
            )
            offset = lead_spec.max_offset_mm if lead_spec is not None else None
            yield _row(
                stack,
                chip,
                "lead_offset",
                lead.offset_mm,
                None,
                limits=None if offset is None else (0.0, -offset, offset),
                side=side,
                lead=index,
            )
        pitch = _tol(lead_spec, "pitch_mm")
        for stat in ("mean", "min", "max"):
            value = getattr(leads.pitch_mm, stat)
            if value is not None:
                yield _row(stack, chip, f"pitch_{stat}", value, pitch)
    body = spec.body if spec is not None else None
    if chip.body is not None:
        for key in ("length_mm", "width_mm"):
            value = getattr(chip.body, key)
            if value is not None:
                tol = getattr(body, key) if body is not None else None
                yield _row(stack, chip, f"body_{key.removesuffix('_mm')}", value, tol)


def _tol(spec: Any, key: str) -> Tolerance | None:
    return None if spec is None else getattr(spec, key)


def csv_text(batch: BatchResult) -> str:
    """The long CSV of every stack's chips (see :func:`chip_rows`)."""
    buffer = io.StringIO()
    writer = csv.DictWriter(buffer, fieldnames=CSV_COLUMNS, lineterminator="\n")
    writer.writeheader()
    for s in batch.stacks:
        if s.report is None:
            continue
        for chip in s.report.chips:
            recipe = s.recipes.get(chip.family or "")
            writer.writerows(chip_rows(s.ref.rel.as_posix(), chip, recipe))
    return buffer.getvalue()
