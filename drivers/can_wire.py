"""An emulated classic CAN wire: frames of all nodes serialised in arbitration
order at a bitrate, each taking its frame time (:mod:`drivers.can_timing`).

:class:`CanWire` keeps the frames waiting for the bus and the one on it, in
*wire time* (seconds of a monotonic clock, the same one the caller uses): a
frame that becomes ready while the bus is busy waits for the end of the frame
on the bus (whose bit count includes the 3-bit interframe space); when the bus
goes idle, each node offers its oldest ready frame and the one with the highest
priority (lowest identifier, see :func:`arbitration_key`) wins; a frame becoming
ready while the bus is idle starts at once.  The frame's wire time is ``bits / bitrate`` with stuffing
``"exact"`` (this frame's own stuff bits), ``"worst"`` or ``"none"``.

:meth:`CanWire.advance` plays the wire forward to ``now``: each completed
frame goes to the ``on_delivered`` callback at its completion time (which may
submit new frames, e.g. a drive's reply, ready at or after that time), so
delivery is never earlier than the wire allows, however late the caller runs.
:class:`WireStats` counts frames, data bytes, bits and busy time.
"""

from __future__ import annotations

import itertools
from collections import deque
from dataclasses import dataclass, field
from typing import Callable

from .can_timing import STUFFING_MODES, frame_bits, frame_bits_exact

__all__ = ["CanWire", "WireFrame", "WireStats", "arbitration_key"]


@dataclass(slots=True)
class WireFrame:
    """One frame on the emulated wire.  ``source`` says who sent it (e.g.
    ``"host"`` or a drive's CAN id); times are wire times [s]."""

    can_id: int
    data: bytes = b""
    extended: bool = False
    remote: bool = False
    dlc: int | None = None
    source: object = None
    t_ready: float = 0.0
    t_start: float = 0.0
    t_end: float = 0.0
    bits: int = 0


def arbitration_key(f: WireFrame) -> tuple[int, ...]:
    """Bitwise arbitration as a sort key (0 = dominant wins): the 11 base id bits;
    then RTR of a standard frame vs SRR (recessive) of an extended one; then IDE
    (standard dominant); then the 18 extension bits and the extended RTR."""
    if f.extended:
        return (f.can_id >> 18, 1, 1, f.can_id & 0x3FFFF, int(f.remote))
    return (f.can_id, int(f.remote), 0, 0, 0)


@dataclass
class WireStats:
    frames: int = 0
    data_bytes: int = 0
    bits: int = 0
    busy_s: float = 0.0
    frames_by_source: dict = field(default_factory=dict)
    max_pending: int = 0
    same_id_contention: int = 0   # two ready frames with one arbitration key: a real bus errors

    def as_dict(self, elapsed_s: float) -> dict:
        return {"frames": self.frames, "data_bytes": self.data_bytes, "bits": self.bits,
                "busy_s": self.busy_s, "elapsed_s": elapsed_s,
                "busy_fraction": self.busy_s / elapsed_s if elapsed_s > 0 else 0.0,
                "frames_by_source": {str(k): v for k, v in self.frames_by_source.items()},
                "max_pending": self.max_pending,
                "same_id_contention": self.same_id_contention}


