"""`lab` command line: plan, sim, mpc, run, report, friction-id (README: Using it)."""
from __future__ import annotations

import argparse
import json
import math
import sys
import time
import warnings
from datetime import datetime, timezone
from pathlib import Path

from lab.system import stop_signals
from lab.planning.plan_check import PlanNotReproduced
from lab.system.stdio import stdout_to_stderr
from planners.constants import REPO
from planners.plan import PlanError
from planners.schema import ConfigError

#: exit codes (README): 0 done; 1 not achieved; 2 bad input, nothing ran; 3 crashed (a bug:
#: drives stopped, summary.json says crashed); 130 e-stop; 128 + N stopped by signal N
EXIT_FAILED, EXIT_BAD_INPUT, EXIT_CRASHED, EXIT_ESTOP = 1, 2, 3, 130


def _eprint(*args) -> None:
    print(*args, file=sys.stderr, flush=True)


def default_plan_path(name: str) -> Path:
    stamp = datetime.now(timezone.utc).strftime("%Y%m%dT%H%M%SZ")
    return REPO / "data" / "plans" / f"{name}-{stamp}.plan.json"


class _Progress:
    """One tqdm bar over the homotopy rungs of every attempt (stderr, never stdout)."""

    def __init__(self, total: int, quiet: bool):
        from tqdm import tqdm
        self.bar = tqdm(total=total, desc="planning", unit="solve", file=sys.stderr,
                        disable=quiet, leave=False)

    def __call__(self, step: dict) -> None:
        where = (f"contact mode {step['branch']}" if "branch" in step   # warm re-solve
                 else f"ε={step['relax']:.0e}")
        self.bar.set_postfix_str(f"{where} {step['status']} {step['iterations']} it")
        self.bar.update(1)

    def close(self) -> None:
        self.bar.close()


def _out_path(path: Path, command: str, flag: str) -> Path:
    """An output file named on the command line: not a folder, not under a file."""
    if path.is_dir() or any(p.exists() and not p.is_dir() for p in path.parents):
        raise ConfigError(f"lab {command}", flag, f"{path} cannot be written: expected a file "
                          "path whose folders are folders")
    return path


def _json(doc) -> str:
    """One JSON object for stdout: NaN and infinities as null (bare NaN is not JSON)."""
    from planners.plan import plain
    return json.dumps(plain(doc), allow_nan=False)


def _seed(text: str) -> int:
    """argparse type of every --seed: a whole number ≥ 0 (numpy's generators take no other)."""
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r}: expected a whole number ≥ 0") from None
    if value < 0:
        raise argparse.ArgumentTypeError(f"{value}: expected a whole number ≥ 0")
    return value


def _milliseconds(text: str) -> float:
    """argparse type of a duration in ms: a finite number ≥ 0."""
    try:
        value = float(text)
    except ValueError:
        value = math.nan
    if not (math.isfinite(value) and value >= 0):
        raise argparse.ArgumentTypeError(f"{text!r}: expected a finite number of ms ≥ 0")
    return value


