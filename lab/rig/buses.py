"""The protocol's rig section as drive-bus configurations: one
:class:`drivers.drive_config.DriveBusConfig` per CAN channel (what `lab run` builds at rig start
and what preflight checks before anything moves)."""
from __future__ import annotations

from drivers.drive_config import BusConfig, DriveBusConfig, DriveSpec, JointLimits
from drivers.mit_protocol import DriveModel
from lab.protocol.config import RigConfig, bus_groups
from planners.robot import RobotModel

__all__ = ["REPLY_WINDOW", "bus_config"]

#: replies are due within this fraction of a period after their commands: live rigs book them
#: in the next cycle, just before its commands leave on the clock's tick (pipelined cycles,
#: drivers.drive_lifecycle); a lock-step rig takes them as its hook returns
REPLY_WINDOW = 0.95


def bus_config(robot_model: RobotModel, rig: RigConfig, rate_hz: float,
               interface: str) -> tuple[DriveBusConfig, ...]:
    """One drive-bus configuration per CAN channel (lab.protocol.config.bus_groups: the
    protocol's ``rig.buses`` or the default split), from the robot's limits and the rig's
    drive model; each bus's drives in the order the channel lists them."""
    names = tuple(robot_model.joint_names)
    if len(rig.drive_ids) != len(names):
        raise ValueError(f"rig.drive_ids has {len(rig.drive_ids)} ids, the robot "
                         f"{len(names)} actuated joints")
    model = DriveModel("arm_drive", -rig.p_range, rig.p_range, -rig.v_range, rig.v_range,
                       0.0, rig.kp_max, 0.0, rig.kd_max, -rig.t_range, rig.t_range)
    joint = {name: (can_id, JointLimits(float(lo), float(hi), float(vm), float(tm)))
             for name, can_id, lo, hi, vm, tm in zip(names, rig.drive_ids, robot_model.q_lower,
                                                     robot_model.q_upper, robot_model.v_max,
                                                     robot_model.tau_max)}
    configs = []
    for i, group in enumerate(bus_groups(rig, names)):
        unknown = [n for n in group.drives if n not in joint]
        if unknown:
            raise ValueError(f"rig.buses[{i}] names {unknown[0]!r}, not an actuated joint "
                             f"({', '.join(names)})")
        drives = tuple(DriveSpec(n, joint[n][0], model, joint[n][1],
                                 reply_length=group.reply_bytes) for n in group.drives)
        bus = BusConfig(interface=interface, channel=group.channel, period_s=1.0 / rate_hz,
                        reply_timeout_s=REPLY_WINDOW / rate_hz, pipelined=True,
                        watchdog_cycles=rig.watchdog_cycles,
                        damping_kd=rig.damping_kd, max_temperature_c=rig.max_temperature_c,
                        bitrate=int(group.bitrate))
        configs.append(DriveBusConfig(bus=bus, drives=drives))
    placed = [n for c in configs for n in (d.name for d in c.drives)]
    if sorted(placed) != sorted(names):
        raise ValueError(f"rig.buses must put every actuated joint ({', '.join(names)}) on "
                         f"exactly one channel, got {placed}")
    return tuple(configs)
