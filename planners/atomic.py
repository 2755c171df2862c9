"""Atomic file writes with unique temporary names.

A reader of ``path`` sees either the old file or the complete new one, never a
part: the content goes to a temporary file in the same folder (same file system,
so :func:`os.replace` is an atomic rename) whose name carries the pid and a
random token, so two processes (or threads) writing the same path at once never
share a temporary file.  Standard library only: drivers, planners and lab all
import it without pulling anything heavy.
"""

from __future__ import annotations

import os
import secrets
from contextlib import contextmanager
from pathlib import Path
from typing import Iterator


def temporary_path(path: str | os.PathLike) -> Path:
    """``<dir>/.<name>.<pid>.<random>.tmp`` next to ``path`` (hidden, so globs such
    as ``*.mcap`` or ``*.plan.json`` never pick up a file being written)."""
    p = Path(path)
    return p.with_name(f".{p.name}.{os.getpid()}.{secrets.token_hex(6)}.tmp")


@contextmanager
def atomic_path(path: str | os.PathLike, fsync: bool = True) -> Iterator[Path]:
    """Yield a unique temporary path; when the block ends without an exception the
    temporary file replaces ``path`` in one rename, otherwise it is removed.
    Whatever writes the file (Python, a compiler) writes to the yielded path."""
    dest = Path(path)
    dest.parent.mkdir(parents=True, exist_ok=True)
    tmp = temporary_path(dest)
    try:
        yield tmp
        if fsync:  # the data is on disk before the name points at it
            fd = os.open(tmp, os.O_RDONLY)
            try:
                os.fsync(fd)
            finally:
                os.close(fd)
        os.replace(tmp, dest)
    finally:
        if tmp.exists():
            tmp.unlink()


def write_atomic(path: str | os.PathLike, data: str | bytes, encoding: str = "utf-8") -> Path:
    """Write ``data`` (text is encoded with ``encoding``) to ``path`` atomically."""
    raw = data.encode(encoding) if isinstance(data, str) else bytes(data)
    dest = Path(path)
    with atomic_path(dest) as tmp:
        with open(tmp, "xb") as fh:  # x: a name clash would fail loudly, never share a file
            fh.write(raw)
    return dest
