"""`lab recover`: make the MCAP files of a crashed run readable by any MCAP tool."""
from __future__ import annotations

from pathlib import Path

from lab.cli.args import EXIT_BAD_INPUT, _eprint


def cmd_recover(args) -> int:
    """Rewrite the truncated MCAP files of run folders as complete, indexed ones."""
    from lab.logs import recovery

    bad = [d for d in args.run_dirs if not Path(d).is_dir()]
    if bad:
        _eprint(f"error: {bad[0]}: not a run folder (a directory with the run's *.mcap files)")
        return EXIT_BAD_INPUT
    done = [r for d in args.run_dirs for r in recovery.recover_run(d)]
    for r in done:
        if r.status == "not_mcap":
            _eprint(f"error: {r.error}")
        else:
            print(f"{r.path}: {r.messages} messages, {r.attachments} attachments, {r.metadata} "
                  f"metadata recovered; original kept as {r.original}"
                  if r.status == "recovered" else f"{r.path}: complete, left alone")
    return EXIT_BAD_INPUT if any(r.status == "not_mcap" for r in done) else 0
