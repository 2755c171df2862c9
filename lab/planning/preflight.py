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

import numpy as np

from calibration import friction
from lab.protocol.protocol import Protocol, load as load_protocol
from planners.plan import Plan, PlanError


def protocol(path: str | Path, rig_kind: str | None = None,
             reality: str | None = None) -> Protocol:
    """The protocol, with ``rig_kind`` (``lab run --rig``) in place of its rig.kind and
    ``reality`` (``--reality``) in place of its sim.reality; the reality file checked too
    (lab.sim.reality)."""
    from lab.sim.reality import with_override
    proto = load_protocol(path)
    if rig_kind:
        proto = dataclasses.replace(proto, rig=dataclasses.replace(proto.rig, kind=rig_kind))
    proto = with_override(proto, reality)
    if proto.sim.reality and proto.rig.kind != "sim":
        from planners.schema import ConfigError
        raise ConfigError(str(reality or proto.path), "sim.reality" if reality is None
                          else "--reality", f"a reality is played by the simulated rig only; "
                          f"the {proto.rig.kind} rig has its own world: drop it or use --rig sim")
    return proto


def robot_model(proto: Protocol):
    """The RobotModel of the protocol's ``robot`` (URDF, joints, q_start and locked joints
    inside the limits), which the rig's drives can command and whose tool reaches the object."""
    from planners.problem import build_robot
    model = build_robot(proto.robot, str(proto.path))
    _drive_ranges(proto, model)
    _object_in_reach(proto, model)
    return model


def _drive_ranges(proto: Protocol, model) -> None:
    """The limits may come from the URDF (not written in the protocol): the drives must still
    be able to encode them — a saturated MIT field would silently cap the torque, and a joint
    range beyond rig.p_range stops the rig at start.  Then the rig's own bus configuration
    (lab.rig.buses.bus_config: what `lab run` builds at rig start), so that nothing it refuses
    gets past validation."""
    from planners.schema import ConfigError
    src, rig = str(proto.path), proto.rig
    top_q = np.maximum(np.abs(model.q_lower), np.abs(model.q_upper))
    j = int(np.argmax(top_q))
    if top_q[j] > rig.p_range:
        raise ConfigError(src, "rig.p_range", f"±{rig.p_range:g} rad does not cover joint "
                          f"{model.joint_names[j]}'s range {model.q_lower[j]:.4g} … "
                          f"{model.q_upper[j]:.4g} rad (the URDF's unless robot.q_min/q_max "
                          f"narrow it): widen rig.p_range to ≥ {top_q[j]:.4g} or narrow the "
                          "joint's range")
    for limit, values, rng, unit in (("torque_limit", model.tau_max, "t_range", "N·m"),
                                     ("velocity_limit", model.v_max, "v_range", "rad/s")):
        top = float(max(values))
        if top > getattr(rig, rng):
            raise ConfigError(src, f"robot.{limit}", f"{top:g} {unit} (from the URDF "
                              f"unless the protocol sets it) is beyond what the drives encode "
                              f"(rig.{rng} = ±{getattr(rig, rng):g} {unit}): ask for less "
                              f"or widen rig.{rng}")
    from lab.rig.buses import bus_config
    try:
        bus_config(model, rig, proto.controller.rate_hz, rig.can_interface)
    except ValueError as exc:          # drivers' ConfigError and ProtocolError are ValueErrors
        raise ConfigError(src, "rig", f"the drives cannot be configured: {exc}") from None


def arm_reach(model) -> float:
    """An upper bound on the tool point's distance from the base origin over every
    configuration [m]: the lengths of the kinematic chain from the base to the tool frame
    (each joint's offset from its parent, the tool's from its joint, a prismatic joint's
    travel)."""
    pm = model.pin_model
    frame = pm.frames[pm.getFrameId(model.tool_frame)]
    reach = float(np.linalg.norm(frame.placement.translation))
    j = frame.parentJoint
    while j > 0:
        reach += float(np.linalg.norm(pm.jointPlacements[j].translation))
        joint = pm.joints[j]
        if joint.shortname().startswith("JointModelP"):
            reach += float(max(abs(pm.lowerPositionLimit[joint.idx_q]),
                               abs(pm.upperPositionLimit[joint.idx_q])))
        j = pm.parents[j]
    return reach


def _object_in_reach(proto: Protocol, model) -> None:
    """The object's start within the arm's reach: the tool must touch it to push it (a block
    on the far side of the table would build and compile an NLP that cannot be solved)."""
    from planners.schema import ConfigError
    task = proto.task
    for name in ("block", "ball"):
        obj = getattr(task, name, None)
        if obj is None or not hasattr(obj, "start"):
            continue
        size = getattr(obj, "size", None)
        half = (float(np.hypot(size[0], size[1])) / 2 if size is not None
                else float(getattr(obj, "radius", 0.0)))
        reach = arm_reach(model) + proto.robot.tool_radius
        distance = float(np.hypot(*obj.start))
        if distance - half > reach:
            raise ConfigError(str(proto.path), f"task.{name}.start", f"{list(obj.start)} is "
                              f"{distance:.3g} m from the arm's base: its nearest side "
                              f"({distance - half:.3g} m) is beyond the tool's reach "
                              f"({reach:.3g} m, the URDF's kinematic chain and the tool radius)")


def calibrated_task(proto: Protocol):
    """(calibration, task with the calibrated block, restitution and drives) — the calibration
    file must exist, parse and lie inside the task's ranges, its per-joint lists one value per
    actuated joint of the protocol's robot."""
    path = proto.calibration_path()
    cal = friction.load(path)
    n_joints = len(proto.robot.actuated_joints) if proto.robot is not None else None
    return cal, friction.calibrated_task(proto.task, cal, str(path), n_joints)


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
    from planners import plan as plan_file
    src = str(path)
    p = plan_file.load(path)              # the file's own structure first: cheaper than verify
    have = sorted(k for k in ("lam_x", "lam_g") if k in p.warm_start)
    if len(have) == 1:
        raise PlanError(src, f"warm_start.{have[0]}", "the multipliers come in pairs: lam_x "
                        "and lam_g, or neither")
    order = p.solver.get("variable_order")
    if order is not None and not (isinstance(order, list) and all(isinstance(b, str)
                                                                  for b in order)):
        raise PlanError(src, "solver.variable_order", "expected a list of block names")
    return accept(p, proto, problem=problem, source=src, warm=True, allow=WARM_PLAN)


def warm_fits(problem, warm: Plan, path: str | Path) -> None:
    """The warm plan against the built NLP (its stage vectors: planners.problem
    stages_from_plan), before any solve."""
    try:
        problem.stages_from_plan(warm)
    except ValueError as exc:
        raise PlanError(str(path), "arrays", str(exc)) from None


def for_plan(proto: Protocol):
    """Everything a plan of the protocol depends on beyond the protocol file, checked before
    any NLP is built or compiled: the robot model (returned; None for a task with its own
    model) with the drives' ranges and the object's reach.  `lab plan`, `lab sim`, `lab mpc`,
    `lab sweep` and (through :func:`for_run`) `lab run` all call this one."""
    return robot_model(proto) if proto.robot is not None else None


def for_run(proto: Protocol):
    """Everything `lab run` reads, checked: :func:`for_plan` (the robot model, returned), and
    the calibration if the procedure has the friction step."""
    model = for_plan(proto)
    if any(s.name == "friction" for s in proto.steps):
        calibrated_task(proto)
    return model