def cmd_plan(args) -> int:
    from lab.planning import plan_check, preflight
    from planners import plan as plan_file
    from planners.problem import PlanningProblem

    proto = preflight.protocol(args.protocol)
    warm = preflight.warm_plan(args.warm, proto) if args.warm else None
    out = _out_path(Path(args.out) if args.out else default_plan_path(proto.name), "plan",
                    "--out")
    if args.mcap:
        _out_path(Path(args.mcap), "plan", "--mcap")     # before the solve, not after
        from lab.sim.objects import lab_task
        if lab_task(proto.task.type, str(args.protocol)).sim_object is None:
            raise ConfigError("lab plan", "--mcap", f"the 3D replay draws the arm tasks; "
                              f"{proto.task.type!r} is planar (its frames: lab report)")
    _eprint(f"building the NLP for {proto.name} …")
    problem = PlanningProblem(proto.robot, proto.task, proto.solver, source=str(args.protocol))
    size = problem.ocp.count()
    _eprint(f"built in {problem.build_time_s:.1f} s: {size['variables']} variables, "
            f"{size['equalities']} equalities, {size['inequalities']} inequalities")
    bar = _Progress(len(proto.solver.schedule) * proto.solver.restarts, args.json)
    try:
        plan = plan_check.plan(problem, proto, seed=args.seed, check=not args.no_check,
                               robot_model=problem.robot, warm=warm, on_step=bar)
    finally:
        bar.close()
    plan.source["protocol_name"] = proto.name
    plan_file.save(plan, out)
    summary = {**plan.summary(), "plan_path": str(out)}
    iters = summary["iterations"] or 0
    summary.update(check=plan.check, solver=plan.solver.get("method"),
                   cached_structure=plan.solver.get("cached_structure"),
                   timing={"build_s": summary["build_time_s"], "solve_s": summary["solve_time_s"],
                           "per_iteration_ms": 1e3 * summary["solve_time_s"] / max(iters, 1)})
    if args.mcap:                                  # to look at in Foxglove's 3D panel
        from lab.sim.objects import object_spec
        from lab.sim.replay3d import export_plan
        obj = object_spec(proto.task.type).from_task(proto.task)
        summary["mcap_path"] = str(export_plan(plan, proto.robot, problem.robot, args.mcap, obj))
    if args.json:
        print(_json(summary))
    else:
        r = plan.residuals
        print(f"{proto.name}: {plan.status} after {summary['iterations']} iterations, "
              f"{summary['solve_time_s']:.1f} s (build {summary['build_time_s']:.1f} s)")
        final = ", ".join(f"{x:.3f}" for x in summary["final_object_position"])
        target = ", ".join(f"{x:.3f}" for x in summary["target"])
        print(f"  {'/'.join(plan.final_signals)} ends at ({final}), target ({target}) ± "
              f"{plan.window:.3g}: {'inside' if plan.within_target else 'OUTSIDE'} the window")
        print(f"  contact stages {summary['contact_stages']}, impulse {plan.impulse():.3f} N·s")
        start = plan.check.get("start") or {}
        print(f"  check: {plan_check.describe(plan)}; from start {start.get('attempt')} "
              f"({start.get('kind')})")
        print("  residuals: " + ", ".join(f"{k} {v:.1e}" for k, v in r.items()
                                          if isinstance(v, (int, float))))
        print(f"  plan: {out}" + ("" if plan.usable else "  (NOT usable: it will not be run)"))
        if args.mcap:
            print(f"  3D replay: {summary['mcap_path']}")
    return 0 if plan.usable else EXIT_FAILED


def cmd_friction_id(args) -> int:
    import numpy as np

    from calibration import friction
    from calibration import wizard

    _check_friction_args(args)
    pull = None
    if args.rig == "sim":
        from calibration.sim_pull import PullTest
        test = PullTest(mu_s=args.sim_mu, mass=args.mass or 1.4)
        rng = np.random.default_rng(args.seed)
        pull = lambda: test.run(rng)                           # noqa: E731
        args.mass = args.mass or 1.4
    try:
        cal = wizard.run(sys.stdin, sys.stderr if args.reading or pull else sys.stdout,
                         mass=args.mass, unit=args.unit, readings=args.reading or None, pull=pull,
                         pulls=args.pulls, min_pulls=args.min_pulls,
                         max_relative_std=args.max_spread, note=args.note,
                         source="sim" if pull else "wizard")
    except wizard.WizardAbort as exc:
        _eprint(f"error: {exc}; nothing written")
        return EXIT_BAD_INPUT
    path = friction.save(cal, args.out)
    print(f"wrote {path}: μ_s = {cal.mu_s:.4f}")
    return 0


def _check_friction_args(args) -> None:
    """`lab friction-id` flags, checked before the first question (exit 2)."""

    def bad(flag, message):
        raise ConfigError("lab friction-id", flag, message)
    for flag, value, hi in (("--mass", args.mass, 1000.0), ("--sim-mu", args.sim_mu, 5.0),
                            ("--max-spread", args.max_spread, 10.0)):
        if value is not None and not (math.isfinite(value) and 0 < value <= hi):
            bad(flag, f"{value!r}: expected a number above 0 and at most {hi:g}")
    for value in args.reading or ():
        if not (math.isfinite(value) and value > 0):
            bad("--reading", f"{value!r}: a breakaway reading is a positive number")
    for flag, value in (("--pulls", args.pulls), ("--min-pulls", args.min_pulls)):
        if not 1 <= value <= 1000:
            bad(flag, f"{value}: expected a whole number from 1 to 1000")
    _out_path(Path(args.out), "friction-id", "--out")


