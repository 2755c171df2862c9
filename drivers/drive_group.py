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
methods own the policy (:class:`~drivers.drive_lifecycle.DriveLifecycle`, shared with
:class:`~drivers.drive_bus.DriveBus`), here over all buses: any fault on any bus (watchdog, bad reply,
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

import time
from typing import Callable, Sequence

import can

from .bus_recording import BusRecorder, log_references, log_states
from .bus_stats import CycleStats
from .command_frames import CommandPacker
from .drive_bus import DriveBus
from .drive_config import DriveBusConfig, DriveSpec
from .drive_lifecycle import BusState, DriveLifecycle
from .faults import DriveFault, InvalidCommandFault, NonFiniteCommandFault
from .joint_states import CycleResult, JointState

__all__ = ["DriveGroup", "on_channel"]


def on_channel(fault: DriveFault, channel: str) -> DriveFault:
    """``fault`` with its reason naming the bus it came from."""
    return type(fault)(f"on {channel}: {fault.reason}", fault.drive,
                       safe_state_reached=fault.safe_state_reached)


class DriveGroup(DriveLifecycle):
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

    _noun = "drive group"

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
        self._recorder = recorder
        self._init_lifecycle(on_sent, time_ns)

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

    # ------------------------------------------------------------------ hooks
    def _buses(self) -> tuple[DriveBus, ...]:
        return self.members

    def _open(self) -> None:
        """Configure every bus (each opens its python-can bus if none was given)."""
        for m in self.members:
            try:
                m.configure()
            except DriveFault as f:
                raise on_channel(f, m.channel) from f

    def _close_io(self) -> None:
        for m in self.members:
            m.member_mark(BusState.CONFIGURED if m.member_open else BusState.UNCONFIGURED)
            try:
                m.close()
            except Exception:  # noqa: BLE001 - close the other buses too
                pass

    def _pipelined(self) -> bool:
        return all(m.config.bus.pipelined for m in self.members)

    def _named(self, fault: DriveFault, member: DriveBus) -> DriveFault:
        return on_channel(fault, member.channel)

    def _send_error(self, member: DriveBus, error: can.CanError):
        raise can.CanOperationError(f"send failed on {member.channel}: {error}") from error

    def _where(self) -> str:
        return " of " + ", ".join(self.channels)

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
