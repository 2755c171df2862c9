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

import heapq
import itertools
from dataclasses import dataclass, field
from typing import Callable

from .can_timing import STUFFING_MODES, frame_bits, frame_bits_exact

__all__ = ["CanWire", "WireFrame", "WireStats", "arbitration_key"]


@dataclass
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
        self._pending: list[tuple[float, int, WireFrame]] = []  # heap by t_ready
        self._seq = itertools.count()
        self._on_bus: WireFrame | None = None
        self._t_idle = float("-inf")
        self._stats_t0: float | None = None

    # ----------------------------------------------------------------- frames
    def bits_of(self, f: WireFrame) -> int:
        n = 0 if f.remote else len(f.data)
        if self.stuffing == "exact":
            return frame_bits_exact(f.can_id, f.data, extended=f.extended, remote=f.remote,
                                    dlc=f.dlc)
        return frame_bits(n, self.stuffing, f.extended)

    def submit(self, f: WireFrame) -> bool:
        """Queue ``f`` for the bus from ``f.t_ready`` on.  False (dropped) if the
        transmit queue is full."""
        if len(self._pending) >= self.max_pending:
            return False
        heapq.heappush(self._pending, (f.t_ready, next(self._seq), f))
        self.stats.max_pending = max(self.stats.max_pending, len(self._pending))
        return True

    @property
    def idle(self) -> bool:
        """Nothing on the bus and nothing waiting."""
        return self._on_bus is None and not self._pending

    def next_event(self) -> float | None:
        """Wire time of the next thing :meth:`advance` would do (None: nothing)."""
        if self._on_bus is not None:
            return self._on_bus.t_end
        if self._pending:
            return max(self._t_idle, self._pending[0][0])
        return None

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
            if not self._pending:
                return delivered
            t_start = max(self._t_idle, self._pending[0][0])
            if t_start > now:
                return delivered
            self._start(t_start)

    def _start(self, t_start: float) -> None:
        """Arbitration at ``t_start`` among the nodes' frames ready by then: each node
        (``source``) offers the oldest frame it queued (its controller transmits in the order
        written: a FIFO, as bxCAN with TXFP=1), a frame without a source is a node of its own;
        the lowest identifier wins.  (With identifier priority inside one node, a backlog after
        a stall would starve its highest id behind the next cycles' lower ones.)"""
        ready = []
        while self._pending and self._pending[0][0] <= t_start:
            ready.append(heapq.heappop(self._pending))
        heads: dict = {}
        for e in ready:                       # e = (t_ready, seq, frame): the oldest per node
            key = e[1] if e[2].source is None else ("node", e[2].source)
            if key not in heads or e[1] < heads[key][1]:
                heads[key] = e
        offers = sorted(heads.values(), key=lambda e: (arbitration_key(e[2]), e[1]))
        win = offers[0]
        winner = win[2]
        if len(offers) > 1 and arbitration_key(offers[1][2]) == arbitration_key(winner):
            self.stats.same_id_contention += 1
        for e in ready:
            if e is not win:
                heapq.heappush(self._pending, e)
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
        n = len(self._pending)
        self._pending.clear()
        return n

    # ------------------------------------------------------------------ stats
    def reset_stats(self, now: float) -> None:
        self.stats = WireStats()
        self._stats_t0 = now

    def stats_dict(self, now: float) -> dict:
        t0 = now if self._stats_t0 is None else self._stats_t0
        d = self.stats.as_dict(now - t0)
        d.update(bitrate=self.bitrate, stuffing=self.stuffing, pending=len(self._pending))
        return d
