"""Protocol files: one YAML file per experiment, validated before anything is built or moves.

Sections: ``name`` (also the run folder's name: letters, digits, ``.``, ``_``, ``-``),
``description``, ``seed``, ``robot`` (planners.config.RobotConfig), ``task`` (the config class
registered for ``task.type`` in planners.tasks), ``solver`` (planners.config.SolverConfig),
``controller``, ``sim``, ``rig``, ``mpc`` (lab.protocol.config), ``calibration`` and ``steps``
(lab.protocol.steps).  ``name``, ``robot``, ``task`` and ``solver`` are required — they define
the experiment and are never filled in silently; the others have defaults (the thesis's gains,
the simulated rig, data/calibration/friction.yaml, the whole procedure).  Every error names the
file, the field and what is allowed.  This module imports only the schema (no hardware,
physics or solver library); the checks that need the robot model or other files are in
lab.planning.preflight.
"""
from __future__ import annotations

import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from lab.protocol.config import ControllerConfig, MpcConfig, RigConfig, SimConfig, bus_groups
from lab.protocol.steps import Step, parse_steps
from planners.config import REPO, RobotConfig, SolverConfig
from planners.constants import WORKSPACE_M
from planners.schema import MAX_SEED, ConfigError, option, parse, to_dict
from planners.tasks import TASK_CONFIGS
from planners.textfile import load_yaml

SECTIONS = ("name", "description", "seed", "robot", "task", "solver", "controller", "sim", "rig",
            "calibration", "steps", "mpc")
REQUIRED = {"robot": "the arm: URDF, actuated and locked joints, tool, limits, start configuration",
            "task": "a mapping with at least 'type'",
            "solver": "Hessian mode, relaxation schedule, restarts"}
#: a protocol name is part of file and folder names: no separators, no dots first, short
NAME = re.compile(r"[A-Za-z0-9][A-Za-z0-9._-]{0,63}")
DEFAULT_CALIBRATION = "data/calibration/friction.yaml"


@dataclass(frozen=True)
class Protocol:
    name: str = option(doc="the experiment's name, also its run folder's: 1–64 letters, digits, "
                           "'.', '_' or '-', starting with a letter or digit")
    robot: RobotConfig | None          # None: the task brings its own model (OWN_ROBOT)
    task: Any
    solver: SolverConfig
    description: str = option("", doc="free text about the experiment")
    controller: ControllerConfig = field(default_factory=ControllerConfig)
    sim: SimConfig = field(default_factory=SimConfig)
    rig: RigConfig = field(default_factory=RigConfig)
    mpc: MpcConfig = field(default_factory=MpcConfig)
    calibration: str = option(DEFAULT_CALIBRATION,
                              doc="the friction calibration file (a relative path is relative "
                                  "to the repository)")
    steps: tuple[Step, ...] = ()
    seed: int = option(0, lo=0, hi=MAX_SEED, doc="seed of the run's random draws (the "
                                                 "repetitions' randomization, sweep samples)")
    path: Path | None = field(default=None, compare=False)

    def calibration_path(self) -> Path:
        """The friction calibration file (a relative path is relative to the repository)."""
        p = Path(self.calibration)
        return p if p.is_absolute() else REPO / p

    def to_dict(self) -> dict:
        return {"name": self.name, "description": self.description, "seed": self.seed,
                "robot": to_dict(self.robot) if self.robot else None, "task": to_dict(self.task),
                "solver": to_dict(self.solver), "controller": to_dict(self.controller),
                "sim": to_dict(self.sim), "rig": to_dict(self.rig), "mpc": to_dict(self.mpc),
                "calibration": self.calibration,
                "steps": [{s.name: to_dict(s.config)} for s in self.steps]}


def load(path: str | Path) -> Protocol:
    path = Path(path)
    return from_mapping(load_yaml(path, "protocol"), str(path), path)


