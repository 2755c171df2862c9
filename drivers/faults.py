"""Exceptions raised by the drivers.

Every :class:`DriveFault` is raised *after* the drive bus has put all drives in
the safe state (damping command, then exit motor mode); the message says which
drive and why.
"""

from __future__ import annotations


class LifecycleError(RuntimeError):
    """An operation was requested in a state that does not allow it
    (e.g. a command before ``arm()``)."""


class DriveFault(RuntimeError):
    """A safety fault; all drives have been damped and left motor mode."""

    kind = "fault"

    def __init__(self, reason: str, drive: str | None = None, *,
                 safe_state_reached: bool | None = True):
        self.reason = reason
        self.drive = drive
        self.safe_state_reached = safe_state_reached  # None: no drive was ever commanded
        who = f"drive {drive!r}" if drive is not None else "drive bus"
        tail = {True: "all drives damped and motor mode exited",
                False: "safe-state frames could not all be sent",
                None: "no drive was commanded"}[safe_state_reached]
        super().__init__(f"[{self.kind}] {who}: {reason} ({tail})")

    def again(self) -> "DriveFault":
        """A fresh exception carrying the same fault (for re-raising later)."""
        return type(self)(self.reason, self.drive, safe_state_reached=self.safe_state_reached)


class WatchdogFault(DriveFault):
    """A drive missed K consecutive replies."""

    kind = "watchdog"


class OutOfRangeFault(DriveFault):
    """A decoded reply lies outside the joint limits plus margin."""

    kind = "out_of_range"


class NonFiniteCommandFault(DriveFault, ValueError):
    """A command contained NaN or inf; nothing of that cycle was sent."""

    kind = "non_finite_command"


class BusSilentFault(DriveFault):
    """No frame at all came back for K consecutive cycles."""

    kind = "bus_silent"


class BusErrorFault(DriveFault):
    """The CAN interface reported an error (send failure, bus off, ...)."""

    kind = "bus_error"


class EmergencyStop(DriveFault):
    """Software e-stop (API call or SIGINT)."""

    kind = "estop"


class InvalidCommandFault(DriveFault, ValueError):
    """A command field was not a number (None, a string, ...) or the commands did
    not match the drives; nothing of that cycle was sent."""

    kind = "invalid_command"


class DriveErrorFault(DriveFault):
    """A drive reported a non-zero error code in its 8-byte reply."""

    kind = "drive_error"


class OverTemperatureFault(DriveFault):
    """A drive reported a temperature above the configured limit."""

    kind = "over_temperature"


class CycleErrorFault(DriveFault):
    """An unexpected exception inside a cycle (the lock-step hook, the recorder, a
    bug); the original exception is the ``__cause__``."""

    kind = "cycle_error"


class StaleSensorFault(DriveFault):
    """A sensor the control loop depends on (the F/T sensor) stopped delivering."""

    kind = "sensor_stale"
