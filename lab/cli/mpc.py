"""`lab mpc`: Algorithm 5.1 in closed loop with the pybullet world (lab.mpc), one log per run."""
from __future__ import annotations

from datetime import datetime, timezone
from pathlib import Path

from lab.cli.args import EXIT_FAILED, _eprint, _json, _out_path
from lab.cli.live import serving
from lab.system import stop_signals
from lab.system.stdio import stdout_to_stderr
from planners.constants import REPO
from planners.schema import ConfigError


def cmd_mpc(args) -> int:
    """Algorithm 5.1 in closed loop with the pybullet world (lab.mpc.mpc): one JSON object."""
    from dataclasses import replace as _replace

    from lab.planning import preflight
    from lab.protocol.config import MpcConfig
    from lab.protocol.protocol import latency_problem
    from lab.sim.objects import lab_task
    from planners.schema import check_field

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
    if args.latency_ms is not None:       # the protocol field's bound, and the horizon's
        ms = check_field(MpcConfig, "fixed_latency_ms", args.latency_ms, "lab mpc",
                         "--latency-ms")
        late = latency_problem(ms, proto.task.horizon)
        if late:
            raise ConfigError("lab mpc", "--latency-ms", late)
        cfg = _replace(cfg, latency="fixed", fixed_latency_ms=ms)
    proto = _replace(proto, mpc=cfg)
    mcap = Path(args.mcap) if args.mcap else (
        REPO / "data" / "runs" / "mpc" / f"{datetime.now(timezone.utc):%Y%m%dT%H%M%SZ}-"
        f"{proto.name}-{cfg.mode}-{cfg.disturbance}-s{args.seed}.mcap")
    _out_path(mcap, "mpc", "--mcap")
    with serving(args, "mpc"):
        return _mpc(args, proto, cfg, mcap)


def _mpc(args, proto, cfg, mcap: Path) -> int:
    from lab.mpc import mpc as lab_mpc
    from lab.planning import plan_cache, plan_check, preflight
    from planners.planning import PlanningProblem

    preflight.for_plan(proto)                    # what `lab run` checks too, before any compile
    problem = PlanningProblem(proto.robot, proto.task, proto.solver, source=str(proto.path))
    if args.plan:
        plan = preflight.plan(args.plan, proto, problem.robot, args.no_check, problem=problem)
    else:
        def new_plan():
            _eprint(f"planning {proto.name} (offline, CIO_1) …")
            return plan_check.plan(problem, proto, seed=args.seed, check=not args.no_check,
                                   robot_model=problem.robot)

        key = plan_cache.key(proto.robot, proto.task, proto.solver, args.seed)
        plan, _ = plan_cache.solved(proto.name, key, new_plan,
                                    check=plan_check.gate(proto, problem=problem))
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
