"""`lab sim`: track a plan (given, or planned now) in pybullet — or, for a planar task, run its
own forward simulation — and report what became of the object."""
from __future__ import annotations

import os
from contextlib import contextmanager
from pathlib import Path

from lab.cli.args import (EXIT_BAD_INPUT, EXIT_FAILED, _eprint, _json, _out_dir, _out_path,
                          _Progress)
from lab.cli.live import serving
from lab.system.stdio import stdout_to_stderr
from planners.schema import ConfigError


def cmd_sim(args) -> int:
    """Track a plan (given, or planned now) in pybullet — or, for a planar task, run its own
    forward simulation — and report what became of the object."""
    from lab.planning import preflight
    from lab.sim.objects import lab_task

    proto = preflight.protocol(args.protocol)
    entry = lab_task(proto.task.type, str(args.protocol))
    if args.out:
        _out_dir(Path(args.out), "sim", "--out", depth=1)   # its files regular, or new
    for flag, given in (("--mcap", args.mcap), ("--live", args.live is not None)):
        if given and entry.forward_sim is not None:
            raise ConfigError("lab sim", flag, f"{proto.task.type!r} runs its own forward "
                              f"simulation, which records nothing: {flag} is for the pybullet "
                              "tasks")
    if args.mcap:
        _out_path(Path(args.mcap), "sim", "--mcap")
    with serving(args, "sim"):
        return _sim(args, proto, entry)


def _sim(args, proto, entry) -> int:
    from lab.planning import experiment, preflight
    from lab.sim import sim

    model = preflight.for_plan(proto)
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
            # the ablation (§6.2) plans without the check: this simulation is its check, and
            # the thesis's point is that such a plan does not reproduce
            plan = experiment.plan_protocol(proto, seed=args.seed,
                                            restitution=False if off else None, on_step=bar,
                                            check=not (args.no_check or off))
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
        with stdout_to_stderr(), _recorder(args) as rec:   # pybullet's C code may print to fd 1
            out = sim.simulate(plan, proto.robot, proto.task, proto.controller, proto.sim,
                               seed=args.seed, gui=args.gui, source=source, robot_model=model,
                               recorder=rec)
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


@contextmanager
def _recorder(args):
    """The simulation's MCAP (--mcap); with --live and no --mcap, a recording to the null
    device, so that the live view gets what a file would; neither: None."""
    if not (args.mcap or args.live is not None):
        yield None
        return
    from lab.logs.recorder import Recorder
    with Recorder(args.mcap or os.devnull, time_ns=lambda: 0, profile="cio-lab sim",
                  compression="zstd" if args.mcap else "none") as rec:
        yield rec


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
