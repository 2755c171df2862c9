"""`lab report`: figures, statistics and an HTML page from run folders, sweep folders, a
`lab sim --out` folder or `lab mpc` recordings."""
from __future__ import annotations

from pathlib import Path

from lab.cli.args import EXIT_BAD_INPUT, _eprint
from planners.schema import ConfigError


def cmd_report(args) -> int:
    from lab import report
    from lab.logs import recovery
    from lab.sweep import sweep as W
    from lab.sweep import sweep_figures

    if all(W.is_sweep_dir(d) for d in args.run_dirs):
        print(sweep_figures.build_report([Path(d) for d in args.run_dirs], args.out))
        return 0
    from lab.mpc import mpc_report
    from lab.sim import sim_report
    if all(mpc_report.recordings([d]) for d in args.run_dirs):    # `lab mpc` recordings
        first = Path(args.run_dirs[0])
        out = (Path(args.out) if args.out else first.parent / f"{first.stem}-report"
               if first.is_file() else first / "report")
        print(mpc_report.build(args.run_dirs, out))
        return 0
    if any(sim_report.is_sim_dir(d) for d in args.run_dirs):     # folders of `lab sim --out`
        if len(args.run_dirs) != 1 or args.out:
            raise ConfigError("lab report", "RUN_DIR", "a `lab sim --out` folder is reported "
                              "alone, into itself (no --out)")
        print(sim_report.build(args.run_dirs[0]))
        return 0

    for d in args.run_dirs:  # crashed runs first: their files become readable by any tool
        for r in recovery.recover_run(d):  # (files that are no MCAP are the report's to judge)
            if r.status == "recovered":
                _eprint(f"recovered {r.path} ({r.messages} messages; original {r.original})")
    try:
        rep = report.build_report(args.run_dirs, args.out,
                                  extra=[sweep_figures.predicted_section(d) for d in args.run_dirs])
    except report.ReportError as exc:
        _eprint(f"error: {exc}")
        return EXIT_BAD_INPUT
    n = len(rep.repetitions)
    truncated = sum(not f.complete for r in rep.runs for f in r.files)
    _eprint(f"{len(rep.runs)} run folder(s), {n} execute repetition(s), "
            f"{len(rep.figures)} figure(s)" + (f", {truncated} truncated file(s)" if truncated else ""))
    print(rep.html)
    return 0
