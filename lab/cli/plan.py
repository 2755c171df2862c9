"""`lab plan`: solve the contact-implicit plan of a protocol (with the task's physics check
inside planning), save it, optionally as an MCAP for Foxglove's 3D panel."""
from __future__ import annotations

from datetime import datetime, timezone
from pathlib import Path

from lab.cli.args import EXIT_FAILED, _eprint, _json, _out_path, _Progress
from planners.constants import REPO
from planners.schema import ConfigError


def default_plan_path(name: str) -> Path:
    stamp = datetime.now(timezone.utc).strftime("%Y%m%dT%H%M%SZ")
    return REPO / "data" / "plans" / f"{name}-{stamp}.plan.json"


def cmd_plan(args) -> int:
    from lab.planning import plan_check, preflight
    from planners import plan as plan_file
    from planners.planning import PlanningProblem

    proto = preflight.protocol(args.protocol)
    out = _out_path(Path(args.out) if args.out else default_plan_path(proto.name), "plan",
                    "--out")
    if args.mcap:
        _out_path(Path(args.mcap), "plan", "--mcap")     # before the solve, not after
        from lab.sim.objects import lab_task
        if lab_task(proto.task.type, str(args.protocol)).sim_object is None:
            raise ConfigError("lab plan", "--mcap", f"the 3D replay draws the arm tasks; "
                              f"{proto.task.type!r} is planar (its frames: lab report)")
    preflight.for_plan(proto)            # what `lab run` checks too, before any compile
    warm = preflight.warm_plan(args.warm, proto) if args.warm else None
    _eprint(f"building the NLP for {proto.name} …")
    problem = PlanningProblem(proto.robot, proto.task, proto.solver, source=str(args.protocol))
    if warm is not None:
        preflight.warm_fits(problem, warm, args.warm)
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
        print(f"  plan: {out}" + ("  (NOT usable: it will not be run)" if not plan.usable else
                                  "" if plan.reproduced else
                                  "  (not checked: tracking it needs --no-check)"))
        if args.mcap:
            print(f"  3D replay: {summary['mcap_path']}")
    return 0 if plan.usable else EXIT_FAILED
