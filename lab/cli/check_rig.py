"""`lab check-rig`: the bring-up check before a day's experiments (lab.rig.bringup): every drive
read with zero gains and zero torque (nothing moves), every bus's load, the F/T stream, the
URDF's limits against the drives; exit 0 ready, 1 not ready (what and why), 2 bad input."""
from __future__ import annotations

import json

from lab.cli.args import EXIT_FAILED, _eprint


def cmd_check_rig(args) -> int:
    from lab.planning import preflight
    from lab.protocol.config import bus_groups
    from lab.rig import bringup
    from lab.rig.kinds import open_rig
    from lab.sim.objects import lab_task

    proto = preflight.protocol(args.protocol, args.rig)   # every field checked before anything
    if proto.robot is None:
        from planners.schema import ConfigError
        raise ConfigError(str(args.protocol), "robot", "the task brings its own planar model: "
                          "there is no arm and no rig to check")
    model = preflight.for_plan(proto)
    groups = bus_groups(proto.rig, model.joint_names)
    task = preflight.calibrated_task(proto)[1] if lab_task(proto.task.type,
                                                        str(args.protocol)).procedure else proto.task
    _eprint(f"checking the {proto.rig.kind} rig of {proto.name} (nothing moves) …")
    rig = open_rig(proto, model, task)
    try:
        report = bringup.check(rig, proto, model, groups, reads=args.reads)
    finally:
        rig.close()
    if args.json:
        print(json.dumps(report.document(), default=float))
    else:
        print(_table(report))
    return 0 if report.ready else EXIT_FAILED


def _table(r) -> str:
    lines = [f"{r.rig} rig at {r.rate_hz:g} Hz: {'READY' if r.ready else 'NOT READY'}", "",
             f"{'drive':<6} {'id':>3} {'bus':<6} {'position':>10} {'temp':>7} {'error':>5} "
             f"{'latency p50/max':>17} {'answered':>9}"]
    for d in r.drives:
        pos = "—" if d.position_rad is None else f"{d.position_rad:.4f}"
        temp = "—" if d.temperature_c is None else f"{d.temperature_c:.1f} °C"
        err = "—" if d.error_code is None else str(d.error_code)
        lat = (f"{d.latency_ms['p50']:.3f}/{d.latency_ms['max']:.3f} ms" if d.latency_ms
               else "—")
        lines.append(f"{d.name:<6} {d.can_id:>3} {d.bus:<6} {pos:>10} {temp:>7} {err:>5} "
                     f"{lat:>17} {d.answered:>4}/{d.reads}")
    lines += ["", f"{'bus':<6} {'bitrate':>9} {'load':>6}  drives"]
    for b in r.buses:
        lines.append(f"{b.channel:<6} {b.bitrate / 1e6:>6g} M {b.load:>6.0%}  "
                     f"{', '.join(b.drives)}  (limit {b.max_load:.0%})")
    ft = r.ft
    rate = "—" if ft["rate_hz"] is None else f"{ft['rate_hz']:.0f} Hz"
    age = "—" if ft["age_s"] is None else f"{ft['age_s'] * 1e3:.1f} ms"
    bias = ("—" if ft["bias"] is None else
            "F " + " ".join(f"{v:+.2f}" for v in ft["bias"]["force_N"]) + " N")
    lines += ["", f"F/T: {ft['samples']} samples, {rate}, newest {age} old, unloaded {bias}, "
                  f"{ft['lost']} lost"]
    bad = [x for x in r.limits if not x.ok]
    lines.append(f"limits: {len(r.limits) - len(bad)}/{len(r.limits)} of the robot's joint, "
                 "velocity and effort limits within what the drives encode")
    if r.problems:
        lines += ["", "not ready:"] + [f"  - {p}" for p in r.problems]
    return "\n".join(lines)
