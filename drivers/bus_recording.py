"""What the drive bus records: the :class:`BusRecorder` protocol and the helpers
that log decoded states, references and events to one.

The CAN frames themselves are logged where they are sent and received
(:mod:`drivers.frame_io`); the timing statistics and frame counters live in
:mod:`drivers.bus_stats`.
"""

from __future__ import annotations

from typing import Callable, Protocol, Sequence


class BusRecorder(Protocol):
    """What the drive bus logs to (``lab.logs.recorder.Recorder`` implements it)."""

    def log_can_frame(self, direction: str, arbitration_id: int, data: bytes,
                      t_ns: int) -> None: ...

    def log_joint_states(self, names: Sequence[str], positions: Sequence[float],
                         velocities: Sequence[float], efforts: Sequence[float],
                         t_ns: int) -> None: ...

    def log_reference(self, names: Sequence[str], positions: Sequence[float],
                      velocities: Sequence[float], kp: Sequence[float], kd: Sequence[float],
                      torque_ff: Sequence[float], t_ns: int) -> None: ...

    def log_event(self, kind: str, message: str, t_ns: int, drive: str | None = None,
                  level: str = "info") -> None: ...

    # optional (called only if the recorder has it): 8-byte reply status, on change
    def log_drive_status(self, names: Sequence[str], temperatures_c: Sequence[float | None],
                         error_codes: Sequence[int | None], t_ns: int) -> None: ...


def log_references(recorder: BusRecorder, names: Sequence[str],
                   refs: Sequence[tuple[float, ...]], t_ns: int) -> None:
    """The commands as sent (one ``(position, velocity, kp, kd, torque_ff)`` row per drive)."""
    cols = list(zip(*refs))
    recorder.log_reference(names, *cols, t_ns=t_ns)


def log_states(recorder: BusRecorder, names: Sequence[str], states: Sequence,
               t_ns: int, status_changed: bool) -> None:
    """Decoded joint states; the drives' temperature and error code too when the
    status changed and the recorder takes it (``log_drive_status`` is optional)."""
    s = states
    recorder.log_joint_states(names, [x.position for x in s], [x.velocity for x in s],
                              [x.torque for x in s], t_ns)
    if status_changed and hasattr(recorder, "log_drive_status"):
        recorder.log_drive_status(names, [x.temperature_c for x in s],
                                  [x.error_code for x in s], t_ns)


def log_event(recorder: BusRecorder | None, time_ns: Callable[[], int], kind: str,
              message: str, drive: str | None = None, level: str = "info") -> None:
    """An event, if there is a recorder; never raises (logging must never block a
    safe stop)."""
    if recorder is not None:
        try:
            recorder.log_event(kind, message, time_ns(), drive=drive, level=level)
        except Exception:  # noqa: BLE001 - logging must never block a safe stop
            pass
