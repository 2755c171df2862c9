"""What the drives answered: :class:`JointState` per drive, :class:`CycleResult`
per cycle, and the :class:`ReplyBook` that keeps them between cycles.

The book holds the last state of every drive (NaN until its first reply, the
previous values with ``fresh=False`` when a reply is missing), the count of
consecutive missed replies per drive and of cycles without any reply, and the
8-byte reply status (temperature, error code), and says which fault an armed
cycle's replies call for (:meth:`ReplyBook.check`): a reply outside the joint
limits plus margin, a non-zero error code or a temperature above the limit
(:func:`reply_fault`), no reply from any drive for ``silent_cycles``, a drive
missing ``watchdog_cycles`` replies in a row.  Whether to check, and what
follows a fault (safe state, FAULTED), is decided by
:class:`~drivers.drive_bus.DriveBus`.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Mapping, Sequence

import numpy as np

from .drive_config import BusConfig, DriveSpec, ReplyMargin
from .faults import (BusSilentFault, DriveErrorFault, DriveFault, OutOfRangeFault,
                     OverTemperatureFault, WatchdogFault)
from .mit_protocol import MitReply


@dataclass(frozen=True, slots=True)
class JointState:
    """Last decoded reply of one drive.  ``fresh`` is False when this cycle's
    reply was missing (values are then the previous ones, NaN if never seen)."""

    name: str
    position: float
    velocity: float
    torque: float
    t_ns: int
    fresh: bool = True
    temperature_raw: int | None = None
    error_code: int | None = None
    temperature_c: float | None = None  # from temperature_raw with the drive model's offset


@dataclass(frozen=True, slots=True)
class CycleResult:
    t_ns: int
    states: tuple[JointState, ...]
    missing: tuple[str, ...] = ()

    @property
    def q(self) -> np.ndarray:
        return np.array([s.position for s in self.states])

    @property
    def v(self) -> np.ndarray:
        return np.array([s.velocity for s in self.states])

    @property
    def tau(self) -> np.ndarray:
        return np.array([s.torque for s in self.states])


class ReplyBook:
    """Per-drive reply bookkeeping between cycles.

    :param missed_replies: running totals of missed replies by drive name to
        update (the drive bus' ``stats.missed_replies``).
    """

    def __init__(self, drives: Sequence[DriveSpec], bus_config: BusConfig,
                 missed_replies: dict[str, int]):
        self.drives: tuple[DriveSpec, ...] = tuple(drives)
        nan = float("nan")
        self.last: list[JointState] = [JointState(d.name, nan, nan, nan, 0, False)
                                       for d in self.drives]
        self.missed = [0] * len(self.drives)   # consecutive missed replies per drive
        self.silent = 0                        # consecutive cycles without any reply
        self._status: list[tuple[int | None, int | None]] = [(None, None)] * len(self.drives)
        self._missed_total = missed_replies
        self._k = bus_config.watchdog_cycles
        self._k_silent = bus_config.k_silent
        self._margin = bus_config.reply_margin
        self._max_temp = bus_config.max_temperature_c

    def reset_watchdog(self) -> None:
        """Forget missed replies and silent cycles (a fresh start: arming)."""
        self.missed = [0] * len(self.drives)
        self.silent = 0

    def update(self, replies: Mapping[int, tuple[MitReply, int]]) -> tuple[list[str], bool]:
        """Take one transaction's replies ({drive index: (reply, t_ns)}).  Returns
        the names of the drives that did not answer and whether a drive's reported
        temperature or error code changed."""
        missing = []
        status_changed = False
        for i, d in enumerate(self.drives):
            r = replies.get(i)
            if r is None:
                old = self.last[i]
                self.last[i] = JointState(d.name, old.position, old.velocity, old.torque,
                                          old.t_ns, False, old.temperature_raw, old.error_code,
                                          old.temperature_c)
                self.missed[i] += 1
                self._missed_total[d.name] += 1
                missing.append(d.name)
                continue
            rep, t_rx = r
            self.missed[i] = 0
            self.last[i] = JointState(d.name, rep.position, rep.velocity, rep.torque, t_rx, True,
                                      rep.temperature_raw, rep.error_code,
                                      d.model.temperature_c(rep.temperature_raw))
            status = (rep.temperature_raw, rep.error_code)
            if status != self._status[i]:
                self._status[i] = status
                status_changed = rep.temperature_raw is not None or status_changed
        return missing, status_changed

    def check(self, replies: Mapping[int, tuple[MitReply, int]]) -> DriveFault | None:
        """After :meth:`update` with an armed cycle's replies: the first fault they
        call for (a bad reply, in drive order; then a silent bus; then a drive's
        watchdog), or None.  Counts the silent cycle unless a reply is bad."""
        for i, d in enumerate(self.drives):
            if i in replies:
                fault = reply_fault(d, self.last[i], self._margin, self._max_temp)
                if fault is not None:
                    return fault
        self.silent = self.silent + 1 if len(replies) == 0 else 0
        if self.silent >= self._k_silent:
            return BusSilentFault(f"no frame from any drive for {self.silent} "
                                  "consecutive cycles")
        for i, d in enumerate(self.drives):
            if self.missed[i] >= self._k:
                return WatchdogFault(f"no reply for {self.missed[i]} consecutive "
                                     f"cycles (CAN id {d.can_id})", d.name)
        return None


def reply_fault(d: DriveSpec, st: JointState, margin: ReplyMargin,
                max_temperature_c: float) -> DriveFault | None:
    """The fault a decoded reply calls for, or None: outside the limits plus
    margin, else a non-zero error code, else hotter than ``max_temperature_c``."""
    why = out_of_range(d, st, margin)
    if why:
        return OutOfRangeFault(why, d.name)
    if st.error_code:
        return DriveErrorFault(f"drive reports error code {st.error_code} "
                               f"(0x{st.error_code:02x}) in its reply", d.name)
    if st.temperature_c is not None and st.temperature_c > max_temperature_c:
        return OverTemperatureFault(
            f"drive reports {st.temperature_c:.0f} °C (raw {st.temperature_raw}), above the "
            f"limit {max_temperature_c:g} °C", d.name)
    return None


def out_of_range(d: DriveSpec, r, margin: ReplyMargin) -> str | None:
    """Why a reply lies outside the joint limits plus margin, or None."""
    lim, m = d.limits, margin
    if not lim.q_min - m.position <= r.position <= lim.q_max + m.position:
        return (f"reply position {r.position:.4f} rad outside "
                f"[{lim.q_min}, {lim.q_max}] +- {m.position} rad")
    if abs(r.velocity) > lim.v_max + m.velocity:
        return f"reply velocity {r.velocity:.4f} rad/s beyond +-({lim.v_max} + {m.velocity})"
    if abs(r.torque) > lim.tau_max + m.torque:
        return f"reply torque {r.torque:.4f} N m beyond +-({lim.tau_max} + {m.torque})"
    return None
