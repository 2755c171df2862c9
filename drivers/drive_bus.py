"""N MIT-mode drives on one python-can bus: the :class:`DriveBus` state machine.

Lifecycle::

    UNCONFIGURED --configure()--> CONFIGURED --arm()--> ARMED
         ^                          |  ^                  |
         +-------- close() ---------+  +--- disarm() -----+
    any fault / estop() --> FAULTED --reset_fault()--> CONFIGURED

* CONFIGURED: reading allowed (:meth:`DriveBus.read_states` sends the
  exit-motor-mode frame, a no-op for a drive at rest, and collects the reply;
  MIT drives answer every frame addressed to them).
* ARMED: commands allowed (:meth:`DriveBus.cycle`).

One :meth:`DriveBus.cycle` packs and sends one command per drive, calls the
optional lock-step hook ``on_sent()`` and collects one reply per drive within
``reply_timeout_s``.  With the hook (simulation) the replies are already queued
when it returns, so the cycle only drains the queue and never waits.

Safety (every fault first puts *all* drives in the safe state -- damping
command Kp=0, Kd=damping, tau_ff=0 for ``safe_damping_cycles`` transactions,
then exit motor mode -- and then raises a :class:`~drivers.faults.DriveFault`
naming the drive and the reason):

* commands are clamped to the per-joint limits before packing;
* a :class:`JointCommand` refuses a bool, a string, NaN / inf or a negative gain
  when it is made (TypeError / ValueError, before the bus sees it); in what
  reaches the bus anyway (:meth:`DriveBus.cycle_arrays`, other command objects)
  NaN / inf -> :class:`NonFiniteCommandFault`, a field that is no number (None,
  a bool, a string, ...), a negative gain in the arrays or commands that do not
  match the drives -> :class:`InvalidCommandFault` (both are ValueErrors);
  nothing of that cycle is sent;
* an 8-byte reply with a non-zero error code -> :class:`DriveErrorFault`, with a
  temperature above ``bus.max_temperature_c`` -> :class:`OverTemperatureFault`
  (temperature and error code go to the recorder whenever they change);
* any other exception inside a cycle (lock-step hook, recorder, ...) ->
  :class:`CycleErrorFault` (the exception is its ``__cause__``): the bus never
  stays ARMED with the drives holding their last command;
* a drive missing K consecutive replies -> :class:`WatchdogFault`;
* no frame at all for K cycles -> :class:`BusSilentFault`;
* a decoded reply outside joint limits + margin -> :class:`OutOfRangeFault`;
* CAN send errors -> :class:`BusErrorFault`;
* :meth:`DriveBus.estop` (or SIGINT with :meth:`install_sigint_handler`) ->
  :class:`EmergencyStop`.

Only standard-id data frames on the host id, of a reply length the drive is
configured for, naming a configured drive, are replies; everything else is
counted in :attr:`DriveBus.stats` and ignored (:mod:`drivers.frame_io`).

The safe-state damping of a joint never exceeds its own ``kd_max`` (clamped, with
a warning and a ``safe_damping_clamped`` event).

As in python-can's ``BusABC``, the public methods own the policy (states,
faults, safe state, e-stop: :class:`~drivers.drive_lifecycle.DriveLifecycle`, shared with
:class:`~drivers.drive_group.DriveGroup`); this class fills in its hooks for one
python-can bus, and helpers do one job each: :mod:`drivers.command_frames`
(check, clamp, pack), :mod:`drivers.frame_io` (send, collect, classify replies),
:mod:`drivers.joint_states` (reply book and checks), :mod:`drivers.bus_recording`,
:mod:`drivers.bus_stats` and :mod:`drivers.sigint_estop`.  :class:`JointCommand`, :class:`JointState`,
:class:`CycleResult` and :class:`BusRecorder` are importable from here too.
"""

from __future__ import annotations

import time
from typing import Callable, Sequence

import can

from .bus_member import GroupMember
from .bus_recording import BusRecorder, log_references, log_states
from .bus_stats import CycleStats
from .command_frames import CommandPacker, safe_damping
from .drive_config import DriveBusConfig, DriveSpec
from .drive_lifecycle import BusState, DriveLifecycle
from .faults import BusErrorFault, InvalidCommandFault, NonFiniteCommandFault
from .frame_io import FrameIO
from .joint_command import JointCommand
from .joint_states import CycleResult, JointState, ReplyBook
from .mit_protocol import EXIT_MOTOR_MODE, ZERO_POSITION

__all__ = ["BusRecorder", "BusState", "CycleResult", "DriveBus", "JointCommand", "JointState"]


