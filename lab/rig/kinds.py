"""The protocol's rig by its ``rig.kind``: ``sim`` (:class:`lab.rig.rig.SimRig`), ``emulated``
(:class:`lab.rig.emulated.EmulatedRig`) or ``hardware`` (:class:`lab.rig.rig.HardwareRig`)."""
from __future__ import annotations

from lab.rig.emulated import EmulatedRig
from lab.rig.rig import HardwareRig, Rig, SimRig
from lab.sim.objects.block import BlockSpec
from planners.robot import RobotModel


def open_rig(proto, robot_model: RobotModel, task, gui: bool = False, reality=None) -> Rig:
    """The protocol's rig (``rig.kind``), for ``task`` (its block as calibrated); ``reality``
    (lab.sim.reality.Reality): the world the simulated rig plays (the other kinds have their
    own world: lab.planning.preflight refuses a reality for them)."""
    rate_hz = proto.controller.rate_hz
    if proto.rig.kind == "sim":
        return SimRig(proto.robot, robot_model, BlockSpec.from_task(task), proto.rig, proto.sim,
                      rate_hz, seed=proto.seed, gui=gui, reality=reality)
    if proto.rig.kind == "emulated":
        return EmulatedRig(proto, robot_model, task)
    return HardwareRig(robot_model, proto.rig, rate_hz)