class CanWire:
    """The emulated bus (see module doc).

    :param bitrate: bit/s (the adapter's S command may change it while closed).
    :param stuffing: ``"exact"``, ``"worst"`` or ``"none"``.
    :param on_delivered: called with each completed :class:`WireFrame`.
    :param max_pending: transmit queue size; :meth:`submit` refuses beyond it.
    """

    def __init__(self, bitrate: float, stuffing: str = "exact",
                 on_delivered: Callable[[WireFrame], None] | None = None,
                 max_pending: int = 64):
        if stuffing not in STUFFING_MODES:
            raise ValueError(f"stuffing must be one of {STUFFING_MODES}, got {stuffing!r}")
        self.bitrate = float(bitrate)
        self.stuffing = stuffing
        self.on_delivered = on_delivered
        self.max_pending = int(max_pending)
        self.stats = WireStats()
        # one FIFO per node (its frames in the order queued), (t_ready, seq, frame) each: only
        # the heads take part in arbitration, so a start costs the number of nodes, not of
        # frames waiting (a backlog must not make the emulator slower still)
        self._queues: dict[object, deque] = {}
        self._n_pending = 0
        self._seq = itertools.count()
        self._on_bus: WireFrame | None = None
        self._t_idle = float("-inf")
        self._stats_t0: float | None = None

    # ----------------------------------------------------------------- frames
    def bits_of(self, f: WireFrame) -> int:
        if self.stuffing == "exact":     # (its stuff count is cached: a held arm's frames repeat)
            return frame_bits_exact(f.can_id, f.data, extended=f.extended, remote=f.remote,
                                    dlc=f.dlc)
        return frame_bits(0 if f.remote else len(f.data), self.stuffing, f.extended)

    def submit(self, f: WireFrame) -> bool:
        """Queue ``f`` for the bus from ``f.t_ready`` on.  False (dropped) if the
        transmit queue is full."""
        if self._n_pending >= self.max_pending:
            return False
        seq = next(self._seq)
        key = ("seq", seq) if f.source is None else ("node", f.source)  # None: a node of its own
        q = self._queues.get(key)
        if q is None:
            q = self._queues[key] = deque()
        q.append((f.t_ready, seq, f))
        self._n_pending += 1
        if self._n_pending > self.stats.max_pending:
            self.stats.max_pending = self._n_pending
        return True

    @property
    def idle(self) -> bool:
        """Nothing on the bus and nothing waiting."""
        return self._on_bus is None and not self._n_pending

    def _first_ready(self) -> float | None:
        """The earliest time a node's oldest frame is ready (None: nothing waits)."""
        return min((q[0][0] for q in self._queues.values()), default=None)

    def next_event(self) -> float | None:
        """Wire time of the next thing :meth:`advance` would do (None: nothing)."""
        if self._on_bus is not None:
            return self._on_bus.t_end
        t = self._first_ready()
        return None if t is None else max(self._t_idle, t)

    def advance(self, now: float) -> int:
        """Play the wire up to ``now``; returns how many frames were delivered."""
        delivered = 0
        while True:
            f = self._on_bus
            if f is not None:
                if f.t_end > now:
                    return delivered
                self._on_bus = None
                self._account(f)
                delivered += 1
                if self.on_delivered is not None:
                    self.on_delivered(f)   # may submit frames ready at >= f.t_end
            t_ready = self._first_ready()
            if t_ready is None:
                return delivered
            t_start = max(self._t_idle, t_ready)
            if t_start > now:
                return delivered
            self._start(t_start)

    def _start(self, t_start: float) -> None:
        """Arbitration at ``t_start`` among the nodes' frames ready by then: each node
        (``source``) offers the oldest frame it queued (its controller transmits in the order
        written: a FIFO, as bxCAN with TXFP=1), a frame without a source is a node of its own;
        the lowest identifier wins.  (With identifier priority inside one node, a backlog after
        a stall would starve its highest id behind the next cycles' lower ones.)"""
        queues = self._queues
        if len(queues) == 1:                 # one node waiting (most starts): no arbitration
            key = next(iter(queues))
        else:
            offers = [(arbitration_key(q[0][2]), q[0][1], key) for key, q in queues.items()
                      if q[0][0] <= t_start]
            offers.sort()
            _, _, key = offers[0]
            if len(offers) > 1 and offers[1][0] == offers[0][0]:
                self.stats.same_id_contention += 1
        q = queues[key]
        winner = q.popleft()[2]
        if not q:
            del self._queues[key]
        self._n_pending -= 1
        winner.t_start = t_start
        winner.bits = self.bits_of(winner)
        winner.t_end = t_start + winner.bits / self.bitrate
        self._t_idle = winner.t_end
        self._on_bus = winner

    def _account(self, f: WireFrame) -> None:
        s = self.stats
        s.frames += 1
        s.data_bytes += 0 if f.remote else len(f.data)
        s.bits += f.bits
        s.busy_s += f.t_end - f.t_start
        s.frames_by_source[f.source] = s.frames_by_source.get(f.source, 0) + 1

    def clear(self) -> int:
        """Drop everything waiting (channel closed); the frame on the bus finishes.
        Returns how many frames were dropped."""
        n = self._n_pending
        self._queues.clear()
        self._n_pending = 0
        return n

    # ------------------------------------------------------------------ stats
    def reset_stats(self, now: float) -> None:
        self.stats = WireStats()
        self._stats_t0 = now

    def stats_dict(self, now: float) -> dict:
        t0 = now if self._stats_t0 is None else self._stats_t0
        d = self.stats.as_dict(now - t0)
        d.update(bitrate=self.bitrate, stuffing=self.stuffing, pending=self._n_pending)
        return d
