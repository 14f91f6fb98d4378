"""Writing outputs without destroying inputs: the one home of these rules.

- :func:`write_atomic` writes a file through a temporary file in the same directory and a
  rename, with the usual permissions (``0o666 & ~umask``, 0644 under the default umask;
  :func:`tempfile.mkstemp` alone makes 0600). It refuses, before the run and again right
  before the rename, a target that exists and is not a regular file (a directory, a
  symbolic link, a FIFO, a device, a socket): those are never renamed over.
- :func:`check_output_file` and :func:`check_output_dir` prove, before anything runs, that
  an output can be written where it will go: they create and remove a file there.
- :func:`check_outputs` refuses outputs that name an input (a recipe, the scene, the
  station file, a stack or a file in it) or each other, by resolved path and, where the
  target exists, by device and inode (hard links).

Every refusal is an :class:`~flexinspect.errors.InputError` (exit status 2) with one line
that names the option, the path and what was expected.
"""

from __future__ import annotations

import contextlib
import os
import re
import stat
import tempfile
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

from flexinspect.errors import InputError

#: The names :class:`flexinspect.overlay.ChipImageWriter` writes into ``--images DIR``.
PICTURE_NAME = re.compile(r"chip-\d+-(?:window|overlay|focus)\.png\Z")

#: Where a recording may keep its report inside its own stack directory.
STACK_REPORT = "report.json"


def current_umask() -> int:
    """The process's umask (read from /proc where there is one, so it is never changed)."""
    with contextlib.suppress(OSError, ValueError):
        for line in Path("/proc/self/status").read_text().splitlines():
            if line.startswith("Umask:"):
                return int(line.split()[1], 8)
    mask = os.umask(0o022)  # no way to read it without setting it
    os.umask(mask)
    return mask


def umask_mode(mode: int = 0o666) -> int:
    """``mode`` under the process's umask: what ``open()`` would give a new file."""
    return mode & ~current_umask()


_KINDS = (
    (stat.S_ISDIR, "a directory"),
    (stat.S_ISLNK, "a symbolic link"),
    (stat.S_ISFIFO, "a FIFO"),
    (stat.S_ISCHR, "a character device"),
    (stat.S_ISBLK, "a block device"),
    (stat.S_ISSOCK, "a socket"),
)


def kind_of(mode: int) -> str:
    """'a directory', 'a symbolic link', 'a FIFO', ... for an ``st_mode``."""
    for test, name in _KINDS:
        if test(mode):
            return name
    return "not a regular file"


def refuse_special(path: Path, option: str) -> os.stat_result | None:
    """Refuse an existing ``path`` that is not a regular file (by ``os.lstat``: a link
    is refused, never followed); returns its status, or None when there is nothing."""
    try:
        st = os.lstat(path)
    except (FileNotFoundError, NotADirectoryError):
        return None
    except OSError as exc:
        raise InputError(f"{option}: {path}: cannot be examined ({exc.strerror or exc})") from None
    if not stat.S_ISREG(st.st_mode):
        hint = f"; '{option} -' writes to stdout" if option.startswith("--") else ""
        raise InputError(
            f"{option}: {path} is {kind_of(st.st_mode)}, not a regular file; nothing is "
            f"written over it{hint}"
        )
    return st


def _parent(path: Path) -> Path:
    return path.parent if str(path.parent) else Path(".")


def _probe(directory: Path, option: str, name: str) -> None:
    """Create and remove a file in ``directory``, as the writer will."""
    try:
        directory.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise InputError(f"{option}: cannot create {directory} ({exc.strerror or exc})") from None
    try:
        fd, tmp = tempfile.mkstemp(prefix=f".{name}.", suffix=".probe", dir=directory)
    except OSError as exc:
        raise InputError(
            f"{option}: cannot write into {directory} ({exc.strerror or exc})"
        ) from None
    os.close(fd)
    Path(tmp).unlink(missing_ok=True)


def check_output_file(path: str | Path, option: str) -> Path:
    """Refuse, before anything runs, a file output that cannot be written or that would
    replace something other than a regular file; creates its directory."""
    path = Path(path)
    refuse_special(path, option)
    _probe(_parent(path), option, path.name)
    return path


