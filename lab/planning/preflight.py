"""Validation before anything: every file a command will use, checked in one pass.

`lab plan`, `lab sim` and `lab run` call these before a run folder exists, a rig starts or a
solver runs.  lab.protocol.protocol checks the protocol on its own (schema and the rules between its
sections); here are the checks that need another file or the robot model: the URDF with the
protocol's joints and start configuration, the friction calibration against the task's
ranges, and a plan against the protocol (lab.planning.plan_check.accept: its robot, limits,
horizon and problem).  Every error is a ConfigError or PlanError naming the file and the field
(exit 2).
"""
from __future__ import annotations

import dataclasses
from pathlib import Path

from calibration import friction
from lab.protocol.protocol import Protocol, load as load_protocol
from planners.plan import Plan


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


def plan(path: str | Path, proto: Protocol, model=None, no_check: bool = False,
         problem=None) -> Plan:
    """A solved plan file the protocol may track: verified against the protocol's problem and
    its physics check passed (``no_check``: the operator tracks it anyway) —
    lab.planning.plan_check.accept, the one gate; ``problem``: the command's, if it has one."""
    from lab.planning.plan_check import accept
    return accept(path, proto, problem=problem, model=model, source=str(path),
                  no_check=no_check)


def warm_plan(path: str | Path, proto: Protocol, problem=None) -> Plan:
    """A plan to warm-start the protocol's NLP from (`lab plan --warm`): one that passes the
    same gate (lab.planning.plan_check.accept) but for the physics check, which the new plan
    gets for itself; parameters it may differ in: plan_check.WARM_PLAN."""
    from lab.planning.plan_check import WARM_PLAN, accept
    return accept(path, proto, problem=problem, source=str(path), warm=True, allow=WARM_PLAN)


def for_run(proto: Protocol):
    """Everything `lab run` reads, checked: the robot model (returned), and the calibration if
    the procedure has the friction step."""
    model = robot_model(proto)
    if any(s.name == "friction" for s in proto.steps):
        calibrated_task(proto)
    return model
