"""Run folders have an owner: unique creation and the lock of whoever changes a folder.

Creation: :func:`create_run_dir` makes ``<base>/<stamp>-<name>`` with an exclusive ``mkdir``
and, if that name is taken (a second run in the same second), ``-2``, ``-3``, ... in a loop —
the kernel decides who gets a name, never an ``exists()`` check before it.

The lock: a file :data:`LOCK_NAME` in the folder, held with ``fcntl.flock(LOCK_EX)`` on an
open descriptor by the one process that may change the folder — `lab run` while it writes,
`lab recover` and `lab report` while they rewrite MCAP files or write the report.  The file
says who holds it (JSON: pid, host, since (UTC), command), so a refusal can name the owner.
Liveness is the flock's, not the file's: the kernel drops the lock when its process ends,
however it ends (SIGKILL, a crash, a power cut of a network client aside), so a lock file left
behind by a dead process blocks nothing — the next process takes the lock and writes itself
in (on a full disk the name may be missing; the lock holds all the same).  The holder
removes the file as it lets go; :func:`acquire` checks after locking that the
file it locked is still the one at the path (else it locked a removed file: it tries again).
Within one process a folder's lock is re-entrant (the runner's own report step, a recovery
inside `lab report`).  :func:`owner` only looks: it opens the file read-only and probes the
lock, changing nothing.
"""
from __future__ import annotations

import fcntl
import json
import os
import shlex
import socket
import sys
import time
from dataclasses import dataclass
from datetime import datetime, timezone
from pathlib import Path

from lab.system import disk

#: the lock file of a run folder
LOCK_NAME = "run.lock"


@dataclass(frozen=True)
class Owner:
    """Who holds a folder's lock (from its lock file; fields empty if it could not be read)."""

    pid: int | None
    host: str
    since: str
    command: str

    def describe(self) -> str:
        if self.pid is None:
            return "a process that has not written its name into the lock file yet"
        return (f"pid {self.pid} on {self.host} since {self.since}"
                + (f" ({self.command})" if self.command else ""))


class FolderBusy(RuntimeError):
    """Another process holds the folder's lock."""

    def __init__(self, folder: Path, owner: Owner):
        self.folder, self.owner = Path(folder), owner
        super().__init__(f"{folder}: in use by {owner.describe()}")


class Lock:
    """A held folder lock; :meth:`release` (or the ``with`` block's end) lets it go."""

    def __init__(self, folder: Path, fd: int | None, key: str):
        self.folder, self._fd, self._key = folder, fd, key
        self._depth = 1

    def release(self) -> None:
        self._depth -= 1
        if self._depth > 0 or self._fd is None:
            return
        _held.pop(self._key, None)
        fd, self._fd = self._fd, None
        try:
            os.unlink(self.folder / LOCK_NAME)     # still ours: we hold it
        except OSError:
            pass
        os.close(fd)                              # the kernel drops the lock with the descriptor

    def __enter__(self) -> "Lock":
        return self

    def __exit__(self, *exc) -> None:
        self.release()


_held: dict[str, Lock] = {}      # folder (real path) → this process's lock on it


def _me(command: str | None) -> dict:
    return {"pid": os.getpid(), "host": socket.gethostname(),
            "since": datetime.now(timezone.utc).strftime("%Y-%m-%dT%H:%M:%SZ"),
            "command": command if command is not None else shlex.join(
                ["lab", *sys.argv[1:]] if sys.argv and sys.argv[0].endswith(
                    ("/lab", os.path.join("lab", "cli", "__main__.py"))) else sys.argv)}


def _read_owner(fd: int) -> Owner:
    """The lock file's content (retried briefly: a new holder writes it just after locking)."""
    for _ in range(20):
        try:
            doc = json.loads(os.pread(fd, 65536, 0) or b"null")
        except (OSError, ValueError):
            doc = None
        if isinstance(doc, dict) and "pid" in doc:
            pid = doc.get("pid")
            return Owner(pid if isinstance(pid, int) else None, str(doc.get("host", "?")),
                         str(doc.get("since", "?")), str(doc.get("command", "")))
        time.sleep(0.01)
    return Owner(None, "", "", "")


def acquire(folder: str | os.PathLike, *, wait_s: float = 0.5,
            command: str | None = None) -> Lock:
    """Take ``folder``'s lock, waiting up to ``wait_s`` for another holder to let go; raises
    :class:`FolderBusy` naming the owner if it does not.  ``command`` goes into the lock file
    (default: this process's command line).  An OSError (no space for the lock file's few
    bytes, a read-only folder) is raised as it is, with nothing left behind."""
    folder = Path(folder)
    key = os.path.realpath(folder)
    mine = _held.get(key)
    if mine is not None:
        mine._depth += 1
        return mine
    path = folder / LOCK_NAME
    deadline = time.monotonic() + wait_s
    while True:
        fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o644)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            if time.monotonic() >= deadline:
                owner = _read_owner(fd)
                os.close(fd)
                raise FolderBusy(folder, owner) from None
            os.close(fd)
            time.sleep(0.02)
            continue
        except BaseException:
            os.close(fd)
            raise
        try:
            same = os.stat(path).st_ino == os.fstat(fd).st_ino
        except FileNotFoundError:
            same = False
        if not same:                    # the holder before us removed the file: lock anew
            os.close(fd)
            continue
        try:
            data = json.dumps(_me(command)).encode()
            os.ftruncate(fd, 0)
            os.pwrite(fd, data, 0)
        except OSError as exc:          # a full disk: the lock holds, only the name is missing
            if exc.errno not in disk.NO_SPACE_ERRNOS:
                _drop(path, fd)
                raise
        except BaseException:
            _drop(path, fd)
            raise
        lock = _held[key] = Lock(folder, fd, key)
        return lock


def _drop(path: Path, fd: int) -> None:
    try:
        os.unlink(path)
    except OSError:
        pass
    os.close(fd)


def owner(folder: str | os.PathLike) -> Owner | None:
    """Who holds ``folder``'s lock now, or None if nobody does (no lock file, or a stale one
    whose process has ended).  Changes nothing; this process's own lock counts as nobody."""
    folder = Path(folder)
    if os.path.realpath(folder) in _held:
        return None
    try:
        fd = os.open(folder / LOCK_NAME, os.O_RDONLY)
    except OSError:
        return None
    try:
        try:             # a shared lock is refused only while someone holds the exclusive one
            fcntl.flock(fd, fcntl.LOCK_SH | fcntl.LOCK_NB)
        except BlockingIOError:
            return _read_owner(fd)
        fcntl.flock(fd, fcntl.LOCK_UN)
        return None
    finally:
        os.close(fd)


def create_run_dir(base: str | os.PathLike, name: str) -> Path:
    """A new folder ``base/name`` (``base/name-2``, ``-3``, ... if taken), created by this
    call alone (exclusive ``mkdir``)."""
    base = Path(base)
    base.mkdir(parents=True, exist_ok=True)
    n = 1
    while True:
        path = base / (name if n == 1 else f"{name}-{n}")
        try:
            path.mkdir()
            return path
        except FileExistsError:
            n += 1
