"""Each task's lab side, in one registry keyed by task type.

A 3-D task has an object in the pybullet world (an :class:`lab.sim.objects.base.ObjectSpec`:
how to build it, what to measure of it); a planar task has an independent forward simulation
instead; either may draw a strip of frames.  Adding a task adds a module here and one line to
``LAB_TASKS``: lab.sim.world, lab.sim.sim, the CLI and the report stay as they are.

Entries are "module:attribute" strings, imported on use, so that reading a protocol imports
neither pybullet nor any task's code.
"""
from __future__ import annotations

import importlib
from dataclasses import dataclass

from planners.schema import ConfigError


@dataclass(frozen=True)
class LabTask:
    #: "module:Class" of the task's ObjectSpec in the pybullet world (3-D tasks)
    sim_object: str | None = None
    #: "module:function" (plan, task_cfg, *, seed) -> outcome with .summary() and .ok
    forward_sim: str | None = None
    #: "module:function" (plan, n_frames) -> matplotlib Figure: a strip of frames of the plan
    frames: str | None = None
    #: the lab procedure of `lab run` (friction identification, placement, ladder) applies
    procedure: bool = False


LAB_TASKS: dict[str, LabTask] = {
    "push_block": LabTask(sim_object="lab.sim.objects.block:BlockSpec", procedure=True),
    "push_ball": LabTask(sim_object="lab.sim.objects.ball:BallSpec"),
    "open_door": LabTask(sim_object="lab.sim.objects.door:DoorSpec"),
    "finger_ellipse": LabTask(forward_sim="lab.sim.planar_sim:simulate_finger",
                              frames="lab.sim.planar_sim:frames_finger"),
    "leg_kick": LabTask(forward_sim="lab.sim.planar_sim:simulate_leg",
                        frames="lab.sim.planar_sim:frames_leg"),
}


def lab_task(kind: str, source: str = "<protocol>") -> LabTask:
    try:
        return LAB_TASKS[kind]
    except KeyError:
        raise ConfigError(source, "task.type", f"{kind!r} has no lab side; known: "
                          f"{', '.join(sorted(LAB_TASKS))}") from None


def resolve(ref: str):
    """The object a "module:attribute" registry entry names."""
    module, _, attr = ref.partition(":")
    return getattr(importlib.import_module(module), attr)


def object_spec(kind: str, source: str = "<protocol>"):
    """The ObjectSpec class of a 3-D task (ConfigError if the task has no pybullet object)."""
    entry = lab_task(kind, source)
    if entry.sim_object is None:
        raise ConfigError(source, "task.type", f"{kind!r} has no pybullet object (it is checked "
                          "by its own forward simulation: lab sim)")
    return resolve(entry.sim_object)
