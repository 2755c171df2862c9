"""MIT-mode drives on several CAN buses as one: :class:`DriveGroup`.

At 1 kHz five drives need more wire time than one classic 1 Mbit/s bus has
(:mod:`drivers.can_timing`), so an arm splits its drives over channels.  A
:class:`DriveGroup` holds one :class:`~drivers.drive_bus.DriveBus` per channel (each with
its own python-can bus) and presents the interface of one: the same lifecycle
(UNCONFIGURED → CONFIGURED → ARMED, FAULTED, CLOSED), ``cycle`` / ``cycle_arrays`` with
commands and results in the robot's joint order, ``read_states``, ``arm``, ``trip``,
``disarm``, ``estop``, ``reset_fault``, ``close``, ``state``, ``fault``, ``last_states``,
``recorder``.

One cycle sends every bus's commands first, then runs the lock-step hook once (simulation:
the world steps once for all buses), then collects every bus's replies — the wires carry
their frames concurrently, so a cycle takes about as long as the slowest bus, not the sum.

As in python-can's ``BusABC`` and in :class:`~drivers.drive_bus.DriveBus`, the public
methods own the policy, here over all buses: any fault on any bus (watchdog, bad reply,
send error, a bad command, an e-stop, :meth:`DriveGroup.trip`) puts *every* drive of every
bus in the safe state together — damping (Kp=0, Kd=damping, tau_ff=0) on all buses, then
exit motor mode on all — and raises the fault, its reason naming the channel.  The member
buses do only their share of each transaction (:mod:`drivers.bus_member`).

Per-bus statistics (cycles, missed replies, reply latency, frame counters) are
:attr:`DriveGroup.stats` (``{channel: CycleStats}``) and :meth:`DriveGroup.bus_stats`
(``{channel: summary dict}``); :meth:`DriveGroup.log_stats` writes them to the recorder's
``/bus/stats`` topic.  Reply latency is measured as the host collects: bus after bus, so a
later bus's latency includes the wait for the earlier ones.
"""
from __future__ import annotations

import threading
import time
from contextlib import contextmanager
from typing import Callable, Mapping, Sequence

import can

from .bus_recording import BusRecorder, log_event, log_references, log_states
from .bus_stats import CycleStats
from .command_frames import CommandPacker, commands_from_arrays
from .drive_bus import BusState, DriveBus
from .drive_config import DriveBusConfig, DriveSpec
from .faults import (BusErrorFault, CycleErrorFault, DriveFault, EmergencyStop,
                     InvalidCommandFault, LifecycleError, NonFiniteCommandFault, WatchdogFault)
from .joint_command import JointCommand
from .joint_states import CycleResult, JointState
from .mit_protocol import ENTER_MOTOR_MODE, EXIT_MOTOR_MODE
from .sigint_estop import SigintEstop

__all__ = ["DriveGroup", "on_channel"]


def on_channel(fault: DriveFault, channel: str) -> DriveFault:
    """``fault`` with its reason naming the bus it came from."""
    return type(fault)(f"on {channel}: {fault.reason}", fault.drive,
                       safe_state_reached=fault.safe_state_reached)


