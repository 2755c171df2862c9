"""The lifecycle policy of MIT drives on CAN, written once: :class:`DriveLifecycle`.

:class:`~drivers.drive_bus.DriveBus` (one python-can bus) and
:class:`~drivers.drive_group.DriveGroup` (several member buses as one) share the state
machine (UNCONFIGURED → CONFIGURED → ARMED, FAULTED, CLOSED), the fault / e-stop / safe
state policy and the SIGINT e-stop.  As in python-can's ``BusABC`` the public methods here
own that policy and each backend overrides a few small hooks:

* :meth:`_buses` -- the :class:`~drivers.bus_member.GroupMember` buses that carry the frames
  (a bus: itself; a group: its members); transactions and the safe sequence go through
  their ``member_*`` halves, every bus sending before the lock-step hook runs once;
* :meth:`_open` / :meth:`_close_io` -- open / release the python-can bus(es);
* :meth:`_command_frames` -- one cycle's commands checked, clamped, packed (per bus);
* :meth:`_book` -- book a transaction's replies into a :class:`CycleResult`;
* :meth:`_pipelined` -- whether a live cycle books the previous cycle's replies before it
  sends (``BusConfig.pipelined``, see :meth:`DriveLifecycle.cycle`);
* :meth:`_named`, :meth:`_send_error`, :meth:`_send_failed`, :meth:`_where` -- how a fault,
  a send error and the "armed" event name the bus they come from.
"""
from __future__ import annotations

import enum
import threading
import time
from contextlib import contextmanager
from typing import TYPE_CHECKING, Callable, Mapping, Sequence

import can

from .bus_recording import log_event
from .command_frames import commands_from_arrays
from .faults import (BusErrorFault, CycleErrorFault, DriveFault, EmergencyStop, InvalidCommandFault,
                     LifecycleError, NonFiniteCommandFault, WatchdogFault)
from .joint_command import JointCommand
from .joint_states import CycleResult
from .mit_protocol import ENTER_MOTOR_MODE, EXIT_MOTOR_MODE
from .sigint_estop import SigintEstop

if TYPE_CHECKING:
    from .bus_member import GroupMember
    from .frame_io import Replies

__all__ = ["BusState", "DriveLifecycle"]

#: one transaction's outcome per bus: (replies, t_ns at send, reply latency ns or None)
Results = list[tuple["Replies", int, "int | None"]]


class BusState(enum.Enum):
    UNCONFIGURED = "unconfigured"
    CONFIGURED = "configured"
    ARMED = "armed"
    FAULTED = "faulted"
    CLOSED = "closed"


