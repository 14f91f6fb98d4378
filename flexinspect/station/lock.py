"""One run per station: an exclusive lock keyed by the controller's address.

Two runs that drive the same lights and stage at once interleave their requests and
both inspect frames the other one lit and moved; so a station is locked for the whole
of a run. The lock is an exclusive, non-blocking ``fcntl.flock`` on a file named after
the controller's host, port and unit id, in a well-known directory:

* ``$FLEXINSPECT_LOCK_DIR`` when it is set (tests; a site that wants another place);
* else ``$XDG_RUNTIME_DIR/flexinspect`` (private to the user, cleared at logout);
* else ``/tmp/flexinspect-locks`` (shared by every user, sticky like ``/tmp``).

The holder writes its pid, its command line and its start time into the file, so that
a refused run can name it::

    station 127.0.0.1:5020 is in use by pid 1234 (flexinspect run ..., since 21:30:02);
    one run per station

``flock`` locks belong to the open file: the kernel releases them when the holder
closes the file (:meth:`StationLock.release`, called by ``Station.close()``) or dies,
so a crashed run never leaves a stale lock (its file stays, unlocked, and the next run
takes it). A run that lets go deletes its file first, while it still holds it; a run
that locks a file checks that it is still the one at its path (else a third run could
lock a new file of the same name at the same time).
"""

from __future__ import annotations

import contextlib
import datetime as dt
import errno
import fcntl
import json
import os
import re
import socket
import stat
import sys
from pathlib import Path

from flexinspect.errors import HardwareError

ENV_DIR = "FLEXINSPECT_LOCK_DIR"
SHARED_DIR = Path("/tmp/flexinspect-locks")
_COMMAND_CHARS = 80


def lock_dir() -> Path:
    """Where the lock files are (see the module docstring)."""
    given = os.environ.get(ENV_DIR)
    if given:
        return Path(given)
    runtime = os.environ.get("XDG_RUNTIME_DIR")
    if runtime and Path(runtime).is_dir():
        return Path(runtime) / "flexinspect"
    return SHARED_DIR


def station_key(host: str, port: int, device_id: int) -> str:
    """``127.0.0.1:5020 unit 1``: the station as the lock knows it. The host is resolved
    to its address when it can be, so that ``localhost`` and ``127.0.0.1`` are one."""
    address = host
    with contextlib.suppress(OSError, UnicodeError):
        infos = socket.getaddrinfo(host, port, type=socket.SOCK_STREAM)
        if infos:
            address = str(infos[0][4][0])
    return f"{address}:{port} unit {device_id}"


def _file_name(key: str) -> str:
    return re.sub(r"[^A-Za-z0-9.]+", "_", key).strip("_") + ".lock"


def _command() -> str:
    args = [Path(sys.argv[0]).name if sys.argv else "python", *sys.argv[1:]]
    if args[0] in ("__main__.py", "-c"):
        args[0] = "flexinspect"
    text = " ".join(args)
    if len(text) > _COMMAND_CHARS:
        cut = text[: _COMMAND_CHARS - 4]
        text = (cut.rsplit(" ", 1)[0] if " " in cut else cut) + " ..."
    return text


def _ensure_dir(path: Path) -> None:
    """Create the lock directory; refuse one that is a symbolic link or writable by
    others without the sticky bit (someone could swap the lock files)."""
    shared = path == SHARED_DIR
    try:
        path.mkdir(mode=0o700, parents=not shared, exist_ok=True)
        if shared:
            with contextlib.suppress(PermissionError):  # another user's: checked below
                os.chmod(path, 0o1777)
        st = os.lstat(path)
    except OSError as exc:
        raise HardwareError(
            f"station lock directory {path}: cannot create it ({exc.strerror or exc})"
        ) from None
    if stat.S_ISLNK(st.st_mode) or not stat.S_ISDIR(st.st_mode):
        raise HardwareError(f"station lock directory {path}: is not a directory")
    if st.st_mode & 0o002 and not st.st_mode & stat.S_ISVTX:
        raise HardwareError(
            f"station lock directory {path}: is writable by everyone without the sticky bit"
        )


