"""JointCommand: the reference a :class:`~drivers.drive_bus.DriveBus` sends to one joint.

The drive applies ``tau = kp (position - q) + kd (velocity - v) + torque_ff``
(thesis eq. 4.13); :data:`COMMAND_FIELDS` names the five fields in that order.

A JointCommand is checked when it is made (:func:`check_command_value`): every
field is a finite real number (an int or a float; a bool, a string, None or a
complex number is refused with a :class:`TypeError`, NaN and +-inf with a
:class:`ValueError`), and the gains ``kp`` and ``kd`` are not negative (the MIT
protocol's gain fields start at 0: the reference firmware's ``kp_min`` and
``kd_min`` are 0, and a negative gain would be positive feedback).  What one
drive allows (its joint limits, ``kp_max``, ``kd_max``) is the bus' clamp
(:mod:`drivers.command_frames`).
"""

from __future__ import annotations

import math
import numbers
from dataclasses import dataclass

import numpy as np

#: the fields of a command, in the order they are checked, clamped and packed
COMMAND_FIELDS = ("position", "velocity", "kp", "kd", "torque_ff")
#: fields that must not be negative
GAIN_FIELDS = ("kp", "kd")
_PLAIN = (float, int)
_isfinite = math.isfinite
_UNITS = {"position": "rad", "velocity": "rad/s", "kp": "N m/rad", "kd": "N m s/rad",
          "torque_ff": "N m"}


def check_command_value(field: str, x) -> float:
    """``x`` as a float if it is a valid value of command field ``field``;
    otherwise :class:`TypeError` (not a real number: bool, str, None, complex, ...)
    or :class:`ValueError` (NaN, +-inf, a negative gain), naming the field and
    what it takes."""
    gain = field in GAIN_FIELDS
    need = (f"a finite number >= 0 [{_UNITS[field]}]" if gain
            else f"a finite number [{_UNITS[field]}]")
    if isinstance(x, (bool, np.bool_)) or not isinstance(x, numbers.Real):
        what = ("a bool is not a number" if isinstance(x, (bool, np.bool_))
                else f"not {type(x).__name__}")
        raise TypeError(f"JointCommand.{field}: must be {need} (an int or a float; {what}), "
                        f"got {x!r}")
    try:
        xf = float(x)
    except OverflowError:  # an int beyond float range
        xf = math.inf
    if not math.isfinite(xf):
        raise ValueError(f"JointCommand.{field}: must be {need}, got {x!r}")
    if gain and xf < 0.0:
        raise ValueError(f"JointCommand.{field}: must be {need} (a negative gain is positive "
                         f"feedback; MIT gains start at 0), got {x!r}")
    return xf


@dataclass(frozen=True, slots=True)
class JointCommand:
    """Reference for one joint, SI: the drive applies
    tau = kp (position - q) + kd (velocity - v) + torque_ff  (thesis eq. 4.13).

    Every field is a finite int or float (bool is not a number), ``kp`` and ``kd``
    are >= 0; anything else raises :class:`TypeError` / :class:`ValueError` here,
    before a frame can be sent."""

    position: float = 0.0
    velocity: float = 0.0
    kp: float = 0.0
    kd: float = 0.0
    torque_ff: float = 0.0

    def __post_init__(self) -> None:
        p, v, kp, kd, t = self.position, self.velocity, self.kp, self.kd, self.torque_ff
        plain = _PLAIN
        try:  # fast path: plain floats and ints (type(True) is bool), finite, gains >= 0
            if (type(p) in plain and type(v) in plain and type(kp) in plain
                    and type(kd) in plain and type(t) in plain
                    and _isfinite(p + v + kp + kd + t) and kp >= 0 and kd >= 0):
                return
        except OverflowError:  # an int beyond float range: the slow path says which
            pass
        for name in COMMAND_FIELDS:
            check_command_value(name, getattr(self, name))
