"""Packet loss and delay on an emulated sensor's outgoing datagrams (the kernel here has no
netem, so the emulator makes them itself).

:class:`Impairment` is the setting (loss fraction, fixed delay, uniform jitter);
:class:`ImpairedSender` applies it per datagram: two seeded uniform draws per datagram
(one for loss, one for jitter, always both, so the drop pattern of a seed does not depend
on the delay settings), then the datagram is sent now, dropped, or queued until it is due.
Queued datagrams leave in submission order: a datagram is never due before the one queued
ahead of it (jitter delays, it never reorders).  :meth:`ImpairedSender.pump` sends the ones
that are due and says when the next one is, so the emulator's loop waits on the earlier of
its next sample and the next due datagram and a delay never blocks the stream.

Counters: ``sent`` (left the socket), ``dropped`` (loss draws and a full queue),
``delayed`` (went through the queue with a delay > 0), ``pending`` (queued now),
``send_errors`` (a due datagram the socket refused: lost, but not by a draw).
"""

from __future__ import annotations

import threading
import time
from collections import deque
from dataclasses import dataclass
from typing import Callable

import numpy as np

from .rdt_protocol import int_arg, real_arg

MAX_DELAY_S = 10.0      # a longer "delay" is an outage: use loss 1.0 for that
MAX_PENDING = 100_000   # bounds the queue (10 s at 10 kHz)
_STREAM = 0x4C494E4B    # "LINK": the draws' stream within a seed


@dataclass(frozen=True)
class Impairment:
    """loss: fraction of datagrams dropped, 0..1; delay_s: fixed one-way delay, 0..10 s;
    jitter_s: extra delay drawn uniformly in [0, jitter_s), 0..10 s.  Bad values raise
    TypeError / ValueError naming the field."""

    loss: float = 0.0
    delay_s: float = 0.0
    jitter_s: float = 0.0

    def __post_init__(self):
        object.__setattr__(self, "loss", real_arg("Impairment", "loss", self.loss,
                                                  ge=0.0, le=1.0))
        for name in ("delay_s", "jitter_s"):
            object.__setattr__(self, name, real_arg("Impairment", name, getattr(self, name),
                                                    ge=0.0, le=MAX_DELAY_S))


class ImpairedSender:
    """:param send: ``send(datagram, address)``, e.g. a socket's ``sendto``.
    :param seed: the draws' seed, an integer >= 0.
    :param time_ns: the clock due times are on, integer ns (monotonic by default; a
        simulated clock's ``now_ns`` makes the delays lock-step and exact).
    """

    def __init__(self, send: Callable[[bytes, tuple], object], seed: int = 0,
                 impairment: Impairment = Impairment(),
                 time_ns: Callable[[], int] = time.monotonic_ns):
        if not callable(send) or not callable(time_ns):
            raise TypeError("ImpairedSender: send and time_ns must be callable")
        if not isinstance(impairment, Impairment):
            raise TypeError(f"ImpairedSender: impairment must be an Impairment, "
                            f"got {impairment!r}")
        self._send = send
        # a stream of its own: the same seed also drives e.g. the emulator's sensor noise
        self._rng = np.random.default_rng([int_arg("ImpairedSender", "seed", seed, 0), _STREAM])
        self._time_ns = time_ns
        self._lock = threading.Condition()
        self._queue: deque[tuple[int, bytes, tuple]] = deque()   # (due ns, datagram, to)
        self._impairment = impairment
        self.sent = 0
        self.dropped = 0
        self.delayed = 0
        self.overflow = 0      # queued datagrams dropped because the queue was full
        self.send_errors = 0   # queued datagrams the socket refused when they were due

    @property
    def impairment(self) -> Impairment:
        return self._impairment

    @impairment.setter
    def impairment(self, value: Impairment) -> None:
        if not isinstance(value, Impairment):
            raise TypeError(f"ImpairedSender: impairment must be an Impairment, got {value!r}")
        self._impairment = value      # one reference swap: a datagram sees old or new, whole

    @property
    def pending(self) -> int:
        return len(self._queue)

    def snapshot(self) -> dict:
        """The counters at one instant: sent, dropped, delayed, pending, overflow,
        send_errors."""
        with self._lock:
            return {"sent": self.sent, "dropped": self.dropped, "delayed": self.delayed,
                    "pending": len(self._queue), "overflow": self.overflow,
                    "send_errors": self.send_errors}

    def submit(self, datagram: bytes, address: tuple) -> bool:
        """Drop, send or queue ``datagram``; False if it was dropped."""
        imp = self._impairment
        with self._lock:
            u_loss, u_jitter = self._rng.random(2)
            if u_loss < imp.loss:
                self.dropped += 1
                return False
            delay = imp.delay_s + u_jitter * imp.jitter_s
            if delay <= 0.0 and not self._queue:
                try:
                    self._send(datagram, address)
                    self.sent += 1
                except OSError:        # no route / the peer went away: lost, as on a wire
                    self.send_errors += 1
                return True
            due = self._time_ns() + round(delay * 1e9)
            if self._queue:
                due = max(due, self._queue[-1][0])      # in order: never before the one ahead
            if len(self._queue) >= MAX_PENDING:
                self.overflow += 1
                self.dropped += 1
                return False
            self._queue.append((due, datagram, address))
            if delay > 0.0:
                self.delayed += 1
        self.pump()
        return True

    def pump(self) -> float | None:
        """Send every queued datagram that is due; -> seconds until the next one is due
        (None: the queue is empty)."""
        with self._lock:
            now = self._time_ns()
            while self._queue and self._queue[0][0] <= now:
                _, datagram, address = self._queue.popleft()
                try:
                    self._send(datagram, address)
                    self.sent += 1
                except OSError:        # the peer went away: lost, as on a wire
                    self.send_errors += 1
            if not self._queue:
                self._lock.notify_all()
                return None
            return (self._queue[0][0] - now) * 1e-9

    def wait_empty(self, timeout: float) -> bool:
        """Wait until every queued datagram has left (``timeout`` >= 0 s; someone must be
        pumping, e.g. the emulator's stream thread); False on timeout."""
        timeout = real_arg("ImpairedSender.wait_empty", "timeout", timeout, ge=0.0)
        with self._lock:
            return self._lock.wait_for(lambda: not self._queue, timeout)

    def clear(self) -> int:
        """Forget the queued datagrams (e.g. a sensor reboot); -> how many."""
        with self._lock:
            n = len(self._queue)
            self._queue.clear()
            return n
