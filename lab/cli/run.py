"""`lab run`: carry out a protocol's procedure on a rig (§6.1–6.2); its exit code says how the
run ended (e-stop, fault, abort, a full disk, crash)."""
from __future__ import annotations

import json
import os
import sys
from pathlib import Path

from lab.cli.args import EXIT_CRASHED, EXIT_ESTOP, EXIT_FAILED, _eprint
from lab.cli.live import serving
from planners.schema import ConfigError


def cmd_run(args) -> int:
    from lab.planning import preflight
    from lab.procedure.runner import RUNS_DIR_ENV

    proto = preflight.protocol(args.protocol, args.rig, reality=args.reality)   # every field checked before anything
    from lab.sim.objects import lab_task
    if not lab_task(proto.task.type, str(args.protocol)).procedure:
        raise ConfigError(str(args.protocol), "task.type", f"{proto.task.type!r}: lab run runs "
                          "the lab procedure of the block experiments (friction identification, "
                          "placement, time-scaling ladder); check this task with lab sim")
    if args.predict < 0:
        raise ConfigError("lab run", "--predict", f"{args.predict}: expected a whole number ≥ 0 "
                          "(0: use a matching predict sweep if one exists)")
    runs_dir = _runs_dir(args.runs_dir, "--runs-dir") if args.runs_dir else (
        _runs_dir(os.environ[RUNS_DIR_ENV], RUNS_DIR_ENV) if os.environ.get(RUNS_DIR_ENV)
        else None)
    with serving(args, "run"):
        if args.iterate:
            return _iterate(args, proto, runs_dir)
        return _run(args, proto, runs_dir)


def _iterate(args, proto, runs_dir) -> int:
    """`--iterate K`: the identify → re-plan loop and the run-to-run baseline
    (lab.procedure.iterate), every iteration a whole run in the loop's own folder."""
    from datetime import datetime, timezone

    from lab.identify import calibration_out
    from lab.identify.identify_runs import identify
    from lab.procedure.iterate import iterate, write
    from lab.procedure.runner import Runner, runs_folder
    from lab.report.iterations import figure

    stamp = datetime.now(timezone.utc).strftime("%Y%m%dT%H%M%SZ")
    folder = runs_folder(runs_dir) / f"{stamp}-{proto.name}-iterate{args.iterate}"
    folder.mkdir(parents=True)
    calibrations = folder / "calibrations"
    failed: list[int] = []

    def run_one(p) -> dict:
        runner = Runner(p, gui=args.gui, quiet=args.quiet, no_check=args.no_check,
                        runs_dir=folder, ask=ask_on_stderr if args.json else input)
        code = _carry_out(runner, p, True)
        if code:
            failed.append(code)      # the loop stops there, keeping what it has (iterate doc)
        return runner.summary.document()

    def identify_one(run_dirs, cal):
        ident = identify(run_dirs)
        if ident.get("mu_k") is None:
            _eprint("identify: μ_k not identified (too little data): the calibration stays")
            return None, ident.document(None, [])
        path = calibration_out.write(ident, calibrations)
        return path, ident.document(str(path), [])

    doc = iterate(proto, args.iterate, run=run_one, identify=identify_one,
                  baseline=not args.no_baseline, log=_eprint)
    doc["folder"] = str(folder)
    doc["figure"] = str(figure(doc, folder / "iterations.png"))
    write(doc, folder)
    if args.json:
        print(json.dumps(doc, default=float), flush=True)
    else:
        def cm(e):
            return "—" if e["mean"] is None else f"{e['mean'] * 100:.1f} cm"
        for it in doc["iterations"]:
            b = it["baseline"]
            print(f"iteration {it['iteration']}: {it['inside']}/{it['repetitions']} inside, "
                  f"error {cm(it['error_m'])}" + (
                      "" if not b or not it["iteration"] else
                      f"; run-to-run: {b['inside']}/{b['repetitions']}, {cm(b['error_m'])}"))
        if doc["stopped"]:
            st = doc["stopped"]
            print(f"stopped at iteration {st['iteration']} ({st['loop']}): {st['message']}")
        print(f"loop: {folder}")
    return failed[-1] if failed else 0


def _run(args, proto, runs_dir) -> int:
    from lab.procedure.runner import Runner

    runner = Runner(proto, gui=args.gui, quiet=args.quiet,  # ... and robot, calibration: no folder yet
                    predict=args.predict, no_check=args.no_check, runs_dir=runs_dir,
                    ask=ask_on_stderr if args.json else input)
    code = _carry_out(runner, proto, args.json)
    if args.json:            # the last word on stdout whatever the outcome (summary.json's)
        print(json.dumps(runner.summary.document(), default=float), flush=True)
    return code


def ask_on_stderr(prompt: str) -> str:
    """input() with its prompt on stderr (stdout carries the one JSON object of --json)."""
    print(prompt, end="", file=sys.stderr, flush=True)
    line = sys.stdin.readline()
    if not line:
        raise EOFError("no answer: stdin is closed")
    return line.rstrip("\n")


def _carry_out(runner, proto, json_out: bool) -> int:
    import signal
    import traceback

    from drivers.faults import DriveFault, EmergencyStop
    from lab.procedure.summary import RunAborted
    try:
        runner.claim()                        # the run's own folder, locked; summary reserved
    except RunAborted as exc:                 # no space even for that
        _eprint(f"stopped: {exc}")
        return EXIT_FAILED
    _eprint(f"run {proto.name} on the {proto.rig.kind} rig -> {runner.run_dir}")
    try:
        summary = runner.run()
    except (EmergencyStop, KeyboardInterrupt) as exc:     # the latter: a solver's interrupt
        sig = runner.stop_signal
        why = str(exc) if isinstance(exc, EmergencyStop) else f"{sig or 'Ctrl-C'} ({exc})"
        _eprint(f"E-STOP: {why}. Everything recorded until now is in {runner.run_dir}")
        return 128 + signal.Signals[sig].value if sig else EXIT_ESTOP
    except (DriveFault, RunAborted) as exc:
        _eprint(f"stopped: {exc}\nrecorded so far: {runner.run_dir}")
        return EXIT_FAILED
    except Exception as exc:                  # a bug: safe stop done, summary.json says crashed
        traceback.print_exc(file=sys.stderr)
        _eprint(f"CRASHED: {type(exc).__name__}: {exc}; drives stopped, recorded so far: "
                f"{runner.run_dir}")
        return EXIT_CRASHED
    say = _eprint if json_out else print     # stdout is the JSON object's alone under --json
    say(f"run complete: {summary.run_dir}")
    if summary.report:
        say(f"report: {summary.report}")
    return 0


def _runs_dir(text: str, flag: str) -> Path:
    path = Path(text)
    if path.exists() and not path.is_dir() or any(p.exists() and not p.is_dir()
                                                  for p in path.parents):
        raise ConfigError("lab run", flag, f"{text}: expected a folder (run folders are "
                          "created in it)")
    return path
