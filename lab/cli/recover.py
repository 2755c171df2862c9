"""`lab recover`: make the MCAP files of a crashed run readable by any MCAP tool.

Only the folder's owner rewrites files (issue 24): a folder that `lab run` (or another
`lab recover` / `lab report`) holds is refused, exit 2, naming the owner; ``--read-only`` says
what would be done and changes nothing, also then.  Before rewriting, the free space for every
rewrite is checked (exit 2, nothing changed, if it is short); an ENOSPC during a rewrite leaves
that original untouched."""
from __future__ import annotations

import errno
from pathlib import Path

from lab.cli.args import EXIT_BAD_INPUT, _eprint


def cmd_recover(args) -> int:
    """Rewrite the truncated MCAP files of run folders as complete, indexed ones."""
    from lab.logs import ownership, recovery
    from lab.system import disk

    bad = [d for d in args.run_dirs if not Path(d).is_dir()]
    if bad:
        _eprint(f"error: {bad[0]}: not a run folder (a directory with the run's *.mcap files)")
        return EXIT_BAD_INPUT
    if getattr(args, "read_only", False):
        return _plan(args.run_dirs)
    for d in args.run_dirs:                      # refuse before changing anything
        if (who := ownership.owner(d)) is not None:
            return _busy(ownership.FolderBusy(Path(d), who))
    done = []
    for d in args.run_dirs:
        try:
            done += recovery.recover_run(d)
        except ownership.FolderBusy as exc:
            return _busy(exc)
        except OSError as exc:
            full = disk.no_space(exc)
            if full is None and exc.errno in (errno.EACCES, errno.EPERM, errno.EROFS):
                _eprint(f"error: {d}: {exc.strerror.lower()}: its files cannot be rewritten "
                        "(--read-only says what recovery would do)")
                return EXIT_BAD_INPUT
            if full is None:
                raise
            _eprint(f"error: {exc.strerror}" if isinstance(exc, recovery.NoSpace) else
                    f"error: {d}: {disk.describe(full)}; nothing was changed")
            return EXIT_BAD_INPUT
    for r in done:
        if r.status == "not_mcap":
            _eprint(f"error: {r.error}")
        elif r.status == "recovered":
            print(f"{r.path}: {r.messages} messages, {r.attachments} attachments, {r.metadata} "
                  f"metadata recovered; original kept as {r.original}")
        elif r.status == "restored":
            print(f"{r.path}: the complete original {r.original} put back ({r.messages} "
                  "messages; the copy recovered while it was still being written is gone)")
        else:
            print(f"{r.path}: complete, left alone")
    return EXIT_BAD_INPUT if any(r.status == "not_mcap" for r in done) else 0


def _plan(run_dirs) -> int:
    """--read-only: what recovery would do, nothing changed."""
    from lab.logs import ownership, recovery

    found = []
    for d in run_dirs:
        if (who := ownership.owner(d)) is not None:
            _eprint(f"{d}: being written by {who.describe()}: its files as they are now")
        found += recovery.plan_run(d)
    for r in found:
        if r.status == "not_mcap":
            _eprint(f"error: {r.error}")
        elif r.status == "would_recover":
            print(f"{r.path}: truncated, {r.messages} messages readable: would be recovered "
                  "(read-only: nothing changed)")
        elif r.status == "would_restore":
            print(f"{r.path}: recovered while still being written: the complete original "
                  f"{r.original} ({r.messages} messages) would be put back (read-only: "
                  "nothing changed)")
        else:
            print(f"{r.path}: complete, left alone")
    return EXIT_BAD_INPUT if any(r.status == "not_mcap" for r in found) else 0


def _busy(exc) -> int:
    _eprint(f"error: {exc}; nothing was changed (wait for it to end, or use --read-only)")
    return EXIT_BAD_INPUT