class DriveGroup:
    """Drives on several CAN buses, one :class:`DriveBus` per channel.

    :param configs: one :class:`DriveBusConfig` per bus (distinct channels, distinct drive
        names).
    :param buses: an existing python-can bus per config (None: the member opens
        ``config.bus.interface`` / ``channel`` in :meth:`configure`).
    :param joint_names: the robot's joint order of commands and results (default: the
        configs' drives in order); every drive exactly once.
    :param on_sent: lock-step hook, called once per transaction after every bus has sent.
    :param time_ns: clock of the timestamps (a sim clock's ``now_ns`` in simulation).
    :param recorder: optional :class:`BusRecorder` (frames of every bus, the states and
        references of all joints at once, events, ``/bus/stats``).
    """

    def __init__(self, configs: Sequence[DriveBusConfig],
                 buses: Sequence[can.BusABC | None] | None = None, *,
                 joint_names: Sequence[str] | None = None,
                 on_sent: Callable[[], None] | None = None,
                 time_ns: Callable[[], int] = time.monotonic_ns,
                 recorder: BusRecorder | None = None, stats_window: int = 10000):
        configs = tuple(configs)
        buses = tuple(buses) if buses is not None else (None,) * len(configs)
        if not configs or len(buses) != len(configs):
            raise ValueError(f"{len(configs)} bus configs and {len(buses)} buses: need one "
                             "bus (or None) per config, at least one")
        channels = [c.bus.channel for c in configs]
        if len(set(channels)) != len(channels):
            raise ValueError(f"channels must be distinct: {channels}")
        self.members: tuple[DriveBus, ...] = tuple(
            DriveBus(c, b, time_ns=time_ns, recorder=recorder, stats_window=stats_window)
            for c, b in zip(configs, buses))
        by_name = {d.name: d for c in configs for d in c.drives}
        own = [d.name for c in configs for d in c.drives]
        names = tuple(own if joint_names is None else joint_names)
        if len(by_name) != len(own) or sorted(names) != sorted(own):
            raise ValueError(f"joint names {list(names)} must name every drive of the buses "
                             f"{own} once")
        self.names: tuple[str, ...] = names
        self.drives: tuple[DriveSpec, ...] = tuple(by_name[n] for n in names)
        index = {n: j for j, n in enumerate(names)}
        #: per member, the joint index of each of its drives
        self._slots = tuple(tuple(index[d.name] for d in m.drives) for m in self.members)
        self._packer = CommandPacker(self.drives)
        self.on_sent = on_sent
        self._time_ns = time_ns
        self._recorder = recorder
        self._state = BusState.UNCONFIGURED
        self._fault: DriveFault | None = None
        self._lock = threading.RLock()
        self._io_thread: int | None = None
        self._estop_pending: str | None = None
        self._sigint = SigintEstop(lambda: self.estop("SIGINT"), lambda: (
            self._estop_pending is not None or self._state is BusState.FAULTED))

    # ------------------------------------------------------------------ state
    @property
    def channels(self) -> tuple[str, ...]:
        return tuple(m.channel for m in self.members)

    @property
    def recorder(self) -> BusRecorder | None:
        return self._recorder

    @recorder.setter
    def recorder(self, recorder: BusRecorder | None) -> None:
        self._recorder = recorder
        for m in self.members:
            m.recorder = recorder

    @property
    def state(self) -> BusState:
        return self._state

    @property
    def fault(self) -> DriveFault | None:
        return self._fault

    @property
    def last_states(self) -> tuple[JointState, ...]:
        return self._in_joint_order([m.last_states for m in self.members])

    @property
    def stats(self) -> dict[str, CycleStats]:
        """Each bus's :class:`CycleStats` by channel."""
        return {m.channel: m.stats for m in self.members}

    def bus_stats(self) -> dict[str, dict]:
        """Each bus's statistics summary (cycles, period, latency, frames, missed replies)
        by channel, cumulative since the group was made."""
        return {m.channel: m.stats.summary() for m in self.members}

    def log_stats(self) -> None:
        """One ``/bus/stats`` message per bus to the recorder (if it takes them); never raises."""
        rec = self._recorder
        if rec is None or not hasattr(rec, "log_bus_stats"):
            return
        t_ns = self._time_ns()
        for channel, summary in self.bus_stats().items():
            try:
                rec.log_bus_stats(channel, summary, t_ns)
            except Exception:  # noqa: BLE001 - statistics must never stop the arm
                pass

    # ------------------------------------------------------------- lifecycle
    def configure(self) -> None:
        """Configure every bus (each opens its python-can bus if none was given)."""
        with self._operation():
            self._require(BusState.UNCONFIGURED, action="configure")
            if self._estop_pending is not None:
                raise LifecycleError(f"e-stop pending ({self._estop_pending}); reset_fault() first")
            for m in self.members:
                try:
                    m.configure()
                except DriveFault as f:
                    raise on_channel(f, m.channel) from f
            self._set_state(BusState.CONFIGURED)

    def read_states(self) -> CycleResult:
        """CONFIGURED only: query every drive on every bus (exit motor mode, a no-op at
        rest); missing replies are reported, not faults."""
        with self._operation():
            self._require(BusState.CONFIGURED, action="read states")
            results = self._transact([[EXIT_MOTOR_MODE] * len(m.drives) for m in self.members])
            return self._book(results, check=False)

    def arm(self) -> CycleResult:
        """CONFIGURED -> ARMED: motor mode on every drive of every bus; every drive must
        answer inside its limits, else every bus goes to the safe state."""
        with self._operation():
            self._require(BusState.CONFIGURED, action="arm")
            self._check_estop_pending()
            for m in self.members:
                m.member_reset_watchdog()
            with self._faults_to_safe_state():
                results = self._transact([[ENTER_MOTOR_MODE] * len(m.drives)
                                          for m in self.members])
                self._set_state(BusState.ARMED)
                for m, (replies, _, _) in zip(self.members, results):
                    missing = [d.name for i, d in enumerate(m.drives) if i not in replies]
                    if missing:
                        self._fail(WatchdogFault(f"on {m.channel}: no reply to enter-motor-mode "
                                                 f"(missing: {missing})", missing[0]))
                self._event("armed", "motor mode entered on all drives of "
                            + ", ".join(self.channels))
                for m in self.members:
                    m.stats.break_period()
                result = self._book(results, check=True)
                self._check_estop_pending()
                return result

    def cycle(self, commands: Sequence[JointCommand] | Mapping[str, JointCommand],
              on_sent: Callable[[], None] | None = None) -> CycleResult:
        """ARMED only: one command per joint (joint order, or by name) to every bus, the
        hook once, every bus's replies; the states in joint order.  Any fault: every bus
        to the safe state, then the fault (and again on every call while FAULTED)."""
        with self._operation():
            start = time.monotonic_ns()
            self._check_estop_pending()
            if self._state is BusState.FAULTED and self._fault is not None:
                raise self._fault.again()
            self._require(BusState.ARMED, action="send commands")
            with self._faults_to_safe_state():
                frames = self._command_frames(commands)
                self._check_estop_pending()  # last chance before the frames go out
                results = self._transact(frames, on_sent)
                self._check_estop_pending()
                result = self._book(results, check=True)
                end = time.monotonic_ns()
                for m, (_, _, latency) in zip(self.members, results):
                    m.stats.record_cycle(start, end, latency)
                return result

    def cycle_arrays(self, position, velocity=0.0, kp=0.0, kd=0.0, torque_ff=0.0,
                     on_sent: Callable[[], None] | None = None) -> CycleResult:
        """:meth:`cycle` from arrays in joint order (or scalars for all joints); arrays that
        do not fit or hold a non-number, NaN / inf or a negative gain fault every bus."""
        if self._state is not BusState.ARMED:  # cycle() says why
            return self.cycle([JointCommand()] * len(self.drives), on_sent)
        try:
            cmds = commands_from_arrays(self.drives, position, velocity, kp, kd, torque_ff)
        except (InvalidCommandFault, NonFiniteCommandFault) as f:
            with self._operation():
                self._fail(f)
        return self.cycle(cmds, on_sent)

    def trip(self, fault: DriveFault) -> None:
        """Every bus to the safe state because of ``fault`` (from a layer above), then raise it."""
        with self._operation():
            if self._state is BusState.FAULTED and self._fault is not None:
                raise self._fault.again()
            self._fail(fault)

    def disarm(self) -> None:
        """ARMED -> CONFIGURED through the safe sequence on every bus."""
        with self._operation():
            self._require(BusState.ARMED, action="disarm")
            ok = self._safe_sequence()
            self._set_state(BusState.CONFIGURED)
            self._event("disarmed", "damped and motor mode exited" if ok
                        else "disarmed; some safe-state frames failed",
                        level="info" if ok else "warning")

    def estop(self, reason: str = "software e-stop") -> None:
        """Software e-stop of every bus (see :meth:`DriveBus.estop`): thread safe; from
        inside a cycle (hook, signal handler) the cycle raises :class:`EmergencyStop`."""
        if self._estop_pending is None:
            self._estop_pending = reason
        if self._io_thread == threading.get_ident():
            return
        with self._lock:
            self._check_estop_pending(raise_=False)

    def reset_fault(self) -> None:
        """FAULTED -> CONFIGURED on every bus (drives out of motor mode; re-arm to use)."""
        with self._lock:
            if self._state is not BusState.FAULTED and self._estop_pending is None:
                raise LifecycleError(f"no fault to reset (state {self._state.name})")
            self._fault = None
            self._estop_pending = None
            opened = all(m.member_open for m in self.members)
            self._set_state(BusState.CONFIGURED if opened else BusState.UNCONFIGURED)
            self._event("fault_reset", "fault cleared by operator")

    def close(self) -> None:
        """Safe-stop every bus if armed, then close every bus."""
        with self._lock:
            if self._state is BusState.ARMED:
                self._safe_sequence()
                self._event("disarmed", "closed while armed: damped and motor mode exited",
                            level="warning")
            self.uninstall_sigint_handler()
            for m in self.members:
                m.member_mark(BusState.CONFIGURED if m.member_open else BusState.UNCONFIGURED)
                try:
                    m.close()
                except Exception:  # noqa: BLE001 - close the other buses too
                    pass
            self._state = BusState.CLOSED

    def __enter__(self) -> "DriveGroup":
        if self._state is BusState.UNCONFIGURED:
            self.configure()
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def install_sigint_handler(self) -> None:
        """First Ctrl-C: :meth:`estop` ('SIGINT') of every bus.  Main thread only."""
        self._sigint.install()

    def uninstall_sigint_handler(self) -> None:
        self._sigint.uninstall()

    # ------------------------------------------------------------- internals
    def _in_joint_order(self, per_member: Sequence[Sequence]) -> tuple:
        out: list = [None] * len(self.names)
        for slots, items in zip(self._slots, per_member):
            for j, x in zip(slots, items):
                out[j] = x
        return tuple(out)

    def _set_state(self, state: BusState) -> None:
        self._state = state
        for m in self.members:
            m.member_mark(state, self._fault)

    def _require(self, *states: BusState, action: str) -> None:
        if self._state in states:
            return
        if self._state is BusState.FAULTED and self._fault is not None:
            raise LifecycleError(f"cannot {action}: drive group is FAULTED ({self._fault}); "
                                 "call reset_fault() first")
        allowed = " or ".join(s.name for s in states)
        raise LifecycleError(f"cannot {action} in state {self._state.name} (needs {allowed})")

    @contextmanager
    def _operation(self):
        """Hold the group for one public operation (an e-stop from this thread meanwhile
        only sets the pending flag, checked after the I/O and on the way out)."""
        with self._lock:
            prev = self._io_thread
            self._io_thread = threading.get_ident()
            try:
                yield
            finally:
                self._io_thread = prev
            if prev is None:
                self._check_estop_pending()

    @contextmanager
    def _faults_to_safe_state(self):
        """Whatever goes wrong inside a transaction ends with every bus in the safe state."""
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

    def _command_frames(self, commands) -> list[list[bytes]]:
        """Each bus's frames of one cycle (checked, clamped, packed; a bad command faults
        every bus and nothing is sent); the references of all joints to the recorder."""
        try:
            cmds = self._packer.ordered(commands)
            frames, refs = [], []
            for m, slots in zip(self.members, self._slots):
                f, r = m.member_pack([cmds[j] for j in slots])
                frames.append(f)
                refs.append(r)
        except (InvalidCommandFault, NonFiniteCommandFault) as f:
            self._fail(f)
        if self._recorder is not None:
            log_references(self._recorder, self.names, self._in_joint_order(refs),
                           self._time_ns())
        return frames

    def _transact(self, frames: Sequence[Sequence[bytes]],
                  on_sent: Callable[[], None] | None = None) -> list[tuple[dict, int, int | None]]:
        """Send on every bus, run the hook once, collect every bus's replies:
        [(replies, t_ns at send, latency ns or None)] per member.  A send error is raised
        as a can.CanError naming the channel."""
        hook = on_sent if on_sent is not None else self.on_sent
        prev, self._io_thread = self._io_thread, threading.get_ident()
        try:
            sent = []
            for m, f in zip(self.members, frames):
                try:
                    sent.append(m.member_send(f))
                except can.CanError as e:
                    raise can.CanOperationError(f"send failed on {m.channel}: {e}") from e
            if hook is not None:
                hook()
            out = []
            for m, (t_ns, t0) in zip(self.members, sent):
                replies, latency = m.member_collect(t0, hooked=hook is not None)
                out.append((replies, t_ns, latency))
            return out
        finally:
            self._io_thread = prev

    def _book(self, results, check: bool) -> CycleResult:
        """Book every bus's replies, record the states of all joints; with ``check`` the
        first bus's fault (in channel order) faults every bus."""
        states, missing, changed, fault = [], set(), False, None
        for m, (replies, _, _) in zip(self.members, results):
            st, miss, ch, f = m.member_book(replies, check)
            states.append(st)
            missing.update(miss)
            changed |= ch
            if f is not None and fault is None:
                fault = on_channel(f, m.channel)
        joint_states = self._in_joint_order(states)
        t_ns = results[0][1]
        if self._recorder is not None and len(missing) < len(self.names):
            log_states(self._recorder, self.names, joint_states, t_ns, changed)
        if fault is not None:
            self._fail(fault)
        return CycleResult(t_ns, joint_states, tuple(n for n in self.names if n in missing))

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
        """Safe state on every open bus, then FAULTED (every member too).  Idempotent."""
        if self._state is BusState.FAULTED:
            return
        ok = True
        if self._state in (BusState.CONFIGURED, BusState.ARMED):
            ok = self._safe_sequence()
        if not ok:
            fault = type(fault)(fault.reason, fault.drive, safe_state_reached=False)
        self._fault = fault
        self._set_state(BusState.FAULTED)
        self._event(fault.kind, str(fault), drive=fault.drive, level="error")

    def _safe_sequence(self) -> bool:
        """Damping on every bus, then exit motor mode on every bus, each step sent on all
        buses before the hook runs once and the replies are taken.  Best effort: every
        frame attempted.  True if all were sent."""
        members = [m for m in self.members if m.member_open]
        steps = [m.member_safe_frames() for m in members]
        hook, ok = self.on_sent, True
        prev, self._io_thread = self._io_thread, threading.get_ident()
        try:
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
        finally:
            self._io_thread = prev
        return ok

    def _event(self, kind: str, message: str, drive: str | None = None,
               level: str = "info") -> None:
        log_event(self._recorder, self._time_ns, kind, message, drive=drive, level=level)