def cmd_sim(args) -> int:
    """Track a plan (given, or planned now) in pybullet — or, for a planar task, run its own
    forward simulation — and report what became of the object."""
    from lab.planning import experiment, preflight
    from lab.sim import sim
    from lab.sim.objects import lab_task

    proto = preflight.protocol(args.protocol)
    entry = lab_task(proto.task.type, str(args.protocol))
    if args.out and (Path(args.out).exists() and not Path(args.out).is_dir()
                     or any(p.exists() and not p.is_dir() for p in Path(args.out).parents)):
        raise ConfigError("lab sim", "--out", f"{args.out} cannot be a folder: a file is in "
                          "the way")
    model = preflight.robot_model(proto) if proto.robot is not None else None
    if args.plan:
        if args.no_restitution:
            _eprint("error: --no-restitution chooses how to plan; it cannot apply to --plan")
            return EXIT_BAD_INPUT
        plan = preflight.plan(args.plan, proto, model, args.no_check)  # before any motion
        source = str(args.plan)
    else:
        off = args.no_restitution
        if off and not hasattr(proto.task, "restitution"):
            raise ConfigError(str(args.protocol), "task.type", f"{proto.task.type!r} has no "
                              "restitution law to switch off (--no-restitution)")
        _eprint(f"planning {proto.name}" + (f" (restitution {'off' if off else 'on'})"
                                            if hasattr(proto.task, "restitution") else "") + " …")
        bar = _Progress(len(proto.solver.schedule) * proto.solver.restarts, args.json)
        try:
            plan = experiment.plan_protocol(proto, seed=args.seed,
                                            restitution=False if off else None, on_step=bar,
                                            check=not args.no_check)
        finally:
            bar.close()
        source = f"plan of {args.protocol}"
        if not plan.usable:
            from lab.planning.plan_check import describe
            _eprint(f"error: the plan of {proto.name} is {plan.status!r}, not 'solved' "
                    f"({describe(plan)}): it is not run")
            return EXIT_FAILED
    head = {"protocol": proto.name, "task": proto.task.type, "plan": source,
            "plan_status": plan.status, "plan_check": plan.check}
    if entry.forward_sim is not None:
        return _forward_sim(args, entry, proto, plan, head)
    _eprint(f"simulating {proto.name} in pybullet …")
    from lab.sim.world import WorldError
    try:
        with stdout_to_stderr():               # pybullet's C code may print to fd 1
            out = sim.simulate(plan, proto.robot, proto.task, proto.controller, proto.sim,
                               seed=args.seed, gui=args.gui, source=source, robot_model=model)
    except WorldError as exc:
        _eprint(f"error: {exc}")
        return EXIT_BAD_INPUT
    doc = {**head, "restitution": bool(plan.task.get("restitution",
                                                     getattr(proto.task, "restitution", False))),
           **out.summary()}
    if args.out:
        from lab.sim import sim_report
        _eprint(f"report: {sim_report.write(args.out, plan, out, doc)}")
    if args.json:
        print(_json(doc))
    else:
        final = ", ".join(f"{x:.3f}" for x in out.final_object_pose)
        planned = ", ".join(f"{x:.3f}" for x in out.planned_final_object_position)
        names = "/".join(plan.final_signals)
        where = ("at rest at" if out.at_rest else "at the horizon at" if not out.must_settle
                 else "NOT at rest, last at")
        print(f"{proto.name}: object {where} ({final}); plan {names} ({planned}); error "
              f"{out.error_m:.3f} m: {'inside' if out.within_target else 'OUTSIDE'} the "
              f"±{out.window:.3g} window" + ("" if out.upright else
                                              f"; the object TIPPED ({out.max_tilt_rad:.2f} rad)"))
        print(f"  impulse: plan {out.impulse_plan_Ns:.3f} N·s, sim {out.impulse_sim_Ns:.3f} N·s "
              f"(ratio {out.impulse_ratio:.2f})")
        print("  max tracking error [rad]: "
              + " ".join(f"{e:.3f}" for e in out.max_tracking_error_rad))
        for link, impulse in sorted(out.other_link_contacts.items()):
            print(f"  link {link} TOUCHED the object (impulse {impulse:.3f} N·s): not the tool")
        print(f"  {out.simulated_time_s:.2f} s simulated in {out.sim_wall_time_s:.2f} s")
    return 0 if out.success else EXIT_FAILED


