"""JointCommand: the reference a :class:`~drivers.drive_bus.DriveBus` sends to one joint.

The drive applies ``tau = kp (position - q) + kd (velocity - v) + torque_ff``
(thesis eq. 4.13); :data:`COMMAND_FIELDS` names the five fields in that order.
"""

from __future__ import annotations

from dataclasses import dataclass

#: the fields of a command, in the order they are checked, clamped and packed
COMMAND_FIELDS = ("position", "velocity", "kp", "kd", "torque_ff")


@dataclass(frozen=True, slots=True)
class JointCommand:
    """Reference for one joint, SI: the drive applies
    tau = kp (position - q) + kd (velocity - v) + torque_ff  (thesis eq. 4.13)."""

    position: float = 0.0
    velocity: float = 0.0
    kp: float = 0.0
    kd: float = 0.0
    torque_ff: float = 0.0