class DriveLifecycle:
    """States, faults, safe state and e-stop of drives on one or more CAN buses."""

    _noun = "bus"  #: what a LifecycleError calls the object

    def _init_lifecycle(self, on_sent: Callable[[], None] | None,
                        time_ns: Callable[[], int]) -> None:
        self.on_sent = on_sent
        self._time_ns = time_ns
        self._state = BusState.UNCONFIGURED
        self._fault: DriveFault | None = None
        self._lock = threading.RLock()
        self._io_thread: int | None = None
        self._estop_pending: str | None = None
        #: pipelined cycles: per bus (t_ns, monotonic ns) of the last send, replies not booked
        self._inflight: list[tuple[int, int]] | None = None
        self._sigint = SigintEstop(lambda: self.estop("SIGINT"), lambda: (
            self._estop_pending is not None or self._state is BusState.FAULTED))

    # ------------------------------------------------------------------ hooks
    def _buses(self) -> Sequence[GroupMember]:
        raise NotImplementedError

    def _open(self) -> None:
        """Open the python-can bus(es) (configure)."""
        raise NotImplementedError

    def _on_configured(self) -> None:
        """Events after configure (none by default)."""

    def _close_io(self) -> None:
        raise NotImplementedError

    def _command_frames(self, commands) -> list[list[bytes]]:
        raise NotImplementedError

    def _book(self, results: Results, check: bool) -> CycleResult:
        raise NotImplementedError

    def _pipelined(self) -> bool:
        """Live cycles (no lock-step hook) book the previous cycle's replies, then send."""
        return False

    def _named(self, fault: DriveFault, member: GroupMember) -> DriveFault:
        """``fault`` of ``member`` as this object reports it."""
        return fault

    def _send_error(self, member: GroupMember, error: can.CanError):
        """A send error on ``member`` inside a transaction (re-raised as it is)."""
        raise error

    def _send_failed(self, error: can.CanError, what: str):
        """A send error while arming / cycling (default: as any CAN error in a cycle)."""
        raise error

    def _where(self) -> str:
        return ""

    # ------------------------------------------------------------------ state
    @property
    def state(self) -> BusState:
        return self._state

    @property
    def fault(self) -> DriveFault | None:
        """The fault that put the bus(es) in FAULTED, if any."""
        return self._fault

    def _set_state(self, state: BusState) -> None:
        self._state = state

    def _require(self, *states: BusState, action: str) -> None:
        if self._state in states:
            return
        if self._state is BusState.FAULTED and self._fault is not None:
            raise LifecycleError(f"cannot {action}: {self._noun} is FAULTED ({self._fault}); "
                                 "call reset_fault() first")
        allowed = " or ".join(s.name for s in states)
        raise LifecycleError(f"cannot {action} in state {self._state.name} (needs {allowed})")

    @contextmanager
    def _doing_io(self):
        """This thread does the I/O meanwhile: an e-stop from it only sets the pending flag."""
        prev, self._io_thread = self._io_thread, threading.get_ident()
        try:
            yield prev
        finally:
            self._io_thread = prev

    @contextmanager
    def _operation(self):
        """Hold the bus(es) for one public operation.  While it runs, an e-stop from this
        same thread (signal handler, lock-step hook) only sets the pending flag; the
        operation checks it after its I/O and once more on the way out, so no command can
        follow an e-stop."""
        with self._lock:
            with self._doing_io() as prev:
                yield
            if prev is None:
                self._check_estop_pending()

    # ------------------------------------------------------------- lifecycle
    def configure(self) -> None:
        """Open the CAN bus(es) (where none was given) and go to CONFIGURED."""
        with self._operation():
            self._require(BusState.UNCONFIGURED, action="configure")
            if self._estop_pending is not None:
                raise LifecycleError(f"e-stop pending ({self._estop_pending}); reset_fault() first")
            self._open()
            self._set_state(BusState.CONFIGURED)
            self._on_configured()

    def read_states(self) -> CycleResult:
        """CONFIGURED only: query every drive (exit-motor-mode frame, a no-op at rest) and
        return the replies.  Missing replies are reported, not faults."""
        with self._operation():
            self._require(BusState.CONFIGURED, action="read states")
            return self._book(self._transact(self._each(EXIT_MOTOR_MODE)), check=False)

    def arm(self) -> CycleResult:
        """CONFIGURED -> ARMED: enter motor mode on every drive.  Every drive must answer
        with a reply inside its limits, otherwise every drive goes to the safe state."""
        with self._operation():
            self._require(BusState.CONFIGURED, action="arm")
            self._check_estop_pending()
            for m in self._buses():
                m.member_reset_watchdog()
            with self._faults_to_safe_state():  # enter-motor-mode may have reached the drives
                try:
                    results = self._transact(self._each(ENTER_MOTOR_MODE))
                except can.CanError as e:
                    self._send_failed(e, "send failed while arming")
                self._set_state(BusState.ARMED)
                for m, (replies, _, _) in zip(self._buses(), results):
                    missing = [d.name for i, d in enumerate(m.drives) if i not in replies]
                    if missing:
                        self._fail(self._named(WatchdogFault(
                            f"no reply to enter-motor-mode (missing: {missing})", missing[0]), m))
                self._event("armed", "motor mode entered on all drives" + self._where())
                for m in self._buses():
                    m.stats.break_period()
                result = self._book(results, check=True)
                self._check_estop_pending()
                return result

    def cycle(self, commands: Sequence[JointCommand] | Mapping[str, JointCommand],
              on_sent: Callable[[], None] | None = None,
              before_send: Callable[[], object] | None = None) -> CycleResult:
        """ARMED only: send one command per drive (in drive order, or by name), call the
        lock-step hook once, collect the replies.  Returns the decoded states.

        ``on_sent`` overrides the hook given at construction for this cycle only; in
        simulation give the hook to the constructor so that the safe-state transactions
        after a fault step the emulators too.  Raises a :class:`DriveFault` (after the
        safe state) on any fault, and the same fault again on every call while FAULTED.

        Pipelined (:meth:`_pipelined`, a live bus without a hook): the cycle first books the
        replies to the previous cycle's commands (waiting for them until ``reply_timeout_s``
        after they were sent; the watchdog and the reply checks act on them), then calls
        ``before_send`` (the loop's clock: commands leave on its tick) and sends; it returns
        the booked states, one period old.  The replies are in flight while the caller
        computes the next command, so a period must hold the larger of the wire's time and
        the host's computation, not their sum (3 drives on 1 Mbit/s take ~0.7 ms of wire)."""
        with self._operation():
            start = time.monotonic_ns()
            self._check_estop_pending()
            if self._state is BusState.FAULTED and self._fault is not None:
                raise self._fault.again()  # a loop that ignored the fault sees it again
            self._require(BusState.ARMED, action="send commands")
            with self._faults_to_safe_state():
                frames = self._command_frames(commands)
                if (on_sent if on_sent is not None else self.on_sent) is None \
                        and self._pipelined():
                    return self._pipelined_cycle(frames, before_send)
                if before_send is not None:
                    before_send()
                self._check_estop_pending()  # last chance before the frames go out
                try:
                    results = self._transact(frames, on_sent)
                except can.CanError as e:
                    self._send_failed(e, "send failed")
                self._check_estop_pending()
                result = self._book(results, check=True)
                end = time.monotonic_ns()
                for m, (_, _, latency) in zip(self._buses(), results):
                    m.stats.record_cycle(start, end, latency)
                return result

    def _pipelined_cycle(self, frames, before_send) -> CycleResult:
        result = self._book_inflight(check=True)
        if before_send is not None:
            before_send()
        self._check_estop_pending()  # last chance before the frames go out
        with self._doing_io():
            sent = []
            try:
                for m, f in zip(self._buses(), frames):
                    try:
                        sent.append(m.member_send(f))
                    except can.CanError as e:
                        self._send_error(m, e)
            except can.CanError as e:
                self._send_failed(e, "send failed")
        self._inflight = sent
        return result

    def _book_inflight(self, check: bool) -> CycleResult:
        """Collect and book the replies to the last pipelined send (the last states, nothing
        missing, if none is in flight: the first cycle after arming)."""
        inflight, self._inflight = self._inflight, None
        if inflight is None:
            return CycleResult(self._time_ns(), tuple(self.last_states), ())
        with self._doing_io():
            results = []
            for m, (t_ns, t0) in zip(self._buses(), inflight):
                replies, latency = m.member_collect(t0, hooked=False)
                results.append((replies, t_ns, latency))
        self._check_estop_pending()
        result = self._book(results, check=check)
        end = time.monotonic_ns()
        for m, (_, _, latency), (_, t0) in zip(self._buses(), results, inflight):
            m.stats.record_cycle(t0, end, latency)   # periods between sends: the ticks
        return result

    def cycle_arrays(self, position, velocity=0.0, kp=0.0, kd=0.0, torque_ff=0.0,
                     on_sent: Callable[[], None] | None = None,
                     before_send: Callable[[], object] | None = None) -> CycleResult:
        """:meth:`cycle` from arrays (or scalars broadcast to all joints).  Arrays that do
        not fit, or hold a bool, a string, NaN / inf or a negative gain fault the bus(es)
        as a bad command in :meth:`cycle` does (nothing of the cycle is sent)."""
        if self._state is not BusState.ARMED:  # cycle() says why
            return self.cycle([JointCommand()] * len(self.drives), on_sent, before_send)
        try:
            cmds = commands_from_arrays(self.drives, position, velocity, kp, kd, torque_ff)
        except (InvalidCommandFault, NonFiniteCommandFault) as f:
            with self._operation():
                self._fail(f)
        return self.cycle(cmds, on_sent, before_send)

    def trip(self, fault: DriveFault) -> None:
        """Put every drive in the safe state because of ``fault`` (raised by a layer above:
        e.g. a stale sensor) and raise it; FAULTED afterwards."""
        with self._operation():
            if self._state is BusState.FAULTED and self._fault is not None:
                raise self._fault.again()
            self._fail(fault)

    def disarm(self) -> None:
        """ARMED -> CONFIGURED through the safe sequence (damping, exit)."""
        with self._operation():
            self._require(BusState.ARMED, action="disarm")
            if self._inflight is not None:     # the last commands' replies, not stale frames
                self._book_inflight(check=False)
            ok = self._safe_sequence()
            self._set_state(BusState.CONFIGURED)
            self._event("disarmed", "damped and motor mode exited" if ok
                        else "disarmed; some safe-state frames failed",
                        level="info" if ok else "warning")

    def estop(self, reason: str = "software e-stop") -> None:
        """Software e-stop: safe state on every drive, state FAULTED; the next (or the
        current, when called from inside a cycle, e.g. from the hook or a signal handler)
        :meth:`cycle` raises :class:`EmergencyStop`.  Thread safe; from another thread it
        waits for a running cycle to end."""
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
            opened = all(m.member_open for m in self._buses())
            self._set_state(BusState.CONFIGURED if opened else BusState.UNCONFIGURED)
            self._event("fault_reset", "fault cleared by operator")

    def close(self) -> None:
        """Safe-stop if armed, then release the bus(es) (those opened here)."""
        with self._lock:
            if self._state is BusState.ARMED:
                self._safe_sequence()
                self._event("disarmed", "closed while armed: damped and motor mode exited",
                            level="warning")
            self.uninstall_sigint_handler()
            self._close_io()
            self._state = BusState.CLOSED

    def __enter__(self):
        if self._state is BusState.UNCONFIGURED:
            self.configure()
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def install_sigint_handler(self) -> None:
        """First Ctrl-C: :meth:`estop` ('SIGINT'); a second one goes to the previous handler
        (KeyboardInterrupt by default).  Main thread only."""
        self._sigint.install()

    def uninstall_sigint_handler(self) -> None:
        self._sigint.uninstall()

    # ------------------------------------------------------------- internals
    def _each(self, frame: bytes) -> list[list[bytes]]:
        """``frame`` to every drive of every bus."""
        return [[frame] * len(m.drives) for m in self._buses()]

    def _transact(self, frames: Sequence[Sequence[bytes]],
                  on_sent: Callable[[], None] | None = None) -> Results:
        """Send on every bus, run the hook once, collect every bus's replies."""
        hook = on_sent if on_sent is not None else self.on_sent
        with self._doing_io():
            sent = []
            for m, f in zip(self._buses(), frames):
                try:
                    sent.append(m.member_send(f))
                except can.CanError as e:
                    self._send_error(m, e)
            if hook is not None:
                hook()
            out = []
            for m, (t_ns, t0) in zip(self._buses(), sent):
                replies, latency = m.member_collect(t0, hooked=hook is not None)
                out.append((replies, t_ns, latency))
            return out

    @contextmanager
    def _faults_to_safe_state(self):
        """Whatever goes wrong inside a cycle ends in the safe state: drive faults are
        raised as they are, CAN errors become :class:`BusErrorFault`, anything else
        :class:`CycleErrorFault` (cause chained)."""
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
        """Safe state on every open bus, then FAULTED.  Idempotent."""
        if self._state is BusState.FAULTED:
            return
        ok = True
        self._inflight = None            # their replies are drained (stale) by the safe sequence
        if self._state in (BusState.CONFIGURED, BusState.ARMED):
            ok = self._safe_sequence()
        if not ok:
            fault = type(fault)(fault.reason, fault.drive, safe_state_reached=False)
        self._fault = fault
        self._set_state(BusState.FAULTED)
        self._event(fault.kind, str(fault), drive=fault.drive, level="error")

    def _safe_sequence(self) -> bool:
        """Damping command (Kp=0, Kd=damping, tau_ff=0) to every drive of every open bus
        for ``safe_damping_cycles`` transactions, then exit motor mode; each step sent on
        all buses before the hook runs once and the replies are taken.  Best effort: every
        frame is attempted even if some fail.  True if all were sent."""
        members = [m for m in self._buses() if m.member_open]
        steps = [m.member_safe_frames() for m in members]
        hook, ok = self.on_sent, True
        with self._doing_io():
            for k in range(max((len(s) for s in steps), default=0)):
                now = [(m, s[k]) for m, s in zip(members, steps) if k < len(s)]
                for m, frames in now:
                    ok &= m.member_send_all(frames)
                if hook is not None:
                    try:
                        hook()
                    except Exception:  # noqa: BLE001 - the safe state goes on
                        pass
                for m, _ in now:
                    m.member_collect_any(hooked=hook is not None)
        return ok

    def _event(self, kind: str, message: str, drive: str | None = None,
               level: str = "info") -> None:
        log_event(self.recorder, self._time_ns, kind, message, drive=drive, level=level)
