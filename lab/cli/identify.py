"""`lab identify RUN_DIR ... [--write] [--json] [--out DIR]`: the parameters that decide where
the object ends, estimated from the runs' MCAP files alone (lab.identify).

Exit 0: μ_k identified (what most decides where a pushed block stops; the rest as far as the
data show it); 1: too little data (no slide, no final positions: μ_k not identified — nothing
is written); 2: bad input (not a run folder, no MCAP, unreadable, an --out that is no folder),
before anything is written.  ``--json`` prints one JSON object; figures of the fits' residuals
go to --out, else next to the written calibration, else into RUN_DIR/identify/.
"""
from __future__ import annotations

import json
import math
from pathlib import Path

from lab.cli.args import EXIT_BAD_INPUT, EXIT_FAILED, _eprint
from planners.schema import ConfigError


def _check_out(out: str | None) -> Path | None:
    if out is None:
        return None
    p = Path(out)
    if p.exists() and not p.is_dir():
        raise ConfigError("lab identify", "--out", f"{p} exists and is not a folder: give a "
                          "folder (it is made if missing)")
    return p


def _print_text(doc: dict) -> None:
    for name, p in doc["parameters"].items():
        lo, hi = p["ci95"]
        fmt = (lambda x: "nan" if x is None else f"{x:.5g}")
        print(f"{name:<22} {fmt(p['value']):>11}  [{fmt(lo)}, {fmt(hi)}] {p['unit']}"
              f"   rms {fmt(doc['residual_rms'].get(name))}")
    for name, why in doc["not_identified"].items():
        print(f"{name:<22} not identified: {why}")
    if doc["calibration_written"]:
        print(doc["calibration_written"])


def cmd_identify(args) -> int:
    from lab.identify import calibration_out, figures
    from lab.identify.identify_runs import identify
    from lab.logs import ownership

    out = _check_out(args.out)
    for d in args.run_dirs:                      # a folder being written is not read yet
        if Path(d).is_dir() and (who := ownership.owner(Path(d))) is not None:
            _eprint(f"error: {d}: being written by {who.describe()}: identify it when the run "
                    "has ended")
            return EXIT_BAD_INPUT
    ident = identify(args.run_dirs)              # ConfigError (exit 2) before any write
    enough = ident.get("mu_k") is not None
    written = None
    if args.write and enough:
        written = calibration_out.write(ident, out)
    elif args.write:
        _eprint("not written: too little data for a calibration (μ_k not identified)")
    fig_dir = out or (written.parent / f"{written.stem}-figures" if written else
                      Path(args.run_dirs[0]) / "identify")
    try:
        figs = [str(p) for p in figures.write(ident.estimates, fig_dir)]
    except OSError as exc:
        _eprint(f"warning: figures not written to {fig_dir}: {exc.strerror or exc}")
        figs = []
    doc = ident.document(str(written) if written else None, figs)
    if args.json:
        print(json.dumps(doc, allow_nan=False, default=lambda x: None
                         if isinstance(x, float) and not math.isfinite(x) else str(x)))
    else:
        _print_text(doc)
    return 0 if enough else EXIT_FAILED