def check_output_dir(path: str | Path, option: str) -> Path:
    """Refuse, before anything runs, an output directory that is not a directory or
    cannot be written into; creates it."""
    path = Path(path)
    try:
        st = os.stat(path)  # a link to a directory is a directory to write into
    except (FileNotFoundError, NotADirectoryError):
        st = None
    except OSError as exc:
        raise InputError(f"{option}: {path}: cannot be examined ({exc.strerror or exc})") from None
    if st is not None and not stat.S_ISDIR(st.st_mode):
        raise InputError(f"{option}: {path} is {kind_of(st.st_mode)}; expected a directory")
    _probe(path, option, "flexinspect")
    return path


def write_atomic(path: str | Path, data: str | bytes, *, what: str = "the report") -> Path:
    """Write ``data`` to ``path`` through a temporary file and a rename.

    The file gets ``0o666 & ~umask``; a target that exists and is not a regular file is
    refused (before writing and again right before the rename), never renamed over.
    """
    path = Path(path)
    payload = data.encode("utf-8") if isinstance(data, str) else data
    refuse_special(path, str(path))
    directory = _parent(path)
    try:
        directory.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=directory)
    except OSError as exc:
        raise InputError(f"{path}: cannot write {what} ({exc.strerror or exc})") from None
    try:
        try:
            os.fchmod(fd, umask_mode())
            with os.fdopen(fd, "wb") as fh:
                fh.write(payload)
                fh.flush()
                os.fsync(fh.fileno())
            refuse_special(path, str(path))
            os.replace(tmp, path)
        except OSError as exc:
            raise InputError(f"{path}: cannot write {what} ({exc.strerror or exc})") from None
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return path


# -- inputs and outputs ------------------------------------------------------------------


@dataclass(frozen=True)
class InputPath:
    """Something a run reads: a file, or a stack (a directory nothing is written into)."""

    what: str  # "recipe", "scene", "station file", "stack"
    path: Path
    directory: bool = False


@dataclass(frozen=True)
class OutputPath:
    """Something a run writes: a file (a report), a directory of pictures (``--images``)
    or the stack a recording writes."""

    option: str  # as the user wrote it: "--out", "--report", "--images"
    path: Path
    kind: Literal["file", "pictures", "stack"] = "file"


def _real(path: Path) -> Path:
    return Path(os.path.realpath(path))


def _identity(path: Path) -> tuple[int, int] | None:
    try:
        st = os.stat(path)
    except OSError:
        return None
    return (st.st_dev, st.st_ino)


def _inside(path: Path, directory: Path) -> bool:
    """``path`` is ``directory`` or under it (both resolved)."""
    return path == directory or path.is_relative_to(directory)


def _files_under(directory: Path, limit: int = 100_000) -> Iterable[Path]:
    """The files under a directory (a stack: its frames), bounded."""
    count = 0
    for root, _dirs, files in os.walk(directory):
        for name in files:
            count += 1
            if count > limit:
                return
            yield Path(root) / name


def _hard_link_of(target: Path, inputs: Sequence[InputPath]) -> InputPath | None:
    """The input that ``target`` (an existing file) is a hard link of, if any."""
    try:
        st = os.stat(target)
    except OSError:
        return None
    ident = (st.st_dev, st.st_ino)
    for item in inputs:
        if not item.directory and _identity(item.path) == ident:
            return item
    if st.st_nlink > 1:  # a second name: maybe a frame of a stack
        for item in inputs:
            if item.directory and any(_identity(f) == ident for f in _files_under(item.path)):
                return item
    return None


def _name(item: InputPath) -> str:
    return f"the {item.what} {item.path}"