class StationLock:
    """An exclusive lock on one station, held until :meth:`release` (or process death)."""

    def __init__(self, key: str, path: Path, fd: int) -> None:
        self.key = key
        self.path = path
        self._fd: int | None = fd

    @classmethod
    def acquire(
        cls, host: str, port: int, device_id: int, *, label: str | None = None
    ) -> StationLock:
        """Lock the station, or raise :class:`HardwareError` naming the run holding it.

        ``label`` is how the station is named in the refusal (default ``host:port``).
        Sends nothing to the device.
        """
        key = station_key(host, port, device_id)
        directory = lock_dir()
        _ensure_dir(directory)
        path = directory / _file_name(key)
        for _ in range(10):
            fd = _open_lock_file(path)
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except OSError as exc:
                holder = _holder(fd)
                os.close(fd)
                if exc.errno not in (errno.EWOULDBLOCK, errno.EAGAIN, errno.EACCES):
                    raise HardwareError(
                        f"station lock {path}: cannot lock it ({exc.strerror})"
                    ) from None
                name = label or f"{host}:{port}"
                raise HardwareError(
                    f"station {name} is in use by {holder}; one run per station"
                ) from None
            # The holder before us deletes the file when it lets go; locking a file that
            # is no longer the one at ``path`` locks nothing: open it again.
            if _same_file(fd, path):
                break
            os.close(fd)
        else:
            raise HardwareError(f"station lock {path}: it keeps being replaced; cannot lock it")
        lock = cls(key, path, fd)
        lock._write_holder()
        return lock

    def _write_holder(self) -> None:
        assert self._fd is not None
        info = {
            "pid": os.getpid(),
            "command": _command(),
            "since": dt.datetime.now().astimezone().isoformat(timespec="seconds"),
            "station": self.key,
        }
        with contextlib.suppress(OSError):  # read-only (another user's file): no holder info
            os.ftruncate(self._fd, 0)
            os.pwrite(self._fd, (json.dumps(info) + "\n").encode(), 0)

    @property
    def held(self) -> bool:
        return self._fd is not None

    def release(self) -> None:
        """Release the lock (idempotent), deleting the lock file while still holding it
        (a run waiting on the deleted file sees it replaced and opens the path again)."""
        fd, self._fd = self._fd, None
        if fd is not None:
            with contextlib.suppress(OSError):  # another user's file: leave it
                if _same_file(fd, self.path):
                    self.path.unlink()
            os.close(fd)  # closing the file releases the flock


def _open_lock_file(path: Path) -> int:
    flags = os.O_CREAT | os.O_NOFOLLOW | os.O_CLOEXEC
    try:
        return os.open(path, flags | os.O_RDWR, 0o644)
    except PermissionError:
        # Another user's lock file in the shared directory: reading is enough to lock.
        try:
            return os.open(path, flags | os.O_RDONLY)
        except OSError as exc:
            raise HardwareError(f"station lock {path}: cannot open it ({exc.strerror})") from None
    except OSError as exc:
        why = "a symbolic link" if exc.errno == errno.ELOOP else exc.strerror
        raise HardwareError(f"station lock {path}: cannot open it ({why})") from None


def _same_file(fd: int, path: Path) -> bool:
    try:
        st = os.stat(path, follow_symlinks=False)
    except OSError:
        return False
    mine = os.fstat(fd)
    return (st.st_dev, st.st_ino) == (mine.st_dev, mine.st_ino)


def _holder(fd: int) -> str:
    """``pid 1234 (flexinspect run ..., since 21:30:02)`` from a lock file's text."""
    try:
        text = os.pread(fd, 4096, 0).decode("utf-8", "replace")
        info = json.loads(text)
        pid = int(info["pid"])
        since = dt.datetime.fromisoformat(str(info["since"]))
    except (OSError, ValueError, KeyError, TypeError):
        return "another run (it has not said which yet)"
    now = dt.datetime.now().astimezone()
    when = since.strftime("%H:%M:%S")
    if since.date() != now.date():
        when = since.strftime("%Y-%m-%d %H:%M:%S")
    return f"pid {pid} ({info.get('command', '?')}, since {when})"
