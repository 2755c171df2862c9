"""`lab sweep`: many plan + simulate runs of one protocol on Dask (lab.sweep)."""
from __future__ import annotations

from pathlib import Path

from lab.cli.args import EXIT_FAILED, _json
from planners.schema import ConfigError


def cmd_sweep(args) -> int:
    from lab.planning import preflight
    from lab.sweep import sweep as W
    from lab.sweep import sweep_spec as SP

    proto = preflight.protocol(args.protocol)
    preflight.robot_model(proto)                           # URDF and limits, before any cluster
    vary = SP.parse_vary(args.vary, args.mode)            # bad fields: exit 2, nothing made
    for flag, value in (("--samples", args.samples), ("--workers", args.workers)):
        if value is not None and value < 1:
            raise ConfigError(flag, flag[2:], f"{value} < 1: expected a whole number ≥ 1")
    samples = args.samples or SP.DEFAULT_SAMPLES[args.mode]
    sweep = W.prepare(proto, SP.SweepSpec(args.mode, samples, vary, proto.seed), args.plan,
                      no_check=args.no_check)
    session = W.run(sweep, sweeps_dir=Path(args.sweeps_dir) if args.sweeps_dir else None,
                    resume=args.resume, scheduler=args.scheduler, workers=args.workers,
                    quiet=args.quiet or args.json)
    doc = W.summarize(session.folder, session)
    if args.json:
        print(_json(doc))
    else:
        e = doc["error_m"]
        print(f"{proto.name} {args.mode}: {doc['done']}/{doc['samples']} rows ok, "
              f"{doc['failed']} failed ({session.computed} computed now on {session.workers} "
              f"workers in {session.wall_s:.1f} s)")
        if e["mean"] is not None:
            print(f"  error: mean {e['mean'] * 100:.1f} cm, std {e['std'] * 100:.1f} cm, "
                  f"5/50/95 % {e['p5'] * 100:.1f} / {e['p50'] * 100:.1f} / "
                  f"{e['p95'] * 100:.1f} cm; inside the window {doc['p_inside_window']:.0%}")
        print(f"  table: {doc['table']}")
    return 0 if doc["failed"] == 0 else EXIT_FAILED
