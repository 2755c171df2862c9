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

    proto = preflight.protocol(args.protocol, args.rig)   # every field checked before anything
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
        return _run(args, proto, runs_dir)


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