def from_mapping(data: Any, src: str, path: Path | None = None) -> Protocol:
    if not isinstance(data, dict):
        raise ConfigError(src, "<top>", "a protocol is a mapping with sections "
                          + ", ".join(SECTIONS))
    unknown = [k for k in data if k not in SECTIONS]
    if unknown:
        raise ConfigError(src, str(unknown[0]), "unknown section; allowed: " + ", ".join(SECTIONS))
    name = data.get("name")
    if not isinstance(name, str) or not name.strip():
        raise ConfigError(src, "name", "missing: a short name for the experiment, e.g. exp2")
    if not NAME.fullmatch(name):
        raise ConfigError(src, "name", f"{name[:80]!r} cannot name a run folder: 1–64 letters, "
                          "digits, '.', '_' or '-', starting with a letter or digit")
    task_data = data.get("task")
    kind = task_data.get("type") if isinstance(task_data, dict) else None
    if isinstance(task_data, dict) and kind not in TASK_CONFIGS:
        raise ConfigError(src, "task.type", f"{kind!r} is not a known task; allowed: "
                          + ", ".join(TASK_CONFIGS))
    # a task that brings its own robot model (the planar examples) has no robot section
    own_robot = kind is not None and getattr(TASK_CONFIGS[kind], "OWN_ROBOT", False)
    for section, what in REQUIRED.items():
        if section == "robot" and own_robot:
            if "robot" in data:
                raise ConfigError(src, "robot", f"task type {kind!r} brings its own robot model "
                                  "(in the task section): remove the robot section")
            continue
        if not isinstance(data.get(section), dict):
            raise ConfigError(src, section, f"missing: a required section ({what})")
    desc = data.get("description", "")
    if not isinstance(desc, str):
        raise ConfigError(src, "description", "expected text")
    calibration = data.get("calibration", DEFAULT_CALIBRATION)
    if not isinstance(calibration, str) or not calibration or not calibration.isprintable():
        raise ConfigError(src, "calibration", "expected the path of a friction calibration file")
    seed = data.get("seed", 0)
    if isinstance(seed, bool) or not isinstance(seed, int) or not 0 <= seed <= MAX_SEED:
        raise ConfigError(src, "seed", f"expected a whole number from 0 to {MAX_SEED}, got "
                          f"{str(seed)[:40]!r}")
    proto = Protocol(
        name=name, description=desc,
        robot=None if own_robot else parse(RobotConfig, data["robot"], src, "robot"),
        task=parse(TASK_CONFIGS[kind], task_data, src, "task"),
        solver=parse(SolverConfig, data["solver"], src, "solver"),
        controller=parse(ControllerConfig, data.get("controller"), src, "controller"),
        sim=parse(SimConfig, data.get("sim"), src, "sim"),
        rig=parse(RigConfig, data.get("rig"), src, "rig"),
        mpc=parse(MpcConfig, data.get("mpc"), src, "mpc"), calibration=calibration,
        steps=parse_steps(data.get("steps"), src), seed=seed, path=path)
    check_sections(proto, src)
    return proto


def latency_problem(latency_ms: float, horizon_s: float) -> str | None:
    """Why a fixed NMPC solve latency cannot be run (None: it can): an answer that arrives
    after the task's horizon is never applied — the run would be the offline plan, reported
    as NMPC."""
    if latency_ms / 1e3 >= horizon_s:
        return (f"{latency_ms:g} ms: every solve's answer would arrive after the task's "
                f"horizon ({horizon_s:g} s) and never apply; allowed: below "
                f"{horizon_s * 1e3:g} ms")
    return None


def _target_on_table(task, src: str) -> None:
    """The requested object position within ±WORKSPACE_M too (its start is, by the schema):
    the target is the start moved by ``displacement``, so |start| + displacement bounds it."""
    for name in ("block", "ball"):
        obj = getattr(task, name, None)
        if obj is None or not hasattr(task, "displacement"):
            continue
        far = max(abs(x) for x in obj.start) + task.displacement
        if far > WORKSPACE_M:
            raise ConfigError(src, "task.displacement", f"{task.displacement:g} m from "
                              f"task.{name}.start {list(obj.start)} may put the target "
                              f"{far:g} m from the robot's base: allowed within ±{WORKSPACE_M:g} "
                              "m on both axes (the table)")


def _per_joint(values, n: int, src: str, where: str, what: str, one_for_all: bool = False):
    if len(values) == n or (one_for_all and len(values) == 1):
        return
    allowed = f"one {what} per actuated joint ({n})" + (" or one for all" if one_for_all else "")
    raise ConfigError(src, where, f"needs {allowed}, got {len(values)}")


def _largest(limit) -> float:
    """A limit given as one number or one per joint, as its largest value."""
    return max(limit) if isinstance(limit, (tuple, list)) else float(limit)


