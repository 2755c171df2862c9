"""`lab report`: figures, statistics and an HTML page from run folders, sweep folders, a
`lab sim --out` folder or `lab mpc` recordings.

A run folder is changed only by its owner (issue 24): `lab report` takes each run folder's
lock while it recovers crashed files and writes the report, and refuses (exit 2, naming the
owner) a folder `lab run` or `lab recover` holds.  ``--read-only`` changes nothing in the
folders — no recovery (truncated files are read up to their last complete chunk), the report
into ``--out`` outside them or a new temporary folder — also while a run writes them."""
from __future__ import annotations

import errno
import tempfile
from contextlib import ExitStack
from pathlib import Path

from lab.cli.args import EXIT_BAD_INPUT, _eprint
from planners.schema import ConfigError


def cmd_report(args) -> int:
    from lab.sweep import sweep as W
    from lab.sweep import sweep_figures

    read_only = getattr(args, "read_only", False)
    if all(W.is_sweep_dir(d) for d in args.run_dirs):
        _not_read_only(read_only, "sweep folders")
        print(sweep_figures.build_report([Path(d) for d in args.run_dirs], args.out))
        return 0
    from lab.mpc import mpc_report
    from lab.sim import sim_report
    if all(mpc_report.recordings([d]) for d in args.run_dirs):    # `lab mpc` recordings
        _not_read_only(read_only, "`lab mpc` recordings")
        first = Path(args.run_dirs[0])
        out = (Path(args.out) if args.out else first.parent / f"{first.stem}-report"
               if first.is_file() else first / "report")
        print(mpc_report.build(args.run_dirs, out))
        return 0
    if any(sim_report.is_sim_dir(d) for d in args.run_dirs):     # folders of `lab sim --out`
        _not_read_only(read_only, "a `lab sim --out` folder (reported into itself)")
        if len(args.run_dirs) != 1 or args.out:
            raise ConfigError("lab report", "RUN_DIR", "a `lab sim --out` folder is reported "
                              "alone, into itself (no --out)")
        print(sim_report.build(args.run_dirs[0]))
        return 0
    return _report_runs(args, read_only)


_NOT_WRITABLE = (errno.EACCES, errno.EPERM, errno.EROFS)


def _not_read_only(read_only: bool, what: str) -> None:
    if read_only:
        raise ConfigError("lab report", "--read-only", f"reads run folders of `lab run` only, "
                          f"not {what}")


def _report_runs(args, read_only: bool) -> int:
    from lab import report
    from lab.logs import ownership, recovery
    from lab.sweep import sweep_figures
    from lab.system import disk

    dirs = [Path(d) for d in args.run_dirs]
    out = Path(args.out) if args.out else None
    if read_only:
        inside = [d for d in dirs if out is not None and d.is_dir() and
                  (out.resolve() == d.resolve() or d.resolve() in out.resolve().parents)]
        if inside:
            raise ConfigError("lab report", "--out", f"{out} is inside the run folder "
                              f"{inside[0]}: with --read-only, a folder outside the run "
                              "folders (or none: a new temporary folder)")
        for d in dirs:
            if (who := ownership.owner(d)) is not None:
                _eprint(f"{d}: being written by {who.describe()}: reporting what is on disk "
                        "now, changing nothing")
        out = out or Path(tempfile.mkdtemp(prefix="lab-report-"))
    else:
        for d in dirs:                         # refuse before changing anything
            if (who := ownership.owner(d)) is not None:
                return _busy(ownership.FolderBusy(d, who))
    try:
        with ExitStack() as locks:
            if not read_only:
                present = [d for d in dirs if d.is_dir()]   # (the others: ReportError)
                for d in list(present):
                    try:
                        locks.enter_context(ownership.acquire(d, command="lab report"))
                    except OSError as exc:
                        if exc.errno not in _NOT_WRITABLE:
                            raise
                        present.remove(d)              # nobody of ours can change it either
                        _eprint(f"{d}: {exc.strerror.lower()}: read as it is, nothing recovered")
                for d in present:  # crashed runs first: their files become readable by any tool
                    for r in recovery.recover_run(d):   # (files no MCAP are the report's)
                        if r.status == "recovered":
                            _eprint(f"recovered {r.path} ({r.messages} messages; original "
                                    f"{r.original})")
                        elif r.status == "restored":
                            _eprint(f"{r.path}: the complete original {r.original} put back")
            rep = report.build_report(dirs, out, extra=[sweep_figures.predicted_section(d)
                                                        for d in dirs])
    except ownership.FolderBusy as exc:
        return _busy(exc)
    except report.ReportError as exc:
        _eprint(f"error: {exc}")
        return EXIT_BAD_INPUT
    except OSError as exc:
        full = disk.no_space(exc)
        if full is None:
            raise
        _eprint(f"error: {getattr(exc, 'strerror', None) or disk.describe(full)}"
                if isinstance(exc, recovery.NoSpace) else
                f"error: {out or dirs[0]}: {disk.describe(full)}: the report was not written")
        return EXIT_BAD_INPUT
    n = len(rep.repetitions)
    truncated = sum(not f.complete for r in rep.runs for f in r.files)
    _eprint(f"{len(rep.runs)} run folder(s), {n} execute repetition(s), "
            f"{len(rep.figures)} figure(s)" + (f", {truncated} truncated file(s)" if truncated else ""))
    print(rep.html)
    return 0


def _busy(exc) -> int:
    _eprint(f"error: {exc}; nothing was changed (wait for it to end, or use --read-only)")
    return EXIT_BAD_INPUT