class DriveBus(GroupMember, DriveLifecycle):
    """N drives on one CAN bus.

    :param config: drives and bus settings.
    :param bus: an existing python-can bus (not shut down by :meth:`close`);
        otherwise ``can.Bus(interface=config.bus.interface,
        channel=config.bus.channel)`` is opened by :meth:`configure`.
    :param on_sent: lock-step hook called after every batch of frames is sent
        (simulation: emulators read their frames, the world steps once, replies
        are sent).  With a hook the reply deadline is never waited on.
    :param time_ns: clock for timestamps (monotonic ns; a sim clock's
        ``now_ns`` in simulation).  Timing statistics always use the wall clock.
    :param recorder: optional :class:`BusRecorder` receiving every frame,
        decoded states, references and events.
    """

    def __init__(self, config: DriveBusConfig, bus: can.BusABC | None = None, *,
                 on_sent: Callable[[], None] | None = None,
                 time_ns: Callable[[], int] = time.monotonic_ns,
                 recorder: BusRecorder | None = None, stats_window: int = 10000):
        self.config = config
        self.drives: tuple[DriveSpec, ...] = config.drives
        self.names: tuple[str, ...] = tuple(d.name for d in self.drives)
        self._init_lifecycle(on_sent, time_ns)
        self._bus = bus
        self._owns_bus = bus is None
        self._packer = CommandPacker(self.drives)
        self._safe_kd, self._safe_kd_note = safe_damping(config)
        self.stats = CycleStats(list(self.names), config.bus.period_s, stats_window)
        self._replies = ReplyBook(self.drives, config.bus, self.stats.missed_replies)
        self._frames = FrameIO(self.drives, config.bus, self.stats.frames, time_ns, recorder)

    # ------------------------------------------------------------------ state
    @property
    def recorder(self) -> BusRecorder | None:
        """The :class:`BusRecorder` (or None); may be replaced between cycles."""
        return self._frames.recorder

    @recorder.setter
    def recorder(self, recorder: BusRecorder | None) -> None:
        self._frames.recorder = recorder

    @property
    def last_states(self) -> tuple[JointState, ...]:
        return tuple(self._replies.last)

    def set_zero_position(self, names: Sequence[str] | None = None) -> CycleResult:
        """CONFIGURED only: make the current position of the named drives (all by
        default) their zero.  Changes the joint frame: recalibrate afterwards."""
        with self._operation():
            self._require(BusState.CONFIGURED, action="zero positions")
            sel = set(self.names if names is None else names)
            unknown = sel - set(self.names)
            if unknown:
                raise ValueError(f"unknown drives {sorted(unknown)}")
            frames = [ZERO_POSITION if n in sel else EXIT_MOTOR_MODE for n in self.names]
            return self._book(self._transact([frames]), check=False)

    # ------------------------------------------------------------------ hooks
    def _buses(self) -> tuple["DriveBus"]:
        return (self,)

    def _open(self) -> None:
        if self._bus is None:
            b = self.config.bus
            kwargs = {} if b.bitrate is None else {"bitrate": b.bitrate}
            try:
                self._bus = can.Bus(interface=b.interface, channel=b.channel, **kwargs)
            except (can.CanError, OSError) as e:
                raise BusErrorFault(f"cannot open CAN bus {b.interface}:{b.channel}: {e}",
                                    safe_state_reached=None) from e
        self._frames.drain(self._bus)

    def _on_configured(self) -> None:
        self._event("configured", f"{len(self.drives)} drives on {self.config.bus.channel}")
        if self._safe_kd_note:
            self._event("safe_damping_clamped", self._safe_kd_note, level="warning")

    def _close_io(self) -> None:
        if self._bus is not None and self._owns_bus:
            self._bus.shutdown()
        self._bus = None

    def _send_failed(self, error: can.CanError, what: str):
        self._fail(BusErrorFault(f"{what}: {error}"))

    def _command_frames(self, commands) -> list[list[bytes]]:
        """The cycle's frames: commands in drive order, checked, clamped, packed (a
        bad command faults the bus, nothing of the cycle is sent); the references
        as sent go to the recorder."""
        packer = self._packer
        try:
            frames, refs, clamped = packer.pack(packer.ordered(commands))
        except (InvalidCommandFault, NonFiniteCommandFault) as f:
            self._fail(f)
        self.stats.frames.clamped += clamped
        if self.recorder is not None:
            log_references(self.recorder, self.names, refs, self._time_ns())
        return [frames]

    def _pipelined(self) -> bool:
        return self.config.bus.pipelined

    def _book(self, results, check: bool) -> CycleResult:
        """Book the replies, record them; with ``check`` fault on a bad reply, a
        silent bus or a drive that missed K replies in a row."""
        (replies, t_ns, _), = results
        book = self._replies
        missing, status_changed = book.update(replies)
        if self.recorder is not None and len(missing) < len(self.drives):
            log_states(self.recorder, self.names, book.last, t_ns, status_changed)
        if check and (fault := book.check(replies)) is not None:
            self._fail(fault)
        return CycleResult(t_ns, tuple(book.last), tuple(missing))
