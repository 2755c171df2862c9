"""Frame I/O of the drive bus: one frame to every drive, the replies collected
and classified.

:class:`FrameIO` does the transport jobs, each in one method:

* :meth:`~FrameIO.transact` -- drain stale frames, send ``frames[i]`` to drive
  *i*, run the lock-step hook, collect one reply per drive (with a hook: what
  is queued when it returns; without: until ``reply_timeout_s`` after sending);
* :meth:`~FrameIO.accept` -- classify one received frame: only standard-id
  data frames on the host id, of a reply length the drive is configured for,
  naming a configured drive, are replies; everything else is counted in
  :class:`~drivers.bus_stats.FrameCounters` and ignored;
* :meth:`~FrameIO.drain` -- frames queued before a transaction are counted as
  stale and never taken as its replies;
* early replies -- MIT replies carry no sequence number, so the late reply of the
  previous cycle, arriving after this cycle's commands went out, looks like this
  cycle's; one that comes sooner than the wire could carry the commands up to its
  drive and the reply (no stuffing, at ``bitrate``) cannot be this cycle's: it is
  counted (``FrameCounters.early``) and kept (its state is one period old);
* :meth:`~FrameIO.send_best_effort` -- the safe-state frames: every frame is
  attempted even if some fail, replies are optional.

Every frame sent and received goes to the recorder (:attr:`FrameIO.recorder`).
What a missing or bad reply means (watchdog, faults, safe state) is decided by
:class:`~drivers.drive_bus.DriveBus`.
"""

from __future__ import annotations

import time
from typing import Callable, Sequence

import can

from .bus_recording import BusRecorder
from .bus_stats import FrameCounters
from .can_timing import frame_bits
from .drive_config import BusConfig, DriveSpec
from .mit_protocol import REPLY_LENGTHS, MitReply, unpack_reply

#: {drive index: (decoded reply, t_ns received)}
Replies = dict[int, tuple[MitReply, int]]


