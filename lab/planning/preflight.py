"""Validation before anything: every file a command will use, checked in one pass.

`lab plan`, `lab sim` and `lab run` call these before a run folder exists, a rig starts or a
solver runs.  lab.protocol.protocol checks the protocol on its own (schema and the rules between its
sections); here are the checks that need another file or the robot model: the URDF with the
protocol's joints and start configuration, the friction calibration against the task's
ranges, and a plan against the protocol's robot, limits and horizon.  Every error is a
ConfigError or PlanError naming the file and the field (exit 2).
"""
from __future__ import annotations

import dataclasses
from pathlib import Path

from calibration import friction
from lab.protocol.protocol import Protocol, load as load_protocol
from planners import plan as plan_file
from planners.plan import Plan, PlanError


def protocol(path: str | Path, rig_kind: str | None = None) -> Protocol:
    """The protocol, with ``rig_kind`` (``lab run --rig``) in place of its rig.kind."""
    proto = load_protocol(path)
    if rig_kind:
        proto = dataclasses.replace(proto, rig=dataclasses.replace(proto.rig, kind=rig_kind))
    return proto


def robot_model(proto: Protocol):
    """The RobotModel of the protocol's ``robot`` (URDF, joints, q_start inside the limits)."""
    from planners.problem import build_robot
    from planners.schema import ConfigError
    model = build_robot(proto.robot, str(proto.path))
    # the limits may come from the URDF (not written in the protocol): the drives must still
    # be able to encode them, or a saturated MIT field would silently cap the torque
    for limit, values, rng, unit in (("torque_limit", model.tau_max, "t_range", "N·m"),
                                     ("velocity_limit", model.v_max, "v_range", "rad/s")):
        top = float(max(values))
        if top > getattr(proto.rig, rng):
            raise ConfigError(str(proto.path), f"robot.{limit}", f"{top:g} {unit} (from the URDF "
                              f"unless the protocol sets it) is beyond what the drives encode "
                              f"(rig.{rng} = ±{getattr(proto.rig, rng):g} {unit}): ask for less "
                              f"or widen rig.{rng}")
    return model


def calibrated_task(proto: Protocol):
    """(calibration, task with the calibrated block) — the calibration file must exist, parse
    and lie inside the task's ranges."""
    path = proto.calibration_path()
    cal = friction.load(path)
    return cal, friction.calibrated_task(proto.task, cal, str(path))


def plan(path: str | Path, proto: Protocol, model=None, no_check: bool = False) -> Plan:
    """A solved plan file that fits the protocol (see lab.sim.sim.check_plan) and passed its
    physics check (lab.planning.plan_check; ``no_check``: the operator tracks it anyway)."""
    from lab.planning.plan_check import require_reproduced
    from lab.sim.sim import check_plan
    p = plan_file.load(path)
    if not p.converged:
        raise PlanError(str(path), "status", f"plan is {p.status!r}, not 'solved': it must not "
                        "be run")
    if proto.robot is None:                # a task with its own model: same task and horizon
        _same_task(p, proto, str(path))
    else:
        check_plan(p, proto.robot, proto.task, str(path), model)
    require_reproduced(p, str(path), no_check)
    return p


def _same_task(p: Plan, proto: Protocol, src: str) -> None:
    from lab.sim.sim import check_task_type
    check_task_type(p, proto.task, src, required=True)
    if abs(p.horizon - proto.task.horizon * p.time_scale) > 1e-6 * max(1.0, proto.task.horizon):
        raise PlanError(src, "arrays.t", f"plan lasts {p.horizon:g} s, the protocol's "
                        f"task.horizon is {proto.task.horizon:g} s")


def warm_plan(path: str | Path, proto: Protocol) -> Plan:
    """A plan to warm-start the protocol's NLP from: same joints, same number of stages."""
    p = plan_file.load(path)
    if proto.robot is None:
        _same_task(p, proto, str(path))
    elif tuple(p.joint_names) != tuple(proto.robot.actuated_joints):
        raise PlanError(str(path), "joint_names", f"plan is for joints {list(p.joint_names)}, "
                        f"the protocol's robot has {list(proto.robot.actuated_joints)}")
    if p.N != proto.task.stages:
        raise PlanError(str(path), "arrays.t", f"plan has {p.N} stages, the protocol's "
                        f"task.stages is {proto.task.stages}")
    return p


def for_run(proto: Protocol):
    """Everything `lab run` reads, checked: the robot model (returned), and the calibration if
    the procedure has the friction step."""
    model = robot_model(proto)
    if any(s.name == "friction" for s in proto.steps):
        calibrated_task(proto)
    return model
