"""N MIT-mode drives on one python-can bus: lifecycle, synchronous cycle, safety.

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
* NaN / inf in any command field -> :class:`NonFiniteCommandFault`, a field that
  is no number (None, ...) or commands that do not match the drives ->
  :class:`InvalidCommandFault`; nothing of that cycle is sent;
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
configured for, naming a configured drive, are taken as replies; everything else
(extended-id or remote frames, wrong length or DLC, unknown drive id, foreign
arbitration id) is counted in :attr:`DriveBus.stats` and ignored.

The safe-state damping of a joint never exceeds its own ``kd_max`` (clamped, with
a warning and a ``safe_damping_clamped`` event).
"""

from __future__ import annotations

import enum
import math
import signal
import threading
import time
import warnings
from contextlib import contextmanager
from dataclasses import dataclass
from typing import Callable, Mapping, Protocol, Sequence

import can
import numpy as np

from .bus_stats import CycleStats
from .drive_config import DriveBusConfig, DriveSpec
from .faults import (BusErrorFault, BusSilentFault, CycleErrorFault, DriveErrorFault, DriveFault,
                     EmergencyStop, InvalidCommandFault, LifecycleError, NonFiniteCommandFault,
                     OutOfRangeFault, OverTemperatureFault, WatchdogFault)
from .mit_protocol import (ENTER_MOTOR_MODE, EXIT_MOTOR_MODE, REPLY_LENGTHS, ZERO_POSITION,
                           MitCommand, MitReply, pack_command, unpack_reply)


class BusState(enum.Enum):
    UNCONFIGURED = "unconfigured"
    CONFIGURED = "configured"
    ARMED = "armed"
    FAULTED = "faulted"
    CLOSED = "closed"


@dataclass(frozen=True, slots=True)
class JointCommand:
    """Reference for one joint, SI: the drive applies
    tau = kp (position - q) + kd (velocity - v) + torque_ff  (thesis eq. 4.13)."""

    position: float = 0.0
    velocity: float = 0.0
    kp: float = 0.0
    kd: float = 0.0
    torque_ff: float = 0.0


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


_FIELDS = ("position", "velocity", "kp", "kd", "torque_ff")