def _forward_sim(args, entry, proto, plan, head: dict) -> int:
    """`lab sim` of a planar task: its independent forward simulation of the planned torques."""
    from lab.sim.objects import resolve
    _eprint(f"simulating {proto.name} forward (own contact solver) …")
    out = resolve(entry.forward_sim)(plan, proto.task, seed=args.seed)
    doc = {**head, **out.summary()}
    if args.out:
        from lab.sim import sim_report
        _eprint(f"report: {sim_report.write(args.out, plan, out, doc)}")
    if args.json:
        print(_json(doc))
    else:
        for key, value in out.summary().items():
            print(f"  {key}: {value}")
    return 0 if out.ok else EXIT_FAILED


def cmd_mpc(args) -> int:
    """Algorithm 5.1 in closed loop with the pybullet world (lab.mpc.mpc): one JSON object."""
    from dataclasses import replace as _replace

    from lab.mpc import mpc as lab_mpc
    from lab.planning import plan_cache, plan_check, preflight
    from lab.sim.objects import lab_task
    from planners.problem import PlanningProblem

    proto = preflight.protocol(args.protocol)
    entry = lab_task(proto.task.type, str(args.protocol))
    if entry.sim_object is None:
        raise ConfigError(str(args.protocol), "task.type", f"{proto.task.type!r} has no "
                          "pybullet object: lab mpc runs the 3-D tasks")
    cfg = proto.mpc
    if args.mode:
        cfg = _replace(cfg, mode=args.mode)
    if args.disturb:
        cfg = _replace(cfg, disturbance=args.disturb)
    if args.latency_ms is not None:
        cfg = _replace(cfg, latency="fixed", fixed_latency_ms=args.latency_ms)
    proto = _replace(proto, mpc=cfg)
    mcap = Path(args.mcap) if args.mcap else (
        REPO / "data" / "runs" / "mpc" / f"{datetime.now(timezone.utc):%Y%m%dT%H%M%SZ}-"
        f"{proto.name}-{cfg.mode}-{cfg.disturbance}-s{args.seed}.mcap")
    _out_path(mcap, "mpc", "--mcap")
    problem = PlanningProblem(proto.robot, proto.task, proto.solver, source=str(proto.path))
    if args.plan:
        plan = preflight.plan(args.plan, proto, problem.robot, args.no_check)
    else:
        def new_plan():
            _eprint(f"planning {proto.name} (offline, CIO_1) …")
            return plan_check.plan(problem, proto, seed=args.seed, check=not args.no_check,
                                   robot_model=problem.robot)

        key = plan_cache.key(proto.robot, proto.task, proto.solver, args.seed)
        plan, _ = plan_cache.solved(proto.name, key, new_plan)
        if not plan.usable:
            _eprint(f"error: the plan of {proto.name} is {plan.status!r}, not 'solved' "
                    f"({plan_check.describe(plan)})")
            return EXIT_FAILED
    _eprint(f"closed loop {proto.name}: {cfg.mode}, disturbance {cfg.disturbance} …")
    try:
        with stdout_to_stderr(), stop_signals.raising() as stopped:
            out = lab_mpc.run(proto, problem, plan, seed=args.seed, mcap=mcap)
    except KeyboardInterrupt:
        name, code = stop_signals.stopped_by(stopped)
        _eprint(f"stopped by {name}; " + (f"the log so far, with the stop: {mcap}"
                                           if mcap.is_file() else "before the loop started"))
        return code
    doc = {"protocol": proto.name, **out.summary(), "mcap": str(mcap)}
    if args.json:
        print(_json(doc))
    else:
        print(f"{proto.name} {out.mode} ({out.disturbance}): object at "
              f"{', '.join(f'{x:.3f}' for x in out.final_object_position)}, target "
              f"{', '.join(f'{x:.3f}' for x in out.target)}, {out.error_m:.3f} m from the "
              "plan's end: "
              f"{'SUCCESS' if out.success else 'NOT ACHIEVED'}")
        ms = doc["solve_ms"]
        if ms["median"] is not None:
            print(f"  {doc['steps']} solves: median {ms['median']:.1f} ms, p99 {ms['p99']:.1f} "
                  f"ms, max {ms['max']:.1f} ms; {doc['deadline_misses']} deadline misses, "
                  f"{doc['fallbacks']} fallbacks; L2 torque {doc['l2_torque']:.2f}")
        print(f"  log: {mcap}")
    return 0 if out.success else EXIT_FAILED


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


