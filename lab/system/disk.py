"""Free space and full disks: what the runner checks before a step and how an ``ENOSPC``
anywhere (an MCAP chunk, summary.json, the plan file, a figure) is told apart from a bug.

:func:`no_space` finds the "no space left" error in an exception or the errors it was raised
from (the drive bus reports a recorder's failure inside a control cycle as a drive fault
*caused by* it); :func:`free_bytes` is ``shutil.disk_usage`` of the nearest existing folder;
:func:`size` writes a byte count for a message.  Standard library only.
"""
from __future__ import annotations

import errno
import os
import shutil
from pathlib import Path

#: the errors of a full disk: no space left, disk quota exceeded
NO_SPACE_ERRNOS = (errno.ENOSPC, errno.EDQUOT)


def no_space(exc: BaseException | None) -> OSError | None:
    """The "no space left on device" (or quota) OSError in ``exc`` or in the chain of errors
    it was raised from or while handling, else None."""
    seen = set()
    while exc is not None and id(exc) not in seen:
        seen.add(id(exc))
        if isinstance(exc, OSError) and exc.errno in NO_SPACE_ERRNOS:
            return exc
        exc = exc.__cause__ or exc.__context__
    return None


def free_bytes(path: str | os.PathLike) -> int:
    """Bytes free for an unprivileged writer on the file system of ``path`` (or of its nearest
    existing parent folder)."""
    p = Path(path).absolute()
    while not p.exists() and p != p.parent:
        p = p.parent
    return shutil.disk_usage(p).free


def size(n: float) -> str:
    """``n`` bytes for a message: ``512 B``, ``12.3 kB``, ``45.6 MB``, ``1.2 GB``."""
    for unit, scale in (("GB", 1e9), ("MB", 1e6), ("kB", 1e3)):
        if abs(n) >= scale:
            return f"{n / scale:.1f} {unit}"
    return f"{int(n)} B"


def describe(exc: OSError) -> str:
    """``no space left on device (<file>)`` for a message, without a traceback."""
    what = exc.strerror or os.strerror(exc.errno or errno.ENOSPC)
    where = exc.filename
    return f"{what.lower()}" + (f" ({where})" if where else "")