class DriveBus:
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
        self.recorder = recorder
        self._time_ns = time_ns
        self._bus = bus
        self._owns_bus = bus is None
        self._state = BusState.UNCONFIGURED
        self._fault: DriveFault | None = None
        self._by_id = {d.can_id: i for i, d in enumerate(self.drives)}
        self._by_name = {d.name: i for i, d in enumerate(self.drives)}
        self._clamps = [(d.limits.q_min, d.limits.q_max, d.limits.v_max, d.kp_max, d.kd_max,
                         d.limits.tau_max) for d in self.drives]
        self._safe_kd, self._safe_kd_note = _safe_damping(config)
        self._status: list[tuple[int | None, int | None]] = [(None, None)] * len(self.drives)
        self._missed = [0] * len(self.drives)
        self._silent = 0
        nan = float("nan")
        self._last: list[JointState] = [JointState(n, nan, nan, nan, 0, False) for n in self.names]
        self.stats = CycleStats(list(self.names), config.bus.period_s, stats_window)
        self._lock = threading.RLock()
        self._io_thread: int | None = None
        self._estop_pending: str | None = None
        self._sigint_prev = None
        self._sigint_installed = False
        b = config.bus
        self._host_id = b.host_id
        self._timeout_s = b.reply_timeout_s
        self._k = b.watchdog_cycles
        self._k_silent = b.k_silent
        self._margin = b.reply_margin
        self._max_temp = b.max_temperature_c
        self._lengths = [REPLY_LENGTHS if d.reply_length is None else (d.reply_length,)
                         for d in self.drives]

    # ------------------------------------------------------------------ state
    @property
    def state(self) -> BusState:
        return self._state

    @property
    def fault(self) -> DriveFault | None:
        """The fault that put the bus in FAULTED, if any."""
        return self._fault

    @property
    def last_states(self) -> tuple[JointState, ...]:
        return tuple(self._last)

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
            self._drain_stale()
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
            self._missed = [0] * len(self.drives)
            self._silent = 0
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
                cmds = self._ordered(commands)
                frames = self._pack_checked(cmds)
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
        """:meth:`cycle` from arrays (or scalars broadcast to all joints)."""
        n = len(self.drives)
        if self._state is BusState.ARMED:
            try:
                cols = [np.broadcast_to(np.asarray(x, dtype=float), (n,))
                        for x in (position, velocity, kp, kd, torque_ff)]
            except (TypeError, ValueError) as e:
                with self._operation():
                    self._fail(InvalidCommandFault(f"command arrays for {n} drives: {e}"))
        else:  # not armed: cycle() says why
            cols = [np.zeros(n)] * 5
        cmds = [JointCommand(float(a), float(b), float(c), float(d), float(e))
                for a, b, c, d, e in zip(*cols)]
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
        if self._sigint_installed:
            return
        if threading.current_thread() is not threading.main_thread():
            raise RuntimeError("install_sigint_handler() must be called from the main thread")

        def handler(signum, frame):
            if self._estop_pending is not None or self._state is BusState.FAULTED:
                prev = self._sigint_prev
                if callable(prev):
                    prev(signum, frame)
                return
            self.estop("SIGINT")

        self._sigint_prev = signal.signal(signal.SIGINT, handler)
        self._sigint_installed = True

    def uninstall_sigint_handler(self) -> None:
        if self._sigint_installed and threading.current_thread() is threading.main_thread():
            signal.signal(signal.SIGINT, self._sigint_prev or signal.default_int_handler)
            self._sigint_installed = False

    # ------------------------------------------------------------- internals
    def _ordered(self, commands) -> list[JointCommand]:
        if isinstance(commands, Mapping):
            missing = [n for n in self.names if n not in commands]
            extra = [n for n in commands if n not in self._by_name]
            if missing or extra:
                self._fail(InvalidCommandFault(
                    f"commands by name: missing {missing}, unknown {extra}"))
            return [commands[n] for n in self.names]
        cmds = list(commands)
        if len(cmds) != len(self.drives):
            self._fail(InvalidCommandFault(
                f"need {len(self.drives)} commands (one per drive), got {len(cmds)}"))
        return cmds

    def _pack_checked(self, cmds: list[JointCommand]) -> list[bytes]:
        """Refuse non-finite values (fault, nothing sent), clamp, pack."""
        isfinite = math.isfinite
        rows = []
        for d, c in zip(self.drives, cmds):
            try:
                row = (c.position, c.velocity, c.kp, c.kd, c.torque_ff)
                ok = isfinite(row[0] + row[1] + row[2] + row[3] + row[4])  # fast path
            except (AttributeError, TypeError):  # not a JointCommand, or a field is no number
                ok = False
            if not ok:
                row = self._checked_row(d, c)
            rows.append(row)
        frames = []
        refs = []
        clamped = 0
        for d, lim, (p0, v0, kp0, kd0, t0) in zip(self.drives, self._clamps, rows):
            q_min, q_max, v_max, kp_max, kd_max, t_max = lim
            p = q_min if p0 < q_min else (q_max if p0 > q_max else p0)
            v = -v_max if v0 < -v_max else (v_max if v0 > v_max else v0)
            kp = 0.0 if kp0 < 0.0 else (kp_max if kp0 > kp_max else kp0)
            kd = 0.0 if kd0 < 0.0 else (kd_max if kd0 > kd_max else kd0)
            t = -t_max if t0 < -t_max else (t_max if t0 > t_max else t0)
            if p != p0 or v != v0 or kp != kp0 or kd != kd0 or t != t0:
                clamped += 1
            frames.append(pack_command(MitCommand(p, v, kp, kd, t), d.model))
            refs.append((p, v, kp, kd, t))
        self.stats.frames.clamped += clamped
        if self.recorder is not None:
            cols = list(zip(*refs))
            self.recorder.log_reference(self.names, *cols, t_ns=self._time_ns())
        return frames

    def _checked_row(self, d: DriveSpec, c) -> tuple[float, ...]:
        """The slow path of :meth:`_pack_checked`: say which field is wrong."""
        out = []
        for f in _FIELDS:
            x = getattr(c, f, None)
            try:
                if isinstance(x, (str, bytes)):  # float("1") would pass: a string is a bug
                    raise TypeError
                xf = float(x)
            except (TypeError, ValueError):
                self._fail(InvalidCommandFault(
                    f"{f}={x!r} in {type(c).__name__} is not a number; nothing of this cycle "
                    "was sent", d.name))
            if not math.isfinite(xf):
                self._fail(NonFiniteCommandFault(
                    f"non-finite {f}={x!r} in command; nothing of this cycle was sent", d.name))
            out.append(xf)
        return tuple(out)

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

    def _drain_stale(self) -> None:
        """Frames queued before a transaction (late replies, other nodes) are
        classified and counted, but never taken as this cycle's replies."""
        bus = self._bus
        while (msg := bus.recv(timeout=0)) is not None:
            self.stats.frames.stale += 1
            self._accept(msg, {})

    def _transact(self, frames: Sequence[bytes], on_sent: Callable[[], None] | None = None
                  ) -> tuple[dict[int, tuple[MitReply, int]], int, int | None]:
        """Send frames[i] to drive i, run the hook, collect replies.
        Returns ({drive index: (reply, t_ns)}, t_ns at send, latency ns or None)."""
        bus = self._bus
        rec = self.recorder
        hook = on_sent if on_sent is not None else self.on_sent
        prev, self._io_thread = self._io_thread, threading.get_ident()
        try:
            self._drain_stale()
            t_ns = self._time_ns()
            t0 = time.monotonic_ns()
            for d, data in zip(self.drives, frames):
                msg = can.Message(arbitration_id=d.can_id, data=data, is_extended_id=False)
                try:
                    bus.send(msg)
                except can.CanError:
                    self.stats.frames.send_errors += 1
                    raise
                self.stats.frames.sent += 1
                if rec is not None:
                    rec.log_can_frame("tx", d.can_id, data, t_ns)
            replies: dict[int, tuple[MitReply, int]] = {}
            n = len(self.drives)
            t_last = None
            if hook is not None:
                hook()
                while True:
                    msg = bus.recv(timeout=0)
                    if msg is None:
                        break
                    if self._accept(msg, replies):
                        t_last = time.monotonic_ns()
            else:
                deadline = t0 + int(self._timeout_s * 1e9)
                while len(replies) < n:
                    left = (deadline - time.monotonic_ns()) * 1e-9
                    if left <= 0:
                        break
                    msg = bus.recv(timeout=left)
                    if msg is None:
                        break
                    if self._accept(msg, replies):
                        t_last = time.monotonic_ns()
            latency = None if t_last is None or len(replies) < n else t_last - t0
            return replies, t_ns, latency
        finally:
            self._io_thread = prev

    def _accept(self, msg: can.Message, replies: dict) -> bool:
        """Classify one received frame; store it if it is a valid reply."""
        fr = self.stats.frames
        fr.received += 1
        data = bytes(msg.data)
        t_ns = self._time_ns()
        if self.recorder is not None:
            self.recorder.log_can_frame("rx", msg.arbitration_id, data, t_ns)
        if msg.is_error_frame:
            fr.error_frames += 1
            return False
        if msg.is_extended_id:  # MIT drives reply on 11-bit ids: a 29-bit frame is another node's
            fr.extended_id += 1
            return False
        if msg.is_remote_frame:
            fr.remote_frames += 1
            return False
        if self._host_id is not None and msg.arbitration_id != self._host_id:
            fr.foreign_id += 1
            return False
        if len(data) not in REPLY_LENGTHS or msg.dlc != len(data):
            fr.malformed_length += 1
            return False
        i = self._by_id.get(data[0])
        if i is None:
            fr.unknown_id += 1
            return False
        if len(data) not in self._lengths[i]:
            fr.malformed_length += 1
            return False
        if i in replies:
            fr.duplicates += 1
        replies[i] = (unpack_reply(data, self.drives[i].model), t_ns)
        return True

    def _update_states(self, replies: dict[int, tuple[MitReply, int]], t_ns: int,
                       check: bool) -> CycleResult:
        missing = []
        status_changed = False
        for i, d in enumerate(self.drives):
            r = replies.get(i)
            if r is None:
                old = self._last[i]
                self._last[i] = JointState(d.name, old.position, old.velocity, old.torque,
                                           old.t_ns, False, old.temperature_raw, old.error_code,
                                           old.temperature_c)
                self._missed[i] += 1
                self.stats.missed_replies[d.name] += 1
                missing.append(d.name)
                continue
            rep, t_rx = r
            self._missed[i] = 0
            self._last[i] = JointState(d.name, rep.position, rep.velocity, rep.torque, t_rx, True,
                                       rep.temperature_raw, rep.error_code,
                                       d.model.temperature_c(rep.temperature_raw))
            status = (rep.temperature_raw, rep.error_code)
            if status != self._status[i]:
                self._status[i] = status
                status_changed = rep.temperature_raw is not None or status_changed
        s = self._last
        if self.recorder is not None and len(missing) < len(self.drives):
            self.recorder.log_joint_states(self.names, [x.position for x in s],
                                           [x.velocity for x in s], [x.torque for x in s], t_ns)
            if status_changed and hasattr(self.recorder, "log_drive_status"):
                self.recorder.log_drive_status(self.names, [x.temperature_c for x in s],
                                               [x.error_code for x in s], t_ns)
        if check:
            for i, d in enumerate(self.drives):
                if i in replies:
                    self._check_reply(d, s[i])
            self._silent = self._silent + 1 if len(replies) == 0 else 0
            if self._silent >= self._k_silent:
                self._fail(BusSilentFault(f"no frame from any drive for {self._silent} "
                                          "consecutive cycles"))
            for i, d in enumerate(self.drives):
                if self._missed[i] >= self._k:
                    self._fail(WatchdogFault(f"no reply for {self._missed[i]} consecutive "
                                             f"cycles (CAN id {d.can_id})", d.name))
        return CycleResult(t_ns, tuple(self._last), tuple(missing))

    def _check_reply(self, d: DriveSpec, st: JointState) -> None:
        why = self._out_of_range(d, st)
        if why:
            self._fail(OutOfRangeFault(why, d.name))
        if st.error_code:
            self._fail(DriveErrorFault(f"drive reports error code {st.error_code} "
                                       f"(0x{st.error_code:02x}) in its reply", d.name))
        if st.temperature_c is not None and st.temperature_c > self._max_temp:
            self._fail(OverTemperatureFault(
                f"drive reports {st.temperature_c:.0f} °C (raw {st.temperature_raw}), above the "
                f"limit {self._max_temp:g} °C", d.name))

    def _out_of_range(self, d: DriveSpec, r) -> str | None:
        lim, m = d.limits, self._margin
        if not lim.q_min - m.position <= r.position <= lim.q_max + m.position:
            return (f"reply position {r.position:.4f} rad outside "
                    f"[{lim.q_min}, {lim.q_max}] +- {m.position} rad")
        if abs(r.velocity) > lim.v_max + m.velocity:
            return f"reply velocity {r.velocity:.4f} rad/s beyond +-({lim.v_max} + {m.velocity})"
        if abs(r.torque) > lim.tau_max + m.torque:
            return f"reply torque {r.torque:.4f} N m beyond +-({lim.tau_max} + {m.torque})"
        return None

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
        b = self.config.bus
        damp = [pack_command(MitCommand(0.0, 0.0, 0.0, kd, 0.0), d.model)
                for d, kd in zip(self.drives, self._safe_kd)]
        ok = True
        for frames in [damp] * b.safe_damping_cycles + [[EXIT_MOTOR_MODE] * len(self.drives)]:
            ok &= self._best_effort(frames)
        return ok

    def _best_effort(self, frames: list[bytes]) -> bool:
        bus = self._bus
        ok = True
        t_ns = self._time_ns()
        prev, self._io_thread = self._io_thread, threading.get_ident()
        try:
            for d, data in zip(self.drives, frames):
                try:
                    bus.send(can.Message(arbitration_id=d.can_id, data=data, is_extended_id=False))
                    self.stats.frames.sent += 1
                    if self.recorder is not None:
                        self.recorder.log_can_frame("tx", d.can_id, data, t_ns)
                except Exception:  # noqa: BLE001 - keep trying the other drives
                    self.stats.frames.send_errors += 1
                    ok = False
            got: dict = {}
            try:
                if self.on_sent is not None:
                    self.on_sent()
                    while (msg := bus.recv(timeout=0)) is not None:
                        self._accept(msg, got)
                else:
                    deadline = time.monotonic() + self._timeout_s
                    while len(got) < len(self.drives) and (left := deadline - time.monotonic()) > 0:
                        msg = bus.recv(timeout=left)
                        if msg is None:
                            break
                        self._accept(msg, got)
            except Exception:  # noqa: BLE001 - replies are optional here
                pass
        finally:
            self._io_thread = prev
        return ok

    def _event(self, kind: str, message: str, drive: str | None = None,
               level: str = "info") -> None:
        if self.recorder is not None:
            try:
                self.recorder.log_event(kind, message, self._time_ns(), drive=drive, level=level)
            except Exception:  # noqa: BLE001 - logging must never block a safe stop
                pass


def _safe_damping(config: DriveBusConfig) -> tuple[list[float], str]:
    """Safe-state Kd per drive, never above the joint's own ``kd_max``, and a note
    naming the drives whose configured damping was clamped (warned once here)."""
    kds, clamped = [], []
    for d in config.drives:
        want = config.bus.damping_kd if d.damping_kd is None else d.damping_kd
        kd = min(want, d.kd_max)
        if kd < want:
            clamped.append(f"{d.name} {want:g} -> {kd:g}")
        kds.append(kd)
    note = ""
    if clamped:
        note = ("safe-state damping Kd clamped to the joints' kd_max [N m s/rad]: "
                + ", ".join(clamped))
        warnings.warn(note, stacklevel=3)
    return kds, note
