"""`lab sweep`: many plan + simulate runs of one protocol on Dask (lab.sweep)."""
from __future__ import annotations

from pathlib import Path

from lab.cli.args import EXIT_FAILED, _json, _out_dir


def cmd_sweep(args) -> int:
    from lab.planning import preflight
    from lab.sweep import sweep as W
    from lab.sweep import sweep_spec as SP

    proto = preflight.protocol(args.protocol, reality=args.reality)
    sweeps_dir = _out_dir(Path(args.sweeps_dir) if args.sweeps_dir else W.SWEEPS_DIR, "sweep",
                          "--sweeps-dir", depth=1)
    preflight.for_plan(proto)                              # URDF and limits, before any cluster
    vary = SP.parse_vary(args.vary, args.mode)            # bad fields: exit 2, nothing made
    samples = args.samples or SP.DEFAULT_SAMPLES[args.mode]
    sweep = W.prepare(proto, SP.SweepSpec(args.mode, samples, vary, proto.seed), args.plan,
                      no_check=args.no_check)
    folder = W.existing_folder(sweep, sweeps_dir, args.resume)   # the rows go on in it
    if folder is not None:
        _out_dir(folder, "sweep", "--resume" if args.resume else "--sweeps-dir")
    session = W.run(sweep, sweeps_dir=sweeps_dir, resume=args.resume, scheduler=args.scheduler,
                    workers=args.workers, quiet=args.quiet or args.json)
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