def cmd_report(args) -> int:
    from lab import report
    from lab.sweep import sweep_figures
    from lab.logs import recovery
    from lab.sweep import sweep as W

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


def cmd_run(args) -> int:
    import signal
    import traceback

    from drivers.faults import DriveFault, EmergencyStop
    from lab.planning import preflight
    from lab.procedure.runner import RunAborted, Runner

    proto = preflight.protocol(args.protocol, args.rig)   # every field checked before anything
    from lab.sim.objects import lab_task
    if not lab_task(proto.task.type, str(args.protocol)).procedure:
        raise ConfigError(str(args.protocol), "task.type", f"{proto.task.type!r}: lab run runs "
                          "the lab procedure of the block experiments (friction identification, "
                          "placement, time-scaling ladder); check this task with lab sim")
    if args.predict < 0:
        raise ConfigError("lab run", "--predict", f"{args.predict}: expected a whole number ≥ 0 "
                          "(0: use a matching predict sweep if one exists)")
    runner = Runner(proto, gui=args.gui, quiet=args.quiet,  # ... and robot, calibration: no folder yet
                    predict=args.predict, no_check=args.no_check)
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
    print(f"run complete: {summary.run_dir}")
    if summary.report:
        print(f"report: {summary.report}")
    return 0


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="lab", description=__doc__)
    sub = ap.add_subparsers(dest="command", required=True)
    p = sub.add_parser("plan", help="solve the contact-implicit plan of a protocol")
    p.add_argument("protocol", help="protocol YAML, e.g. protocols/exp2.yaml")
    p.add_argument("--out", help="plan file to write (default data/plans/<name>-<UTC>.plan.json)")
    p.add_argument("--seed", type=_seed, default=0, help="seed of the random initial guesses")
    p.add_argument("--warm", metavar="PLAN", help="warm-start from a stored plan")
    p.add_argument("--json", action="store_true", help="print one JSON object on stdout")
    p.add_argument("--mcap", metavar="PATH", help="also write the plan as an MCAP for "
                                                  "Foxglove's 3D panel (README)")
    p.add_argument("--no-check", action="store_true", help="skip the physics check inside "
                   "planning (the plan says so; tracking it then needs --no-check too)")
    p.set_defaults(func=cmd_plan)

    f = sub.add_parser("friction-id", help="identify μ_s block–table by pull tests (§6.1)")
    f.add_argument("--mass", type=float, help="block mass [kg] (asked if not given)")
    f.add_argument("--reading", type=float, action="append",
                   help="a breakaway reading (repeat the flag for each pull; non-interactive)")
    f.add_argument("--unit", choices=("kg", "N"), default="kg", help="unit of the scale readings")
    f.add_argument("--note", help="operator note (asked if not given interactively)")
    f.add_argument("--out", default=str(REPO / "data" / "calibration" / "friction.yaml"))
    f.add_argument("--min-pulls", type=int, default=3)
    f.add_argument("--max-spread", type=float, default=0.10,
                   help="largest std of μ_s relative to the mean before asking for more pulls")
    f.add_argument("--rig", choices=("operator", "sim"), default="operator",
                   help="sim: pull the simulated block instead of asking for readings")
    f.add_argument("--sim-mu", type=float, default=0.13, help="true μ_s of the simulated table")
    f.add_argument("--pulls", type=int, default=5, help="pulls of the simulated test")
    f.add_argument("--seed", type=_seed, default=0)
    f.set_defaults(func=cmd_friction_id)

    s = sub.add_parser("sim", help="track a plan in pybullet, or run a planar task's own "
                                   "forward simulation (plans first if no --plan)",
                       description="Exit 0: the object came to rest (upright) inside the "
                                   "target window; 1: it did not (or the plan is not solved); "
                                   "2: bad input.")
    s.add_argument("protocol", help="protocol YAML, e.g. protocols/exp2.yaml")
    s.add_argument("--plan", metavar="PATH", help="plan file to track (default: plan now)")
    s.add_argument("--json", action="store_true", help="print one JSON object on stdout")
    s.add_argument("--gui", action="store_true", help="pybullet GUI, paced to real time")
    s.add_argument("--seed", type=_seed, default=0,
                   help="seed of the planner's initial guesses and of the sim's randomisation")
    s.add_argument("--no-restitution", action="store_true",
                   help="plan without Newton's restitution law (the ablation of §6.2)")
    s.add_argument("--out", metavar="DIR", help="write the plan, the time series, the figures "
                   "and report.html into DIR (lab report DIR rebuilds them)")
    s.add_argument("--no-check", action="store_true", help="track a plan whose physics "
                   "check failed or was skipped (and plan without the check)")
    s.set_defaults(func=cmd_sim)
    r = sub.add_parser("report", help="figures, statistics and an HTML report from run folders",
                       description="Reads only the MCAP files of each run folder; prints the "
                                   "path of the HTML report. Exit 2: bad input.")
    r.add_argument("run_dirs", nargs="+", metavar="RUN_DIR", help="data/runs/<UTC>-<protocol>/ "
                   "(or sweep folders data/sweeps/<UTC>-<protocol>-<mode>/, a `lab sim --out` "
                   "folder, or `lab mpc` recordings: *.mcap files or data/runs/mpc/)")
    r.add_argument("--out", metavar="DIR", help="output folder (default RUN_DIR/report/, or "
                                                "report-<UTC>/ next to the first of several)")
    r.set_defaults(func=cmd_report)
    c = sub.add_parser("recover", help="make the MCAP files of a crashed run readable by any "
                                       "MCAP tool (`lab report` does this by itself)",
                       description="Rewrites each truncated *.mcap of RUN_DIR as a complete, "
                                   "indexed MCAP with every record up to the last complete "
                                   "chunk; the original is kept as *.mcap.orig. Complete files "
                                   "are left alone. Exit 2: bad input.")
    c.add_argument("run_dirs", nargs="+", metavar="RUN_DIR", help="data/runs/<UTC>-<protocol>/")
    c.set_defaults(func=cmd_recover)

    m = sub.add_parser("mpc", help="NMPC (Algorithm 5.1) in closed loop with the pybullet "
                                   "world: re-solve on measured joint states, real-time "
                                   "semantics on a simulated clock",
                       description="Prints success, final_object_position, target, error_m, "
                                   "steps, solve_ms, deadline_misses, fallbacks, l2_torque, "
                                   "mode. Exit 0: task achieved; 1: not; 2: bad input.")
    m.add_argument("protocol", help="protocol YAML with an optional mpc: section")
    m.add_argument("--json", action="store_true", help="print one JSON object on stdout")
    m.add_argument("--seed", type=_seed, default=0, help="seed of the plan and the disturbance")
    m.add_argument("--mode", choices=("nmpc", "nmpc_pd", "open_loop_pd"),
                   help="override mpc.mode")
    m.add_argument("--disturb", choices=("none", "impulse", "displaced", "friction", "delay"),
                   help="override mpc.disturbance")
    m.add_argument("--latency-ms", type=_milliseconds, help="fixed solve latency (simulated clock) "
                                                    "instead of the measured wall time")
    m.add_argument("--plan", metavar="PATH", help="offline plan (default: plan or plan cache)")
    m.add_argument("--mcap", metavar="PATH", help="the run's log (default data/runs/mpc/...)")
    m.add_argument("--no-check", action="store_true", help="track a plan whose physics "
                   "check failed or was skipped (and plan without the check)")
    m.set_defaults(func=cmd_mpc)

    w = sub.add_parser("sweep", help="many plan + simulate runs on Dask: predicted error "
                                     "distribution, parameter grid, multi-start",
                       description="Rows stream into data/sweeps/<UTC>-<name>-<mode>/"
                                   "results.parquet; the same sweep again resumes it. Exit 1: "
                                   "some rows failed; 2: bad input.")
    w.add_argument("protocol", help="protocol YAML, e.g. protocols/exp2.yaml")
    w.add_argument("--mode", choices=("predict", "grid", "multistart"), required=True)
    w.add_argument("--samples", type=int, help="rows per point (predict 100, grid 1) or cold "
                                               "seeds (multistart 8)")
    w.add_argument("--vary", action="append", default=[], metavar="FIELD=LO:HI[:STEPS]",
                   help="predict: mu_s, mass, offset_x, offset_y, yaw_offset, force_noise "
                        "(uniform in LO..HI, or STEPS values); grid: displacement, mu_s, mass, "
                        "length, width, height (STEPS values each)")
    w.add_argument("--plan", metavar="PATH", help="predict with this plan file (default: the "
                                                  "protocol's plan from the plan cache)")
    w.add_argument("--scheduler", metavar="ADDRESS", help="an existing Dask scheduler, e.g. "
                                                          "tcp://host:8786 (default: LocalCluster)")
    w.add_argument("--workers", type=int, help="LocalCluster worker processes (default: cores)")
    w.add_argument("--resume", metavar="DIR", help="continue this sweep folder")
    w.add_argument("--sweeps-dir", metavar="DIR", help="where sweep folders go (data/sweeps)")
    w.add_argument("--json", action="store_true", help="print one JSON object on stdout")
    w.add_argument("--quiet", action="store_true", help="no progress bar")
    w.add_argument("--no-check", action="store_true", help="track a plan whose physics "
                   "check failed or was skipped (and plan without the check)")
    w.set_defaults(func=cmd_sweep)

    u = sub.add_parser("run", help="carry out a protocol's procedure on a rig (§6.1–6.2)")
    u.add_argument("protocol", help="protocol YAML, e.g. protocols/exp2.yaml")
    u.add_argument("--rig", choices=("sim", "hardware"), help="override the protocol's rig.kind")
    u.add_argument("--gui", action="store_true", help="show the simulated rig (needs a display)")
    u.add_argument("--quiet", action="store_true", help="no progress bars")
    u.add_argument("--predict", type=int, default=0, metavar="N",
                   help="before the repetitions, predict their final error from N simulated "
                        "rows (`lab sweep --mode predict`); 0: use such a sweep if one exists")
    u.add_argument("--no-check", action="store_true", help="track a plan whose physics "
                   "check failed or was skipped (and plan without the check)")
    u.set_defaults(func=cmd_run)
    return ap


def _warning(message, category, filename, lineno, file=None, line=None) -> None:
    _eprint(f"warning: {message}")


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    warnings.showwarning = _warning
    t0 = time.perf_counter()
    try:
        # every command stops on Ctrl-C, SIGTERM (a job scheduler's time limit) or SIGHUP with
        # its `finally`s run — files closed, a Dask cluster shut down; `lab run` and `lab mpc`
        # put their own e-stop handling inside
        with stop_signals.raising() as stopped:
            code = args.func(args)
    except PlanNotReproduced as exc:      # a well-formed plan that is not one to track
        _eprint(f"error: {exc}")
        return EXIT_FAILED
    except (ConfigError, PlanError) as exc:
        _eprint(f"error: {exc}")
        return EXIT_BAD_INPUT
    except KeyboardInterrupt:
        name, code = stop_signals.stopped_by(stopped)
        _eprint(f"stopped by {name}")
        return code
    _eprint(f"done in {time.perf_counter() - t0:.1f} s")
    return code