class FrameIO:
    """Sends to and receives from the configured drives on a python-can bus
    (given per call: the bus opens and closes with the drive bus' lifecycle).

    :param counters: frame counters to update (the drive bus' ``stats.frames``).
    :param time_ns: clock of the frame timestamps.
    """

    #: a collect that reaches its deadline with replies missing waits this much longer, once
    #: [s] (see :meth:`collect`)
    grace_s: float = 50e-6

    def __init__(self, drives: Sequence[DriveSpec], bus_config: BusConfig,
                 counters: FrameCounters, time_ns: Callable[[], int],
                 recorder: BusRecorder | None = None):
        self.drives: tuple[DriveSpec, ...] = tuple(drives)
        self.counters = counters
        self.recorder = recorder
        self._time_ns = time_ns
        self._host_id = bus_config.host_id
        self._timeout_s = bus_config.reply_timeout_s
        self._by_id = {d.can_id: i for i, d in enumerate(self.drives)}
        self._lengths = [REPLY_LENGTHS if d.reply_length is None else (d.reply_length,)
                         for d in self.drives]
        #: the earliest a reply of this cycle can arrive after the first command was sent:
        #: the commands up to its drive, then its reply, on the wire (no stuffing)
        rate = bus_config.bitrate
        self._earliest_ns = None if not rate else [
            int(((i + 1) * frame_bits(8) + frame_bits(min(self._lengths[i]))) / rate * 1e9)
            for i in range(len(self.drives))]

    def drain(self, bus: can.BusABC) -> None:
        """Frames queued before a transaction (late replies, other nodes) are
        classified and counted, but never taken as this cycle's replies."""
        while (msg := bus.recv(timeout=0)) is not None:
            self.counters.stale += 1
            self.accept(msg, {})

    def transact(self, bus: can.BusABC, frames: Sequence[bytes],
                 hook: Callable[[], None] | None) -> tuple[Replies, int, int | None]:
        """Send frames[i] to drive i, run the hook, collect replies.
        Returns ({drive index: (reply, t_ns)}, t_ns at send, latency ns or None).
        A send error is counted and raised (:class:`can.CanError`)."""
        t_ns, t0 = self.send(bus, frames)
        if hook is not None:
            hook()
        replies, latency = self.collect(bus, t0, hooked=hook is not None)
        return replies, t_ns, latency

    def send(self, bus: can.BusABC, frames: Sequence[bytes]) -> tuple[int, int]:
        """The first half of :meth:`transact` (a :class:`~drivers.drive_group.DriveGroup`
        sends on every bus before it collects): drain stale frames, send frames[i] to drive
        i.  Returns (t_ns at send, wall-clock monotonic ns at send).  (Keeping late replies
        for the next booking instead made exp2's emulated time scaling track 0.3–0.9 rad off:
        the drain stays.)"""
        rec = self.recorder
        fr = self.counters
        self.drain(bus)
        t_ns = self._time_ns()
        t0 = time.monotonic_ns()
        msgs = [can.Message(arbitration_id=d.can_id, data=data, is_extended_id=False)
                for d, data in zip(self.drives, frames)]
        many = getattr(bus, "send_many", None)  # one write for them all (ChunkedSlcanBus)
        batches = [msgs] if many is not None else [[m] for m in msgs]
        try:
            for batch in batches:
                if many is not None:
                    many(batch)
                else:
                    bus.send(batch[0])
                fr.sent += len(batch)
                if rec is not None:
                    for m in batch:
                        rec.log_can_frame("tx", m.arbitration_id, bytes(m.data), t_ns)
        except can.CanError:
            fr.send_errors += 1
            raise
        return t_ns, t0

    def collect(self, bus: can.BusABC, t0: int, hooked: bool) -> tuple[Replies, int | None]:
        """The second half of :meth:`transact`: the replies (``hooked``: what is queued now,
        the lock-step hook has run; else until every drive answered or ``reply_timeout_s``
        after ``t0``) and the latency from ``t0`` to the last one (None if one is missing)."""
        replies: Replies = {}
        n = len(self.drives)
        t_last = None
        if hooked:
            while True:
                msg = bus.recv(timeout=0)
                if msg is None:
                    break
                if self.accept(msg, replies):
                    t_last = time.monotonic_ns()
        else:
            deadline = t0 + int(self._timeout_s * 1e9)
            earliest = self._earliest_ns
            # first all that is queued: in a pipelined cycle a late reply of the cycle before
            # may wait ahead of this cycle's, and the newest per drive must win (a queue read
            # only until every drive answered once would fall behind for good)
            while (msg := bus.recv(timeout=0)) is not None:
                if self.accept(msg, replies):
                    t_last = time.monotonic_ns()
            graced = False
            while len(replies) < n:
                # past the deadline still take what is queued already: a group collects its
                # buses one after the other, and the replies a later bus got in time wait in
                # its queue while an earlier bus is read
                left = max(0.0, (deadline - time.monotonic_ns()) * 1e-9)
                if left < self.grace_s and not graced:
                    # and wait a little once: a serial port's bytes reach the reader through a
                    # kernel worker that a real-time loop which has not blocked since its
                    # send has kept from running (the replies are there, not readable yet)
                    left, graced = self.grace_s, True
                msg = bus.recv(timeout=left)
                if msg is None:
                    break
                if self.accept(msg, replies):
                    t_last = time.monotonic_ns()
                    i = self._by_id.get(msg.data[0]) if earliest is not None else None
                    if i is not None and t_last - t0 < earliest[i]:
                        self.counters.early += 1
        latency = None if t_last is None or len(replies) < n else t_last - t0
        return replies, latency

    def accept(self, msg: can.Message, replies: dict) -> bool:
        """Classify one received frame; store it if it is a valid reply."""
        fr = self.counters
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

    def send_best_effort(self, bus: can.BusABC, frames: Sequence[bytes],
                         hook: Callable[[], None] | None) -> bool:
        """Send frames[i] to drive i, every one even if some fail, then take what
        replies come (run the hook, or wait up to ``reply_timeout_s``); errors while
        receiving are ignored.  True if every frame was sent."""
        ok = self.send_all(bus, frames)
        try:
            if hook is not None:
                hook()
        except Exception:  # noqa: BLE001 - replies are optional here
            pass
        self.collect_any(bus, hooked=hook is not None)
        return ok

    def send_all(self, bus: can.BusABC, frames: Sequence[bytes]) -> bool:
        """The sending half of :meth:`send_best_effort`: every frame attempted."""
        ok = True
        t_ns = self._time_ns()
        for d, data in zip(self.drives, frames):
            try:
                bus.send(can.Message(arbitration_id=d.can_id, data=data, is_extended_id=False))
                self.counters.sent += 1
                if self.recorder is not None:
                    self.recorder.log_can_frame("tx", d.can_id, data, t_ns)
            except Exception:  # noqa: BLE001 - keep trying the other drives
                self.counters.send_errors += 1
                ok = False
        return ok

    def collect_any(self, bus: can.BusABC, hooked: bool) -> None:
        """The receiving half of :meth:`send_best_effort`: replies taken and counted if
        they come, errors ignored."""
        got: dict = {}
        try:
            if hooked:
                while (msg := bus.recv(timeout=0)) is not None:
                    self.accept(msg, got)
            else:
                deadline = time.monotonic() + self._timeout_s
                while len(got) < len(self.drives) and (left := deadline - time.monotonic()) > 0:
                    msg = bus.recv(timeout=left)
                    if msg is None:
                        break
                    self.accept(msg, got)
        except Exception:  # noqa: BLE001 - replies are optional here
            pass
