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
faults, safe state, e-stop); helpers do one job each: :mod:`drivers.command_frames`
(check, clamp, pack), :mod:`drivers.frame_io` (send, collect, classify replies),
:mod:`drivers.joint_states` (reply book and checks), :mod:`drivers.bus_recording`,
:mod:`drivers.bus_stats` and :mod:`drivers.sigint_estop`.  :class:`JointCommand`, :class:`JointState`,
:class:`CycleResult` and :class:`BusRecorder` are importable from here too.
"""

from __future__ import annotations

import enum
import threading
import time
from contextlib import contextmanager
from typing import Callable, Mapping, Sequence

import can

from .bus_member import GroupMember
from .bus_recording import BusRecorder, log_event, log_references, log_states
from .bus_stats import CycleStats
from .command_frames import CommandPacker, commands_from_arrays, safe_damping
from .drive_config import DriveBusConfig, DriveSpec
from .faults import (BusErrorFault, CycleErrorFault, DriveFault, EmergencyStop,
                     InvalidCommandFault, LifecycleError, NonFiniteCommandFault, WatchdogFault)
from .frame_io import FrameIO, Replies
from .joint_command import JointCommand
from .joint_states import CycleResult, JointState, ReplyBook
from .mit_protocol import ENTER_MOTOR_MODE, EXIT_MOTOR_MODE, ZERO_POSITION
from .sigint_estop import SigintEstop

__all__ = ["BusRecorder", "BusState", "CycleResult", "DriveBus", "JointCommand", "JointState"]


class BusState(enum.Enum):
    UNCONFIGURED = "unconfigured"
    CONFIGURED = "configured"
    ARMED = "armed"
    FAULTED = "faulted"
    CLOSED = "closed"


class DriveBus(GroupMember):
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
        self.on_sent = on_sent
        self._time_ns = time_ns
        self._bus = bus
        self._owns_bus = bus is None
        self._state = BusState.UNCONFIGURED
        self._fault: DriveFault | None = None
        self._packer = CommandPacker(self.drives)
        self._safe_kd, self._safe_kd_note = safe_damping(config)
        self.stats = CycleStats(list(self.names), config.bus.period_s, stats_window)
        self._replies = ReplyBook(self.drives, config.bus, self.stats.missed_replies)
        self._frames = FrameIO(self.drives, config.bus, self.stats.frames, time_ns, recorder)
        self._lock = threading.RLock()
        self._io_thread: int | None = None
        self._estop_pending: str | None = None
        self._sigint = SigintEstop(lambda: self.estop("SIGINT"), lambda: (
            self._estop_pending is not None or self._state is BusState.FAULTED))

    # ------------------------------------------------------------------ state
    @property
    def recorder(self) -> BusRecorder | None:
        """The :class:`BusRecorder` (or None); may be replaced between cycles."""
        return self._frames.recorder

    @recorder.setter
    def recorder(self, recorder: BusRecorder | None) -> None:
        self._frames.recorder = recorder

    @property
    def state(self) -> BusState:
        return self._state

    @property
    def fault(self) -> DriveFault | None:
        """The fault that put the bus in FAULTED, if any."""
        return self._fault

    @property
    def last_states(self) -> tuple[JointState, ...]:
        return tuple(self._replies.last)

    def _require(self, *states: BusState, action: str) -> None:
        if self._state in states:
            return
        if self._state is BusState.FAULTED and self._fault is not None:
            raise LifecycleError(f"cannot {action}: bus is FAULTED ({self._fault}); "
                                 "call reset_fault() first")
        allowed = " or ".join(s.name for s in states)
        raise LifecycleError(f"cannot {action} in state {self._state.name} (needs {allowed})")

    @contextmanager
    def _operation(self):
        """Hold the bus for one public operation.  While it runs, an e-stop
        from this same thread (signal handler, lock-step hook) only sets the
        pending flag; the operation checks it after its I/O and once more on
        the way out, so no command can follow an e-stop."""
        with self._lock:
            prev = self._io_thread
            self._io_thread = threading.get_ident()
            try:
                yield
            finally:
                self._io_thread = prev
            if prev is None:
                self._check_estop_pending()

    # ------------------------------------------------------------- lifecycle
    def configure(self) -> None:
        """Open the CAN bus (if none was given) and go to CONFIGURED."""
        with self._operation():
            self._require(BusState.UNCONFIGURED, action="configure")
            if self._estop_pending is not None:
                raise LifecycleError(f"e-stop pending ({self._estop_pending}); reset_fault() first")
            if self._bus is None:
                b = self.config.bus
                kwargs = {} if b.bitrate is None else {"bitrate": b.bitrate}
                try:
                    self._bus = can.Bus(interface=b.interface, channel=b.channel, **kwargs)
                except (can.CanError, OSError) as e:
                    raise BusErrorFault(f"cannot open CAN bus {b.interface}:{b.channel}: {e}",
                                        safe_state_reached=None) from e
            self._frames.drain(self._bus)
            self._state = BusState.CONFIGURED
            self._event("configured", f"{len(self.drives)} drives on {self.config.bus.channel}")
            if self._safe_kd_note:
                self._event("safe_damping_clamped", self._safe_kd_note, level="warning")

    def read_states(self) -> CycleResult:
        """CONFIGURED only: query every drive (exit-motor-mode frame, a no-op at
        rest) and return the replies.  Missing replies are reported, not faults."""
        with self._operation():
            self._require(BusState.CONFIGURED, action="read states")
            replies, t_ns, _ = self._transact([EXIT_MOTOR_MODE] * len(self.drives))
            return self._update_states(replies, t_ns, check=False)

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
            replies, t_ns, _ = self._transact(frames)
            return self._update_states(replies, t_ns, check=False)

    def arm(self) -> CycleResult:
        """CONFIGURED -> ARMED: enter motor mode on every drive.  Every drive must
        answer with a reply inside its limits, otherwise the bus faults."""
        with self._operation():
            self._require(BusState.CONFIGURED, action="arm")
            self._check_estop_pending()
            self._replies.reset_watchdog()
            with self._faults_to_safe_state():  # enter-motor-mode may have reached the drives
                try:
                    replies, t_ns, _ = self._transact([ENTER_MOTOR_MODE] * len(self.drives))
                except can.CanError as e:
                    self._fail(BusErrorFault(f"send failed while arming: {e}"))
                self._state = BusState.ARMED
                missing = [self.names[i] for i in range(len(self.drives)) if i not in replies]
                if missing:
                    self._fail(WatchdogFault(f"no reply to enter-motor-mode (missing: {missing})",
                                             missing[0]))
                self._event("armed", "motor mode entered on all drives")
                self.stats.break_period()
                result = self._update_states(replies, t_ns, check=True)
                self._check_estop_pending()
                return result

    def cycle(self, commands: Sequence[JointCommand] | Mapping[str, JointCommand],
              on_sent: Callable[[], None] | None = None) -> CycleResult:
        """ARMED only: send one command per drive (in drive order, or by name),
        call the lock-step hook, collect the replies.  Returns the decoded states.

        ``on_sent`` overrides the hook given at construction for this cycle
        only; in simulation give the hook to the constructor so that the
        safe-state transactions after a fault step the emulators too.
        Raises a :class:`DriveFault` (after the safe state) on any fault, and
        the same fault again on every call while FAULTED."""
        with self._operation():
            start = time.monotonic_ns()
            self._check_estop_pending()
            if self._state is BusState.FAULTED and self._fault is not None:
                raise self._fault.again()  # a loop that ignored the fault sees it again
            self._require(BusState.ARMED, action="send commands")
            with self._faults_to_safe_state():
                frames = self._command_frames(commands)
                self._check_estop_pending()  # last chance before the frames go out
                try:
                    replies, t_ns, latency = self._transact(frames, on_sent)
                except can.CanError as e:
                    self._fail(BusErrorFault(f"send failed: {e}"))
                self._check_estop_pending()
                result = self._update_states(replies, t_ns, check=True)
                self.stats.record_cycle(start, time.monotonic_ns(), latency)
                return result

    def cycle_arrays(self, position, velocity=0.0, kp=0.0, kd=0.0, torque_ff=0.0,
                     on_sent: Callable[[], None] | None = None) -> CycleResult:
        """:meth:`cycle` from arrays (or scalars broadcast to all joints).  Arrays that
        do not fit, or hold a bool, a string, NaN / inf or a negative gain fault the
        bus as a bad command in :meth:`cycle` does (nothing of the cycle is sent)."""
        if self._state is not BusState.ARMED:  # cycle() says why
            return self.cycle([JointCommand()] * len(self.drives), on_sent)
        try:
            cmds = commands_from_arrays(self.drives, position, velocity, kp, kd, torque_ff)
        except (InvalidCommandFault, NonFiniteCommandFault) as f:
            with self._operation():
                self._fail(f)
        return self.cycle(cmds, on_sent)

    def trip(self, fault: DriveFault) -> None:
        """Put every drive in the safe state because of ``fault`` (raised by a layer
        above: e.g. a stale sensor) and raise it; the bus is FAULTED afterwards."""
        with self._operation():
            if self._state is BusState.FAULTED and self._fault is not None:
                raise self._fault.again()
            self._fail(fault)

    def disarm(self) -> None:
        """ARMED -> CONFIGURED through the safe sequence (damping, exit)."""
        with self._operation():
            self._require(BusState.ARMED, action="disarm")
            ok = self._safe_sequence()
            self._state = BusState.CONFIGURED
            self._event("disarmed", "damped and motor mode exited" if ok
                        else "disarmed; some safe-state frames failed",
                        level="info" if ok else "warning")

    def estop(self, reason: str = "software e-stop") -> None:
        """Software e-stop: safe state on every drive, state FAULTED; the next
        (or the current, when called from inside a cycle, e.g. from the hook or
        a signal handler) :meth:`cycle` raises :class:`EmergencyStop`.
        Thread safe; from another thread it waits for a running cycle to end."""
        if self._estop_pending is None:
            self._estop_pending = reason
        if self._io_thread == threading.get_ident():
            return  # inside our own I/O (hook / signal handler): cycle() handles it
        with self._lock:
            self._check_estop_pending(raise_=False)

    def reset_fault(self) -> None:
        """FAULTED -> CONFIGURED (drives stay out of motor mode; re-arm to use)."""
        with self._lock:
            if self._state is not BusState.FAULTED and self._estop_pending is None:
                raise LifecycleError(f"no fault to reset (state {self._state.name})")
            self._fault = None
            self._estop_pending = None
            self._state = BusState.CONFIGURED if self._bus is not None else BusState.UNCONFIGURED
            self._event("fault_reset", "fault cleared by operator")

    def close(self) -> None:
        """Safe-stop if armed, then release the bus (if we opened it)."""
        with self._lock:
            if self._state is BusState.ARMED:
                self._safe_sequence()
                self._event("disarmed", "closed while armed: damped and motor mode exited",
                            level="warning")
            self.uninstall_sigint_handler()
            if self._bus is not None and self._owns_bus:
                self._bus.shutdown()
            self._bus = None
            self._state = BusState.CLOSED

    def __enter__(self) -> "DriveBus":
        if self._state is BusState.UNCONFIGURED:
            self.configure()
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    # ---------------------------------------------------------------- SIGINT
    def install_sigint_handler(self) -> None:
        """First Ctrl-C: :meth:`estop` ('SIGINT'); a second one goes to the
        previous handler (KeyboardInterrupt by default).  Main thread only."""
        self._sigint.install()

    def uninstall_sigint_handler(self) -> None:
        self._sigint.uninstall()

    # ------------------------------------------------------------- internals
    def _command_frames(self, commands) -> list[bytes]:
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
        return frames

    @contextmanager
    def _faults_to_safe_state(self):
        """Whatever goes wrong inside a cycle ends in the safe state: drive faults
        are raised as they are, CAN errors become :class:`BusErrorFault`, anything
        else :class:`CycleErrorFault` (cause chained)."""
        try:
            yield
        except DriveFault:
            raise
        except can.CanError as e:
            self._fail_from(BusErrorFault(f"CAN error during cycle: {e}"), e)
        except Exception as e:  # the hook (simulated world), the recorder, a bug
            self._fail_from(CycleErrorFault(f"unexpected error during cycle: {e!r}"), e)
        except BaseException as e:  # KeyboardInterrupt, SystemExit: safe first, then go on
            self._enter_fault(CycleErrorFault(f"interrupted during cycle: {e!r}"))
            raise

    def _fail_from(self, fault: DriveFault, cause: BaseException):
        try:
            self._fail(fault)
        except DriveFault as f:
            raise f from cause

    def _transact(self, frames: Sequence[bytes], on_sent: Callable[[], None] | None = None
                  ) -> tuple[Replies, int, int | None]:
        """One transaction (:meth:`FrameIO.transact`) with this thread marked as
        doing the bus' I/O (an e-stop from the hook only sets the pending flag)."""
        hook = on_sent if on_sent is not None else self.on_sent
        prev, self._io_thread = self._io_thread, threading.get_ident()
        try:
            return self._frames.transact(self._bus, frames, hook)
        finally:
            self._io_thread = prev

    def _update_states(self, replies: Replies, t_ns: int, check: bool) -> CycleResult:
        """Book the replies, record them; with ``check`` fault on a bad reply, a
        silent bus or a drive that missed K replies in a row."""
        book = self._replies
        missing, status_changed = book.update(replies)
        if self.recorder is not None and len(missing) < len(self.drives):
            log_states(self.recorder, self.names, book.last, t_ns, status_changed)
        if check and (fault := book.check(replies)) is not None:
            self._fail(fault)
        return CycleResult(t_ns, tuple(book.last), tuple(missing))

    def _check_estop_pending(self, raise_: bool = True) -> None:
        reason = self._estop_pending
        if reason is None or self._state is BusState.CLOSED:
            return
        if self._state is BusState.FAULTED:
            if raise_ and self._fault is not None:
                raise self._fault.again()
            return
        fault = EmergencyStop(reason)
        if raise_:
            self._fail(fault)
        else:
            self._enter_fault(fault)

    def _fail(self, fault: DriveFault):
        self._enter_fault(fault)
        raise self._fault.again() if self._fault is not fault else fault

    def _enter_fault(self, fault: DriveFault) -> None:
        """Safe state (if a bus is open) and FAULTED.  Idempotent."""
        if self._state is BusState.FAULTED:
            return
        ok = True
        if self._bus is not None and self._state in (BusState.CONFIGURED, BusState.ARMED):
            ok = self._safe_sequence()
        if not ok:
            fault = type(fault)(fault.reason, fault.drive, safe_state_reached=False)
        self._fault = fault
        self._state = BusState.FAULTED
        self._event(fault.kind, str(fault), drive=fault.drive, level="error")

    def _safe_sequence(self) -> bool:
        """Damping command (Kp=0, Kd=damping, tau_ff=0) to every drive for
        ``safe_damping_cycles`` transactions, then exit motor mode.  Best
        effort: every frame is attempted even if some fail.  True if all sent."""
        ok = True
        for frames in self.member_safe_frames():
            ok &= self._best_effort(frames)
        return ok

    def _best_effort(self, frames: list[bytes]) -> bool:
        prev, self._io_thread = self._io_thread, threading.get_ident()
        try:
            return self._frames.send_best_effort(self._bus, frames, self.on_sent)
        finally:
            self._io_thread = prev

    def _event(self, kind: str, message: str, drive: str | None = None,
               level: str = "info") -> None:
        log_event(self.recorder, self._time_ns, kind, message, drive=drive, level=level)