def _check_file(
    out: OutputPath, inputs: Sequence[InputPath], outputs: Sequence[OutputPath]
) -> None:
    real = _real(out.path)
    for item in inputs:
        src = _real(item.path)
        if item.directory and _inside(real, src):
            raise InputError(
                f"{out.option}: {out.path} is inside {_name(item)}, an input of the run; "
                "nothing is written into an input stack"
            )
        if not item.directory and real == src:
            raise InputError(
                f"{out.option}: {out.path} is {_name(item)}; the report would replace it"
            )
    linked = _hard_link_of(out.path, inputs)
    if linked is not None:
        raise InputError(
            f"{out.option}: {out.path} is a hard link of {_name(linked)} (the same file); "
            "the report would replace it"
        )
    for other in outputs:
        if other is out:
            continue
        where = _real(other.path)
        if real == where:
            raise InputError(
                f"{out.option}: {out.path} is also {other.option}; choose two different places"
            )
        if other.kind == "pictures" and real.parent == where and PICTURE_NAME.match(real.name):
            raise InputError(
                f"{out.option}: {out.path} is the name of a picture {other.option} writes; "
                "choose another name"
            )
        if (
            other.kind == "stack"
            and _inside(real, where)
            and real.relative_to(where) != Path(STACK_REPORT)
        ):
            raise InputError(
                f"{out.option}: {out.path} is inside the stack {other.path} being recorded; "
                f"there the report may only be {other.path / STACK_REPORT}"
            )


def _check_dir(out: OutputPath, inputs: Sequence[InputPath], outputs: Sequence[OutputPath]) -> None:
    real = _real(out.path)
    for item in inputs:
        src = _real(item.path)
        if item.directory and (_inside(real, src) or (out.kind == "stack" and _inside(src, real))):
            relation = "is" if real == src else ("is inside" if _inside(real, src) else "holds")
            raise InputError(
                f"{out.option}: {out.path} {relation} {_name(item)}, an input of the run; "
                "nothing is written into an input stack"
            )
        if not item.directory and real == src:
            raise InputError(f"{out.option}: {out.path} is {_name(item)}; expected a directory")
        if not item.directory and out.kind == "stack" and _inside(src, real):
            raise InputError(
                f"{out.option}: {out.path} holds {_name(item)}, an input of the run; "
                "a stack is recorded into a directory of its own"
            )
        if (
            not item.directory
            and out.kind == "pictures"
            and src.parent == real
            and PICTURE_NAME.match(src.name)
        ):
            raise InputError(
                f"{out.option}: {out.path} holds {_name(item)}, which a picture would replace"
            )
    if out.kind == "pictures":
        _check_pictures(out, inputs)
    for other in outputs:
        if other is out or other.kind == "file":
            continue  # a file against a directory is checked from the file's side
        where = _real(other.path)
        if _inside(real, where) or _inside(where, real):
            raise InputError(
                f"{out.option}: {out.path} and {other.option} {other.path} overlap; "
                "choose two separate directories"
            )


def _check_pictures(out: OutputPath, inputs: Sequence[InputPath]) -> None:
    """A picture already in the directory that is a symbolic or hard link of an input:
    writing the picture would write through it."""
    try:
        names = [e for e in os.scandir(out.path) if PICTURE_NAME.match(e.name)]
    except OSError:
        return  # not there yet: nothing in it
    for entry in names:
        path = Path(entry.path)
        real = _real(path)
        for item in inputs:
            src = _real(item.path)
            if real == src or (item.directory and _inside(real, src)):
                raise InputError(
                    f"{out.option}: {path} leads to {_name(item)}; writing the picture "
                    "would replace it"
                )
        linked = _hard_link_of(path, inputs)
        if linked is not None:
            raise InputError(
                f"{out.option}: {path} is a hard link of {_name(linked)} (the same file); "
                "writing the picture would replace it"
            )


def check_outputs(outputs: Sequence[OutputPath], inputs: Sequence[InputPath]) -> None:
    """Refuse outputs that name an input or each other (see the module docstring).

    A file output may not be an input file (by resolved path or as a hard link of one),
    lie inside an input stack, be another output, carry the name of a picture in the
    ``--images`` directory, or lie inside the stack being recorded other than as its
    ``report.json``. An output directory may not be, lie inside or (for a recorded stack)
    hold an input stack, hold an input file a picture would replace (for a recorded
    stack, any input file), or overlap another output directory.
    """
    for out in outputs:
        if out.kind == "file":
            _check_file(out, inputs, outputs)
        else:
            _check_dir(out, inputs, outputs)
