"""Loop clocks with one interface for simulation and the real arm.

* :class:`SimClock` -- simulated time, advanced by the rig step (``tick()``),
  deterministic, never sleeps.
* :class:`RealTimeClock` -- fixed-rate loop on ``time.monotonic_ns()``; counts
  overruns (deadlines already passed when ``wait_next()`` is called).

Interface (:class:`LoopClock`): ``now_ns()``, ``wait_next()`` (alias
``tick()``), ``period_ns``, ``overruns``, ``cycles``.
"""

from __future__ import annotations

import time
from typing import Callable, Protocol


class LoopClock(Protocol):
    period_ns: int
    overruns: int
    cycles: int

    def now_ns(self) -> int: ...

    def wait_next(self) -> int: ...

    def tick(self) -> int: ...


class SimClock:
    """Simulated time in ns.  ``tick()`` / ``wait_next()`` advance it by one
    period (the simulated rig calls it once per world step) and return the new
    time.  Overruns cannot happen (always 0)."""

    def __init__(self, rate_hz: float = 1000.0, start_ns: int = 0):
        if rate_hz <= 0:
            raise ValueError("rate_hz must be > 0")
        self.period_ns = int(round(1e9 / rate_hz))
        self._t = int(start_ns)
        self.cycles = 0
        self.overruns = 0

    def now_ns(self) -> int:
        return self._t

    def now_s(self) -> float:
        return self._t * 1e-9

    def tick(self) -> int:
        self._t += self.period_ns
        self.cycles += 1
        return self._t

    wait_next = tick

    def advance(self, ns: int) -> int:
        """Jump forward by ``ns`` (not counted as cycles)."""
        if ns < 0:
            raise ValueError("time does not go backwards")
        self._t += int(ns)
        return self._t


class RealTimeClock:
    """Fixed-rate loop: ``wait_next()`` blocks until the next deadline
    ``t0 + k * period`` and returns it.

    If the deadline has already passed, that is an overrun: ``overruns`` is
    incremented and the schedule is re-anchored to now (the further deadlines
    that passed meanwhile are skipped, counted in ``missed_periods``) so a
    slow cycle does not cause a burst of catch-up cycles.  The wait sleeps until ``spin_ns`` before the
    deadline and busy-waits the rest, for sub-100 us jitter on a normal kernel.

    ``time_ns``/``sleep`` are injectable for tests.
    """

    #: a SCHED_FIFO thread's sleep overshoots by < 85 µs on these machines (p99, 0 timer
    #: slack): spinning longer only burns CPU another process of the rig may need
    SPIN_NS = 100_000

    def __init__(self, rate_hz: float = 1000.0, *, spin_ns: int | None = None,
                 time_ns: Callable[[], int] = time.monotonic_ns,
                 sleep: Callable[[float], None] = time.sleep):
        if rate_hz <= 0:
            raise ValueError("rate_hz must be > 0")
        self.period_ns = int(round(1e9 / rate_hz))
        self.spin_ns = int(self.SPIN_NS if spin_ns is None else spin_ns)
        self._time_ns = time_ns
        self._sleep = sleep
        self.overruns = 0
        self.missed_periods = 0
        self.cycles = 0
        self.max_lateness_ns = 0
        self._next: int | None = None

    def now_ns(self) -> int:
        return self._time_ns()

    def next_ns(self) -> int:
        """The next deadline (one period from now before the first wait): when a command that
        waits for the tick will leave."""
        return self._next if self._next is not None else self._time_ns() + self.period_ns

    def start(self) -> int:
        """(Re)anchor the schedule at now; the first deadline is one period later."""
        now = self._time_ns()
        self._next = now + self.period_ns
        return now

    def wait_next(self) -> int:
        if self._next is None:
            self.start()
        deadline = self._next
        now = self._time_ns()
        if now > deadline:
            late = now - deadline
            self.overruns += 1
            self.max_lateness_ns = max(self.max_lateness_ns, late)
            self.missed_periods += late // self.period_ns
            self._next = now + self.period_ns
            self.cycles += 1
            return now
        remaining = deadline - now
        if remaining > self.spin_ns:
            self._sleep((remaining - self.spin_ns) * 1e-9)
        while self._time_ns() < deadline:
            pass
        self._next = deadline + self.period_ns
        self.cycles += 1
        return deadline

    tick = wait_next
