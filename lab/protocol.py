"""Protocol files: one YAML file per experiment, validated before anything is built or moves.

Sections so far: ``name``, ``description``, ``robot`` (planners.problem.RobotConfig), ``task``
(the config class registered for ``task.type`` in planners.tasks), ``solver``
(planners.problem.SolverConfig), ``controller`` (lab.controller.ControllerConfig) and ``sim``
(lab.sim.SimConfig); the last two are optional.  Every error names the file, the field and
what is allowed.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml

from lab.controller import ControllerConfig
from lab.procedure import Step, parse_steps
from lab.rig import RigConfig
from lab.sim import SimConfig
from planners.problem import RobotConfig, SolverConfig
from planners.schema import ConfigError, parse, to_dict
from planners.tasks import TASKS

SECTIONS = ("name", "description", "seed", "robot", "task", "solver", "controller", "sim", "rig",
            "calibration", "steps")
DEFAULT_CALIBRATION = "data/calibration/friction.yaml"


@dataclass(frozen=True)
class Protocol:
    name: str
    robot: RobotConfig
    task: Any
    solver: SolverConfig
    description: str = ""
    controller: ControllerConfig = field(default_factory=ControllerConfig)
    sim: SimConfig = field(default_factory=SimConfig)
    rig: RigConfig = field(default_factory=RigConfig)
    calibration: str = DEFAULT_CALIBRATION
    steps: tuple[Step, ...] = ()
    seed: int = 0
    path: Path | None = field(default=None, compare=False)

    def to_dict(self) -> dict:
        return {"name": self.name, "description": self.description, "seed": self.seed,
                "robot": to_dict(self.robot), "task": to_dict(self.task),
                "solver": to_dict(self.solver), "controller": to_dict(self.controller),
                "sim": to_dict(self.sim), "rig": to_dict(self.rig),
                "calibration": self.calibration,
                "steps": [{s.name: to_dict(s.config)} for s in self.steps]}


def load(path: str | Path) -> Protocol:
    path = Path(path)
    src = str(path)
    if not path.is_file():
        raise ConfigError(src, "<file>", "no such protocol file")
    try:
        data = yaml.safe_load(path.read_text())
    except yaml.YAMLError as exc:
        raise ConfigError(src, "<file>", f"not valid YAML: {exc}") from None
    return from_mapping(data, src, path)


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
    task_data = data.get("task")
    if not isinstance(task_data, dict):
        raise ConfigError(src, "task", "missing: a mapping with at least 'type'")
    kind = task_data.get("type")
    if kind not in TASKS:
        raise ConfigError(src, "task.type", f"{kind!r} is not a known task; allowed: "
                          + ", ".join(TASKS))
    task = parse(TASKS[kind][0], task_data, src, "task")
    robot = parse(RobotConfig, data.get("robot"), src, "robot")
    if len(task.torque_weights) != len(robot.actuated_joints):
        raise ConfigError(src, "task.torque_weights",
                          f"needs one weight per actuated joint ({len(robot.actuated_joints)})")
    solver = parse(SolverConfig, data.get("solver"), src, "solver")
    controller = parse(ControllerConfig, data.get("controller"), src, "controller")
    if len(controller.kp) != len(robot.actuated_joints):
        raise ConfigError(src, "controller.kp", f"needs one gain per actuated joint "
                          f"({len(robot.actuated_joints)}), got {len(controller.kp)}")
    sim = parse(SimConfig, data.get("sim"), src, "sim")
    ratio = sim.physics_rate_hz / controller.rate_hz
    if abs(ratio - round(ratio)) > 1e-6 or round(ratio) < 1:
        raise ConfigError(src, "sim.physics_rate_hz", f"{sim.physics_rate_hz} Hz must be a whole "
                          f"multiple of controller.rate_hz ({controller.rate_hz} Hz)")
    desc = data.get("description", "")
    if not isinstance(desc, str):
        raise ConfigError(src, "description", "expected text")
    rig = parse(RigConfig, data.get("rig"), src, "rig")
    if len(rig.drive_ids) != len(robot.actuated_joints):
        raise ConfigError(src, "rig.drive_ids", f"needs one CAN id per actuated joint "
                          f"({len(robot.actuated_joints)}), got {len(rig.drive_ids)}")
    if len(set(rig.drive_ids)) != len(rig.drive_ids):
        raise ConfigError(src, "rig.drive_ids", "CAN ids must be distinct")
    if max(controller.kd) > rig.kd_max or max(controller.kp) > rig.kp_max:
        raise ConfigError(src, "controller", f"gains exceed the drives' MIT ranges (Kp ≤ "
                          f"{rig.kp_max}, Kd ≤ {rig.kd_max}: see rig.kp_max, rig.kd_max)")
    calibration = data.get("calibration", DEFAULT_CALIBRATION)
    if not isinstance(calibration, str) or not calibration:
        raise ConfigError(src, "calibration", "expected the path of a friction calibration file")
    seed = data.get("seed", 0)
    if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
        raise ConfigError(src, "seed", f"expected a whole number ≥ 0, got {seed!r}")
    steps = parse_steps(data.get("steps"), src)
    return Protocol(name=name, description=desc, robot=robot, task=task, solver=solver,
                    controller=controller, sim=sim, rig=rig, calibration=calibration,
                    steps=steps, seed=seed, path=path)