def check_sections(proto: Protocol, src: str) -> None:
    """The rules that join sections, each stated once (a section's own rules are its
    ``validate``; those that need the robot model or another file are in lab.planning.preflight)."""
    mpc = proto.mpc
    if mpc.latency == "fixed" and (late := latency_problem(mpc.fixed_latency_ms,
                                                           proto.task.horizon)):
        raise ConfigError(src, "mpc.fixed_latency_ms", late)
    _target_on_table(proto.task, src)
    if proto.robot is None:           # a task with its own (planar) model: no arm, no rig
        return
    robot, ctrl, rig, n = proto.robot, proto.controller, proto.rig, len(proto.robot.actuated_joints)
    if getattr(proto.task, "torque_weights", None) is not None:
        _per_joint(proto.task.torque_weights, n, src, "task.torque_weights", "weight")
    _per_joint(ctrl.kp, n, src, "controller.kp", "gain")
    _per_joint(rig.drive_ids, n, src, "rig.drive_ids", "CAN id")
    if len(set(rig.drive_ids)) != len(rig.drive_ids):
        raise ConfigError(src, "rig.drive_ids", "CAN ids must be distinct")
    _check_buses(rig, robot.actuated_joints, ctrl.rate_hz, src)
    ratio = proto.sim.physics_rate_hz / ctrl.rate_hz
    if abs(ratio - round(ratio)) > 1e-6 or round(ratio) < 1:
        raise ConfigError(src, "sim.physics_rate_hz", f"{proto.sim.physics_rate_hz} Hz must be a "
                          f"whole multiple of controller.rate_hz ({ctrl.rate_hz} Hz)")
    if max(ctrl.kd) > rig.kd_max or max(ctrl.kp) > rig.kp_max:
        raise ConfigError(src, "controller", f"gains exceed the drives' MIT ranges (Kp ≤ "
                          f"{rig.kp_max}, Kd ≤ {rig.kd_max}: see rig.kp_max, rig.kd_max)")
    for limit, rng, unit in (("torque_limit", "t_range", "N·m"),
                             ("velocity_limit", "v_range", "rad/s")):
        value = getattr(robot, limit)
        if value is not None and _largest(value) > getattr(rig, rng):
            raise ConfigError(src, f"robot.{limit}", f"{_largest(value):g} {unit} is beyond what "
                              f"the drives encode (rig.{rng} = ±{getattr(rig, rng):g} {unit})")
    for i, step in enumerate(proto.steps):
        limits = getattr(step.config, "max_tracking_error_rad", None)
        if limits is not None:
            _per_joint(limits, n, src, f"steps[{i}].{step.name}.max_tracking_error_rad",
                       "limit", one_for_all=True)


#: bytes of an MIT-mode command frame (drivers.mit_protocol.COMMAND_LENGTH)
COMMAND_BYTES = 8


def _check_buses(rig: RigConfig, joints: tuple[str, ...], rate_hz: float, src: str) -> None:
    """Every actuated joint's drive on exactly one channel, channels distinct, and each
    channel's wire time per control period within drivers.can_timing.MAX_LOAD (one command
    and one reply per drive and cycle, worst-case bit stuffing)."""
    from drivers.can_timing import MAX_LOAD, bus_load, cycle_bits   # pure math, lazy: python-can
    groups = bus_groups(rig, joints)
    where: dict[str, int] = {}
    channels: dict[str, int] = {}
    for i, g in enumerate(groups):
        if g.channel in channels:
            raise ConfigError(src, f"rig.buses[{i}].channel", f"{g.channel!r} is already "
                              f"rig.buses[{channels[g.channel]}]: one entry per channel")
        channels[g.channel] = i
        for name in g.drives:
            if name not in joints:
                raise ConfigError(src, f"rig.buses[{i}].drives", f"{name[:40]!r} is not an "
                                  "actuated joint; allowed: " + ", ".join(joints))
            if name in where:
                raise ConfigError(src, f"rig.buses[{i}].drives", f"joint {name!r} is already on "
                                  f"rig.buses[{where[name]}] ({groups[where[name]].channel}): "
                                  "each drive is on exactly one channel")
            where[name] = i
    missing = [j for j in joints if j not in where]
    if missing:
        raise ConfigError(src, "rig.buses", f"joint {missing[0]!r} is on no channel: every "
                          "actuated joint's drive is on one of rig.buses")
    for i, g in enumerate(groups):
        n = len(g.drives)
        load = bus_load(n, rate_hz, g.bitrate, COMMAND_BYTES, g.reply_bytes, "worst")
        if load <= MAX_LOAD:
            continue
        per_drive = cycle_bits(1, COMMAND_BYTES, g.reply_bytes, "worst")
        fit = int(MAX_LOAD * g.bitrate / (per_drive * rate_hz))
        split = (f"split the drives over more channels ({fit} per channel at most at this "
                 "rate)" if fit >= 1 else "no drive fits one channel at this rate")
        raise ConfigError(src, f"rig.buses[{i}]", f"{g.channel}: {load:.2f} of the wire at "
                          f"{rate_hz:g} Hz ({n} drives × ({COMMAND_BYTES}-byte command + "
                          f"{g.reply_bytes}-byte reply), {n * per_drive} bits per cycle with "
                          f"worst-case bit stuffing at {g.bitrate / 1e6:g} Mbit/s) is above "
                          f"{MAX_LOAD:g} (drivers.can_timing.MAX_LOAD). Ways out: {split}; "
                          f"lower controller.rate_hz to {MAX_LOAD * g.bitrate / (n * per_drive):.0f}"
                          " Hz or less; or CAN FD (a faster data phase), if the drives have it")
